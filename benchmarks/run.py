"""The project's benchmarks, one table each, with their targets.

Run: ``python benchmarks/run.py [--json FILE] [--figure FILE] [--quick] [--reference-fmus DIR]``

1. The paper's closed loop at h = 1e-4 (100 000 steps) with each backend.
2. A breakdown of one fmpy step: FMI calls, the plant step inside the FMU, the
   controller, the logging.
3. The plant's exactness against an independent closed form, at h = 1e-4, 1e-3, 1e-2.
4. Peak memory of a 10^6-step fmpy run (in a child process).
5. How the paper run's tracking error scales with h (table and log-log figure).
6. The launcher's cost per fmi2 call in a bare C host.
7. The cost per step (fmi2SetReal + fmi2DoStep + fmi2GetReal) in one C host: this FMU beside
   the first-order C FMU of tests/third_party.
8. 4 instances stepped by 1 and by 2 threads of one C host, this FMU beside that C FMU
   (benchmarks/bench_threads.py).
9. FMI 3.0: the cost per step (fmi3SetFloat64 + fmi3DoStep + fmi3GetFloat64) of CableFmu3 beside
   Reference-FMUs' StateSpace compiled as a C FMI 3.0 FMU (benchmarks/bench_fmi3.py; needs a
   checkout of modelica/Reference-FMUs, ``--reference-fmus DIR`` or ``$REFERENCE_FMUS``).

Targets are printed beside the figures ("ok" / "MISSED"); nothing here fails a build.
``--quick`` shortens every measurement (for a smoke check, not for the README).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.loop.backends import REGISTRY, make_backend  # noqa: E402
from cosim.errors import CosimError  # noqa: E402
from cosim.fmu_cache import ensure_fmu  # noqa: E402
from cosim.loop.master import metrics, run_loop  # noqa: E402
from cosim.scenario.load import load_scenario  # noqa: E402
from benchmarks.bench_threads import c_host_run, report as report_threads, thread_speedup  # noqa: E402
from benchmarks import bench_fmi3  # noqa: E402


def _mark(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "platform": platform.platform()}


# 1 -------------------------------------------------------------------------------------
# a backend whose run takes longer than this [s] is run once, not best of three
SLOW_RUN = 5.0


def closed_loop(fmu, quick: bool) -> dict:
    """Loop wall time per backend of :data:`cosim.loop.backends.REGISTRY` on the paper run at h = 1e-4.

    Best of three repeats (one for a slow backend). A backend that closes the loop itself
    (an exported system) is not stepped by :func:`run_loop` and is left out; one whose host
    package is not installed is skipped.
    """
    stop = 3.0 if quick else 10.0
    out = {}
    for backend, info in REGISTRY.items():
        if info.closes_loop:
            continue
        best = None
        for _ in range(1 if quick else 3):
            try:
                r = run_loop(load_scenario(step=1e-4, stop=stop, backend=backend), make_backend(backend, fmu))
            except CosimError as e:  # e.g. libcosimpy not installed
                print(f"   {backend}: skipped ({e})")
                break
            m = metrics(r)
            if best is None or m["loop_seconds"] < best["loop_seconds"]:
                best = m
            if m["loop_seconds"] > SLOW_RUN:
                break
        if best is None:
            continue
        out[backend] = {"steps": best["steps"], "loop_seconds": best["loop_seconds"],
                        "us_per_step": best["us_per_step"],
                        "max_abs_error_after_transient": best["max_abs_error_after_transient"]}
    ip, fm = out["inprocess"], out["fmpy"]
    out["fmpy_over_inprocess"] = fm["loop_seconds"] / ip["loop_seconds"]
    if "libcosim" in out:
        out["libcosim_over_fmpy"] = out["libcosim"]["us_per_step"] / fm["us_per_step"]
    return out


# 2 -------------------------------------------------------------------------------------
def breakdown(fmu, quick: bool) -> dict:
    """Microseconds per piece of one fmpy closed-loop step."""
    import zipfile
    import tempfile

    from cosim.loop.backends import FmpyBackend
    from controller import FlatnessController
    from cosim.loop.signals import reference_grid, time_grid

    n_calls = 20_000 if quick else 200_000
    s = load_scenario()
    b = FmpyBackend(fmu)
    b.start(s)
    fmu_i = b.fmu

    def per_call(fn) -> float:
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            fn()
            best = min(best, (time.perf_counter() - t0) / n_calls * 1e6)
        return best

    u_port, out_port = b._in_u, b._out
    set_us = per_call(lambda: [fmu_i.set_port(u_port) for _ in range(n_calls)])
    clock = [0.0]

    def steps():
        t = clock[0]
        # the raw ctypes fmi2DoStep, as FmuInstance.stepper calls it
        do, comp = fmu_i._do_step, fmu_i._comp
        for i in range(n_calls):
            if do(comp, t + i * 1e-3, 1e-3, 1):
                raise RuntimeError("fmi2DoStep failed")
        clock[0] = t + n_calls * 1e-3

    step_us = per_call(steps)
    get_us = per_call(lambda: [fmu_i.get_port(out_port) for _ in range(n_calls)])
    b.close()

    # the FMU's own Python, run in this process without FMI
    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp)
        res = str(Path(tmp) / "resources")
        sys.path.insert(0, res)
        try:
            import importlib

            slave_mod = importlib.import_module("cable_fmu")
            slave = slave_mod.CableFmu(instance_name="bench", resources=res)
            slave.setup_experiment(0.0)
            slave.enter_initialization_mode()
            slave.exit_initialization_mode()

            slave_clock = [0.0]

            def slave_steps():
                t = slave_clock[0]
                for i in range(n_calls):
                    slave.do_step(t + i * 1e-3, 1e-3)
                slave_clock[0] = t + n_calls * 1e-3

            inner_us = per_call(slave_steps)
        finally:
            sys.path.remove(res)
            for name in ("cable_fmu", "cable_core", "cable_model", "cable_descriptor", "cable_state",
                         "cable_variables", "fmi_slave", "fmi_modes"):
                sys.modules.pop(name, None)

    t = time_grid(s)
    ref = reference_grid(s, t)
    ctrl = FlatnessController(s.controller, s.model, 1e-3, ref)
    y = np.array([2.95, 4.95, 6.05])
    steps_avail = len(t) - 1

    def ctrl_steps():
        ctrl.reset(y)
        st = ctrl.step
        for i in range(n_calls):
            st(i % steps_avail, y)

    ctrl_us = per_call(ctrl_steps)
    X = np.empty((1000, 6))
    U = np.empty(1000)
    S = np.empty(1000)
    x = np.zeros(6)

    def logging():
        for i in range(n_calls):
            k = i % 999
            X[k + 1] = x
            U[k] = 0.1
            S[k] = 0.2

    log_us = per_call(logging)
    return {"fmi2SetReal(u)": set_us, "fmi2DoStep": step_us, "fmi2GetReal(y, v)": get_us,
            "plant step in plain Python (do_step without the launcher)": inner_us,
            "controller step": ctrl_us, "logging (array writes)": log_us}


# 3 -------------------------------------------------------------------------------------
def exactness(quick: bool) -> dict:
    """Max |y - y_closed_form| / max |y| along the paper's closed loop, per step size.

    Against two independent closed forms: the long-double ZOH solution (the reference;
    its own rounding is negligible) and the float64 modal solution (whose own rounding
    over 10^5 steps is of the same order as what is measured).
    """
    # the test oracle lives beside the tests, out of the wheel
    sys.path.insert(0, str(ROOT / "tests"))
    from closed_form import modal_solution, zoh_longdouble

    out = {}
    for h in (1e-4, 1e-3, 1e-2):
        s = load_scenario(step=h, stop=2.0 if quick else 10.0, backend="inprocess")
        r = run_loop(s, make_backend("inprocess"))
        args = (s.plant, s.initial.y, s.initial.v)
        sched = [(float(u), h) for u in r.u[:-1]]
        ld, modal = zoh_longdouble(*args, sched), modal_solution(*args, sched)
        scale = np.max(np.abs(ld))
        out[f"{h:g}"] = {"vs_longdouble": float(np.max(np.abs(r.y - ld)) / scale),
                         "vs_modal_float64": float(np.max(np.abs(r.y - modal)) / scale),
                         "modal_vs_longdouble": float(np.max(np.abs(modal - ld)) / scale)}
    return out


# 4 -------------------------------------------------------------------------------------
MEMORY_CHILD = """
import resource, sys
sys.path.insert(0, {root!r})
from cosim.loop.backends import make_backend
from cosim.loop.master import metrics, run_loop
from cosim.scenario.load import load_scenario
steps = int(sys.argv[1])
r = run_loop(load_scenario(step=10.0 / steps, backend="fmpy"), make_backend("fmpy", sys.argv[2]))
m = metrics(r)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, m["us_per_step"])
"""


def memory(fmu, quick: bool) -> dict:
    out = {}
    for steps in ((10_000, 100_000) if quick else (100_000, 1_000_000)):
        p = subprocess.run([sys.executable, "-c", MEMORY_CHILD.format(root=str(ROOT)), str(steps), str(fmu)],
                           capture_output=True, text=True, check=True)
        rss, us = map(float, p.stdout.split())
        out[str(steps)] = {"peak_rss_mb": rss, "us_per_step": us}
    a, b = (out[k]["peak_rss_mb"] for k in out)
    k_a, k_b = (int(k) for k in out)
    out["bytes_per_step"] = (b - a) * 2 ** 20 / (k_b - k_a)
    return out


# 6 -------------------------------------------------------------------------------------
def launcher_overhead(fmu) -> dict | None:
    """ns per fmi2 call through the launcher and straight into pythonfmu's wrapper (C host)."""
    import re

    out = c_host_run(fmu, "host.c", ["bench"], first_order=False)
    if out is None:
        return None
    found = {m[0]: (float(m[1]), float(m[2]))
             for m in re.findall(r"^bench (\w+) step_us (\S+) call_ns (\S+)$", out, re.M)}
    if "launcher" not in found:
        return {"error": out[-500:]}
    return {"launcher_call_ns": found["launcher"][1], "direct_call_ns": found["direct"][1],
            "launcher_step_us": found["launcher"][0], "direct_step_us": found["direct"][0]}


# 7 -------------------------------------------------------------------------------------
def c_host_cost(fmu) -> dict | None:
    """us per fmi2SetReal + fmi2DoStep + fmi2GetReal in one C host: our FMU and the C FMU of
    tests/third_party (first_order.c, compiled as tests/test_validate.py does), in one run."""
    import re

    out = c_host_run(fmu, "host.c", ["compare"])
    if out is None:
        return None
    m = re.search(r"^compare ours_step_us (\S+) theirs_step_us (\S+)$", out, re.M)
    if not m:
        return {"error": out[-500:]}
    ours, theirs = float(m[1]), float(m[2])
    return {"ours_step_us": ours, "first_order_step_us": theirs, "ratio": ours / theirs}


# 5 -------------------------------------------------------------------------------------
H_GRID = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3)


def error_vs_h(quick: bool) -> dict:
    out = {}
    for h in (H_GRID[2:5] if quick else H_GRID):
        try:
            m = metrics(run_loop(load_scenario(step=h, backend="inprocess"), make_backend("inprocess")))
            out[f"{h:g}"] = {"max_abs_error_after_transient": m["max_abs_error_after_transient"],
                             "final_abs_error": m["final_abs_error"],
                             "u_total_variation_late": m["u_total_variation_late"]}
        except Exception as e:  # a diverging run is a result too
            out[f"{h:g}"] = {"error": str(e)}
    return out


def error_figure(table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hs = [float(h) for h, v in table.items() if "error" not in v]
    e = [table[f"{h:g}"]["max_abs_error_after_transient"] for h in hs]
    f = [table[f"{h:g}"]["final_abs_error"] for h in hs]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(hs, e, "o-", label="max |e| for t >= 2 s")
    ax.loglog(hs, f, "s--", label="|e| at t = 10 s")
    ax.set(xlabel="communication step h [s]", ylabel="tracking error [m]",
           title="Paper's law: tracking error against h")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="also write the results as JSON to this file")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "error_vs_h.png"),
                    help="where the error-vs-h figure goes (default docs/figures/error_vs_h.png)")
    ap.add_argument("--quick", action="store_true", help="short runs: a smoke check, not for the README")
    ap.add_argument("--reference-fmus", type=Path, default=os.environ.get("REFERENCE_FMUS"),
                    help="a checkout of modelica/Reference-FMUs for section 9, CableFmu3 beside its StateSpace "
                         "(default: $REFERENCE_FMUS; without one, section 9 is skipped)")
    args = ap.parse_args(argv)
    fmu = ensure_fmu(3)
    res = {"machine": machine(), "quick": args.quick}
    print(f"machine: {res['machine']['cpu']}, {res['machine']['cores']} cores, Python {res['machine']['python']}")

    res["closed_loop"] = cl = closed_loop(fmu, args.quick)
    print("\n1. paper closed loop at h = 1e-4 (%d steps)" % cl["inprocess"]["steps"])
    print(f"   {'backend':10s} {'loop [s]':>9s} {'us/step':>8s}  max|e| t>=2s")
    for b in REGISTRY:
        if b in cl:
            v = cl[b]
            print(f"   {b:10s} {v['loop_seconds']:9.3f} {v['us_per_step']:8.2f}  {v['max_abs_error_after_transient']:.2e}")
    print(f"   fmpy us/step {cl['fmpy']['us_per_step']:.2f} (target <= 15: {_mark(cl['fmpy']['us_per_step'] <= 15)})")
    print(f"   fmpy / inprocess loop time {cl['fmpy_over_inprocess']:.2f}x "
          f"(target <= 2.0: {_mark(cl['fmpy_over_inprocess'] <= 2.0)})")
    if "libcosim_over_fmpy" in cl:
        print(f"   libcosim / fmpy per step {cl['libcosim_over_fmpy']:.1f}x")

    res["breakdown_us"] = bd = breakdown(fmu, args.quick)
    print("\n2. one fmpy step, us per piece")
    for k, v in bd.items():
        print(f"   {k:45s} {v:6.2f}")
    fmi = bd["fmi2SetReal(u)"] + bd["fmi2DoStep"] + bd["fmi2GetReal(y, v)"]
    print(f"   {'sum of the three FMI calls':45s} {fmi:6.2f}")

    res["exactness"] = ex = exactness(args.quick)
    print("\n3. plant vs independent closed forms, max |y - y_ref| / max |y| over the paper's closed loop")
    print(f"   {'h [s]':>7s} {'vs long double':>15s} {'vs modal (f64)':>15s} {'modal vs ld':>12s}")
    for h, v in ex.items():
        print(f"   {h:>7s} {v['vs_longdouble']:15.2e} {v['vs_modal_float64']:15.2e} {v['modal_vs_longdouble']:12.2e}"
              f"  (target <= 1e-12: {_mark(v['vs_longdouble'] <= 1e-12)})")

    res["memory"] = mem = memory(fmu, args.quick)
    print("\n4. peak memory of an fmpy run (child process)")
    for k, v in mem.items():
        if k != "bytes_per_step":
            print(f"   {int(k):>9d} steps: {v['peak_rss_mb']:7.1f} MB peak RSS ({v['us_per_step']:.2f} us/step)")
    big = max((k for k in mem if k != "bytes_per_step"), key=int)
    print(f"   growth {mem['bytes_per_step']:.0f} bytes/step: preallocated float64 arrays, no Python object per step")
    if not args.quick:
        print(f"   10^6 steps under 200 MB: {_mark(mem[big]['peak_rss_mb'] < 200)}")

    res["error_vs_h"] = ev = error_vs_h(args.quick)
    print("\n5. paper run (inprocess): tracking error against h")
    print(f"   {'h [s]':>7s} {'max|e| t>=2s':>13s} {'|e(10 s)|':>10s} {'TV(u) late':>11s}")
    for h, v in ev.items():
        if "error" in v:
            print(f"   {h:>7s} failed: {v['error']}")
        else:
            print(f"   {h:>7s} {v['max_abs_error_after_transient']:13.2e} {v['final_abs_error']:10.2e} "
                  f"{v['u_total_variation_late']:11.1f}")
    if not args.quick:
        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        error_figure(ev, Path(args.figure))
        print(f"   figure: {args.figure}")
    res["launcher"] = lo = launcher_overhead(fmu)
    if lo and "error" not in lo:
        print("\n6. launcher in a bare C host (no Python in the process)")
        print(f"   one fmi2 call: {lo['launcher_call_ns']:.1f} ns through the launcher, {lo['direct_call_ns']:.1f} ns "
              f"straight into pythonfmu (overhead {lo['launcher_call_ns'] - lo['direct_call_ns']:.1f} ns; "
              f"target < 100: {_mark(lo['launcher_call_ns'] - lo['direct_call_ns'] < 100)})")
        print(f"   closed-loop step in the C host: {lo['launcher_step_us']:.3g} us (direct {lo['direct_step_us']:.1f} us)")
    res["c_host"] = ch = c_host_cost(fmu)
    if ch and "error" not in ch:
        print("\n7. fmi2SetReal + fmi2DoStep + fmi2GetReal in one C host, this FMU beside the C FMU of tests/third_party")
        print(f"   ours {ch['ours_step_us'] * 1e3:.0f} ns/step, first-order C FMU {ch['first_order_step_us'] * 1e3:.0f} "
              f"ns/step: {ch['ratio']:.1f}x (target <= 5: {_mark(ch['ratio'] <= 5)})")
    elif ch:
        print(f"\n7. C host comparison failed: {ch['error']}")
    res["threads"] = th = thread_speedup(fmu, steps=10000 if args.quick else 100000)
    if th and "error" not in th:
        report_threads(th)
    elif th:
        print(f"\n8. thread comparison failed: {th['error']}")
    print("\n9. FMI 3.0: fmi3SetFloat64 + fmi3DoStep + fmi3GetFloat64 in one C host, CableFmu3 beside Reference-FMUs' "
          "StateSpace (C)")
    if bench_fmi3.has_checkout(args.reference_fmus):
        res["fmi3_c_host"] = found = bench_fmi3.compare(Path(args.reference_fmus), runs=1 if args.quick else 3)
        bench_fmi3.report(found, indent="   ")
    else:
        print("   skipped: no Reference-FMUs checkout (--reference-fmus DIR or $REFERENCE_FMUS)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
