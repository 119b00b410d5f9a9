"""The closed loop as one FMU: ``CableLoop.fmu``, an FMI 2.0 co-simulation FMU holding the plant and the controller.

For importers that take one FMU, not an SSP (Simulink's and Dymola's FMU import, fmpy's
``simulate_fmu``). It is an FMU container of fmu-manipulation-toolbox (PyPI
``fmu-manipulation-toolbox``, BSD 2-Clause; the optional extra ``cable-cosim[container]``): the
toolbox's C runtime (``binaries/linux64/CableLoop.so``) steps the FMUs it embeds, here the two
that ``cosim export`` writes (:func:`cosim.loop.system_export.scenario_fmus`, with the scenario's
values as their own start values), wired as in the SSP::

    plant.y_i -> controller.y_i,   controller.u -> plant.u

Each step of h it steps both FMUs on the values they hold and then moves outputs to inputs
(its parallel mode, a Jacobi master), so ``u_n = f(y(t_n))`` reaches the plant one step later:
the FMU runs ``cosim run --set simulation.input_delay=1`` of the scenario. Its inputs are the
plant's disturbance forces ``d1..dN`` (start 0; the scenario has none, as the export refuses
``[[disturbance]]``); its outputs ``y1..yN``, ``u`` (the force the plant holds over the next
step), ``sigma``, ``F_ref`` and ``v1_hat..vN_hat``. ``documentation/index.html`` says so.
"""
from __future__ import annotations

import html
import logging
import shutil
import tempfile
import zipfile
from pathlib import Path

from ..errors import CosimError
from .system_export import CONTROLLER, PLANT, connections, controller_parameters, plant_parameters

FMU_NAME = "CableLoop.fmu"
EXTRA = "pip install 'cable-cosim[container]'"
# the controller's outputs CableLoop.fmu shows under their own names (besides y_i and v_i_hat)
OUTPUTS = ((CONTROLLER, "u"), (CONTROLLER, "sigma"), (CONTROLLER, "F_ref"))


def container_problem() -> str | None:
    """Why ``CableLoop.fmu`` cannot be built here (one line), or None."""
    try:
        import fmu_manipulation_toolbox.assembly  # noqa: F401
    except ImportError:
        return f"--fmu needs fmu-manipulation-toolbox (BSD 2-Clause): {EXTRA}"
    return None


def ports(n: int) -> tuple[list, list, list]:
    """``(links, inputs, outputs)`` of the container for ``n`` masses.

    links ``(from, port, to, port)`` between the two FMUs; inputs ``(name, to, port)``;
    outputs ``(from, port, name)``.
    """
    links = [link for link in connections(n) if PLANT in (link[0], link[2]) and CONTROLLER in (link[0], link[2])]
    inputs = [(f"d{i + 1}", PLANT, f"d{i + 1}") for i in range(n)]
    outputs = [(PLANT, f"y{i + 1}", f"y{i + 1}") for i in range(n)] + [(k, v, v) for k, v in OUTPUTS]
    outputs += [(CONTROLLER, f"v{i + 1}_hat", f"v{i + 1}_hat") for i in range(n)]
    return links, inputs, outputs


def write_loop_fmu(scenario, out_dir: str | Path, plant_fmu: str | Path, controller_fmu: str | Path) -> Path:
    """Write ``out_dir/CableLoop.fmu`` of the two FMUs (built with the scenario's start values) and return its path.

    :class:`~cosim.errors.CosimError` (one line) without fmu-manipulation-toolbox, or when the
    toolbox logs an error while it builds.
    """
    problem = container_problem()
    if problem:
        raise CosimError(problem)
    from fmu_manipulation_toolbox.assembly import AssemblyNode

    links, inputs, outputs = ports(scenario.n)
    with tempfile.TemporaryDirectory(prefix="cable-loop-fmu-") as tmp:
        folder = Path(tmp)
        for instance, path in ((PLANT, plant_fmu), (CONTROLLER, controller_fmu)):
            shutil.copyfile(path, folder / f"{instance}.fmu")
        node = AssemblyNode(FMU_NAME, step_size=scenario.simulation.step, auto_link=False, auto_input=False,
                            auto_output=False)
        for instance in (PLANT, CONTROLLER):
            node.add_fmu(f"{instance}.fmu")
        for a, a_port, b, b_port in links:
            node.add_link(f"{a}.fmu", a_port, f"{b}.fmu", b_port)
        for name, b, b_port in inputs:
            node.add_input(name, f"{b}.fmu", b_port)
        for a, a_port, name in outputs:
            node.add_output(f"{a}.fmu", a_port, name)
        with _toolbox_log() as errors:
            node.make_fmu(folder, fmi_version=2)
        if errors:
            raise CosimError(f"fmu-manipulation-toolbox could not build {FMU_NAME}: {errors[0]}")
        built = folder / FMU_NAME
        dest = Path(out_dir) / FMU_NAME
        source = {f"{a}.{a_port}": (a, a_port) for a, a_port, _, _ in links}
        source.update({name: (b, b_port) for name, b, b_port in inputs})
        source.update({name: (a, a_port) for a, a_port, name in outputs})
        fmus = {PLANT: Path(plant_fmu), CONTROLLER: Path(controller_fmu)}
        _finish(built, dest, documentation(scenario, inputs, outputs), lambda md: with_units(md, source, fmus))
    return dest


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.ERROR)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


class _toolbox_log:
    """The toolbox's log quiet (its info lines are not ours to print); its errors collected."""

    def __enter__(self):
        self.logger = logging.getLogger("fmu_manipulation_toolbox")
        self.level, self.propagate = self.logger.level, self.logger.propagate
        self.handler = _Collect()
        self.logger.addHandler(self.handler)
        self.logger.setLevel(logging.ERROR)
        self.logger.propagate = False
        return self.handler.messages

    def __exit__(self, *exc):
        self.logger.removeHandler(self.handler)
        self.logger.setLevel(self.level)
        self.logger.propagate = self.propagate
        return False


def _finish(built: Path, dest: Path, page: bytes, complete) -> None:
    """``built`` copied to ``dest`` with ``documentation/index.html`` (the toolbox writes none) and its
    modelDescription completed by ``complete(xml) -> xml``."""
    part = dest.with_name(f".{dest.name}.part")
    with zipfile.ZipFile(built) as zin, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = complete(data)
            if info.filename != "documentation/index.html":
                zout.writestr(info, data)
        zout.writestr("documentation/index.html", page)
    part.replace(dest)


def with_units(xml: bytes, source: dict, fmus: dict) -> bytes:
    """The container's modelDescription with the units of the embedded FMUs' variables (the toolbox writes none).

    ``source`` maps a container variable to ``(instance, variable)``; ``fmus`` an instance to its FMU.
    ``time`` is in s. The definitions of the units used go into ``UnitDefinitions`` (after
    ``CoSimulation``, the schema's order).
    """
    from xml.etree import ElementTree as ET

    inner = {}
    for instance, path in fmus.items():
        with zipfile.ZipFile(path) as z:
            inner[instance] = ET.fromstring(z.read("modelDescription.xml"))
    unit_of = {k: {sv.get("name"): sv.find("Real").get("unit") for sv in md.iter("ScalarVariable")
                   if sv.find("Real") is not None} for k, md in inner.items()}
    definitions = {u.get("name"): u for md in inner.values() for u in md.iter("Unit")}
    root = ET.fromstring(xml)
    used = {}
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        where = source.get(sv.get("name"))
        unit = "s" if sv.get("causality") == "independent" else unit_of[where[0]].get(where[1]) if where else None
        if real is not None and unit:
            real.set("unit", unit)
            used[unit] = definitions.get(unit)
    block = ET.Element("UnitDefinitions")
    for name, unit in used.items():
        if unit is None:  # s, if no embedded FMU defines it
            unit = ET.Element("Unit", name=name)
            ET.SubElement(unit, "BaseUnit", s="1")
        block.append(unit)
    root.insert(list(root).index(root.find("CoSimulation")) + 1, block)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def documentation(scenario, inputs, outputs) -> bytes:
    """``documentation/index.html``: what the FMU holds, its step semantics (input_delay = 1), its variables."""
    from fmu_kit.build import package_version

    h = scenario.simulation.step
    values = {PLANT: plant_parameters(scenario), CONTROLLER: controller_parameters(scenario)}
    rows = "".join(f"<tr><td>{html.escape(k)}.{html.escape(name)}</td><td>{html.escape(repr(v))}</td></tr>"
                   for k, vals in values.items() for name, v in vals.items())
    ins = ", ".join(name for name, _, _ in inputs)
    outs = ", ".join(name for _, _, name in outputs)
    text = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>CableLoop</title></head><body>
<h1>CableLoop: the cable and its flatness-based sliding-mode controller in one FMU</h1>
<p>An FMI 2.0 co-simulation FMU written by <code>cosim export --fmu</code> (cable-cosim {package_version()}):
an FMU container of fmu-manipulation-toolbox holding the plant FMU (instance <code>plant</code>, N = {scenario.n}
lumped masses) and the controller FMU (<code>controller</code>), wired <code>plant.y_i -&gt; controller.y_i</code>
and <code>controller.u -&gt; plant.u</code>. Both carry the scenario's values below as their own start values.</p>
<h2>Step semantics: input_delay = 1</h2>
<p>Each communication step the container steps both FMUs over [t<sub>n</sub>, t<sub>n+1</sub>) on the values
they hold, then moves outputs to inputs. The controller's output u<sub>n</sub> = f(y(t<sub>n</sub>)) therefore
reaches the plant one step later: the plant holds u<sub>n-1</sub> over [t<sub>n</sub>, t<sub>n+1</sub>), and
<code>initial.u</code> over the first step. This is <code>cosim run --set simulation.input_delay=1</code> of
the same scenario (the controller's estimators account for the delay). Step it with the communication
step h = {h!r} s, the controller's sampling period (the plant takes any step; the controller only h).</p>
<h2>Variables</h2>
<p>Inputs: {ins}, the disturbance forces on the masses [N], start 0 (the exported scenario has none).<br>
Outputs: {outs}: the measured positions [m], the force u the plant holds over the next step [N],
the sliding variable sigma, the reference F* [m] and the estimated velocities [m/s].</p>
<h2>Start values</h2>
<table><tr><th>variable</th><th>value</th></tr>{rows}</table>
</body></html>
"""
    return text.encode()
