"""Two self-contained FMUs in one process without Python, in either order (issue 14).

The plant FMU (its runtime: the standard-library modules the plant imports) and the controller
FMU (its runtime: a few more of them, and numpy) each carry a libpython. In a host without
Python the first FMU instantiated starts its own; the second finds that interpreter running,
loads no libpython of its own and adds its runtime to the interpreter's ``sys.path``
(fmu_kit/launcher/runtime.c, ``join_running``). Checked with the C host of tests/c_host
(scenario ``loop``, a Jacobi master of the closed loop) where every Python installation is
hidden, and with the Ecos command line on an export listing either FMU first; a Python host's
own ``sys.path`` stays as it is.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.loop import system_export as export
from fmu_hosts import BARE_ENV, extract, host, log_lines, statuses  # noqa: F401 (fixture)
from fmu_kit import launcher

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the self-contained FMUs are built on Linux with a C compiler")

N_MASSES, H, STEPS = 3, 1e-3, 300
ECOS_STOP = 0.3
ORDERS = {"plant first": ("plant", "controller"), "controller first": ("controller", "plant")}


class Fmu:
    """An extracted FMU and what the C host needs of it: identifier, GUID, inputs and outputs of the loop."""

    def __init__(self, fmu: Path, folder: Path, inputs: list[str], outputs: list[str]):
        from fmpy import read_model_description

        self.fmu, self.dir = fmu, extract(fmu, folder)
        self.md = read_model_description(str(self.dir / "modelDescription.xml"))
        vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.model, self.guid = self.md.coSimulation.modelIdentifier, self.md.guid
        self.inputs, self.outputs = [vr[n] for n in inputs], [vr[n] for n in outputs]

    def args(self) -> list[str]:
        """``DIR MODEL_ID GUID VR_IN VR_OUT``, as the C host takes each FMU."""
        return [str(self.dir), self.model, self.guid, ",".join(map(str, self.inputs)),
                ",".join(map(str, self.outputs))]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Fmu]:
    """The plant and the controller FMU (N = 3, from the cache), extracted: ``{"plant": ..., "controller": ...}``."""
    from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu

    ys = [f"y{i + 1}" for i in range(N_MASSES)]
    return {"plant": Fmu(ensure_fmu(N_MASSES), tmp_path_factory.mktemp("plant"), ["u"], ys),
            "controller": Fmu(ensure_controller_fmu(N_MASSES), tmp_path_factory.mktemp("controller"), ys, ["u"])}


def loop_command(host: Path, first: Fmu, second: Fmu, steps: int = STEPS) -> list[str]:
    """The C host's closed loop: ``first`` instantiated and initialised before ``second``."""
    a = first.args()
    return [str(host), *a[:3], a[3], a[4], "loop", *second.args(), str(steps)]


def rows_of(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines() if line[:1].isdigit()])


def in_namespace_without_python(command: list[str]) -> subprocess.CompletedProcess:
    """``command`` in a bare environment, in a mount namespace where every Python is hidden.

    As tests/test_self_contained.py does; prints ``encodings RC`` first (the sanity check: no
    interpreter imports anything there).
    """
    from hidden_python import _namespace_error, python_installations

    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    folders, files = python_installations()
    assert folders and files  # this machine has Python: the test hides something
    script = ["set -e"] + [f"mount --bind /dev/null '{f}'" for f in files]
    script += [f"mount -t tmpfs none '{d}'" for d in folders] + ["set +e"]
    script += [f"'{sys.executable}' -c 'import encodings' >/dev/null 2>&1; echo \"encodings $?\""]
    script += [f"exec env -i PATH='{BARE_ENV['PATH']}' " + " ".join(f"'{a}'" for a in command)]
    return subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", "\n".join(script)],
                          capture_output=True, text=True, timeout=300)


def fmpy_loop(first: Fmu, second: Fmu, steps: int = STEPS) -> np.ndarray:
    """The C host's ``loop`` in this process (fmpy, a Python host): rows ``t, outputs of first, of second``."""
    from fmpy.fmi2 import FMU2Slave

    slaves = []
    for k, f in enumerate((first, second)):
        s = FMU2Slave(guid=f.guid, unzipDirectory=str(f.dir), modelIdentifier=f.model, instanceName=f"i{k}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves.append(s)
    a, b = slaves
    rows = []
    try:
        for i in range(steps):
            b.setReal(second.inputs, a.getReal(first.outputs))
            a.setReal(first.inputs, b.getReal(second.outputs))
            a.doStep(i * H, H)
            b.doStep(i * H, H)
            rows.append([(i + 1) * H, *a.getReal(first.outputs), *b.getReal(second.outputs)])
    finally:
        for s in slaves:
            s.terminate()
            s.freeInstance()
    return np.array(rows)


def by_variable(rows: np.ndarray, order: tuple[str, str]) -> dict[str, np.ndarray]:
    """The columns of a ``loop`` trajectory by name: ``t``, ``y1..yN`` (the plant's), ``u`` (the controller's)."""
    names = {"plant": [f"y{i + 1}" for i in range(N_MASSES)], "controller": ["u"]}
    columns = ["t"] + names[order[0]] + names[order[1]]
    return {name: rows[:, j] for j, name in enumerate(columns)}


# -- a C host on a machine without Python ---------------------------------------------------------

def test_either_order_runs_in_a_c_host_without_python(host, fmus):
    """Plant first (which failed: the controller's model found no numpy) and controller first, one process each."""
    runs = {}
    for label, order in ORDERS.items():
        first, second = fmus[order[0]], fmus[order[1]]
        run = in_namespace_without_python(loop_command(host, first, second))
        assert run.returncode == 0, (label, run.stdout[-3000:] + run.stderr[-2000:])
        sanity = re.findall(r"^encodings (\d+)$", run.stdout, re.M)
        assert len(sanity) == 1 and sanity != ["0"], sanity  # no Python works in the namespace
        assert not [line for line in log_lines(run.stdout) if line.startswith(("LOG 3", "LOG 4"))], label
        assert statuses(run.stdout)["terminate"] == 0 and statuses(run.stdout)["terminate2"] == 0
        # one libpython in the process: the first FMU's (the second loads none of its own)
        assert re.findall(r"^libpython (.*)$", run.stdout, re.M) == [
            str((first.dir / "binaries/linux64/libpython3.11.so.1.0").resolve())], label
        runs[label] = by_variable(rows_of(run.stdout), order)
    plant_first, controller_first = runs["plant first"], runs["controller first"]
    assert plant_first["t"].shape == (STEPS,)
    # the same loop whichever FMU came first, bit for bit, and the controller acts on the plant
    for name in plant_first:
        assert np.array_equal(plant_first[name], controller_first[name]), name
    assert np.ptp(plant_first["u"]) > 1.0 and np.all(np.isfinite(plant_first["y1"]))
    # and the same as in a Python host (fmpy, this process)
    reference = by_variable(fmpy_loop(fmus["plant"], fmus["controller"]), ORDERS["plant first"])
    for name in plant_first:
        assert np.array_equal(plant_first[name], reference[name]), name


@pytest.mark.parametrize("label", list(ORDERS))
def test_a_second_fmu_of_another_python_version_is_refused_in_one_line(host, fmus, tmp_path, label):
    """The two stdlib zips must be subsets of one CPython release: else the second FMU says so and gives NULL."""
    first, second = (fmus[k] for k in ORDERS[label])
    other = Fmu(second.fmu, tmp_path / "other", [], [])
    other.inputs, other.outputs = second.inputs, second.outputs
    record = other.dir / "resources" / launcher.RECORD_FILE
    text = record.read_text()
    assert re.search(r"^python_version=3\.11\.", text, re.M)
    record.write_text(re.sub(r"^python_version=.*$", "python_version=3.11.0", text, flags=re.M))
    run = subprocess.run(loop_command(host, first, other, 5), env=BARE_ENV, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr  # the host's own "instantiate failed", not a crash
    assert "instantiate (second FMU) NULL" in run.stdout
    log = log_lines(run.stdout)
    assert len(log) == 1, log
    assert log[0].startswith("LOG 3 ") and "carries Python 3.11.0" in log[0] and "same Python" in log[0], log[0]


def test_a_python_host_keeps_its_own_sys_path(fmus, tmp_path):
    """In fmpy (a Python host) neither FMU adds its bundled runtime to the host's sys.path."""
    code = "\n".join([
        "import sys",
        "from fmpy.fmi2 import FMU2Slave",
        f"for guid, folder, model in {[(f.guid, str(f.dir), f.model) for f in fmus.values()]!r}:",
        "    s = FMU2Slave(guid=guid, unzipDirectory=folder, modelIdentifier=model, instanceName=model)",
        "    s.instantiate()",
        "    s.freeInstance()",
        "print('mark', hasattr(sys, '_cable_runtime'))",
        "print('bundled', [p for p in sys.path if '/binaries/' in p])",
    ])
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "mark False" in run.stdout and "bundled []" in run.stdout, run.stdout


# -- Ecos: a C++ command line, the export listing either FMU first --------------------------------

@pytest.mark.parametrize("label", list(ORDERS))
def test_ecos_cli_runs_an_export_listing_either_fmu_first(fmus, tmp_path, monkeypatch, label):
    """``ecos simulate`` instantiates in the SSD's order; with the plant first it ran on with no controller (u = 0)."""
    pytest.importorskip("ecospy")
    import zipfile

    from cosim.loop.runner import run_scenario
    from cosim.scenario.load import load_scenario
    from cosim.loop.system_run import ecos_cli

    monkeypatch.setattr(export, "ORDER", ORDERS[label])
    scenario = load_scenario(None, {"simulation.stop": ECOS_STOP}, backend="libcosim-ssp")
    paths = export.export_system(scenario, tmp_path, fmus["plant"].fmu, fmus["controller"].fmu)
    with zipfile.ZipFile(paths["ssp"]) as z:
        ssd = z.read(export.SSD_NAME).decode()
    assert re.findall(r'<ssd:Component name="(\w+)"', ssd) == list(ORDERS[label])
    proc, col = ecos_cli(paths["ssp"], tmp_path, scenario, {export.PLANT: ["y1", "y2", "y3"], export.CONTROLLER: ["u"]})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    reference = run_scenario(load_scenario(None, {"simulation.stop": ECOS_STOP, "simulation.input_delay": 1},
                                           backend="inprocess"))
    steps = col["iterations"].astype(int)
    assert steps[-1] >= round(ECOS_STOP / H) - 1
    x = np.column_stack([col[f"{export.PLANT}::y{i + 1}"] for i in range(N_MASSES)])
    assert np.max(np.abs(x - reference.x[steps, :N_MASSES])) <= 1e-5
    u = col[f"{export.CONTROLLER}::u"]
    assert np.max(np.abs(u[1:] - reference.u_cmd[steps[1:] - 1])) <= 1e-5 and np.ptp(u) > 1.0
