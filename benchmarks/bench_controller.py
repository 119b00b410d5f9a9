"""Cost of one ``FlatnessController.step`` for the paper's N = 3, reference precomputed.

Run: ``python benchmarks/bench_controller.py [--steps 200000]``. Prints microseconds per
step for every estimator and law (best of 5 repeats over a pre-recorded measurement record).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from controller import ControllerConfig, FlatnessController, paper_schedule
from plant_fmu.cable_model import CableParams


def bench(config: ControllerConfig, steps: int, repeats: int = 5) -> float:
    """Best per-step time in microseconds over ``repeats`` runs of ``steps`` steps."""
    h = 1e-3
    p = CableParams()
    ref = paper_schedule().grid(0.0, h, steps, 2 * p.n)
    ctl = FlatnessController(config, p, h, ref)
    rng = np.random.default_rng(0)
    ys = [np.array([2.95, 4.95, 6.05]) + 1e-4 * rng.standard_normal(3) for _ in range(steps)]
    best = float("inf")
    for _ in range(repeats):
        ctl.reset(ys[0])
        step = ctl.step
        t0 = time.perf_counter()
        for n, y in enumerate(ys):
            step(n, y)
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    args = ap.parse_args()
    for est in ("backward1", "backward2", "observer"):
        for law in ("sign", "boundary_layer", "equivalent"):
            us = bench(ControllerConfig(law=law, estimator=est), args.steps)
            print(f"{est:10s} {law:15s} {us:6.2f} us/step")
    for est in ("backward1", "backward2"):
        us = bench(ControllerConfig(law="equivalent", adaptive=True, reach_rate=10.0, estimator=est), args.steps)
        print(f"{est:10s} {'adaptive':15s} {us:6.2f} us/step (equivalent, adaptive = true)")


if __name__ == "__main__":
    main()
