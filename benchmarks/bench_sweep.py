"""Throughput of ``cosim sweep``: the smoke sweep on 1 and 2 local workers; tiny runs on the local pool and dask.

Run: ``python benchmarks/bench_sweep.py [--workers 1 2] [--repeats 2] [--json FILE]``.
Each measurement is a complete fresh sweep into a temporary folder, timed from the call
to the last row written: pool start-up, FMU instantiation in every worker and the
fsynced rows included (figures and the progress bar off). The best of ``--repeats`` is
kept. The target on a 2-core machine is a ratio of at least 1.7 between 2 workers and 1.

``python benchmarks/bench_sweep.py --tiny 5000 [50000 ...]``: N tiny runs (inprocess, stop 0.1 s,
a grid of plant.m_c x plant.k) side by side on 2 local worker processes and on a dask
scheduler with 2 worker processes (``dask scheduler`` and ``dask worker --nworkers 2
--nthreads 1``, started before and kept warm, as on a cluster). Each sweep runs in a client
process of its own (``--child``), which reports the time of ``execute`` (planning excluded:
the same for both pools), and its memory: RSS after planning and the peak (``ru_maxrss``).
Targets (issue 23): dask's cost per run <= 1.3x the local pool's at 5,000 runs; the dask
client's peak under 100 MB at 5,000 runs and 150 MB at 50,000.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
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


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def tiny_spec(folder: Path, runs: int) -> Path:
    import tomli_w

    a = 50 if runs >= 50 else 1
    spec = {"sweep": {"name": f"tiny{runs}", "metrics": ["final_abs_error"]},
            "set": {"simulation.backend": "inprocess", "simulation.stop": 0.1},
            "grid": [{"key": "plant.m_c", "start": 0.09, "stop": 0.11, "num": a},
                     {"key": "plant.k", "start": 0.9, "stop": 1.1, "num": runs // a}]}
    path = folder / f"tiny{runs}.toml"
    path.write_text(tomli_w.dumps(spec))
    return path


def child(kind: str, spec: Path, out: Path, scheduler: str | None) -> None:
    """One sweep in this process: print its figures as JSON."""
    from cosim.study import DaskPool

    begin = time.perf_counter()
    p = plan(spec, out)
    planned, after_plan = time.perf_counter() - begin, rss_mb()
    pool = DaskPool(scheduler) if kind == "dask" else LocalPool(2)
    begin = time.perf_counter()
    report = execute(p, pool, progress=False, figures=False)
    wall = time.perf_counter() - begin
    pool.close()
    assert report.ok == len(p.runs), report
    print(json.dumps({"pool": kind, "runs": len(p.runs), "plan_s": planned, "execute_s": wall,
                      "ms_per_run": 1e3 * wall / len(p.runs), "rss_after_plan_mb": after_plan,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def dask_cluster(folder: Path):
    """A scheduler and 2 worker processes, as subprocesses: (address, [processes])."""
    info = folder / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    run = [sys.executable, "-m"]
    sched = subprocess.Popen([*run, "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(info)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    while not info.exists() or not info.read_text():
        time.sleep(0.1)
    time.sleep(0.2)
    address = json.loads(info.read_text())["address"]
    workers = subprocess.Popen([*run, "distributed.cli.dask_worker", address, "--nworkers", "2", "--nthreads", "1",
                                "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True, env=env)
    import distributed

    with distributed.Client(address) as c:
        c.wait_for_workers(2, timeout=120)
    return address, [workers, sched]


def tiny(sizes: list[int], pools=("local", "dask")) -> list[dict]:
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        tmp = Path(tmp)
        address, procs = dask_cluster(tmp)
        try:
            for n in sizes:
                spec = tiny_spec(tmp, n)
                for kind in pools:
                    r = subprocess.run([sys.executable, __file__, "--child", kind, "--spec", str(spec), "--out",
                                        str(tmp / f"{kind}{n}"), "--scheduler", address],
                                       capture_output=True, text=True, check=True)
                    results.append(json.loads(r.stdout.strip().splitlines()[-1]))
                    print(json.dumps(results[-1]), flush=True)
        finally:
            for p in procs:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=30)
    print(f"tiny runs (inprocess, stop 0.1 s), 2 worker processes each, {os.cpu_count()} cores, "
          f"load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'runs':>6} {'pool':>6} {'plan [s]':>9} {'execute [s]':>12} {'ms/run':>7} {'dask/local':>10} "
          f"{'RSS after plan':>15} {'peak RSS':>9}")
    local = {}
    for r in results:
        if r["pool"] == "local":
            local[r["runs"]] = r["ms_per_run"]
        ratio = f"{r['ms_per_run'] / local[r['runs']]:>9.2f}x" if r["runs"] in local else f"{'':>10}"
        print(f"{r['runs']:>6} {r['pool']:>6} {r['plan_s']:>9.1f} {r['execute_s']:>12.2f} {r['ms_per_run']:>7.2f} "
              f"{ratio} {r['rss_after_plan_mb']:>12.0f} MB {r['peak_rss_mb']:>6.0f} MB")
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", type=int, nargs="+", metavar="N", help="N tiny runs on the local pool and on dask")
    ap.add_argument("--pools", nargs="+", choices=["local", "dask"], default=["local", "dask"],
                    help="with --tiny: the pools to measure (default both)")
    ap.add_argument("--child", choices=["local", "dask"], help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--scheduler", help=argparse.SUPPRESS)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2, help="best of this many sweeps per worker count")
    ap.add_argument("--spec", type=Path, default=SMOKE)
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args()
    if args.child:
        return child(args.child, args.spec, args.out, args.scheduler)
    if args.tiny:
        results = tiny(args.tiny, args.pools)
        if args.json:
            args.json.write_text(json.dumps({"cores": os.cpu_count(), "tiny": results}, indent=2) + "\n")
        return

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
