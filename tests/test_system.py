"""The closed loop as a standard system (issue 14): the SSP/OSP export, libcosim and Ecos running it.

Every engine's trajectory is read through the engine itself (libcosim's observer, Ecos's
``get_real``; the Ecos command line through its CSV) and compared with the Python master's
``cosim run --set simulation.input_delay=1 --backend inprocess`` of the same scenario.
Every engine runs the paper's full 10 s. libcosim passes each step as ``h = t_n+1 - t_n`` of
times converted from integer nanoseconds, which differs from 1e-3 by an ulp of ``t`` either
side; the plant's step key absorbs it (``test_libcosim_h_jitter``).
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import ScenarioError
from cosim.loop.system_export import CONTROLLER, DISTURBANCE, PARAMETER_SET, PLANT, export_problems, export_system
from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario
from cosim.loop.system_run import EcosSystem, LibcosimSystem, ecos_cli, record, run_system

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = ROOT / "tests" / "data" / "ssp" / "SSP10.xsd"
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
LIBCOSIM_STOP = 10.0
TOL = 1e-9


@pytest.fixture(scope="module")
def fmus():
    """``(plant, controller)`` FMUs for N = 3, from the cache (built on first use)."""
    from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu

    return ensure_fmu(3), ensure_controller_fmu(3)


def paper(stop=10.0, backend="libcosim-ssp", **overrides):
    return load_scenario(None, {"simulation.stop": stop, **overrides}, backend=backend)


def delayed(stop=10.0, **overrides):
    """What the system must reproduce: ``cosim run --set simulation.input_delay=1 --backend inprocess``."""
    return run_scenario(paper(stop, "inprocess", **{"simulation.input_delay": 1, **overrides}))


@pytest.fixture(scope="module")
def reference():
    return delayed(10.0)


@pytest.fixture(scope="module")
def exported(fmus, tmp_path_factory):
    """The paper scenario exported into a folder: ``{"ssp": ..., "osp": ..., ...}``."""
    return export_system(paper(), tmp_path_factory.mktemp("export"), *fmus)


def deviation(result, ref) -> dict:
    """Largest difference of each array of two runs over the rows of ``result``."""
    rows = len(result.t)
    return {name: float(np.max(np.abs(getattr(result, name) - getattr(ref, name)[:rows])))
            for name in ("x", "u", "u_cmd", "sigma", "F_ref")}


# -- the files -------------------------------------------------------------------------------
def test_ssd_is_valid_ssp_1_0(exported):
    from lxml import etree

    schema = etree.XMLSchema(etree.parse(str(SCHEMA)))
    with zipfile.ZipFile(exported["ssp"]) as z:
        assert z.namelist() == ["SystemStructure.ssd", "resources/plant.fmu", "resources/controller.fmu",
                                "resources/disturbance.fmu"]
        ssd = etree.fromstring(z.read("SystemStructure.ssd"))
    assert schema.validate(ssd), schema.error_log
    # the inline parameter sets are checked by the schema too: one without a value fails
    real = ssd.find(".//ssv:Real", NS)
    del real.attrib["value"]
    assert not schema.validate(ssd)
    assert "'value' is required" in str(schema.error_log.last_error)


def test_ssd_wires_the_loop_and_carries_the_experiment(exported):
    from lxml import etree

    with zipfile.ZipFile(exported["ssp"]) as z:
        ssd = etree.fromstring(z.read("SystemStructure.ssd"))
    links = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in ssd.iterfind(".//ssd:Connection", NS)}
    assert links == ({(PLANT, f"y{i}", CONTROLLER, f"y{i}") for i in (1, 2, 3)} | {(CONTROLLER, "u", PLANT, "u")}
                     | {(DISTURBANCE, f"d{i}", PLANT, f"d{i}") for i in (1, 2, 3)})  # every input connected
    experiment = ssd.find("ssd:DefaultExperiment", NS)
    assert (experiment.get("startTime"), experiment.get("stopTime")) == ("0.0", "10.0")
    algorithm = experiment.find(".//{http://opensimulationplatform.com/SSP/OSPAnnotations}FixedStepAlgorithm")
    assert algorithm.get("baseStepSize") == "0.001"
    sets = ssd.findall(".//ssv:ParameterSet", NS)
    assert [s.get("name") for s in sets] == [PARAMETER_SET, PARAMETER_SET]
    osp = Path(exported["osp"])
    assert all((osp.parent / f"{k}.fmu").is_file() for k in (PLANT, CONTROLLER, DISTURBANCE))


# -- the engines -----------------------------------------------------------------------------
def test_the_delay_matters(reference):
    """The 1e-9 agreements below are not vacuous: the undelayed loop is far from the delayed one."""
    undelayed = run_scenario(paper(10.0, "inprocess", **{"simulation.input_delay": 0}))
    assert deviation(undelayed, reference)["u"] > 1.0


@pytest.mark.parametrize("source", ["ssp", "osp"])
def test_libcosim_runs_the_delayed_loop(fmus, source):
    ref = delayed(LIBCOSIM_STOP)
    result = run_system(paper(LIBCOSIM_STOP), plant_fmu=fmus[0], controller_fmu=fmus[1], source=source)
    assert len(result.t) == len(ref.t) == 10_001
    assert max(deviation(result, ref).values()) <= TOL, deviation(result, ref)
    assert result.backend == "libcosim-ssp" and result.controller["law"] == "boundary_layer"


def test_libcosim_h_jitter():
    """libcosim's steps, differences of times from integer nanoseconds, all get the grid's propagator.

    From t = 4 s they are ``1e-3 - 8.9e-16`` as often as ``1e-3 + 8.9e-16``; a plain rounding
    to 12 digits keyed the first as ``9.99999999999e-4``, a different propagator, and the
    chattering loop then left the Python master's trajectory.
    """
    from plant_fmu.cable_core import step_key

    t = np.arange(10_001) * 1_000_000 / 1e9  # libcosim's times, from integer nanoseconds
    assert len(set(np.diff(t))) > 1
    assert {step_key(h) for h in np.diff(t)} == {1e-3}


def test_libcosim_backend_equals_fmpy(fmus):
    """The plant-only ``libcosim`` backend gives fmpy's trajectory to the bit over the paper's 10 s."""
    by_libcosim = run_scenario(paper(10.0, "libcosim"), fmu_path=fmus[0])
    by_fmpy = run_scenario(paper(10.0, "fmpy"), fmu_path=fmus[0])
    assert np.array_equal(by_libcosim.x, by_fmpy.x) and np.array_equal(by_libcosim.u, by_fmpy.u)


def test_ecos_api_runs_the_delayed_loop(exported, reference):
    scenario = paper()
    result = record(EcosSystem(exported["ssp"], scenario), scenario)
    assert len(result.t) == 10_001
    assert max(deviation(result, reference).values()) <= TOL, deviation(result, reference)


def test_ecos_cli_in_a_bare_environment(exported, reference, tmp_path):
    """``ecos simulate`` (C++, no Python) with nothing but PATH: its CSV against the delayed loop to 1e-5."""
    proc, col = ecos_cli(exported["ssp"], tmp_path, paper(),
                         {PLANT: ["y1", "y2", "y3", "v1", "v2", "v3", "u"], CONTROLLER: ["u"]})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    steps = col["iterations"].astype(int)
    assert steps[0] == 0 and steps[-1] >= 9_999 and np.all(np.diff(steps) == 1)
    x = np.column_stack([col[f"{PLANT}::{v}{i}"] for v in "yv" for i in (1, 2, 3)])
    assert np.max(np.abs(x - reference.x[steps])) <= 1e-5
    # Ecos shows the plant's input as the value it holds over the next step, the controller's output after it
    assert np.max(np.abs(col[f"{PLANT}::u"] - reference.u[steps])) <= 1e-5
    assert np.max(np.abs(col[f"{CONTROLLER}::u"][1:] - reference.u_cmd[steps[1:] - 1])) <= 1e-5


def test_mismatch_export_carries_the_plant_and_the_model(fmus, tmp_path):
    """A plant that differs from the controller's model: each FMU gets its own m_c and k, read back by the engines."""
    mismatch = {"plant.m_c": 0.12, "plant.k": 1.15, "controller.model.m_c": 0.1, "controller.model.k": 1.0}
    scenario = paper(1.0, **mismatch)
    paths = export_system(scenario, tmp_path, *fmus)
    names = ["m_c", "k"]
    engine = LibcosimSystem(paths["ssp"], scenario.simulation.step)
    try:
        engine.step()
        assert engine.reader(PLANT, names)() == [0.12, 1.15]
        assert engine.reader(CONTROLLER, names)() == [0.1, 1.0]
    finally:
        engine.close()
    ecos = EcosSystem(paths["ssp"], scenario)
    try:
        assert ecos.reader(PLANT, names)() == [0.12, 1.15]
        assert ecos.reader(CONTROLLER, names)() == [0.1, 1.0]
    finally:
        ecos.close()
    result = run_system(scenario, plant_fmu=fmus[0], controller_fmu=fmus[1], source="osp")
    assert max(deviation(result, delayed(1.0, **mismatch)).values()) <= TOL


def test_actuator_limits_are_carried(fmus, tmp_path):
    """[actuator] runs inside the controller FMU: finite limits are written, ``inf`` (its default) is left out."""
    limits = {"actuator.u_max": 4.0, "actuator.du_max": 2000.0}
    scenario = paper(1.0, **limits)
    text = Path(export_system(scenario, tmp_path, *fmus)["osp"]).read_text()
    assert '<InitialValue variable="u_max">\n          <Real value="4.0" />' in text
    assert 'variable="du_max"' not in Path(export_system(paper(1.0), tmp_path, *fmus)["osp"]).read_text()
    result = run_system(scenario, plant_fmu=fmus[0], controller_fmu=fmus[1], source="osp")
    ref = delayed(1.0, **limits)
    assert np.max(np.abs(result.x - ref.x)) <= TOL and np.max(np.abs(result.u - ref.u)) <= TOL
    assert np.max(np.abs(result.u)) == 4.0 < np.max(np.abs(ref.u_cmd))  # the saturation acts
    assert result.u_cmd is None  # the FMU outputs the actuator's output, not the command


def test_the_robust_variant_in_the_system_accounts_for_the_delay(fmus, tmp_path):
    """The system delays the input a step; the robust filter, told so (controller.input_delay = 1), still tracks.

    The plant is robust.toml's (m_c +30 %, k -30 %) without noise and disturbance, which the
    system cannot carry. The controller FMU gets ``input_delay = 1`` from the export.
    """
    from cosim.loop.master import metrics

    robust = {"controller.law": "equivalent", "controller.robust": True, "plant.m_c": 0.13, "plant.k": 0.7,
              "controller.model.m_c": 0.1, "controller.model.k": 1.0}
    scenario = paper(10.0, **robust)
    assert scenario.controller.input_delay == 1
    paths = export_system(scenario, tmp_path, *fmus)
    assert '<InitialValue variable="input_delay">\n          <Integer value="1" />' in Path(paths["osp"]).read_text()
    ref = delayed(10.0, **robust)
    for result in (run_system(scenario, plant_fmu=fmus[0], controller_fmu=fmus[1], source="osp"),
                   record(EcosSystem(paths["ssp"], scenario), scenario)):  # the SSP's parameter set, in Ecos
        assert max(deviation(result, ref).values()) <= TOL, deviation(result, ref)
        assert metrics(result)["max_abs_error_after_transient"] <= 1e-2
    # a filter that takes the input as applied at once loses the loop (3.7 m here)
    blind = delayed(10.0, **robust, **{"controller.input_delay": 0})
    assert metrics(blind)["max_abs_error_after_transient"] > 1.0


# -- what the system cannot express ----------------------------------------------------------
@pytest.mark.parametrize("overrides, key", [
    ({"noise.std": 0.01}, "noise.std"),
    ({"simulation.open_loop": True}, "simulation.open_loop"),
    ({"controller.gains_form": "roots", "controller.roots": [-5.0] * 5}, "controller.gains_form"),
    ({"simulation.start": 1.0}, "simulation.start"),
])
def test_unexpressible_scenarios_are_named(overrides, key, fmus, tmp_path):
    scenario = load_scenario(None, overrides)
    problems = export_problems(scenario)
    assert len(problems) == 1 and problems[0].startswith(key), problems
    with pytest.raises(ScenarioError):
        export_system(scenario, tmp_path, *fmus)
    assert list(tmp_path.iterdir()) == []


def test_disturbances_are_named(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[[disturbance]]\nkind = \"step\"\nmass = 2\namplitude = 0.1\n")
    problems = export_problems(load_scenario(spec))
    assert len(problems) == 1 and problems[0].startswith("disturbance"), problems


# -- the commands ----------------------------------------------------------------------------
def cosim(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=600)


def test_export_command(fmus, tmp_path):
    out = tmp_path / "system"
    r = cosim("export", "--out", str(out), "--set", "plant.m_c=0.12")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == str(out / "CableLoop.ssp")
    assert sorted(p.name for p in out.iterdir()) == ["CableLoop.ssp", "OspSystemStructure.xml", "controller.fmu",
                                                     "disturbance.fmu", "plant.fmu"]
    osp = (out / "OspSystemStructure.xml").read_text()
    assert '<InitialValue variable="m_c">\n          <Real value="0.12" />' in osp
    # the scenario is read as the system runs it: the controller accounts for the one-step delay
    assert '<InitialValue variable="input_delay">\n          <Integer value="1" />' in osp
    # a second export needs --force, which replaces the first
    r = cosim("export", "--out", str(out))
    assert r.returncode == 2 and "not empty" in r.stderr and len(r.stderr.splitlines()) == 1
    r = cosim("export", "--out", str(out), "--force")
    assert r.returncode == 0, r.stderr
    assert '<InitialValue variable="m_c">\n          <Real value="0.1" />' in (out / "OspSystemStructure.xml").read_text()
    # --force clears only what an export writes
    (out / "notes.txt").write_text("mine")
    r = cosim("export", "--out", str(out), "--force")
    assert r.returncode == 2 and "notes.txt" in r.stderr


def test_export_command_refuses_what_it_cannot_express(tmp_path):
    out = tmp_path / "system"
    r = cosim("export", "--out", str(out), "--set", "noise.std=0.01", "--set", "simulation.open_loop=true")
    assert r.returncode == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 2 and lines[0].startswith("cosim export: error: simulation.open_loop"), lines
    assert lines[1].startswith("cosim export: error: noise.std")
    assert not out.exists() and "Traceback" not in r.stderr
    # the system's master delays the input one step, whatever the scenario says
    r = cosim("export", "--out", str(out), "--set", "simulation.input_delay=0")
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.startswith("cosim export: error: simulation.input_delay must be 1 with backend libcosim-ssp"), \
        r.stderr


def test_run_backend_libcosim_ssp(fmus, tmp_path):
    """``cosim run --backend libcosim-ssp``: the usual run folder, the delayed loop's numbers."""
    out = tmp_path / "run"
    r = cosim("run", "--backend", "libcosim-ssp", "--stop", "1", "--no-figures", "--out", str(out))
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    ref = delayed(1.0)
    assert np.max(np.abs(data["y3"] - ref.x[:, 2])) <= TOL
    assert np.max(np.abs(data["u"] - ref.u)) <= TOL
    assert np.max(np.abs(data["u_cmd"] - ref.u_cmd)) <= TOL
    assert '"backend": "libcosim-ssp"' in (out / "metrics.json").read_text()
    # the open-loop companion of Fig. 2 steps the plant FMU alone in libcosim
    assert (out / "results_open_loop.csv").is_file()


@pytest.mark.parametrize("args, start", [
    (["--set", "simulation.input_delay=0"], "cosim run: error: simulation.input_delay must be 1 with backend"),
    (["--set", "noise.std=0.01"], "cosim run: error: backend libcosim-ssp: noise.std must be 0"),
])
def test_run_backend_libcosim_ssp_refuses(args, start, tmp_path):
    out = tmp_path / "run"
    r = cosim("run", "--backend", "libcosim-ssp", "--stop", "0.1", "--no-figures", "--out", str(out), *args)
    assert r.returncode == 2 and r.stderr.startswith(start), r.stderr
    assert len(r.stderr.splitlines()) == 1 and not out.exists()
