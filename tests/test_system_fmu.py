"""The closed loop as one FMU, and fmu-manipulation-toolbox as a reader of the export (issue 24).

``cosim export --fmu`` of the mismatched plant (``--set plant.m_c=0.12 --set plant.k=0.85``,
10 s) writes ``CableLoop.fmu``, our own FMU of plant and controller (:mod:`loop_fmu`), with
fmu-manipulation-toolbox hidden: it needs no extra. It must give the delayed master's trajectory
(``cosim run --set simulation.input_delay=1``) in fmpy and in the bare C host with every Python
hidden, pass ``fmpy validate`` and every check of ``cosim validate``, refuse a step other than h,
and be the same bytes when built again. The toolbox's own container made from ``CableLoop.ssp``
must give that trajectory too, and ``fmutool -check`` must find nothing to say about the exported
FMUs: those tests are skipped, with the reason, where the toolbox is not installed (it is in the
``test`` extra).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario
# imported before any test runs CableLoop.fmu in this process: pythonfmu's wrapper puts a running
# FMU's resources/ first on sys.path, and that FMU's copy of loop_fmu (no build module) would then
# stand for the package (README, "Our FMUs in a Python host")
from loop_fmu.build import source_digest
from fmu_hosts import extract, host  # noqa: F401 (fixture)
from hidden_python import _namespace_error, run_without_python

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MISMATCH = ["--set", "plant.m_c=0.12", "--set", "plant.k=0.85"]
TOL = 1e-9
STEPS = 10_000
try:
    import fmu_manipulation_toolbox  # noqa: F401
    TOOLBOX = None
except ImportError:
    TOOLBOX = "fmu-manipulation-toolbox is not installed (pip install fmu-manipulation-toolbox): its readers are not tested"
needs_toolbox = pytest.mark.skipif(TOOLBOX is not None, reason=TOOLBOX or "")


def cosim(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600, **kwargs)


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    """The export, with fmu-manipulation-toolbox hidden: CableLoop.fmu needs no extra."""
    out = tmp_path_factory.mktemp("loop-fmu") / "system"
    code = ("import sys; sys.modules['fmu_manipulation_toolbox'] = None; from cosim.cli import main; "
            f"sys.exit(main({['export', '--fmu', '--out', str(out), *MISMATCH]!r}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-2:] == [str(out / "CableLoop.fmu"), str(out / "CableLoop.ssp")]
    return out


@pytest.fixture(scope="module")
def reference():
    return run_scenario(load_scenario(None, {"simulation.stop": 10.0, "plant.m_c": 0.12, "plant.k": 0.85,
                                             "simulation.input_delay": 1}, backend="inprocess"))


def simulate(fmu: Path):
    from fmpy import simulate_fmu

    return simulate_fmu(str(fmu), stop_time=10.0, step_size=1e-3, output_interval=1e-3)


def test_loop_fmu_in_fmpy_is_the_delayed_master(export, reference):
    r = simulate(export / "CableLoop.fmu")
    y = np.column_stack([r[f"y{i}"] for i in (1, 2, 3)])
    assert len(r) == STEPS + 1
    # the same arithmetic in the same order as the master's: bit for bit
    assert np.max(np.abs(y - reference.x[:, :3])) == 0.0
    # u is the force the plant holds over the next step; sigma the controller's of the step before
    assert np.max(np.abs(r["u"] - reference.u)) == 0.0
    assert np.max(np.abs(r["sigma"][1:] - reference.sigma[:-1])) == 0.0


def test_loop_fmu_in_the_bare_c_host_with_every_python_hidden(export, reference, host, tmp_path):
    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    folder = extract(export / "CableLoop.fmu", tmp_path / "CableLoop")
    text = (folder / "modelDescription.xml").read_text()
    vr = dict(re.findall(r'name="([^"]+)" valueReference="(\d+)"', text))
    guid = re.search(r'guid="([^"]+)"', text).group(1)
    run, sanity = run_without_python([str(host), str(folder), "CableLoop", guid, vr["d1"],
                                      ",".join(vr[v] for v in ("y1", "y2", "y3", "u")), "free", str(STEPS)],
                                     hide=[str(Path(sys.prefix).resolve())])
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    assert "terminate 0" in run.stdout
    rows = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines() if line[:1].isdigit()])
    assert rows.shape == (STEPS, 5)
    assert np.max(np.abs(rows[:, 1:4] - reference.x[1:, :3])) <= TOL
    assert np.max(np.abs(rows[:, 4] - reference.u[1:])) <= TOL


def test_loop_fmu_validates_and_documents_its_step(export):
    import cosim
    from fmpy.validation import validate_fmu

    fmu = export / "CableLoop.fmu"
    assert validate_fmu(str(fmu)) == []
    result = cosim.validate(fmu)
    report = result.to_dict()
    status = {c["name"]: c["status"] for c in report["checks"]}
    # the toolbox's container failed step.non-positive: its runtime returned fmi2OK doing nothing
    assert "failed" not in status.values() and status["step.non-positive"] == "passed", report["problems"]
    assert result.ok, report["problems"]
    with zipfile.ZipFile(fmu) as z:
        page = z.read("documentation/index.html").decode()
        md = z.read("modelDescription.xml").decode()
    assert "input_delay = 1" in page and "cosim run --set simulation.input_delay=1" in page
    assert "plant.m_c</td><td>0.12" in page and "h = 0.001 s" in page
    assert 'needsExecutionTool="false"' in md and 'modelName="CableLoop"' in md
    names = re.findall(r'name="([^"]+)" valueReference="\d+"[^>]*causality="(\w+)"', md)
    assert [v for v, c in names if c == "input"] == ["d1", "d2", "d3"]
    assert [v for v, c in names if c == "output"] == ["y1", "y2", "y3", "u", "sigma", "F_ref",
                                                      "v1_hat", "v2_hat", "v3_hat"]
    # the scenario's values as the parameters' start values, written to read back to the same double
    assert re.search(r'name="plant.m_c"[^>]*causality="parameter".*?<Real start="0.12" unit="kg"', md, re.S)
    assert re.search(r'name="controller.input_delay"[^>]*>\s*<Integer start="1"', md)


def test_loop_fmu_refuses_a_step_other_than_h(export, tmp_path, capfd):
    """A step of 2h: fmi2Error and one log line, nothing changed; the step of h then runs. A refused
    parameter: the same, named ``controller.<name>``."""
    from fmpy import extract as fmpy_extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = export / "CableLoop.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy_extract(str(fmu), str(tmp_path / "x")),
                      modelIdentifier="CableLoop", instanceName="loop")
    slave.instantiate(loggingOn=True, callbacks=None)
    slave.setupExperiment(startTime=0.0)
    capfd.readouterr()
    # a parameter refused as the controller FMU refuses it, named as this FMU names it; nothing changed
    with pytest.raises(Exception, match="fmi2SetReal"):
        slave.setReal([vr["plant.k"], vr["controller.W"]], [1.0, float("nan")])
    assert "controller.W = nan rejected: parameters must be finite" in capfd.readouterr().out
    assert slave.getReal([vr["plant.k"], vr["controller.W"]]) == [0.85, 5000.0]
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    y0 = slave.getReal([vr["y1"]])
    capfd.readouterr()
    with pytest.raises(Exception, match="fmi2DoStep"):
        slave.doStep(0.0, 2e-3)
    logged = [line for line in capfd.readouterr().out.splitlines() if "communicationStepSize" in line]
    assert len(logged) == 1 and "must be the controller's sampling period h = 0.001" in logged[0], logged
    assert slave.getReal([vr["y1"]]) == y0
    slave.doStep(0.0, 1e-3)
    assert slave.getReal([vr["y1"]]) != y0
    slave.terminate()
    slave.freeInstance()


def test_loop_fmu_is_the_same_bytes_built_again_and_its_guid_follows_the_values(export, tmp_path):
    from cosim.loop.system_fmu import loop_start_values

    # built in a process of its own: one that has run an FMU imports pythonfmu from the FMU's resources
    code = ("from cosim.loop.system_fmu import write_loop_fmu; from cosim.scenario.load import load_scenario; "
            "write_loop_fmu(load_scenario(None, {'plant.m_c': 0.12, 'plant.k': 0.85}, backend='libcosim-ssp'), "
            f"{str(tmp_path)!r})")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "CableLoop.fmu").read_bytes() == (export / "CableLoop.fmu").read_bytes()
    scenario = load_scenario(None, {"plant.m_c": 0.12, "plant.k": 0.85}, backend="libcosim-ssp")
    plant, controller = loop_start_values(scenario)
    assert source_digest(3, {**plant, "m_c": 0.13}, controller) != source_digest(3, plant, controller)
    assert source_digest(3, plant, {**controller, "W": 4000.0}) != source_digest(3, plant, controller)


# -- fmu-manipulation-toolbox reading the export ---------------------------------------------
@needs_toolbox
def test_toolbox_container_made_from_the_ssp(export, reference, tmp_path):
    """``fmucontainer -container CableLoop.ssp``: every input connected (d_i from the zero source), the scenario run."""
    shutil.copy(export / "CableLoop.ssp", tmp_path)
    r = subprocess.run([str(BIN / "fmucontainer"), "-container", "CableLoop.ssp:0.001"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    log = r.stdout + r.stderr
    assert r.returncode == 0 and (tmp_path / "CableLoop.fmu").is_file(), log[-2000:]
    assert "ERROR" not in log and "Input" not in log, log[-2000:]
    c = simulate(tmp_path / "CableLoop.fmu")
    y = np.column_stack([c[f"plant.y{i}"] for i in (1, 2, 3)])
    assert np.max(np.abs(y - reference.x[:, :3])) <= TOL


@needs_toolbox
@pytest.mark.parametrize("name", ["plant.fmu", "controller.fmu", "disturbance.fmu", "CableLoop.fmu"])
def test_fmutool_check_finds_nothing(export, name):
    r = subprocess.run([str(BIN / "fmutool"), "-input", str(export / name), "-summary", "-check"],
                       capture_output=True, text=True, timeout=300)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-2000:]
    assert "No semantic error against the FMI-2 standard." in log, log[-2000:]
    assert not re.search(r"^(ERROR|WARNING)", log, re.M), log[-2000:]


def test_loop_fmu_package_is_below_cosim():
    """loop_fmu/ goes into the FMU: it imports the packages below it, nothing of cosim (docs/architecture.md)."""
    import ast

    files = sorted((ROOT / "loop_fmu").glob("*.py"))
    assert len(files) >= 4
    for path in files:
        tree = ast.parse(path.read_text())
        top = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        top |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module
                and not n.level}
        assert "cosim" not in top and top <= {"json", "math", "os", "hashlib", "pathlib", "__future__", "pythonfmu",
                                               "fmu_kit", "plant_fmu", "controller_fmu", "loop_fmu"}, (path, top)
