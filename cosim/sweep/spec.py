"""Sweep specs: TOML parsed into frozen dataclasses, every problem collected at once.

A spec names a base scenario, values applied to every run, and what varies::

    [sweep]
    name = "mismatch"
    base = "paper.toml"              # relative to the spec; omit for the paper's defaults
    metrics = ["final_abs_error", "u_total_variation_late"]

    [set]                            # every run (dotted scenario keys)
    "simulation.backend" = "inprocess"

    [[case]]                         # optional named variants, each a table of overrides
    label = "paper"
    set = { "controller.law" = "boundary_layer" }

    [[grid]]                         # a Cartesian product over the axes
    key = "plant.m_c"
    values = [0.07, 0.1, 0.13]       # or start, stop, num and scale = "linear" | "log"

    [monte_carlo]                    # seeded samples, combined with every grid point
    samples = 32
    seed = 1
    [[monte_carlo.param]]
    key = "noise.std"
    dist = "loguniform"              # "uniform" (low, high), "normal" (mean, std[, low, high])
    low = 1e-7
    high = 1e-3

    [figures]                        # optional; see :class:`FigureSpec`
    heatmap = ["plant.m_c", "plant.k"]

:func:`load_spec` raises :class:`~cosim.errors.ScenarioError` holding every problem,
one line each naming the item, the value and what is expected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..master import SCALAR_METRICS
from .axes import (Axis, Distribution, FigureSpec, fill_axis, only_keys, parse_axis, parse_distribution,
                   parse_figures, round_sig)

# scalar entries of cosim.master.metrics() a sweep can collect
METRICS = SCALAR_METRICS
DEFAULT_METRICS = ("max_abs_error_after_transient", "final_abs_error", "rms_error_after_transient",
                   "peak_abs_u", "u_total_variation_late", "loop_seconds")
_TABLES = ("sweep", "set", "case", "grid", "monte_carlo", "figures")


@dataclass(frozen=True)
class Case:
    """A named set of overrides, e.g. one controller variant."""

    label: str
    set: tuple   # ((key, value), ...)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, checked sweep spec."""

    name: str
    description: str = ""
    base: str | None = None            # absolute path of the base scenario, None = paper defaults
    set: tuple = ()                    # ((key, value), ...) applied to every run
    cases: tuple = ()                  # Case, ...
    grid: tuple = ()                   # Axis, ...
    samples: int = 0
    seed: int = 0
    random: tuple = ()                 # Distribution, ...
    metrics: tuple = DEFAULT_METRICS
    figures: FigureSpec = field(default_factory=FigureSpec)
    source: str = ""

    @property
    def varied_keys(self) -> tuple:
        """Every key a run's parameters are reported under, in spec order, without repeats."""
        keys = []
        for c in self.cases:
            keys += [k for k, _ in c.set]
        keys += [a.key for a in self.grid] + [d.key for d in self.random]
        return tuple(dict.fromkeys(keys))

    def scale_of(self, key: str) -> str:
        for a in (*self.grid, *self.random):
            if a.key == key:
                return a.scale
        return "linear"

    def to_dict(self) -> dict:
        """Plain tables (JSON/TOML-ready), used to fingerprint and compare specs."""
        return {
            "name": self.name, "description": self.description, "base": self.base,
            "set": {k: v for k, v in self.set},
            "cases": [{"label": c.label, "set": {k: v for k, v in c.set}} for c in self.cases],
            "grid": [{"key": a.key, "values": list(a.values), "scale": a.scale} for a in self.grid],
            "monte_carlo": {"samples": self.samples, "seed": self.seed,
                            "param": [{k: v for k, v in vars(d).items() if v is not None} for d in self.random]},
            "metrics": list(self.metrics),
            "figures": {"heatmap": self.figures.heatmap, "pareto": self.figures.pareto,
                        "error": self.figures.error, "chattering": self.figures.chattering},
        }


# -- parsing --------------------------------------------------------------------------------
def load_spec(path: str | Path, budget: int | None = None) -> SweepSpec:
    """Parse and check the spec at ``path``; raise :class:`ScenarioError` with every problem."""
    from ..scenario import read_toml

    path = Path(path)
    return parse_spec(read_toml(path, "sweep spec"), source=str(path), base_dir=path.parent, budget=budget)


def parse_spec(data: dict, source: str = "<spec>", base_dir: Path = Path("."), budget: int | None = None) -> SweepSpec:
    """Build a :class:`SweepSpec` from TOML tables; collect every problem before raising.

    The number of runs (cases x grid points x samples) is checked against the memory
    ``budget`` (:func:`cosim.budget.default_budget` if ``None``) before any ranged axis is
    filled in, so a spec of 10^9 runs is refused before it is expanded.
    """
    problems: list[str] = []
    for name in data:
        if name not in _TABLES:
            problems.append(f"{name}: unknown table; allowed: {', '.join(_TABLES)}")

    head = _table(data, "sweep", problems)
    only_keys(head, "sweep", ("name", "description", "base", "metrics"), problems)
    name = head.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        problems.append(f"sweep.name must be a non-empty string, got {name!r}")
        name = "sweep"
    description = head.get("description", "")
    if not isinstance(description, str):
        problems.append(f"sweep.description must be a string, got {description!r}")
        description = ""
    base = head.get("base")
    if base is not None:
        if not isinstance(base, str):
            problems.append(f"sweep.base must be a path to a scenario file, got {base!r}")
            base = None
        elif "\x00" in base:
            problems.append(f"sweep.base must be a path without NUL characters, got {base!r}")
            base = None
        else:
            p = (base_dir / base).resolve()
            if not p.is_file():
                problems.append(f"sweep.base must be an existing scenario file, got {base!r} (looked for {p})")
                base = None
            else:
                base = str(p)
    metrics = head.get("metrics", list(DEFAULT_METRICS))
    if not (isinstance(metrics, list) and metrics and all(isinstance(m, str) for m in metrics)):
        problems.append(f"sweep.metrics must be a non-empty list of metric names, got {metrics!r}")
        metrics = list(DEFAULT_METRICS)
    for m in metrics:
        if m not in METRICS:
            problems.append(f"sweep.metrics: unknown metric {m!r}; allowed: {', '.join(METRICS)}")
    if len(set(metrics)) != len(metrics):
        problems.append(f"sweep.metrics lists a metric twice: {metrics!r}")
    metrics = tuple(m for m in dict.fromkeys(metrics) if m in METRICS)

    fixed = tuple(flatten(_table(data, "set", problems), "set", problems))

    cases = []
    raw_cases = _array(data, "case", problems)
    for i, c in enumerate(raw_cases):
        where = f"case[{i}]"
        if not isinstance(c, dict):
            problems.append(f"{where}: expected a table, got {c!r}")
            continue
        only_keys(c, where, ("label", "set"), problems)
        label = c.get("label")
        if not isinstance(label, str) or not label:
            problems.append(f"{where}.label must be a non-empty string, got {label!r}")
            label = f"case{i}"
        items = tuple(flatten(c.get("set", {}), f"{where}.set", problems))
        if not items:
            problems.append(f"{where}.set must hold at least one scenario key = value")
        cases.append(Case(label, items))
    labels = [c.label for c in cases]
    for lab in sorted({x for x in labels if labels.count(x) > 1}):
        problems.append(f"case.label {lab!r} is used by {labels.count(lab)} cases; labels must be unique")

    pending = []
    raw_grid = _array(data, "grid", problems)
    for i, g in enumerate(raw_grid):
        axis = parse_axis(g, f"grid[{i}]", problems)
        if axis is not None:
            pending.append(axis)

    mc = _table(data, "monte_carlo", problems)
    only_keys(mc, "monte_carlo", ("samples", "seed", "param"), problems)
    samples, seed, random = 0, 0, []
    if mc:
        samples = mc.get("samples")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            problems.append(f"monte_carlo.samples must be an integer >= 1, got {samples!r}")
            samples = 0
        seed = mc.get("seed")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            problems.append(f"monte_carlo.seed must be an integer >= 0 (the samples are seeded), got {seed!r}")
            seed = 0
        params = mc.get("param", [])
        if not isinstance(params, list) or not params:
            problems.append("monte_carlo.param must be a non-empty array of tables ([[monte_carlo.param]])")
            params = []
        for i, d in enumerate(params):
            dist = parse_distribution(d, f"monte_carlo.param[{i}]", problems)
            if dist is not None:
                random.append(dist)

    # the run count, before a ranged axis is filled in: refuse what would not fit in memory
    problem = _size_problem(len(cases), [a.length for a in pending], samples if mc else 0, base, fixed, budget)
    if problem:
        raise ScenarioError(problems + [problem])
    grid = [a for a in (fill_axis(a, problems) for a in pending) if a is not None]
    keys = [a.key for a in grid] + [d.key for d in random]
    for k in sorted({k for k in keys if keys.count(k) > 1}):
        problems.append(f"{k}: varied by more than one [[grid]] / [[monte_carlo.param]] entry; vary each key once")
    if not (raw_cases or raw_grid or mc):
        problems.append(f"sweep spec {source}: varies nothing; add a [[grid]], [monte_carlo] or [[case]]")

    figures = parse_figures(_table(data, "figures", problems), metrics, problems)
    varied = [k for c in cases for k, _ in c.set] + keys
    for fig in ("heatmap", "pareto"):
        for k in getattr(figures, fig) or ():
            if k not in varied:
                problems.append(f"figures.{fig}: {k!r} is not varied by this spec; varied: {', '.join(dict.fromkeys(varied))}")
    if problems:
        raise ScenarioError(problems)
    return SweepSpec(name=name, description=description, base=base, set=fixed, cases=tuple(cases),
                     grid=tuple(grid), samples=samples, seed=seed, random=tuple(random), metrics=metrics,
                     figures=figures, source=source)


def flatten(table: Any, where: str, problems: list[str], prefix: str = "") -> list[tuple[str, Any]]:
    """``{"controller": {"model": {"m_c": 0.1}}}`` and ``{"controller.model.m_c": 0.1}`` -> dotted pairs."""
    if not isinstance(table, dict):
        problems.append(f"{where}: expected a table of scenario key = value, got {table!r}")
        return []
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += flatten(v, where, problems, prefix=key + ".")
        else:
            out.append((key, v))
    return out


def _table(data, name, problems) -> dict:
    value = data.get(name, {})
    if not isinstance(value, dict):
        problems.append(f"{name}: expected a table ([{name}]), got {value!r}")
        return {}
    return value


def _array(data, name, problems) -> list:
    value = data.get(name, [])
    if not isinstance(value, list):
        problems.append(f"{name}: expected an array of tables ([[{name}]])")
        return []
    return value


def run_count(cases: int, lengths: list, samples: int) -> int:
    """Runs of a spec: cases x grid points x Monte Carlo samples (each factor at least 1)."""
    return max(1, cases) * math.prod(lengths) * max(1, samples)


def _size_problem(cases: int, lengths: list, samples: int, base, fixed, budget) -> str | None:
    """The budget problem of a spec's run count, with how it multiplies; ``None`` if it fits."""
    from ..budget import sweep_size_problem

    runs = run_count(cases, lengths, samples)
    parts = [f"{cases} cases"] if cases else []
    parts += [" x ".join(map(str, lengths)) + " grid points"] if lengths else []
    parts += [f"{samples} samples"] if samples else []
    return sweep_size_problem(runs, " x ".join(parts), _segments(base, fixed), budget)


def _segments(base, fixed) -> int:
    """Reference segments of each run's scenario (its memory grows with them): from [set], the base, or 2."""
    from ..scenario import read_toml

    segs = dict(fixed).get("reference.segments")
    if segs is None and base is not None:
        try:
            segs = read_toml(Path(base), "scenario file").get("reference", {}).get("segments")
        except (ScenarioError, AttributeError):
            segs = None
    return len(segs) if isinstance(segs, list) else 2


