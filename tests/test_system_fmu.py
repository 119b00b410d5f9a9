"""The closed loop as one FMU, and fmu-manipulation-toolbox as a reader of the export (issue 24).

``cosim export --fmu`` of the mismatched plant (``--set plant.m_c=0.12 --set plant.k=0.85``,
10 s) writes ``CableLoop.fmu``, an FMU container of fmu-manipulation-toolbox holding the plant
and the controller FMU. It must give the delayed master's trajectory (``cosim run --set
simulation.input_delay=1``) in fmpy and in the bare C host with every Python hidden; the
toolbox's own container made from ``CableLoop.ssp`` must too; ``fmutool -check`` must find
nothing to say about the exported FMUs. Skipped, with the reason, where the toolbox does not
install (it is the optional extra ``cable-cosim[container]``, and in the ``test`` extra).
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

pytest.importorskip("fmu_manipulation_toolbox", reason="fmu-manipulation-toolbox is not installed "
                    "(pip install 'cable-cosim[container]'): CableLoop.fmu and the toolbox's readers are not tested")

from cosim.loop.runner import run_scenario  # noqa: E402
from cosim.scenario.load import load_scenario  # noqa: E402
from fmu_hosts import extract, host  # noqa: E402,F401 (fixture)
from hidden_python import _namespace_error, run_without_python  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MISMATCH = ["--set", "plant.m_c=0.12", "--set", "plant.k=0.85"]
TOL = 1e-9
STEPS = 10_000


def cosim(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600, **kwargs)


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("loop-fmu") / "system"
    r = cosim("export", "--fmu", "--out", str(out), *MISMATCH)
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
    assert np.max(np.abs(y - reference.x[:, :3])) <= TOL
    # u is the force the plant holds over the next step; sigma the controller's of the step before
    assert np.max(np.abs(r["u"] - reference.u)) <= TOL
    assert np.max(np.abs(r["sigma"][1:] - reference.sigma[:-1])) <= TOL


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
    report = cosim.validate(fmu).to_dict()
    failed = {c["name"] for c in report["checks"] if c["status"] == "failed"}
    # the toolbox's runtime returns early, fmi2OK, from a step shorter than its own (container.c,
    # container_do_step), 0 and negative steps included: the one check it does not pass
    assert failed == {"step.non-positive"}, report["problems"]
    with zipfile.ZipFile(fmu) as z:
        page = z.read("documentation/index.html").decode()
        md = z.read("modelDescription.xml").decode()
    assert "input_delay = 1" in page and "cosim run --set simulation.input_delay=1" in page
    assert "plant.m_c</td><td>0.12" in page
    assert re.findall(r'name="(d\d)" valueReference="\d+" causality="input"', md) == ["d1", "d2", "d3"]
    assert 'name="y3" valueReference="10" causality="output"' in md and 'unit="m"' in md


def test_export_fmu_without_the_toolbox_is_one_line(tmp_path):
    out = tmp_path / "system"
    code = ("import sys; sys.modules['fmu_manipulation_toolbox'] = None; from cosim.cli import main; "
            f"sys.exit(main(['export', '--fmu', '--out', {str(out)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.splitlines() == ["cosim export: error: --fmu needs fmu-manipulation-toolbox (BSD 2-Clause): "
                                     "pip install 'cable-cosim[container]'"], r.stderr


# -- fmu-manipulation-toolbox reading the export ---------------------------------------------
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


@pytest.mark.parametrize("name", ["plant.fmu", "controller.fmu", "disturbance.fmu", "CableLoop.fmu"])
def test_fmutool_check_finds_nothing(export, name):
    r = subprocess.run([str(BIN / "fmutool"), "-input", str(export / name), "-summary", "-check"],
                       capture_output=True, text=True, timeout=300)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-2000:]
    assert "No semantic error against the FMI-2 standard." in log, log[-2000:]
    assert not re.search(r"^(ERROR|WARNING)", log, re.M), log[-2000:]
