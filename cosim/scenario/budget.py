"""Memory budgets: what a run or a sweep will allocate, computed before anything is allocated.

A run preallocates its arrays (:func:`cosim.loop.master.run_loop`): their size is the step count
``(stop - start) / h`` times a number of float64 words per step that depends on ``N`` and on
what the run logs. A sweep holds, in the parent, one planned run, one resolved scenario and
one summary row per run. ``cosim run`` and ``cosim sweep`` compare these sizes with a budget
and refuse, with one line and exit status 2, what would exceed it.

The budget is half the machine's memory (at most :data:`DEFAULT_CAP`, or
:data:`DEFAULT_UNKNOWN` where the memory cannot be read), or ``--max-memory SIZE``.
"""
from __future__ import annotations

import os
import re

from ..errors import ScenarioError

GiB = 1 << 30
DEFAULT_UNKNOWN = 4 * GiB
DEFAULT_CAP = 64 * GiB
MAX_BUDGET = 1 << 50   # 1 PiB: more than any machine has; a larger --max-memory is refused
WORD = 8               # bytes of one float64
ALLOCATOR = 1.25       # peak RSS over what is allocated: malloc keeps some freed memory (measured: 1.19)
# parent memory per planned sweep run: the Run, the resolved Scenario, its fingerprint text, the
# Task, the summary row (tracemalloc's peak over plan() and execute(): 10 KiB for the paper's scenario)
SWEEP_RUN_BYTES = 16 * 1024
SWEEP_SEGMENT_BYTES = 400  # per reference segment of each run's scenario (measured: 170)
_UNITS = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB", "ZiB", "YiB")
_SIZE = re.compile(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kmgtpe]?)(i?b)?\s*", re.IGNORECASE)


class BudgetError(ScenarioError):
    """A run or a sweep would allocate more memory than the budget."""


def parse_size(text: str) -> int:
    """``"512M"``, ``"4G"``, ``"1.5T"``, ``"64GiB"`` or a plain byte count -> bytes (units of 1024).

    Raises :class:`ValueError` with a one-line message for anything else, or a size that
    is 0 or above 1 EiB.
    """
    m = _SIZE.fullmatch(str(text))
    if m is None:
        raise ValueError(f"expected a size such as 512M, 4G or 1T, got {text!r}")
    value = float(m.group(1)) * 1024 ** " kmgtpe".index(m.group(2).lower() or " ")
    if not 1 <= value <= MAX_BUDGET:
        raise ValueError(f"expected a size from 1 byte to 1P (1 PiB), got {text!r}")
    return int(value)


def format_size(n: float) -> str:
    """Bytes as a short human-readable text: ``7.11 PiB``, ``512 MiB``, ``1.2e+300 B``."""
    n = float(n)
    for i, unit in enumerate(_UNITS):
        if abs(n) < 1024 ** (i + 1) or i == len(_UNITS) - 1:
            value = n / 1024 ** i
            if value >= 10000:  # beyond YiB
                return f"{n:.3g} B"
            return f"{value:.3g} {unit}" if i else f"{int(n)} B"
    raise AssertionError("unreachable")  # pragma: no cover


def machine_memory() -> int | None:
    """Physical memory in bytes (the cgroup limit when lower), or ``None`` if it cannot be read."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        total = None
    if total is not None and total <= 0:
        total = None
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                limit = int(f.read().strip())
        except (OSError, ValueError):  # absent, or "max"
            continue
        if limit > 0 and (total is None or limit < total):
            total = limit
    return total


def default_budget() -> int:
    """Half the machine's memory, at most 64 GiB; 4 GiB if the memory cannot be read."""
    total = machine_memory()
    return DEFAULT_UNKNOWN if total is None else min(total // 2, DEFAULT_CAP)


def _count(n: int) -> str:
    return str(n) if n < 10 ** 9 else f"{n:.3g}"


def _over(what: str, need: int, budget: int) -> str:
    return (f"{what} would allocate {format_size(need)}, above the memory budget of {format_size(budget)} "
            "(raise it with --max-memory SIZE, e.g. --max-memory 64G)")


# -- one run ------------------------------------------------------------------------------------
def _loop_words(scenario) -> tuple[int, int]:
    """Float64 words per step of :func:`cosim.loop.master.run_loop`: ``(peak, kept)``.

    ``peak`` is while the loop is set up (the reference grid is alive), ``kept`` what the
    returned :class:`~cosim.loop.master.RunResult` holds: ``t``, ``x`` (2N), ``u``, ``sigma``, ``F*``
    and, in closed loop, ``u_cmd``.
    """
    n = scenario.n
    ctrl = scenario.controller
    closed = not scenario.simulation.open_loop
    kept = 2 * n + 4 + closed           # + the commands u_cmd in closed loop
    peak = kept + 1 + (2 * n + 1)       # + time-grid temporary, + the reference grid F*..F*^(2N)
    if closed:
        peak += 3                       # the controller's two per-step terms (+ one being built)
        if scenario.simulation.input_delay:
            peak += 1                   # the delay's ring: input_delay <= steps values
        if ctrl.adaptive:
            peak += 2                   # its adaptive variant builds two more
    if scenario.disturbance:
        peak += n + 3                   # the forces on each mass, + one disturbance being sampled
    if scenario.noise.std > 0:
        peak += n                       # the measurement noise
    return peak, kept


def _write_words(scenario) -> int:
    """Float64 words per step to write ``results.csv`` and the metrics: the stacked columns, ``e``."""
    return 2 * scenario.n + 5 + (not scenario.simulation.open_loop) + 3


def _figure_words(scenario) -> int:
    """Float64 words per step while a figure is drawn: matplotlib copies each of its N + 2 lines
    about 10 times over (measured: 43 words per step for the paper's Fig. 2 with N = 3)."""
    return 12 * (scenario.n + 2)


def run_bytes(scenario, companion=None, figures: bool = True) -> int:
    """Peak bytes of the arrays of ``cosim run`` on ``scenario`` (and its open-loop ``companion``).

    The main run's result stays alive while the companion runs and while the files and then
    the figures are made, so the peak is the largest of these phases.
    """
    rows = scenario.steps + 1
    peak, kept = _loop_words(scenario)
    held = kept
    phases = [peak]
    if companion is not None:
        c_peak, c_kept = _loop_words(companion)
        phases.append(kept + c_peak)
        held += c_kept
    phases.append(held + _write_words(scenario))
    if figures:
        phases.append(held + _figure_words(scenario))
    return int(ALLOCATOR * WORD * rows * max(phases))


def check_run(scenario, companion=None, figures: bool = True, budget: int | None = None) -> int:
    """Raise :class:`BudgetError` if ``cosim run`` on ``scenario`` needs more than ``budget`` bytes.

    Returns the bytes it needs. ``budget`` ``None`` means :func:`default_budget`.
    """
    budget = default_budget() if budget is None else budget
    need = run_bytes(scenario, companion, figures)
    if need > budget:
        sim = scenario.simulation
        raise BudgetError(_over(f"simulation: {_count(scenario.steps)} steps (stop - start = "
                                f"{sim.stop - sim.start:g} s, step = {sim.step:g} s)", need, budget))
    return need


# -- a sweep --------------------------------------------------------------------------------------
def sweep_parent_bytes(runs: int, segments: int = 2) -> int:
    """Bytes the parent of a sweep holds for ``runs`` planned runs with ``segments`` reference segments each."""
    return runs * (SWEEP_RUN_BYTES + SWEEP_SEGMENT_BYTES * segments)


def sweep_size_problem(runs: int, parts: str, segments: int, budget: int | None = None) -> str | None:
    """The one-line problem of a sweep of ``runs`` runs (``parts``: how they multiply) above ``budget``."""
    budget = default_budget() if budget is None else budget
    need = sweep_parent_bytes(runs, segments)
    if need <= budget:
        return None
    return _over(f"sweep: {_count(runs)} runs ({parts}), for the planned runs and their summary rows,", need, budget)


def _worker_bytes(scenario) -> int:
    """Peak bytes of one sweep run in its worker: the loop, then its metrics (no files, no figures)."""
    peak, kept = _loop_words(scenario)
    return int(ALLOCATOR * WORD * (scenario.steps + 1) * max(peak, kept + 3))


def check_sweep_runs(runs, scenarios, workers: int, budget: int | None = None) -> int:
    """Raise :class:`BudgetError` if ``workers`` runs at a time, beside the parent's lists, exceed ``budget``.

    Each worker runs one scenario at a time, with no files and no figures: the largest
    run's arrays count ``workers`` times. Returns the bytes needed.
    """
    budget = default_budget() if budget is None else budget
    parent = sweep_parent_bytes(len(scenarios), max((len(s.reference.segments) for s in scenarios), default=0))
    sizes = [_worker_bytes(s) for s in scenarios]
    if not sizes:
        return parent
    i = max(range(len(sizes)), key=sizes.__getitem__)
    need = parent + workers * sizes[i]
    if need > budget:
        s, run = scenarios[i], runs[i]
        what = f"sweep: {len(scenarios)} planned runs"
        if workers:
            what = (f"sweep: {workers} worker{'s' if workers > 1 else ''} x run {run.index} "
                    f"({run.label() or 'the base scenario'}) of {_count(s.steps)} steps "
                    f"(step = {s.simulation.step:g} s), with {len(scenarios)} planned runs,")
        raise BudgetError(_over(what, need, budget))
    return need


def size_arg(text: str) -> int:
    """argparse ``type=`` for ``--max-memory``: :func:`parse_size`, a bad value is a usage error."""
    import argparse

    try:
        return parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


MAX_MEMORY_HELP = ("memory budget, e.g. 512M, 4G, 1T: a larger run or sweep is refused before it allocates "
                   "(default: half the machine's memory, at most 64G, here {default})")


def add_max_memory(parser) -> None:
    """The ``--max-memory SIZE`` option of ``cosim run`` and ``cosim sweep``."""
    parser.add_argument("--max-memory", type=size_arg, metavar="SIZE",
                        help=MAX_MEMORY_HELP.format(default=format_size(default_budget())))
