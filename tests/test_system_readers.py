"""Readers that apply no parameter set run the exported scenario (issue 24): the FMUs carry its values.

``cosim export`` of the mismatched plant (``--set plant.m_c=0.12 --set plant.k=0.85``, 10 s) is
run by readers that ignore the SSD's inline parameter set, or are not told its name, and
compared with the delayed master (``cosim run --set simulation.input_delay=1``, ``inprocess``):
Ecos (API and command line, no set named) and fmpy 0.3.32's ``simulate_ssp`` (FMPy issue
#234). Before issue 24 each ran the nominal plant.
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cosim.loop.runner import run_scenario
from cosim.loop.system_export import CONTROLLER, PLANT, export_system
from cosim.loop.system_run import EcosSystem, ecos_cli, record
from cosim.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
MISMATCH = {"plant.m_c": 0.12, "plant.k": 0.85}
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
TOL = 1e-9
CSV_TOL = 5.01e-7  # Ecos's CSV holds 6 decimals


def scenario(backend="libcosim-ssp", **overrides):
    return load_scenario(None, {"simulation.stop": 10.0, **MISMATCH, **overrides}, backend=backend)


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    """``cosim export --set plant.m_c=0.12 --set plant.k=0.85`` as a user runs it: the folder written."""
    out = tmp_path_factory.mktemp("readers") / "system"
    sets = [a for key, value in MISMATCH.items() for a in ("--set", f"{key}={value}")]
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "export", "--out", str(out), *sets],
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def reference():
    """The delayed master: ``cosim run --set simulation.input_delay=1 --backend inprocess``."""
    return run_scenario(scenario("inprocess", **{"simulation.input_delay": 1}))


def deviation(result, ref) -> float:
    return max(float(np.max(np.abs(getattr(result, k) - getattr(ref, k)))) for k in ("x", "u", "sigma", "F_ref"))


def starts(fmu: Path) -> dict:
    from fmpy import read_model_description

    return {v.name: v.start for v in read_model_description(str(fmu)).modelVariables if v.start is not None}


def guid(fmu: Path) -> str:
    from fmpy import read_model_description

    return read_model_description(str(fmu)).guid


# -- the FMUs --------------------------------------------------------------------------------
def test_the_exported_fmus_start_at_the_scenario(export):
    """Each FMU's own start values are the scenario's (repr, exact), its GUID is not the default FMU's."""
    from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu

    s = scenario()
    plant, controller = starts(export / "plant.fmu"), starts(export / "controller.fmu")
    assert (plant["m_c"], plant["k"]) == ("0.12", "0.85")
    assert [float(plant[f"y{i}_start"]) for i in (1, 2, 3)] == list(s.initial.y)
    assert float(plant["u"]) == s.initial.u
    # the controller's model is the scenario's (here the plant's), and it knows the system's one-step delay
    assert (controller["m_c"], controller["k"], controller["input_delay"]) == ("0.12", "0.85", "1")
    assert guid(export / "plant.fmu") != guid(ensure_fmu(3))
    assert guid(export / "controller.fmu") != guid(ensure_controller_fmu(3))
    # the SSP holds the same FMUs, and keeps its parameter set
    with zipfile.ZipFile(export / "CableLoop.ssp") as z:
        assert z.read("resources/plant.fmu") == (export / "plant.fmu").read_bytes()
        assert z.read("resources/controller.fmu") == (export / "controller.fmu").read_bytes()
        assert b'<ssv:ParameterSet version="1.0" name="scenario">' in z.read("SystemStructure.ssd")


def test_the_started_plant_is_reproducible(export, tmp_path):
    """The same start values give the same bytes (a build of its own, not the cache's copy)."""
    from cosim.loop.system_export import plant_parameters
    from plant_fmu.started import build_started_fmu, source_digest

    values = plant_parameters(scenario())
    again = build_started_fmu(tmp_path / "again", 3, values)
    assert again.read_bytes() == (export / "plant.fmu").read_bytes()
    assert source_digest(3, {**values, "k": 0.86}) != source_digest(3, values)  # another key, another GUID
    with pytest.raises(ValueError, match="unknown variables y4_start"):
        build_started_fmu(tmp_path / "bad", 3, {"y4_start": 1.0})


# -- the readers -----------------------------------------------------------------------------
def needs_ecos():
    pytest.importorskip("ecospy", reason="ecospy is not installed (a test extra; Ecos also needs Debian's libtbb12)")


def test_ecos_api_with_no_set_named(export, reference):
    needs_ecos()
    result = record(EcosSystem(export / "CableLoop.ssp", scenario(), parameter_set=None), scenario())
    assert deviation(result, reference) <= TOL, deviation(result, reference)


def test_ecos_cli_with_no_set_named(export, reference, tmp_path):
    """``ecos simulate --path CableLoop.ssp`` with nothing else: the scenario to the 6 decimals of its CSV."""
    needs_ecos()
    proc, col = ecos_cli(export / "CableLoop.ssp", tmp_path, scenario(),
                         {PLANT: ["y1", "y2", "y3", "u"], CONTROLLER: ["u"]}, parameter_set=None)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    steps = col["iterations"].astype(int)
    assert steps[-1] >= 9_999
    y = np.column_stack([col[f"{PLANT}::y{i}"] for i in (1, 2, 3)])
    assert np.max(np.abs(y - reference.x[steps, :3])) <= CSV_TOL
    assert np.max(np.abs(col[f"{PLANT}::u"] - reference.u[steps])) <= CSV_TOL


def simulate_ssp(ssp: Path, parameter_set=None, first_inputs_from_outputs=False):
    """fmpy's ``simulate_ssp`` over the 10 s; optionally with its master's first inputs patched (see below)."""
    import fmpy.ssp.simulation as fs

    do_step = fs.do_step
    fed = set()

    def first_from_outputs(component, time, step_size):
        # fmpy sets every connected input to 0.0 before the first step; here the controller's take the plant's y(t0)
        if component.name == CONTROLLER and not fed:
            fed.add(component.name)
            plant = next(c for c in component.parent.elements if c.name == PLANT)
            for connector in component.connectors:
                if connector.kind == "input":
                    connector.value = fs.get_value(plant, connector.name)
        do_step(component, time, step_size)

    if first_inputs_from_outputs:
        fs.do_step = first_from_outputs
    try:
        return fs.simulate_ssp(str(ssp), stop_time=10.0, step_size=1e-3, parameter_set=parameter_set)
    finally:
        fs.do_step = do_step


def inline_set(ssp: Path):
    """The SSD's inline parameter sets as one fmpy parameter set (``instance.name``), which fmpy can apply when given."""
    from lxml import etree

    with zipfile.ZipFile(ssp) as z:
        ssd = etree.fromstring(z.read("SystemStructure.ssd"))
    # as fmpy's set_value takes them; it sets no String (the reference's segments, the paper's here too)
    read = {"Real": float, "Integer": int, "Boolean": lambda text: float(text == "true")}
    params = []
    for comp in ssd.iterfind(".//ssd:Component", NS):
        for p in comp.iterfind(".//ssv:Parameter", NS):
            kind = etree.QName(p[0]).localname
            if kind in read:
                params.append(SimpleNamespace(name=f"{comp.get('name')}.{p.get('name')}", value=read[kind](p[0].get("value"))))
    return SimpleNamespace(parameters=params)


@pytest.fixture(scope="module")
def fmpy_run(export):
    """fmpy's ``simulate_ssp`` of the export, as a user calls it."""
    return simulate_ssp(export / "CableLoop.ssp")


def test_fmpy_simulate_ssp_needs_no_parameter_set(export, fmpy_run, tmp_path):
    """fmpy ignores the inline set: the exported FMUs start at the scenario, so the run is the one with the set applied.

    The comparison is the default FMUs (``cosim build``) with the SSD's set given to fmpy, which
    is what a reader that applies the set runs; without it they run the nominal plant.
    """
    from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu

    plain = export_system(scenario(), tmp_path, ensure_fmu(3), ensure_controller_fmu(3))["ssp"]
    applied = simulate_ssp(plain, parameter_set=inline_set(plain))
    nominal = simulate_ssp(plain)
    ours = fmpy_run
    for name in ("plant.y1", "plant.y2", "plant.y3", "plant.u", "controller.u"):
        assert np.array_equal(ours[name], applied[name]), name
    assert np.max(np.abs(nominal["plant.y3"] - applied["plant.y3"])) > 1e-2


def test_fmpy_simulate_ssp_differs_from_the_delayed_master_only_by_its_first_inputs(export, fmpy_run, reference):
    """fmpy 0.3.32's master sets every connected input to 0.0 before its first step (simulation.py:
    ``connector.value = 0.0``), so the controller's first sample is y = 0, not y(t0): 0.3 m off.
    Given the plant's y(t0) there instead, its run is the delayed master's to 1e-9: nothing else differs."""
    first = simulate_ssp(export / "CableLoop.ssp", first_inputs_from_outputs=True)
    zero = fmpy_run
    n = 10_000  # fmpy's rows are after each step (and it takes one step more: its time is a running sum)
    y = np.column_stack([first[f"plant.y{i}"][:n] for i in (1, 2, 3)])
    assert np.max(np.abs(y - reference.x[1:n + 1, :3])) <= TOL
    assert np.max(np.abs(zero["plant.y3"][:n] - reference.x[1:n + 1, 2])) > 1e-2
