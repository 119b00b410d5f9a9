"""Cost of one ``FlatnessController.step`` for the paper's N = 3, reference precomputed.

Run: ``python benchmarks/bench_controller.py [--steps 200000]``. Prints microseconds per
step for every estimator and law (best of 5 repeats over a pre-recorded measurement record),
then the robust variant beside the paper's law in the same in-process loop (``cosim run
scenarios/robust.toml`` and its plant under law (28), h = 1e-3 s, 10 s, best of 5 each,
alternated), with the ratio issue 25 bounds (<= 3x), robust.toml with the ramp-only force model
(``--set controller.robust_force_band=0``: no band, no onset test), and robust.toml with a 0.01 N sine of
0.4 Hz on mass 3 instead of its step (corrected at its onset, its frequency found three times and the band
tuned to it: docs/robust.md, section 1).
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


def loop_side_by_side(repeats: int = 5) -> tuple[float, float, float, float]:
    """Best ``us_per_step`` of the in-process loop: the paper's law (28), the robust variant of robust.toml
    (the band model and its onset test, docs/robust.md section 1), robust.toml with the ramp-only force
    model (``controller.robust_force_band = 0``), same plant, and robust.toml with a 0.4 Hz sine on mass 3."""
    from cosim.loop.master import metrics
    from cosim.loop.runner import run_scenario
    from cosim.scenario.load import load_scenario
    from cosim.scenario.named import resolve

    base = {"simulation.backend": "inprocess"}
    robust = load_scenario(resolve("robust"), base)
    paper = load_scenario(resolve("robust"), {**base, "controller.robust": False, "controller.law": "boundary_layer",
                                     "controller.omega": 5.0, "controller.p": 5.0})
    ramp = load_scenario(resolve("robust"), {**base, "controller.robust_force_band": 0.0})
    sine = load_scenario(resolve("robust"), {**base, "disturbance.0.kind": "sine", "disturbance.0.amplitude": 0.01,
                                             "disturbance.0.frequency": 0.4, "disturbance.0.start": 2.0,
                                             "disturbance.0.mass": 3})
    best = [float("inf")] * 4
    for _ in range(repeats):
        for i, s in enumerate((paper, robust, ramp, sine)):
            best[i] = min(best[i], metrics(run_scenario(s))["us_per_step"])
    return best[0], best[1], best[2], best[3]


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
    us = bench(ControllerConfig(law="equivalent", robust=True, robust_noise=1e-5), args.steps)
    print(f"{'joint':10s} {'robust':15s} {us:6.2f} us/step (equivalent, robust = true)")
    paper, robust, ramp, sine = loop_side_by_side()
    print(f"in-process loop, scenarios/robust.toml: paper's law (28) {paper:.1f} us/step, robust {robust:.1f} us/step: "
          f"{robust / paper:.2f}x (target <= 3x); with the ramp-only force model {ramp:.1f} us/step: {ramp / paper:.2f}x")
    print(f"  with a 0.4 Hz sine on mass 3 instead of the step (corrected, its frequency found, the band tuned): "
          f"{sine:.1f} us/step, {sine / paper:.2f}x")


if __name__ == "__main__":
    main()
