"""The varied parts of a sweep spec: grid axes, Monte Carlo distributions, figure options.

Each parser appends its problems (one line each, naming the item) and returns ``None``
for an item it cannot use, so that :func:`cosim.sweep.spec.parse_spec` reports them all.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

from ..schema import is_finite as _is_num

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


def only_keys(table, where, allowed, problems):
    for k in table:
        if k not in allowed:
            problems.append(f"{where}.{k}: unknown key; allowed: {', '.join(allowed)}")


def _keyed_table(t, where, allowed, other, example, problems) -> str | None:
    """Check a table that names a dotted scenario ``key`` and return the key (``None`` if unusable)."""
    if not isinstance(t, dict):
        problems.append(f"{where}: expected a table with key and {other}, got {t!r}")
        return None
    only_keys(t, where, allowed, problems)
    key = t.get("key")
    if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
        problems.append(f"{where}.key must be a dotted scenario key such as \"{example}\", got {key!r}")
        return None
    return key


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
    key = _keyed_table(g, where, ("key", "values", "start", "stop", "num", "scale"), "values", "plant.m_c",
                       problems)
    if key is None:
        return None
    where = f"{where} ({key})"
    scale = g.get("scale", "linear")
    if scale not in SCALES:
        problems.append(f"{where}.scale must be one of {', '.join(SCALES)}, got {scale!r}")
        scale = "linear"
    ranged = [k for k in ("start", "stop", "num") if k in g]
    if "values" in g:
        if ranged:
            problems.append(f"{where}: give either values or start/stop/num, not both")
            return None
        values = g["values"]
        if not isinstance(values, list) or not values:
            problems.append(f"{where}.values must be a non-empty list, got {values!r}")
            return None
        if any(isinstance(v, (dict, list)) for v in values):
            problems.append(f"{where}.values must hold numbers, strings or booleans, got {values!r}")
            return None
        if scale == "log" and not all(_is_num(v) and v > 0 for v in values):
            problems.append(f"{where}.values must all be numbers > 0 with scale = \"log\", got {values!r}")
        return _Pending(key, where, scale, values, None)
    if len(ranged) == 3:
        start, stop, num = g["start"], g["stop"], g["num"]
        bad = False
        if not (_is_num(start) and _is_num(stop)):
            problems.append(f"{where}: start and stop must be finite numbers, got {start!r} and {stop!r}")
            bad = True
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            problems.append(f"{where}.num must be an integer >= 1, got {num!r}")
            bad = True
        if not bad and scale == "log" and not (start > 0 and stop > 0):
            problems.append(f"{where}: start and stop must be > 0 with scale = \"log\", got {start!r} and {stop!r}")
            bad = True
        return None if bad else _Pending(key, where, scale, None, (float(start), float(stop), num))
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
    key = _keyed_table(d, where, ("key", "dist", "low", "high", "mean", "std"), "dist", "noise.std", problems)
    if key is None:
        return None
    where = f"{where} ({key})"
    dist = d.get("dist")
    if dist not in DISTRIBUTIONS:
        problems.append(f"{where}.dist must be one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
        return None
    nums = {}
    for k in ("low", "high", "mean", "std"):
        if k in d:
            if not _is_num(d[k]):
                problems.append(f"{where}.{k} must be a finite number, got {d[k]!r}")
                return None
            nums[k] = float(d[k])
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
        if nums["std"] <= 0:
            problems.append(f"{where}.std must be > 0, got {nums['std']!r}")
            return None
        lo, hi = nums.get("low", -math.inf), nums.get("high", math.inf)
        if not lo < hi:
            problems.append(f"{where}: low must be < high, got low = {lo!r}, high = {hi!r}")
            return None
        if not lo <= nums["mean"] <= hi:
            problems.append(f"{where}.mean must lie in [low, high] = [{lo!r}, {hi!r}], got {nums['mean']!r}")
            return None
    return Distribution(key=key, dist=dist, **nums)


def parse_figures(f, metrics, problems) -> FigureSpec:
    only_keys(f, "figures", ("heatmap", "pareto", "error", "chattering"), problems)
    out = {}
    for name in ("heatmap", "pareto"):
        if name in f:
            v = f[name]
            if v == []:  # no such figure
                out[name] = ()
            elif not (isinstance(v, list) and len(v) == 2 and all(isinstance(k, str) for k in v) and v[0] != v[1]):
                problems.append(f"figures.{name} must be two different scenario keys (or [] for none), got {v!r}")
            else:
                out[name] = tuple(v)
    for name in ("error", "chattering"):
        if name in f:
            v = f[name]
            if v not in metrics:
                problems.append(f"figures.{name} must be one of sweep.metrics ({', '.join(metrics)}), got {v!r}")
            else:
                out[name] = v
    defaults = FigureSpec()
    for name in ("error", "chattering"):
        if name not in out and getattr(defaults, name) not in metrics:
            out[name] = metrics[0] if metrics else getattr(defaults, name)
    return FigureSpec(**out)
