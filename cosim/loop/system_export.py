"""The closed loop as a standard co-simulation system: an SSP 1.0 archive and libcosim's OSP file.

Two FMUs, instances ``plant`` (the cable, :mod:`plant_fmu`) and ``controller`` (the
flatness-based sliding-mode controller, :mod:`controller_fmu`), wired::

    plant.y_i  -> controller.y_i      (i = 1..N, the sampled positions)
    controller.u -> plant.u           (the force on the first spring)
    disturbance.d_i -> plant.d_i      (the disturbance forces, 0: a third FMU, the zero source)

A fixed-step Jacobi master (libcosim, Ecos) steps both FMUs over ``[t_n, t_n+1)`` and then
moves outputs to inputs, so the controller's ``u_n = f(y(t_n))`` reaches the plant one step
later: the system is ``cosim run --set simulation.input_delay=1``, and ``initial.u`` is held
over the first step.

Files (:func:`export_system`):

- ``CableLoop.ssp``: a zip holding ``SystemStructure.ssd`` and ``resources/plant.fmu``,
  ``resources/controller.fmu`` and ``resources/disturbance.fmu`` (the zero source of the plant's
  ``d_i``, so that every input is connected). The SSD carries the connections, a DefaultExperiment (start,
  stop) with libcosim's fixed-step annotation (the step ``h``), and the scenario's values as an
  inline parameter set named ``scenario`` on each component: libcosim applies a component's
  first set, Ecos the set named at its ``init`` (``--parameterSet scenario``).
- ``OspSystemStructure.xml``: the same system in libcosim's own format, with the FMUs beside it.

``cosim export`` gives it the FMUs rebuilt with the scenario's values as their own start values
(:func:`scenario_fmus`), so that readers which apply no parameter set run the scenario too.

Values are written with ``repr``, the shortest text that reads back to the same double.
"""
from __future__ import annotations

import math
import os
import shutil
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .backends import fmu_parameters, libcosim_problems
from ..errors import CosimError, ScenarioError

PLANT, CONTROLLER, DISTURBANCE = "plant", "controller", "disturbance"
# the instances in the order of the files; a host without Python may instantiate them in any order (a later
# FMU's launcher adds its runtime to the interpreter the first one started: tests/test_two_fmus.py)
ORDER = (PLANT, CONTROLLER, DISTURBANCE)
SSP_NAME, SSD_NAME, OSP_NAME = "CableLoop.ssp", "SystemStructure.ssd", "OspSystemStructure.xml"
# the name of the inline parameter sets (Ecos applies a set only when it is named)
PARAMETER_SET = "scenario"
# the FMUs inside the .ssp, and beside OspSystemStructure.xml
SOURCES = {k: f"resources/{k}.fmu" for k in ORDER}
OSP_SOURCES = {k: f"{k}.fmu" for k in ORDER}

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


def export_problems(scenario) -> list[str]:
    """What the two-FMU system cannot express, one line each naming the key.

    The controller FMU sees the plant's positions as they are (no noise), nothing but the
    controller drives the plant (no disturbances, no open loop), and libcosim counts time in
    integer nanoseconds from 0.
    """
    out = []
    if scenario.simulation.open_loop:
        out.append("simulation.open_loop = true cannot be exported: the system is the closed loop "
                   "(run the open loop with --backend libcosim)")
    if scenario.noise.std > 0:
        out.append(f"noise.std must be 0 to export the system (the controller FMU reads the plant's positions "
                   f"as they are), got {scenario.noise.std!r}")
    if scenario.controller.gains_form not in ("printed", "standard"):
        out.append(f"controller.gains_form must be \"printed\" or \"standard\" to export the system (the controller "
                   f"FMU takes omega, p and zeta, not a list of gains), got {scenario.controller.gains_form!r}")
    if scenario.disturbance:
        out.append(f"disturbance cannot be exported: the system has no disturbance source "
                   f"({len(scenario.disturbance)} [[disturbance]] given)")
    return out + libcosim_problems(scenario.simulation)


def connections(n: int, instances=ORDER) -> list[tuple[str, str, str, str]]:
    """``(start element, start connector, end element, end connector)`` of the loop for ``n`` masses,
    between the ``instances`` given.

    Every input is connected: the plant's disturbance forces d_i come from the zero source
    ``disturbance`` (:mod:`plant_fmu.cable_disturbance`; the export refuses ``[[disturbance]]``).
    """
    links = ([(PLANT, f"y{i + 1}", CONTROLLER, f"y{i + 1}") for i in range(n)] + [(CONTROLLER, "u", PLANT, "u")]
             + [(DISTURBANCE, f"d{i + 1}", PLANT, f"d{i + 1}") for i in range(n)])
    return [link for link in links if link[0] in instances and link[2] in instances]


def plant_parameters(scenario) -> dict[str, float]:
    """The plant's values: parameters and start state, and ``u = initial.u`` held before the first output."""
    return {**fmu_parameters(scenario), "u": float(scenario.initial.u)}


def controller_parameters(scenario) -> dict:
    """The controller FMU's parameters (CONTRACTS C3): its settings, model, sampling, reference, actuator."""
    from controller_fmu.build import start_values

    return start_values(scenario)


def scenario_fmus(scenario, allow_light: bool = True) -> tuple:
    """``(plant, controller)``: the two FMUs rebuilt with the scenario's values as their own start values.

    A reader that applies no parameter set (fmpy's ``simulate_ssp``, Ecos with none named, an FMU
    container made from the SSP) then runs the scenario all the same. Each is cached by a hash
    of its sources and start values (:mod:`cosim.fmu_cache`): other values, another FMU and
    GUID; the same ones, the same bytes.
    """
    from ..fmu_cache import ensure_controller_fmu, ensure_fmu

    return (ensure_fmu(scenario.n, allow_light=allow_light, start=plant_parameters(scenario)),
            ensure_controller_fmu(scenario.n, start=controller_parameters(scenario), allow_light=allow_light))


def fmu_variables(fmu_path: str | Path) -> dict:
    """``{name: fmpy ScalarVariable}`` of an FMU's model variables (``.type``, ``.causality``, ``.start``)."""
    from fmpy import read_model_description

    return {v.name: v for v in read_model_description(str(fmu_path)).modelVariables}


def typed_values(values: dict, variables: dict, instance: str) -> list[tuple[str, str, str]]:
    """``(name, type, text)`` of each value, typed by the FMU's variable; a name it lacks is an error.

    An infinite Real (an actuator without a limit) is left out when it is the FMU's own start
    value: neither libcosim's nor Ecos's parser reads an infinite double (``INF``) the same way.
    """
    out = []
    for name, value in values.items():
        if name not in variables:
            raise CosimError(f"the {instance} FMU has no variable {name!r} for the scenario's value {value!r}")
        var = variables[name]
        kind = "Integer" if var.type == "Enumeration" else var.type
        if kind == "Real" and math.isinf(float(value)):
            if var.start is not None and float(var.start) == float(value):
                continue
            raise ScenarioError(f"{instance}.{name} = {value!r} cannot be exported: the FMU's start value is "
                                f"{var.start}, and SSP engines read no infinite parameter value")
        out.append((name, kind, _text(value, kind)))
    return out


def _text(value, kind: str) -> str:
    """``value`` as an XML attribute of type ``kind`` (a Real by ``repr``: it reads back to the same double)."""
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        return str(int(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _sub(parent, prefix: str, tag: str, **attrs):
    return ET.SubElement(parent, _q(prefix, tag), {k: v for k, v in attrs.items() if v is not None})


def system_structure(scenario, values: dict, variables: dict) -> ET.ElementTree:
    """The ``SystemStructure.ssd`` tree (SSP 1.0).

    Parameters
    ----------
    values : dict
        ``{instance: [(name, type, text), ...]}``, the inline parameter set of each instance.
    variables : dict
        ``{instance: {name: ScalarVariable}}`` (:func:`fmu_variables`), to type the connectors.
    """
    from fmu_kit.build import package_version

    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    sim = scenario.simulation
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": "CableLoop",
                       "generationTool": f"cable-cosim {package_version()}",
                       "description": "Flatness-based sliding-mode control of a flexible cable: the plant FMU and "
                                      "the controller FMU in a closed loop (u reaches the plant one step later)"})
    system = _sub(root, "ssd", "System", name="CableLoop")
    elements = _sub(system, "ssd", "Elements")
    present = [k for k in ORDER if k in variables]
    links = connections(scenario.n, present)
    for instance in present:
        comp = _sub(elements, "ssd", "Component", name=instance, type="application/x-fmu-sharedlibrary",
                    source=SOURCES[instance])
        connectors = _sub(comp, "ssd", "Connectors")
        used = [(a_conn, "output") for a, a_conn, _, _ in links if a == instance]
        used += [(b_conn, "input") for _, _, b, b_conn in links if b == instance]
        for name, kind in used:
            conn = _sub(connectors, "ssd", "Connector", name=name, kind=kind)
            _sub(conn, "ssc", variables[instance][name].type)
        if not values.get(instance):  # the zero source has no parameters
            continue
        bindings = _sub(comp, "ssd", "ParameterBindings")
        pvalues = _sub(_sub(bindings, "ssd", "ParameterBinding"), "ssd", "ParameterValues")
        pset = _sub(pvalues, "ssv", "ParameterSet", version="1.0", name=PARAMETER_SET)
        params = _sub(pset, "ssv", "Parameters")
        for name, kind, text in values[instance]:
            _sub(_sub(params, "ssv", "Parameter", name=name), "ssv", kind, value=text)
    conns = _sub(system, "ssd", "Connections")
    for a, a_conn, b, b_conn in links:
        _sub(conns, "ssd", "Connection", startElement=a, startConnector=a_conn, endElement=b, endConnector=b_conn)
    experiment = _sub(root, "ssd", "DefaultExperiment", startTime=repr(sim.start), stopTime=repr(sim.stop))
    # libcosim's fixed-step master at the communication step h (without it libcosim needs a step size given)
    note = _sub(_sub(experiment, "ssd", "Annotations"), "ssc", "Annotation", type="com.opensimulationplatform")
    _sub(_sub(note, "osp", "Algorithm"), "osp", "FixedStepAlgorithm", baseStepSize=repr(sim.step))
    ET.indent(root)
    return ET.ElementTree(root)


def osp_structure(scenario, values: dict, instances=ORDER) -> ET.ElementTree:
    """The ``OspSystemStructure.xml`` tree (libcosim's format, version 0.1) of ``instances``, FMUs beside it."""
    def sub(parent, tag, text=None, **attrs):
        e = ET.SubElement(parent, tag, attrs)
        e.text = text
        return e

    sim = scenario.simulation
    # the default namespace as a plain attribute: ElementTree qualifies no unprefixed attribute
    root = ET.Element("OspSystemStructure", {"xmlns": OSP_NS, "version": "0.1"})
    sub(root, "StartTime", repr(sim.start))
    sub(root, "BaseStepSize", repr(sim.step))
    sub(root, "Algorithm", "fixedStep")
    simulators = sub(root, "Simulators")
    for instance in instances:
        simulator = sub(simulators, "Simulator", name=instance, source=OSP_SOURCES[instance])
        initial = sub(simulator, "InitialValues")
        for name, kind, text in values.get(instance, ()):
            sub(sub(initial, "InitialValue", variable=name), kind, value=text)
    conns = sub(root, "Connections")
    for a, a_conn, b, b_conn in connections(scenario.n, instances):
        link = sub(conns, "VariableConnection")
        sub(link, "Variable", simulator=a, name=a_conn)
        sub(link, "Variable", simulator=b, name=b_conn)
    ET.indent(root)
    return ET.ElementTree(root)


def export_system(scenario, out_dir: str | Path, plant_fmu: str | Path, controller_fmu: str | Path,
                  disturbance_fmu: str | Path | None | bool = None) -> dict:
    """Write ``CableLoop.ssp`` and ``OspSystemStructure.xml`` (with the FMUs beside it) into ``out_dir``.

    ``out_dir`` must exist; files of these names in it are replaced. Returns
    ``{"ssp": path, "osp": path, "plant": path, "controller": path, "disturbance": path}``; the zero
    source of the plant's d_i is the cached one unless ``disturbance_fmu`` is given (``False``: none,
    the d_i left unconnected, as for the ``libcosim-ssp`` backend's own run). A scenario the
    system cannot express raises :class:`~cosim.errors.ScenarioError` holding every problem.
    """
    problems = export_problems(scenario)
    if problems:
        raise ScenarioError(problems)
    out = Path(out_dir)
    if disturbance_fmu is None:
        from ..fmu_cache import ensure_disturbance_fmu

        disturbance_fmu = ensure_disturbance_fmu(scenario.n, allow_light=True)
    fmus = {PLANT: Path(plant_fmu), CONTROLLER: Path(controller_fmu)}
    if disturbance_fmu is not False:
        fmus[DISTURBANCE] = Path(disturbance_fmu)
    variables = {k: fmu_variables(p) for k, p in fmus.items()}
    values = {PLANT: typed_values(plant_parameters(scenario), variables[PLANT], PLANT),
              CONTROLLER: typed_values(controller_parameters(scenario), variables[CONTROLLER], CONTROLLER)}
    ssd = system_structure(scenario, values, variables)
    paths = {"ssp": out / SSP_NAME, "osp": out / OSP_NAME}
    # the archive: the SSD first, then the FMUs under resources/ (fixed dates, as the FMUs' own zips)
    tmp = out / f".{SSP_NAME}.partial-{os.getpid()}"
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(_entry(SSD_NAME), _xml_bytes(ssd))
            for instance, path in fmus.items():
                z.writestr(_entry(SOURCES[instance]), path.read_bytes(), compress_type=zipfile.ZIP_STORED)
        os.replace(tmp, paths["ssp"])
    finally:
        tmp.unlink(missing_ok=True)
    for instance, path in fmus.items():
        paths[instance] = out / OSP_SOURCES[instance]
        shutil.copyfile(path, paths[instance])
    paths["osp"].write_bytes(_xml_bytes(osp_structure(scenario, values, list(fmus))))
    return paths


def _entry(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
    info.external_attr = 0o644 << 16
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


def _xml_bytes(tree: ET.ElementTree) -> bytes:
    text = ET.tostring(tree.getroot(), encoding="unicode")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + text + "\n").encode()
