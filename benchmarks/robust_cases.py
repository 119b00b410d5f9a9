"""Issue 25's table, run in process: the robust variant over the +/-30 % box with forces that vary.

``python benchmarks/robust_sweep.py --issue25 [--workers 2] [--csv FILE] [--set KEY=VALUE ...]`` (this module does
the work); ``python benchmarks/robust_sweep.py --rows TITLE=FILE [TITLE=FILE ...]`` prints those CSVs row by row
(a kind of force on one mass over the 9 plants), side by side.
Each of the 9 plants (m_c in 0.07, 0.1, 0.13 kg x k in 0.7, 1.0, 1.3 N/m), 1e-5 m of noise, runs
``scenarios/robust.toml`` with one force on one mass (1, 2 or 3):

- steps of +/-0.02 N from 2, 4.5 or 7 s;
- sines of 0.01 N from 2 s at 0.05 to 0.5 Hz, every 0.05 Hz (:data:`SINES`: the table's whole band);
- ramps from 0 at 3 s to +/-0.02 N over 1 or 3 s (a CSV force);

each without a bound and with ``u_max = 1.15 x`` that plant's true feedforward peak, and the nominal
plant without noise or force. Per case it prints the runs meeting all four targets and the worst value
of each, with the run it came from (the peak's target: 1.3x the true feedforward, or u_max).
"""
from __future__ import annotations

import csv
import itertools
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from robust_sweep import input_limit

TARGETS = (("max_abs_error_after_transient", 1e-2), ("final_abs_error", 1e-3), ("u_total_variation_late", 1.0),
           ("peak_ratio", 1.0))
PLANTS = list(itertools.product((0.07, 0.1, 0.13), (0.7, 1.0, 1.3)))
#: the sines' frequencies [Hz]: issue 25 asks for 0.05 to 0.5 Hz, so the band every 0.05 Hz
SINES = tuple(round(0.05 * i, 2) for i in range(1, 11))


def forces(folder: Path) -> list:
    """``(label, overrides)`` of each force, without its mass."""
    out = [(f"step {a:+g} N at {t:g} s", {"disturbance.0.amplitude": a, "disturbance.0.start": t})
           for a in (0.02, -0.02) for t in (2.0, 4.5, 7.0)]
    out += [(f"sine 0.01 N {f:g} Hz", {"disturbance.0.kind": "sine", "disturbance.0.amplitude": 0.01,
                                       "disturbance.0.frequency": f, "disturbance.0.start": 2.0})
            for f in SINES]
    for a, d in itertools.product((0.02, -0.02), (1.0, 3.0)):
        path = folder / f"ramp_{a:+g}_{d:g}.csv"
        path.write_text(f"t,force\n0,0\n3,0\n{3 + d:g},{a}\n20,{a}\n")
        out.append((f"ramp {a:+g} N over {d:g} s", {"disturbance.0.kind": "csv", "disturbance.0.file": str(path),
                                                     "disturbance.0.start": 0.0}))
    return out


def one(task) -> dict:
    """The metrics of one run, with the peak's ratio to its target."""
    from cosim.loop.master import metrics
    from cosim.loop.runner import run_scenario
    from cosim.scenario.load import load_scenario
    from cosim.scenario.named import resolve

    case, label, m_c, k, mass, overrides = task
    feedforward = input_limit(m_c, k) / 2.0
    over = {"simulation.backend": "inprocess", "plant.m_c": m_c, "plant.k": k, "disturbance.0.mass": mass,
            **overrides}
    limit = 1.3 * feedforward
    if case == "bounded":
        over["actuator.u_max"] = limit = 1.15 * feedforward
    m = metrics(run_scenario(load_scenario(resolve("robust"), over)))
    return {"case": case, "force": label, "m_c": m_c, "k": k, "mass": mass,
            **{key: m[key] for key, _ in TARGETS[:3]}, "peak_abs_u": m["peak_abs_u"],
            "peak_ratio": m["peak_abs_u"] / limit, "stretch": m["controller"]["stretch"],
            "sine_onsets": m["controller"].get("sine_onsets", 0)}


def table(rows: list) -> str:
    lines = ["| case | runs meeting all four | worst max \\|e\\|, t >= 2 s (<= 0.01 m) | worst \\|e(10 s)\\| (<= 1e-3 m) "
             "| worst TV(u) late (<= 1 N) | worst peak \\|u\\| / target (<= 1) | largest stretch "
             "| runs corrected at a sine's onset |",
             "|---|---|---|---|---|---|---|---|"]
    for case in dict.fromkeys(r["case"] for r in rows):
        runs = [r for r in rows if r["case"] == case]
        meet = sum(all(r[key] <= bound for key, bound in TARGETS) for r in runs)
        cells = []
        for key, _ in TARGETS:
            worst = max(runs, key=lambda r: r[key])
            cells.append(f"{worst[key]:.3g} ({worst['force']}, mass {worst['mass']}, m_c {worst['m_c']}, k {worst['k']})")
        onsets = {}
        for r in runs:
            if r["sine_onsets"]:
                kind = r["force"].split()[0] + ("s" if r["force"].split()[0] != "none" else "")
                onsets[kind] = onsets.get(kind, 0) + 1
        lines.append(f"| {case} | {meet} / {len(runs)} | " + " | ".join(cells)
                     + f" | {max(r['stretch'] for r in runs):.3f} | "
                     + (", ".join(f"{v} {k}" for k, v in onsets.items()) or "none") + " |")
    return "\n".join(lines)


def _row(force: str, mass: str) -> str:
    """The row of the row-by-row table a run belongs to: its kind of force (the sine's frequency), on its mass."""
    words = force.split()
    kind = {"sine": f"sine {words[-2]} Hz", "step": "steps +/-0.02 N", "ramp": "ramps"}.get(words[0], force)
    return f"{kind} on mass {mass}"


def _order(row: str) -> tuple:
    """Sines (the fastest first), steps, ramps, each by mass."""
    words = row.split()
    rank = {"sine": 0, "steps": 1, "ramps": 2}.get(words[0], 3)
    return rank, -float(words[1]) if rank == 0 else 0.0, words[-1]


def rows_table(runs: dict) -> str:
    """Row by row (a kind of force on one mass over the 9 plants; unbounded, then bounded), one column per CSV of
    ``--issue25 --csv`` in ``runs`` (title: rows): runs meeting all four; worst max |e| after 2 s / worst
    |e(10 s)| [mm], worst TV(u) late [N], worst peak over its target."""
    titles = list(runs)
    out = []
    for case in ("unbounded", "bounded"):
        out += [f"| {case}: rows (9 plants each) | " + " | ".join(titles) + " |", "|---|" + "---|" * len(titles)]
        groups = {}
        for title in titles:
            for r in runs[title]:
                if r["case"] == case:
                    groups.setdefault(_row(r["force"], r["mass"]), {}).setdefault(title, []).append(r)
        for name, cols in sorted(groups.items(), key=lambda item: _order(item[0])):
            cells = []
            for title in titles:
                rs = cols.get(title, [])
                meet = sum(all(float(r[key]) <= bound for key, bound in TARGETS) for r in rs)
                worst = [max(float(r[key]) for r in rs) for key, _ in TARGETS]
                cells.append(f"{meet}/{len(rs)}: {1e3 * worst[0]:.1f} / {1e3 * worst[1]:.2f} mm, {worst[2]:.2f} N, "
                             f"{worst[3]:.2f}")
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out).rstrip()


def main(workers: int = 2, out: Path | None = None, overrides: dict | None = None) -> None:
    """Run every case (``overrides``: scenario keys set in every run, e.g. the band model) and print the table."""
    common = dict(overrides or {})
    with tempfile.TemporaryDirectory() as folder:
        tasks = [(case, label, m_c, k, mass, {**common, **over}) for case in ("unbounded", "bounded")
                 for label, over in forces(Path(folder)) for (m_c, k) in PLANTS for mass in (1, 2, 3)]
        tasks.append(("nominal, no noise, no force", "none", 0.1, 1.0, 1,
                      {**common, "noise.std": 0.0, "disturbance.0.amplitude": 0.0}))
        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(one, tasks, chunksize=4))
    if out is not None:
        with open(out, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print(table(rows))
