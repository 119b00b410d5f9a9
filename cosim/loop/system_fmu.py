"""The closed loop as one FMU: ``CableLoop.fmu``, an FMI 2.0 co-simulation FMU holding the plant and the controller.

For importers that take one FMU, not an SSP (Simulink's and Dymola's FMU import, fmpy's
``simulate_fmu``). It is our own FMU (:mod:`loop_fmu`), built with :mod:`fmu_kit` as the plant and
controller FMUs are (the launcher, the self-contained runtime: ``needsExecutionTool="false"``), with
the scenario's values as its parameters' start values (its content GUID follows them). Each step
of h it samples the controller FMU's slave and takes the plant's exact step, the controller's
``u_n = f(y(t_n))`` reaching the plant one step later: the FMU runs ``cosim run --set
simulation.input_delay=1`` of the scenario, bit for bit, as the SSP's Jacobi masters do. It takes
only the communication step h (any other: ``fmi2Error`` and one log line). Its inputs are the
plant's disturbance forces ``d1..dN`` (start 0; the export refuses ``[[disturbance]]``); its
outputs ``y1..yN``, ``u`` (the force the plant holds over the next step), ``sigma``, ``F_ref`` and
``v1_hat..vN_hat``. ``documentation/index.html`` says so.

fmu-manipulation-toolbox's FMU container of the two FMUs (the previous ``CableLoop.fmu``) is left
to the tests as a reader of the SSP: its C runtime returns ``fmi2OK`` doing nothing for a step
shorter than its own, zero and negative ones included, which ``cosim validate`` refuses.
"""
from __future__ import annotations

import html
from pathlib import Path

from .system_export import CONTROLLER, PLANT, controller_parameters, plant_parameters

FMU_NAME = "CableLoop.fmu"


def loop_start_values(scenario) -> tuple[dict, dict]:
    """``(plant, controller)``: the scenario's values of the loop FMU's parameters.

    The plant's parameters and start state (its held ``u`` is the controller's ``u0``, the
    scenario's ``initial.u``) and the controller FMU's parameters, as the SSP sets them.
    """
    plant = plant_parameters(scenario)
    plant.pop("u")
    return plant, controller_parameters(scenario)


def write_loop_fmu(scenario, out_dir: str | Path) -> Path:
    """Write ``out_dir/CableLoop.fmu`` of the scenario (``out_dir`` must exist) and return its path.

    The self-contained FMU; where it cannot carry its runtime, the light one with one warning line,
    as the export's other FMUs (:func:`cosim.fmu_cache.ensure_fmu` with ``allow_light``).
    """
    from loop_fmu.build import build_loop_fmu

    from ..fmu_cache import _self_contained

    plant, controller = loop_start_values(scenario)

    def document(model_description, requirements):
        return {"documentation/index.html": documentation(scenario, requirements)}

    return _self_contained(lambda light: build_loop_fmu(out_dir, scenario.n, plant=plant, controller=controller,
                                                        document=document, light=light), allow_light=True)


def documentation(scenario, host_requirements: str = "") -> bytes:
    """``documentation/index.html``: what the FMU holds, its step semantics (input_delay = 1), its variables."""
    from fmu_kit.build import package_version

    n, h = scenario.n, scenario.simulation.step
    plant, controller = loop_start_values(scenario)
    values = {PLANT: plant, CONTROLLER: controller}
    rows = "".join(f"<tr><td>{html.escape(k)}.{html.escape(name)}</td><td>{html.escape(repr(v))}</td></tr>"
                   for k, vals in values.items() for name, v in vals.items())
    ins = ", ".join(f"d{i + 1}" for i in range(n))
    outs = ", ".join([f"y{i + 1}" for i in range(n)] + ["u", "sigma", "F_ref"] + [f"v{i + 1}_hat" for i in range(n)])
    text = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>CableLoop</title></head><body>
<h1>CableLoop: the cable and its flatness-based sliding-mode controller in one FMU</h1>
<p>An FMI 2.0 co-simulation FMU written by <code>cosim export --fmu</code> (cable-cosim {package_version()}):
the plant (N = {n} lumped masses, its exact zero-order-hold step) and the controller FMU's slave in one model,
wired <code>plant.y_i -&gt; controller.y_i</code> and <code>controller.u -&gt; plant.u</code>. Its parameters
start at the scenario's values below. It carries its own Python runtime: no Python installation is needed.</p>
<h2>Step semantics: input_delay = 1</h2>
<p>Each communication step [t<sub>n</sub>, t<sub>n+1</sub>) the controller takes the sample of the positions
y(t<sub>n</sub>) and computes u<sub>n</sub> = f(y(t<sub>n</sub>)); the plant holds u<sub>n-1</sub> over the step
(<code>controller.u0</code>, the scenario's <code>initial.u</code>, over the first one). u<sub>n</sub>
therefore reaches the plant one step later, as in a fixed-step Jacobi master of the two FMUs (libcosim, Ecos,
the SSP): this is <code>cosim run --set simulation.input_delay=1</code> of the same scenario (the controller's
estimators account for the delay, <code>controller.input_delay = 1</code>).</p>
<p>Step it with the communication step h = {h!r} s, the controller's sampling period
(<code>controller.h</code>): any other step, zero and negative ones included, is refused with fmi2Error and
one log line, and changes nothing.</p>
<h2>Variables</h2>
<p>Inputs: {ins}, the disturbance forces on the masses [N], start 0 (the exported scenario has none).<br>
Outputs: {outs}: the positions y(t<sub>n+1</sub>) [m], the force u = u<sub>n</sub> the plant holds over the
next step [N], the sliding variable sigma<sub>n</sub>, the reference F*(t<sub>n</sub>) [m] and the velocities
estimated at t<sub>n</sub> [m/s].</p>
<h2>Start values</h2>
<table><tr><th>parameter</th><th>value</th></tr>{rows}</table>
<h2>Host requirements</h2>
<pre>{html.escape(host_requirements)}</pre>
</body></html>
"""
    return text.encode()
