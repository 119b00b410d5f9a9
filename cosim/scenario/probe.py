"""What a scenario derives must be finite float64 numbers: the time grid, and a probe of its first steps.

Each check returns its problems, one line each naming the input at fault; an empty list
means the scenario can run.
"""
from __future__ import annotations

import functools
import math

from ..errors import ScenarioError

# the largest position [m] a run may reach in its first steps: the metrics square the error
MAGNITUDE = 1e150


def time_grid_problems(sim) -> list[str]:
    """``t_n = start + n h`` for ``n = 0..steps`` must be a finite step count of increasing float64 times."""
    start, stop, h = sim.start, sim.stop, sim.step
    span = stop - start
    if not stop > start:
        return [f"simulation.stop must be > simulation.start = {start}, got {stop}"]
    if not math.isfinite(span):
        return [f"simulation.stop - simulation.start = {stop!r} - {start!r} overflows float64, so the step "
                "count is infinite; expected a span below 1.7e308 s"]
    if not math.isfinite(span / h):
        return [f"simulation.step = {h!r} gives (stop - start) / step = {span!r} / {h!r}, which overflows "
                "float64: the step count is infinite; expected a larger step"]
    if h > span:
        return [f"simulation.step must be <= stop - start = {span}, got {h}"]
    # t_n + h must round to a larger float64 than t_n all along the grid; a step count that could
    # not fit in the largest memory budget is left to cosim.scenario.budget, which names its size
    from .budget import MAX_BUDGET, WORD

    ulp = math.ulp(max(abs(start), abs(stop)))
    if h <= 4 * ulp and span / h < MAX_BUDGET / WORD:
        return [f"simulation.step = {h!r} is below the float64 resolution of the time t near "
                f"{max(abs(start), abs(stop)):g} s ({ulp:.3g} s): the times t_n = start + n h would not increase"]
    return []


STEPS_TOLERANCE = 1e-9  # relative: (stop - start) / step within this of an integer is that integer


def whole_steps_problem(start: float, stop: float, h: float) -> str | None:
    """``stop - start`` must be a whole number of steps (to within :data:`STEPS_TOLERANCE` relative).

    Asked once the grid is sound (:func:`time_grid_problems`) and the backend takes the step.

    The grid ``t_n = start + n h`` ends at ``stop`` then; otherwise the run would end at
    another time than the scenario says. The problem names both values and the valid stops
    on either side.
    """
    ratio = (stop - start) / h
    n = round(ratio)
    if n >= 1 and abs(ratio - n) <= STEPS_TOLERANCE * n:
        return None
    # the valid stops on either side, the nearest first
    sides = sorted(dict.fromkeys((max(math.floor(ratio), 1), math.floor(ratio) + 1)), key=lambda k: abs(k - ratio))
    stops = " or ".join(f"{start + k * h:.12g} ({k} step{'s' if k > 1 else ''})" for k in sides)
    return (f"simulation.stop = {stop!r} is not simulation.start + a whole number of simulation.step = {h!r} "
            f"((stop - start) / step = {ratio:.12g}); expected a stop such as {stops}, or a step that divides "
            f"stop - start")


def out_of_range(what: str, inputs: dict) -> str:
    """One problem line: ``what`` would overflow float64; the input farthest from unit scale is named first."""
    def scale(v):
        return abs(math.log10(abs(v))) if v else 0.0

    (key, value), *rest = sorted(inputs.items(), key=lambda kv: -scale(kv[1]))
    others = ", ".join(f"{k} = {v:g}" for k, v in rest[:3])
    return (f"{key} = {value!r} is out of range: {what} would overflow float64"
            + (f" (next largest: {others})" if others else "") + "; expected values of physical scale")


def controller_problems(scenario) -> list[str]:
    """The controller's settings for this plant: each rule it breaks, then its gains (Hurwitz, length 2N - 1)."""
    found = scenario.controller.problems()
    if found:
        return found
    try:
        scenario.controller.kappa(scenario.n)
    except ValueError as e:  # the gains name their own problem ("roots: ...", "controller.roots: ...")
        msg = " ".join(str(e).split())  # one line, also for a message holding an array
        return [msg if msg.startswith("controller.") else f"controller: {msg}"]
    return []


def number_problems(scenario, model_keys: dict) -> list[str]:
    """What a run derives before and in its first steps must be finite float64 numbers.

    Huge or tiny inputs (``plant.g = 1e308``, ``plant.m_c = 1e-300``, a move of
    ``reference.segments`` over 1e-100 s) overflow in the reference's derivatives, the
    plant's step or the controller's precomputed terms: numpy would warn, and the run
    would end in NaN. This computes them once, and two steps of the loop on the
    reference's bounds (not its whole grid), with floating-point errors raised; a failure
    is one line naming the input farthest from unit scale. A closed loop's controller
    settings are checked first (:func:`controller_problems`).
    """
    import warnings

    import numpy as np

    from .schema import MODEL_KEYS
    from .sections import table
    from ..loop.signals import disturbance_bounds, reference_bounds

    sim, init = scenario.simulation, scenario.initial
    plant_in = {f"plant.{k}": getattr(scenario.plant, k) for k in ("m_c", "k", "g", "c")}
    state_in = {"simulation.step": sim.step, "initial.y": max(map(abs, init.y)), "initial.v": max(map(abs, init.v))}
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:  # each names the segment or file at fault itself
            F_bound = reference_bounds(scenario)
            d_bound = disturbance_bounds(scenario)
        except ScenarioError as e:
            return e.problems
        forces = {f"disturbance[{i}].amplitude": d.amplitude for i, d in enumerate(scenario.disturbance)
                  if d.kind != "csv"}
        model_in = {model_keys[k]: getattr(scenario.model, k) for k in MODEL_KEYS}
        ref_in = {"reference.F0": scenario.reference.F0,
                  "reference.segments (largest |F*^(i)|)": float(np.max(F_bound[1:], initial=0.0))}
        ctrl_in = {f"controller.{k}": (max(map(abs, v), default=0.0) if isinstance(v, list) else v)
                   for k, v in table(scenario.controller).items() if v is not None and not isinstance(v, (bool, str))}
        noise_in = {"noise.std": scenario.noise.std} if scenario.noise.std else {}
        u0 = 0.0  # the closed loop's first input is the controller's
        stage = "the open-loop input k F* - N(N+1)/2 m_c g"
        try:
            if sim.open_loop:
                from ..loop.master import open_loop_input

                u0 = float(open_loop_input(scenario, F_bound[:1])[0])
                if not abs(u0) <= MAGNITUDE:
                    raise FloatingPointError("the open-loop input is out of range")
            stage = "the plant's first step"
            plant = _probe_plant(scenario, d_bound, u0)
            ok = True
            if not sim.open_loop:
                stage = "the controller's precomputed terms or first inputs"
                found = controller_problems(scenario)
                if found:
                    return found
                ok = _probe_controller(scenario, F_bound, plant)
        except (ArithmeticError, RuntimeWarning, np.linalg.LinAlgError):
            ok = False
        except (ValueError, TypeError) as e:  # a check the sections above do not make: said as it is
            return [f"{stage}: {' '.join(str(e).split())}"]
    if ok:
        return []
    if stage.startswith("the plant"):
        return [out_of_range(stage, {**plant_in, **state_in, **forces})]
    if stage.startswith("the open-loop"):
        return [out_of_range(stage, {**model_in, **ref_in})]
    return [out_of_range(stage, {**model_in, **ctrl_in, **ref_in, **plant_in, **state_in, **noise_in, **forces,
                                 "initial.u": init.u})]


def _probe_plant(scenario, d_bound, u: float):
    """One step ``(x, u) -> x+`` of the plant (its own exact step), checked once from the initial state.

    The step holds ``u`` and the largest forces ``d_bound``; it raises ``FloatingPointError``
    if the state leaves ``MAGNITUDE``.
    """
    import numpy as np

    h = scenario.simulation.step
    stepper = _stepper(scenario.plant, h)

    def step(x, u):
        out = stepper.step(x, u, h, d_bound)
        if not np.all(np.abs(out) <= MAGNITUDE):
            raise FloatingPointError("the plant's state is out of range")
        return out

    step(np.concatenate([scenario.initial.y, scenario.initial.v]), u)
    return step


@functools.lru_cache(maxsize=4)
def _stepper(plant, h: float):
    """The plant's exact stepper for step ``h`` alone, kept for the next scenarios of the same plant and step.

    Its propagator (:func:`plant_fmu.cable_core.propagator`) is the probe's largest cost: a
    ``cosim run`` and its open-loop companion, or the runs of a sweep that vary no plant key,
    share it. Keyed by ``(plant, h)``, each stepper holds one step size only.
    """
    from plant_fmu.cable_model import ZohStepper

    return ZohStepper(plant)


def _probe_controller(scenario, F_bound, plant_step) -> bool:
    """Two steps of the loop on a two-row reference (F0 at rest, then the bounds): are they finite?"""
    import numpy as np
    from controller import FlatnessController

    n, h = scenario.n, scenario.simulation.step
    ref = np.zeros((2, 2 * n + 1))
    ref[0, 0] = scenario.reference.F0
    ref[1] = F_bound
    ctrl = FlatnessController(scenario.controller, scenario.model, h, ref)
    # measurements with a 5-sigma noise sample on every position
    noise = 5.0 * scenario.noise.std
    y = np.asarray(scenario.initial.y) + noise
    ctrl.reset(y, float(scenario.initial.u))
    x = np.concatenate([scenario.initial.y, scenario.initial.v])
    for k in range(2):
        u, sigma = ctrl.step(k, y)
        if not (math.isfinite(u) and math.isfinite(sigma)):
            return False
        x = plant_step(x, u)
        y = x[:n] + noise
    return True
