"""Per-step cost of the exported system (issue 14): the paper's loop in libcosim and Ecos, no Python master.

Run: ``python benchmarks/bench_system.py [--repeats 3] [--stop 10] [--json FILE]``.
The paper's closed loop (h = 1e-3 s) exported once (``cosim export``), then stepped by

- the Python master, ``cosim run --set simulation.input_delay=1`` (``inprocess`` and ``fmpy``),
  the run every engine below must reproduce;
- libcosim through libcosimpy, from ``CableLoop.ssp`` and from ``OspSystemStructure.xml``
  (``--backend libcosim-ssp``), reading the state through its observer after each step;
- Ecos through ecospy (``get_real`` after each step);
- libcosim and Ecos on the same system without the zero source of the plant's d1..dN (the third
  FMU, stepped in Python, that connects every input since issue 24), for its cost side by side;
- Ecos's C++ command line ``ecos simulate`` in a bare environment (no Python), timed by its own
  log line ("simulated 10.000s in X s"), writing 8 columns of CSV.

Each figure is the loop time divided by the steps, best of ``--repeats``; loading and
initialising the system are not counted. Also printed: the largest difference of each
engine's plant state (positions and velocities) from the delayed Python run's.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs per engine")
    ap.add_argument("--stop", type=float, default=10.0, help="simulated time [s] (default: the paper's 10)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args()

    from cosim.loop.system_export import CONTROLLER, PLANT, export_system
    from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu
    from cosim.loop.runner import run_scenario
    from cosim.scenario.load import load_scenario
    from cosim.loop.system_run import EcosSystem, LibcosimSystem, ecos_cli, record

    plant, controller = ensure_fmu(3), ensure_controller_fmu(3)  # built once, outside the timing
    delayed = {"simulation.input_delay": 1, "simulation.stop": args.stop}
    scenario = load_scenario(None, {"simulation.stop": args.stop}, backend="libcosim-ssp")
    steps = scenario.steps
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench-system-") as tmp:
        paths = export_system(scenario, tmp, plant, controller)
        (Path(tmp) / "bare").mkdir()  # the same system without the zero source of d1..dN (issue 24)
        bare = export_system(scenario, Path(tmp) / "bare", plant, controller, disturbance_fmu=False)
        ref = run_scenario(load_scenario(None, delayed, backend="inprocess"))
        engines = {
            "python master, inprocess": lambda: run_scenario(load_scenario(None, delayed, backend="inprocess")),
            "python master, fmpy": lambda: run_scenario(load_scenario(None, delayed, backend="fmpy"), fmu_path=plant),
            "libcosim, CableLoop.ssp": lambda: record(LibcosimSystem(paths["ssp"], scenario.simulation.step), scenario),
            "libcosim, OspSystemStructure.xml": lambda: record(LibcosimSystem(paths["osp"], scenario.simulation.step),
                                                               scenario),
            "Ecos (ecospy)": lambda: record(EcosSystem(paths["ssp"], scenario), scenario),
            "libcosim, CableLoop.ssp without the zero source": lambda: record(
                LibcosimSystem(bare["ssp"], scenario.simulation.step), scenario),
            "Ecos (ecospy), without the zero source": lambda: record(EcosSystem(bare["ssp"], scenario), scenario),
        }
        for name, run in engines.items():
            runs = [run() for _ in range(args.repeats)]
            best = min(r.loop_seconds for r in runs)
            dev = float(np.max(np.abs(runs[0].x - ref.x)))
            results[name] = {"us_per_step": best / steps * 1e6, "max_abs_difference": dev}
        # the C++ command line: its own timing of the loop, from its log
        seconds, dev = [], None
        for i in range(args.repeats):
            folder = Path(tmp) / f"cli{i}"
            folder.mkdir()
            proc, col = ecos_cli(paths["ssp"], folder, scenario, {PLANT: ["y1", "y2", "y3", "v1", "v2", "v3", "u"],
                                                                   CONTROLLER: ["u"]})
            found = re.findall(r"simulated [0-9.]+s in ([0-9.]+)s", proc.stdout + proc.stderr)
            if proc.returncode != 0 or not found:
                raise SystemExit(f"ecos simulate failed (exit {proc.returncode}): {proc.stderr[-500:]}")
            seconds.append(float(found[-1]))
            n = col["iterations"].astype(int)
            x = np.column_stack([col[f"{PLANT}::{v}{j}"] for v in "yv" for j in (1, 2, 3)])
            dev = float(np.max(np.abs(x - ref.x[n])))
        results["Ecos CLI, bare environment (CSV, 6 decimals)"] = {"us_per_step": min(seconds) / steps * 1e6,
                                                                   "max_abs_difference": dev}
    print(f"the paper's closed loop, h = 1e-3 s, {steps} steps, input delay 1; best of {args.repeats}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'engine':<50} {'us/step':>9} {'max |x - x of the delayed python run|':>38}")
    for name, r in results.items():
        print(f"{name:<50} {r['us_per_step']:>9.1f} {r['max_abs_difference']:>38.3g}")
    if args.json:
        args.json.write_text(json.dumps({"steps": steps, "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
