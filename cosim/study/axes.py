"""The varied parts of a sweep spec: grid axes, Monte Carlo distributions, figure options.

Each table is checked against its schema by :func:`cosim.scenario.schema.check_table` (one line per
problem, naming the item, the value and what is allowed); what ties its keys together is
checked here. A parser returns ``None`` for an item it cannot use, so that
:func:`cosim.study.spec.parse_spec` reports every problem at once.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

from controller.checks import NUMBER, POSITIVE, Rule, integer, is_finite, one_of

from ..scenario.schema import check_table, field_of, number

DISTRIBUTIONS = ("uniform", "normal", "loguniform")
SCALES = ("linear", "log")


@dataclass(frozen=True)
class Axis:
    """One grid axis: a scenario key and the values it takes, in order."""

    key: str
    values: tuple
    scale: str = "linear"   # how figures draw it


@dataclass(frozen=True)
class Distribution:
    """One Monte Carlo parameter. ``normal`` is truncated to ``[low, high]`` when given."""

    key: str
    dist: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None

    @property
    def scale(self) -> str:
        return "log" if self.dist == "loguniform" else "linear"


@dataclass(frozen=True)
class FigureSpec:
    """What the figures plot.

    ``heatmap``: two numeric keys for the heat map (default: the grid's two numeric axes,
    when it has exactly two). ``pareto``: the two keys whose trade-off is drawn (default:
    ``controller.W`` and ``controller.mu`` when both vary). ``error`` and ``chattering``: the
    metrics on the tracking and chattering axes.
    """

    heatmap: tuple | None = None   # None: the default; (): none
    pareto: tuple | None = None
    error: str = "max_abs_error_after_transient"
    chattering: str = "u_total_variation_late"


def scenario_key(example: str) -> Rule:
    """A dotted scenario key such as ``example``."""
    return Rule(f'a dotted scenario key such as "{example}"',
                lambda v: isinstance(v, str) and v != "" and all(v.split(".")))


def _scalars(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and not any(isinstance(x, (dict, list)) for x in v)


def _pair(v) -> bool:
    return v == [] or (isinstance(v, list) and len(v) == 2 and all(isinstance(k, str) for k in v) and v[0] != v[1])


AXIS = {
    "key": field_of(scenario_key("plant.m_c"), required=True),
    "values": field_of(Rule("a non-empty list of numbers, strings or booleans", _scalars)),
    "start": number(), "stop": number(), "num": field_of(integer(1)),
    "scale": field_of(one_of(SCALES)),
}
DISTRIBUTION = {
    "key": field_of(scenario_key("noise.std"), required=True),
    "dist": field_of(one_of(DISTRIBUTIONS), required=True),
    **{k: number(NUMBER) for k in ("low", "high", "mean", "std")},
}
PAIR = field_of(Rule("two different scenario keys (or [] for none)", _pair))


def _checked(t, where: str, schema: dict, problems: list) -> tuple[dict | None, str]:
    """``t`` checked against ``schema`` under ``where (key)``: its entries, or ``None`` if any is bad."""
    key = t.get("key") if isinstance(t, dict) else None
    if schema["key"].rule.ok(key):
        where = f"{where} ({key})"
    before = len(problems)
    checked = check_table(where, t, schema, problems)
    return (checked if len(problems) == before else None), where


class _Pending(NamedTuple):
    """A grid axis before its values are filled in: ``values`` given, or ``start, stop, num``."""

    key: str
    where: str
    scale: str
    values: list | None
    span: tuple | None   # (start, stop, num)

    @property
    def length(self) -> int:
        return len(self.values) if self.values is not None else self.span[2]


def parse_axis(g, where, problems) -> _Pending | None:
    g, where = _checked(g, where, AXIS, problems)
    if g is None:
        return None
    key, scale = g["key"], g.get("scale", "linear")
    ranged = [k for k in ("start", "stop", "num") if k in g]
    if "values" in g:
        if ranged:
            problems.append(f"{where}: give either values or start/stop/num, not both")
            return None
        values = g["values"]
        if scale == "log" and not all(is_finite(v) and v > 0 for v in values):
            problems.append(f"{where}.values must all be numbers > 0 with scale = \"log\", got {values!r}")
        return _Pending(key, where, scale, values, None)
    if len(ranged) == 3:
        start, stop, num = g["start"], g["stop"], g["num"]
        if scale == "log" and not (start > 0 and stop > 0):
            problems.append(f"{where}: start and stop must be > 0 with scale = \"log\", got {start!r} and {stop!r}")
            return None
        return _Pending(key, where, scale, None, (start, stop, num))
    problems.append(f"{where}: give values = [...], or start, stop and num (missing "
                    + ", ".join(k for k in ("start", "stop", "num") if k not in g) + ")")
    return None


def fill_axis(a: _Pending, problems) -> Axis | None:
    """The :class:`Axis` of a pending axis: its values, each listed once."""
    values = a.values if a.values is not None else _range(*a.span, a.scale)
    dup = sorted(r for r, count in Counter(map(repr, values)).items() if count > 1)
    if dup:
        problems.append(f"{a.where}.values lists {', '.join(dup)} more than once")
    return Axis(key=a.key, values=tuple(values), scale=a.scale)


def _range(start: float, stop: float, num: int, scale: str) -> list[float]:
    """``num`` points from ``start`` to ``stop``, rounded to 12 significant digits (stable run ids)."""
    import numpy as np

    pts = np.geomspace(start, stop, num) if scale == "log" else np.linspace(start, stop, num)
    return [round_sig(float(v)) for v in pts]


def round_sig(v: float, digits: int = 12) -> float:
    return float(f"{v:.{digits}g}")


def parse_distribution(d, where, problems) -> Distribution | None:
    d, where = _checked(d, where, DISTRIBUTION, problems)
    if d is None:
        return None
    dist = d["dist"]
    nums = {k: d[k] for k in ("low", "high", "mean", "std") if k in d}
    if dist in ("uniform", "loguniform"):
        missing = [k for k in ("low", "high") if k not in nums]
        extra = [k for k in ("mean", "std") if k in nums]
        if missing or extra:
            problems.append(f"{where}: dist = \"{dist}\" takes low and high"
                            + (f" (missing {', '.join(missing)})" if missing else "")
                            + (f" (not {', '.join(extra)})" if extra else ""))
            return None
        if not nums["low"] < nums["high"]:
            problems.append(f"{where}: low must be < high, got low = {nums['low']!r}, high = {nums['high']!r}")
            return None
        if dist == "loguniform" and nums["low"] <= 0:
            problems.append(f"{where}.low must be > 0 for dist = \"loguniform\", got {nums['low']!r}")
            return None
    else:
        missing = [k for k in ("mean", "std") if k not in nums]
        if missing:
            problems.append(f"{where}: dist = \"normal\" takes mean and std (missing {', '.join(missing)})")
            return None
        if (msg := POSITIVE.problem(f"{where}.std", nums["std"])) is not None:
            problems.append(msg)
            return None
        lo, hi = nums.get("low", -math.inf), nums.get("high", math.inf)
        if not lo < hi:
            problems.append(f"{where}: low must be < high, got low = {lo!r}, high = {hi!r}")
            return None
        if not lo <= nums["mean"] <= hi:
            problems.append(f"{where}.mean must lie in [low, high] = [{lo!r}, {hi!r}], got {nums['mean']!r}")
            return None
    return Distribution(key=d["key"], dist=dist, **nums)


def parse_figures(f, metrics, problems) -> FigureSpec:
    """The figure options; ``error`` and ``chattering`` are metrics the sweep collects."""
    pick = field_of(one_of(tuple(metrics), f"one of sweep.metrics ({', '.join(metrics)})"))
    out = check_table("figures", f, {"heatmap": PAIR, "pareto": PAIR, "error": pick, "chattering": pick},
                      problems) or {}
    out.update({k: tuple(out[k]) for k in ("heatmap", "pareto") if k in out})
    defaults = FigureSpec()
    for name in ("error", "chattering"):
        if name not in out and getattr(defaults, name) not in metrics:
            out[name] = metrics[0] if metrics else getattr(defaults, name)
    return FigureSpec(**out)
