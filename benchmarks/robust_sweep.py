"""Worst case of each controller over a finished ``scenarios/sweep-robust.toml``, and its figure.

Run: ``python benchmarks/robust_sweep.py runs/sweep-robust [--figure docs/figures/sweep_robust.png]``, or
``python benchmarks/robust_sweep.py --issue25 [--workers 2] [--csv FILE] [--set KEY=VALUE ...]`` for issue 25's
table (run here, in
process: steps, sines and ramps, each unbounded and with u_max = 1.15x the true feedforward peak;
:mod:`robust_cases`).
Prints the Markdown table of ``docs/robust.md``: per controller (the spec's cases), how many runs
meet all four targets of issue 15 and the worst value of each, with the run it came from. The
input-peak target is ``2 x`` the peak of the true plant's flat feedforward ``u*(t)`` (eq. (10) with
the plant's ``m_c`` and ``k``) for the paper's reference. The figure puts every run at
(max |e| after 2 s, TV(u) late), one colour per controller, with the target box.
"""
from __future__ import annotations

import argparse
import csv
import functools
import math
from pathlib import Path

import numpy as np

from controller import paper_schedule
from controller.flatness import FlatnessModel
from plant_fmu.cable_model import CableParams

# issue 15's targets, on the figures of metrics.json (peak: the ratio to 2 x the feedforward peak)
TARGETS = {"max_abs_error_after_transient": ("max \\|e\\|, t >= 2 s", 1e-2, "m"),
           "final_abs_error": ("\\|e(10 s)\\|", 1e-3, "m"),
           "u_total_variation_late": ("TV(u) on [8.5, 10] s", 1.0, "N"),
           "peak_ratio": ("peak \\|u\\| / (2 x feedforward peak)", 1.0, "")}


@functools.lru_cache(maxsize=None)
def input_limit(m_c: float, k: float) -> float:
    """``2 max |u*(t)|``: the true plant's flat feedforward (10) on the paper's reference, h = 1e-3 s."""
    ref = paper_schedule().grid(0.0, 1e-3, 10000, 6)
    return 2.0 * float(np.max(np.abs(FlatnessModel(CableParams(m_c=m_c, k=k)).parametrisation(ref[:, 0::2])[1])))


def _where(row: dict) -> str:
    return (f"m_c {row['plant.m_c']}, k {row['plant.k']}, mass {row['disturbance.0.mass']}, "
            f"{row['disturbance.0.start']} s, seed {row['noise.seed']}")


def _value(row: dict, key: str) -> float:
    v = float(row[key]) if row.get(key) not in (None, "") else math.inf
    return v if math.isfinite(v) else math.inf


def table(rows: list[dict]) -> str:
    """The Markdown table: per case, runs meeting all targets and the worst of each figure."""
    lines = ["| controller | runs meeting all four | " + " | ".join(
        f"worst {name} (<= {bound:g}{' ' + unit if unit else ''})" for name, bound, unit in TARGETS.values()) + " |",
        "|---|---|" + "---|" * len(TARGETS)]
    for case in dict.fromkeys(r["case"] for r in rows):
        runs = [r for r in rows if r["case"] == case]
        ok = [r for r in runs if r["status"] == "ok"]
        meet = sum(all(_value(r, k) <= bound for k, (_, bound, _) in TARGETS.items()) for r in ok)
        cells = []
        for key in TARGETS:
            worst = max(ok, key=lambda r: _value(r, key))
            cells.append(f"{_value(worst, key):.3g} ({_where(worst)})")
        failed = f", {len(runs) - len(ok)} failed" if len(ok) < len(runs) else ""
        lines.append(f"| {case} | {meet} / {len(runs)}{failed} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    """Every run at (max |e| after 2 s, TV(u) late), one colour per case, and the target box."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for case in dict.fromkeys(r["case"] for r in rows):
        ok = [r for r in rows if r["case"] == case and r["status"] == "ok"]
        ax.scatter([_value(r, "max_abs_error_after_transient") for r in ok],
                   [_value(r, "u_total_variation_late") for r in ok], s=10, alpha=0.6,
                   label=f"{case} ({len(ok)} runs)")
    ax.axvline(1e-2, color="k", lw=0.8, ls="--")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set(xscale="log", yscale="log", xlabel="max |F* - y3| for t >= 2 s [m]", ylabel="TV(u) on [8.5, 10] s [N]",
           title="issue 15's cases: +/-30 % box x noise 1e-5 m x 0.01 N step (target: lower left)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, nargs="?", help="the --out folder of cosim sweep scenarios/sweep-robust.toml")
    parser.add_argument("--figure", type=Path, help="write the scatter figure here (PNG)")
    parser.add_argument("--issue25", action="store_true", help="run issue 25's cases and print its table")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--csv", type=Path, help="--issue25: write every run's figures here")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="--issue25: a scenario override for every run, as cosim run --set (repeatable)")
    parser.add_argument("--rows", nargs="+", metavar="TITLE=CSV",
                        help="print --issue25 CSVs row by row (a kind of force on one mass), one column each")
    args = parser.parse_args()
    if args.rows:
        from robust_cases import rows_table

        runs = {}
        for item in args.rows:
            title, sep, name = item.rpartition("=")
            if not sep or not title:
                parser.error(f"--rows {item}: expected TITLE=CSV")
            try:
                with open(name, newline="", encoding="utf-8") as f:
                    runs[title] = list(csv.DictReader(f))
            except OSError as exc:
                parser.error(f"--rows {item}: cannot read {name}: {exc.strerror}")
        print(rows_table(runs))
        return
    if args.issue25:
        from cosim.commands.common import parse_overrides
        from robust_cases import main as cases_main

        cases_main(args.workers, args.csv, parse_overrides(args.set))
        return
    if args.sweep is None:
        parser.error("give the sweep folder, or --issue25")
    with open(args.sweep / "summary.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if r["status"] == "ok":
            r["peak_ratio"] = float(r["peak_abs_u"]) / input_limit(float(r["plant.m_c"]), float(r["plant.k"]))
    print(table(rows))
    if args.figure:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
