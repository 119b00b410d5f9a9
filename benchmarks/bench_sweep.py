"""Throughput of ``cosim sweep`` on the smoke sweep with 1 and 2 local workers.

Run: ``python benchmarks/bench_sweep.py [--workers 1 2] [--repeats 2] [--json FILE]``.
Each measurement is a complete fresh sweep into a temporary folder, timed from the call
to the last row written: pool start-up, FMU instantiation in every worker and the
fsynced rows included (figures and the progress bar off). The best of ``--repeats`` is
kept. The target on a 2-core machine is a ratio of at least 1.7 between 2 workers and 1.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from cosim.study import LocalPool, execute, plan

SMOKE = Path(__file__).resolve().parents[1] / "scenarios" / "sweep-smoke.toml"


def measure(workers: int, spec: Path) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        p = plan(spec, Path(tmp) / "out")
        begin = time.perf_counter()
        report = execute(p, LocalPool(workers), progress=False, figures=False)
        wall = time.perf_counter() - begin
        rows = list(p.folder.read_rows().values())
    assert report.ok == len(p.runs), f"{report.failed} runs failed"
    busy = sum(float(r["seconds"]) for r in rows)
    return {"workers": workers, "runs": len(p.runs), "wall_s": wall, "runs_per_s": len(p.runs) / wall,
            "mean_run_s": busy / len(rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2, help="best of this many sweeps per worker count")
    ap.add_argument("--spec", type=Path, default=SMOKE)
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args()

    from cosim.fmu_cache import ensure_fmu

    ensure_fmu(3)  # built once, outside the timing
    load = os.getloadavg()[0]
    results = []
    for w in args.workers:
        best = min((measure(w, args.spec) for _ in range(args.repeats)), key=lambda r: r["wall_s"])
        results.append(best)
    base = results[0]["runs_per_s"]
    print(f"smoke sweep ({results[0]['runs']} runs, {args.spec.name}), {os.cpu_count()} cores, "
          f"best of {args.repeats}, load average before: {load:.2f} (other work on the machine skews the ratio)")
    print(f"{'workers':>7} {'wall [s]':>9} {'runs/s':>8} {'s/run':>7} {'speed-up':>9}")
    for r in results:
        r["speedup"] = r["runs_per_s"] / base
        print(f"{r['workers']:>7} {r['wall_s']:>9.2f} {r['runs_per_s']:>8.2f} {r['mean_run_s']:>7.3f} "
              f"{r['speedup']:>8.2f}x")
    if args.json:
        args.json.write_text(json.dumps({"spec": str(args.spec), "cores": os.cpu_count(), "load_before": load,
                                         "results": results},
                                        indent=2) + "\n")


if __name__ == "__main__":
    main()
