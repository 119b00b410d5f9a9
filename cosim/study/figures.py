"""A sweep's figures, drawn from the rows of ``summary.csv`` (runs with ``status = ok``).

- ``error_vs_<key>.png``: tracking error and chattering against each varied key, one line
  per combination of the other grid values when there are few, else a scatter;
- ``heatmap.png``: both metrics over a two-parameter box (e.g. mass x stiffness mismatch);
- ``pareto.png``: chattering against tracking error for a two-parameter trade-off (W-mu),
  the non-dominated runs joined and labelled.
"""
from __future__ import annotations

import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

MAX_LINES = 8


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Draw into a temporary file and rename it: a figure on disk is always complete."""
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    _plt().close(fig)
    os.replace(tmp, path)
    return path


def _num(text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _value(text):
    v = _num(text)
    return text if v is None else v


def _label(key: str) -> str:
    return {"max_abs_error_after_transient": "max |e| after 2 s [m]", "final_abs_error": "|e| at stop [m]",
            "rms_error_after_transient": "rms e after 2 s [m]", "rms_error": "rms e [m]",
            "u_total_variation_late": "TV(u) on [8.5, 10] s [N]", "peak_abs_u": "peak |u| [N]",
            "loop_seconds": "loop time [s]"}.get(key, key)


def _axis_scale(ax, values, axis="y"):
    vals = [v for v in values if v is not None]
    if vals and min(vals) > 0 and max(vals) / min(vals) > 30:
        (ax.set_yscale if axis == "y" else ax.set_xscale)("log")


def make_figures(spec, rows: list[dict], out: Path) -> list[Path]:
    """Every figure the spec's sweep supports, written into ``out``; the paths written."""
    out = Path(out)
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = len(rows) - len(ok)
    if not ok:
        return []
    metrics = [m for m in (spec.figures.error, spec.figures.chattering) if m in spec.metrics]
    metrics = list(dict.fromkeys(metrics))
    paths = []
    keys = list(spec.varied_keys)
    swept = [a.key for a in (*spec.grid, *spec.random)]  # a case's keys are shown through its label
    for key in swept:
        paths.append(_versus(spec, ok, failed, key, swept, metrics, out))
    if any(isinstance(v, str) for a in spec.grid for v in a.values):
        paths.append(_variants(spec, ok, metrics, out / "variants.png"))
    pair = spec.figures.heatmap if spec.figures.heatmap is not None else _default_heatmap(spec)
    if pair:
        paths.append(_heatmap(spec, ok, pair, metrics, out / "heatmap.png"))
    pair = spec.figures.pareto if spec.figures.pareto is not None else \
        (("controller.W", "controller.mu") if {"controller.W", "controller.mu"} <= set(keys) else ())
    if pair and spec.figures.error in spec.metrics and spec.figures.chattering in spec.metrics:
        paths.append(_pareto(spec, ok, pair, out / "pareto.png"))
    return [p for p in paths if p is not None]


def _default_heatmap(spec):
    numeric = [a.key for a in spec.grid if all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in a.values) and len(a.values) > 1]
    return tuple(numeric) if len(numeric) == 2 else ()


def _versus(spec, rows, failed, key, keys, metrics, out: Path) -> Path | None:
    """Each metric against ``key``: median over repeats, one line per combination of the other keys."""
    plt = _plt()
    xs = [_value(r.get(key, "")) for r in rows]
    numeric = all(isinstance(x, float) for x in xs)
    others = [k for k in keys if k != key] + (["case"] if spec.cases else [])
    if len(others) > 1:
        # many other keys: one line per combination of the categorical ones (and the case),
        # the median over the numeric ones (repeats, seeds, ...)
        others = [k for k in others if k == "case" or any(_num(r.get(k)) is None for r in rows)]
    groups = defaultdict(list)
    for r, x in zip(rows, xs):
        groups[tuple(r.get(k, "") for k in others)].append((x, r))
    if len(groups) > MAX_LINES and len(others) == 1:
        # one other axis with many values: a line for every few of them, ends included
        order = sorted(groups, key=lambda g: (_num(g[0]) is None, _num(g[0]) or 0.0, g[0]))
        pick = sorted({round(i * (len(order) - 1) / (MAX_LINES - 2)) for i in range(MAX_LINES - 1)})
        groups = {order[i]: groups[order[i]] for i in pick}
    few = len(groups) <= MAX_LINES and all(len(set(x for x, _ in g)) > 1 for g in groups.values()) \
        if numeric else len(groups) <= MAX_LINES
    cats = sorted(set(xs), key=str) if not numeric else None
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        allv = []
        if few:
            for gi, (gkey, members) in enumerate(sorted(groups.items(), key=lambda kv: str(kv[0]))):
                by_x = defaultdict(list)
                for x, r in members:
                    v = _num(r.get(metric))
                    if v is not None:
                        by_x[x].append(v)
                if not by_x:
                    continue
                px = sorted(by_x, key=(lambda v: v) if numeric else str)
                py = [float(np.median(by_x[x])) for x in px]
                allv += py
                lab = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in zip(others, gkey)) or None
                pos = px if numeric else [cats.index(x) + (gi - len(groups) / 2) * 0.06 for x in px]
                ax.plot(pos, py, "o-" if numeric else "o", ms=4, lw=1.2, label=lab)
            if len(groups) > 1 and ax.get_legend_handles_labels()[0]:  # groups with no value draw nothing
                ax.legend(fontsize=7, loc="best")
        else:
            px = [x if numeric else cats.index(x) for x in xs]
            py = [_num(r.get(metric)) for r in rows]
            keep = [(a, b) for a, b in zip(px, py) if b is not None]
            if keep:
                ax.plot([a for a, _ in keep], [b for _, b in keep], ".", ms=4, alpha=0.6)
                allv += [b for _, b in keep]
        if numeric:
            if spec.scale_of(key) == "log":
                ax.set_xscale("log")
        else:
            ax.set_xticks(range(len(cats)), [str(c) for c in cats], rotation=20, ha="right")
        _axis_scale(ax, allv)
        ax.set(xlabel=key, ylabel=_label(metric))
        ax.grid(alpha=0.3, which="both")
    title = f"{spec.name}: against {key}" + (f" ({failed} failed runs not shown)" if failed else "")
    fig.suptitle(title, fontsize=10)
    return _save(fig, out / f"error_vs_{key.replace('.', '_')}.png")


def _heatmap(spec, rows, pair, metrics, path: Path) -> Path | None:
    """Each metric over the (pair[0], pair[1]) box, median over everything else, values printed."""
    from matplotlib.colors import LogNorm

    plt = _plt()
    kx, ky = pair
    xs = sorted({_num(r.get(kx)) for r in rows} - {None})
    ys = sorted({_num(r.get(ky)) for r in rows} - {None})
    if len(xs) < 2 or len(ys) < 2 or len(xs) * len(ys) > 4000:
        return None
    size = 1.0 if len(xs) <= 10 else 1.35
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.6 * size * len(metrics), 4.6 * size), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        cells = defaultdict(list)
        for r in rows:
            x, y, v = _num(r.get(kx)), _num(r.get(ky)), _num(r.get(metric))
            if None not in (x, y, v):
                cells[(x, y)].append(v)
        Z = np.full((len(ys), len(xs)), np.nan)
        for (x, y), vs in cells.items():
            Z[ys.index(y), xs.index(x)] = np.median(vs)
        finite = Z[np.isfinite(Z)]
        norm = LogNorm(vmin=finite.min(), vmax=finite.max()) \
            if finite.size and finite.min() > 0 and finite.max() / finite.min() > 10 else None
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        fig.colorbar(im, ax=ax, label=_label(metric))
        if len(xs) * len(ys) <= 200:
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if np.isfinite(Z[i, j]):
                        ax.text(j, i, _short(Z[i, j]), ha="center", va="center",
                                fontsize=6 if len(xs) <= 10 else 5, color="w")
        step_x = max(1, len(xs) // 8)
        step_y = max(1, len(ys) // 8)
        ax.set_xticks(range(0, len(xs), step_x), [f"{v:g}" for v in xs[::step_x]], rotation=45, ha="right")
        ax.set_yticks(range(0, len(ys), step_y), [f"{v:g}" for v in ys[::step_y]])
        ax.set(xlabel=kx, ylabel=ky, title=_label(metric))
    fig.suptitle(f"{spec.name}: {kx} x {ky}", fontsize=10)
    return _save(fig, path)


def _short(v: float) -> str:
    """A cell label: 2 significant digits, thousands as k."""
    return f"{v / 1000:.2g}k" if abs(v) >= 1000 else f"{v:.2g}"


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points (both coordinates minimised), by increasing first coordinate."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _pareto(spec, rows, pair, path: Path) -> Path | None:
    """Chattering against tracking error, coloured by pair[0], sized by pair[1]; the front joined."""
    from matplotlib.colors import LogNorm

    plt = _plt()
    ke, kc = spec.figures.error, spec.figures.chattering
    pts, a, b = [], [], []
    for r in rows:
        e, c, pa, pb = (_num(r.get(k)) for k in (ke, kc, *pair))
        if None in (e, c, pa, pb):
            continue
        pts.append((e, c))
        a.append(pa)
        b.append(pb)
    if len(pts) < 2:
        return None
    e, c = np.array(pts).T
    fig, ax = plt.subplots(figsize=(7, 5))
    norm = LogNorm() if min(a) > 0 and max(a) / min(a) > 10 else None
    bs = np.array(b)
    rank = np.argsort(np.argsort(bs))  # size by rank of pair[1]
    sc = ax.scatter(e, c, c=a, s=20 + 60 * rank / max(1, rank.max()), cmap="plasma", norm=norm,
                    edgecolors="k", linewidths=0.3)
    fig.colorbar(sc, ax=ax, label=pair[0])
    front = pareto_front(pts)
    ax.plot(e[front], c[front], "-", color="gray", lw=1, zorder=0, label="Pareto front")
    for j, i in enumerate(front):
        ax.annotate(f"{pair[0].split('.')[-1]}={a[i]:.3g}, {pair[1].split('.')[-1]}={b[i]:.3g}", (e[i], c[i]),
                    fontsize=6, xytext=(6, -8 if j % 2 else 4), textcoords="offset points")
    if e.min() > 0 and e.max() / e.min() > 30:
        ax.set_xscale("log")
    if c.min() > 0 and c.max() / c.min() > 30:
        ax.set_yscale("log")
    ax.set(xlabel=_label(ke), ylabel=_label(kc),
           title=f"{spec.name}: {pair[0]}-{pair[1]} trade-off (marker size: {pair[1]})")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, path)


def _variants(spec, rows, metrics, path: Path) -> Path | None:
    """Each combination of the categorical grid values (e.g. law x estimator) side by side, one colour per case."""
    plt = _plt()
    cat = [a.key for a in spec.grid if any(isinstance(v, str) for v in a.values)]
    combos = sorted({tuple(r.get(k, "") for k in cat) for r in rows})
    cases = [c.label for c in spec.cases] or [""]
    height = 0.8 / len(cases)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.5 * len(metrics), 1.2 + 0.32 * len(combos) * len(cases) ** 0.5),
                             squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        allv = []
        for ci, case in enumerate(cases):
            vals = []
            for combo in combos:
                vs = [_num(r.get(metric)) for r in rows
                      if tuple(r.get(k, "") for k in cat) == combo and (not case or r.get("case") == case)]
                vs = [v for v in vs if v is not None]
                vals.append(float(np.median(vs)) if vs else np.nan)
            allv += [v for v in vals if np.isfinite(v)]
            ax.barh(np.arange(len(combos)) + (ci - (len(cases) - 1) / 2) * height, vals, height=height,
                    label=case or None)
        ax.set_yticks(range(len(combos)), [" / ".join(c) for c in combos], fontsize=8)
        ax.invert_yaxis()
        if allv and min(allv) > 0 and max(allv) / min(allv) > 30:
            ax.set_xscale("log")
        ax.set(xlabel=_label(metric))
        ax.grid(alpha=0.3, axis="x", which="both")
        if len(cases) > 1:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{spec.name}: {' x '.join(cat)}" + (" (median over the other keys)" if len(spec.grid) > len(cat)
                                                      or spec.random else ""), fontsize=10)
    return _save(fig, path)
