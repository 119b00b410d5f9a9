"""Sweep specs: TOML parsed into frozen dataclasses, every problem collected at once.

A spec names a base scenario, values applied to every run, and what varies::

    [sweep]
    name = "mismatch"
    base = "paper.toml"              # relative to the spec, or a shipped name ("paper"); omit for the paper's defaults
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

from controller.checks import COUNT, NAME, TEXT, Rule, integer, plain

from ..errors import ScenarioError
from ..loop.master import SCALAR_METRICS
from ..scenario.named import SHIPPED, is_path, names as shipped
from ..scenario.schema import PATH, check_table, field_of, names
from .axes import Axis, Distribution, FigureSpec, fill_axis, parse_axis, parse_distribution, parse_figures, round_sig

# scalar entries of cosim.loop.master.metrics() a sweep can collect
METRICS = SCALAR_METRICS
DEFAULT_METRICS = ("max_abs_error_after_transient", "final_abs_error", "rms_error_after_transient",
                   "peak_abs_u", "u_total_variation_late", "loop_seconds")


def _table(name: str):
    """A ``[name]`` table."""
    return field_of(Rule(f"a table ([{name}])", lambda v: isinstance(v, dict)))


def _array(name: str):
    """A ``[[name]]`` array of tables."""
    return field_of(Rule(f"an array of tables ([[{name}]])", lambda v: isinstance(v, list)))


def dotted(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """``{"controller": {"model": {"m_c": 0.1}}}`` and ``{"controller.model.m_c": 0.1}`` -> dotted pairs."""
    out = []
    for k, v in table.items():
        out += dotted(v, f"{prefix}{k}.") if isinstance(v, dict) else [(f"{prefix}{k}", v)]
    return out


# the spec's tables, then the keys of each
TABLES = {"sweep": _table("sweep"), "set": _table("set"), "case": _array("case"), "grid": _array("grid"),
          "monte_carlo": _table("monte_carlo"), "figures": _table("figures")}
SWEEP = {
    "name": field_of(NAME),
    "description": field_of(TEXT),
    "base": field_of(Rule("a path to a scenario file or a shipped scenario's name (a string without NUL characters)",
                         PATH.ok)),
    "metrics": names(METRICS, "metric names"),
}
CASE = {
    "label": field_of(NAME, required=True),
    "set": field_of(Rule("a non-empty table of scenario key = value", lambda v: isinstance(v, dict) and bool(dotted(v))),
                    required=True),
}
MONTE_CARLO = {
    "samples": field_of(integer(1), required=True),
    "seed": field_of(COUNT, required=True),
    "param": field_of(Rule("a non-empty array of tables ([[monte_carlo.param]])",
                           lambda v: isinstance(v, list) and len(v) > 0), required=True),
}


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
    from ..scenario.load import read_toml

    path = Path(path)
    return parse_spec(read_toml(path, "sweep spec"), source=str(path), base_dir=path.parent, budget=budget)


def parse_spec(data: dict, source: str = "<spec>", base_dir: Path = Path("."), budget: int | None = None) -> SweepSpec:
    """Build a :class:`SweepSpec` from TOML tables; collect every problem before raising.

    Each table is checked against its schema (:func:`cosim.scenario.schema.check_table`), then what
    ties tables together. The number of runs (cases x grid points x samples) is checked
    against the memory ``budget`` (:func:`cosim.scenario.budget.default_budget` if ``None``) before any
    ranged axis is filled in, so a spec of 10^9 runs is refused before it is expanded.
    """
    problems: list[str] = []
    top = {}
    data = plain(data)  # numpy values given from Python are checked, hashed and written as Python's
    for name, value in data.items():
        if name not in TABLES:
            problems.append(f"{name}: unknown table; allowed: {', '.join(TABLES)}")
            continue
        found = TABLES[name].problems(name, value)
        problems += found
        if not found:
            top[name] = value

    head = check_table("sweep", top.get("sweep", {}), SWEEP, problems)
    name = head.get("name", Path(source).stem)
    base = head.get("base")
    if base is not None:
        # a file's path, relative to the spec; or a shipped scenario's name (cosim.scenario.named)
        p = (base_dir / base).resolve() if is_path(base) or base not in shipped() else SHIPPED / f"{base}.toml"
        if not p.is_file():
            problems.append(f"sweep.base must be an existing scenario file, got {base!r} (looked for {p})")
            base = None
        else:
            base = str(p)
    metrics = head.get("metrics", DEFAULT_METRICS)

    fixed = tuple(dotted(top.get("set", {})))

    cases = []
    raw_cases = top.get("case", [])
    for i, c in enumerate(raw_cases):
        before = len(problems)
        c = check_table(f"case[{i}]", c, CASE, problems)
        if len(problems) == before:
            cases.append(Case(c["label"], tuple(dotted(c["set"]))))
    labels = [c.label for c in cases]
    for lab in sorted({x for x in labels if labels.count(x) > 1}):
        problems.append(f"case.label {lab!r} is used by {labels.count(lab)} cases; labels must be unique")

    raw_grid = top.get("grid", [])
    pending = [a for a in (parse_axis(g, f"grid[{i}]", problems) for i, g in enumerate(raw_grid)) if a is not None]

    mc = top.get("monte_carlo", {})
    samples, seed, random = 0, 0, []
    if mc:
        checked = check_table("monte_carlo", mc, MONTE_CARLO, problems)
        samples, seed = checked.get("samples", 0), checked.get("seed", 0)
        random = [d for d in (parse_distribution(d, f"monte_carlo.param[{i}]", problems)
                              for i, d in enumerate(checked.get("param", []))) if d is not None]

    # the run count, before a ranged axis is filled in: refuse what would not fit in memory
    problem = _size_problem(len(cases), [a.length for a in pending], samples, base, fixed, budget)
    if problem:
        raise ScenarioError(problems + [problem])
    grid = [a for a in (fill_axis(a, problems) for a in pending) if a is not None]
    keys = [a.key for a in grid] + [d.key for d in random]
    for k in sorted({k for k in keys if keys.count(k) > 1}):
        problems.append(f"{k}: varied by more than one [[grid]] / [[monte_carlo.param]] entry; vary each key once")
    if not (raw_cases or raw_grid or mc):
        problems.append(f"sweep spec {source}: varies nothing; add a [[grid]], [monte_carlo] or [[case]]")

    figures = parse_figures(top.get("figures", {}), metrics, problems)
    varied = [k for c in cases for k, _ in c.set] + keys
    for fig in ("heatmap", "pareto"):
        for k in getattr(figures, fig) or ():
            if k not in varied:
                problems.append(f"figures.{fig}: {k!r} is not varied by this spec; varied: {', '.join(dict.fromkeys(varied))}")
    if problems:
        raise ScenarioError(problems)
    return SweepSpec(name=name, description=head.get("description", ""), base=base, set=fixed, cases=tuple(cases),
                     grid=tuple(grid), samples=samples, seed=seed, random=tuple(random), metrics=metrics,
                     figures=figures, source=source)


def run_count(cases: int, lengths: list, samples: int) -> int:
    """Runs of a spec: cases x grid points x Monte Carlo samples (each factor at least 1)."""
    return max(1, cases) * math.prod(lengths) * max(1, samples)


def _size_problem(cases: int, lengths: list, samples: int, base, fixed, budget) -> str | None:
    """The budget problem of a spec's run count, with how it multiplies; ``None`` if it fits."""
    from ..scenario.budget import sweep_size_problem

    runs = run_count(cases, lengths, samples)
    parts = [f"{cases} cases"] if cases else []
    parts += [" x ".join(map(str, lengths)) + " grid points"] if lengths else []
    parts += [f"{samples} samples"] if samples else []
    return sweep_size_problem(runs, " x ".join(parts), _segments(base, fixed), budget)


def _segments(base, fixed) -> int:
    """Reference segments of each run's scenario (its memory grows with them): from [set], the base, or 2."""
    from ..scenario.load import read_toml

    segs = dict(fixed).get("reference.segments")
    if segs is None and base is not None:
        try:
            segs = read_toml(Path(base), "scenario file").get("reference", {}).get("segments")
        except (ScenarioError, AttributeError):
            segs = None
    return len(segs) if isinstance(segs, list) else 2


