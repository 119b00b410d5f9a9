"""Built anywhere, the same FMU (issue 20): the build does not depend on how its Python was installed.

Users build in a venv; before issue 20 a venv's build came out light (its ``platstdlib`` has no
lib-dynload). Three installations each build the plant and the controller FMU, as a user does
(``pip install`` of this project into a fresh venv, then a build): a venv of Debian's
``/usr/bin/python3``, a venv of the default ``python3``, and the interpreter that runs the tests.
Each FMU is self-contained, carries only the platform it is self-contained on, and runs in
the bare C host where every Python of the machine (and the venvs) is hidden, with trajectories
bit-identical across the installations. Two builds with one interpreter give the same bytes;
a default build that cannot carry its runtime fails with one line, never turns light.

The venvs get only what the build imports (this project with ``--no-deps``, pythonfmu, and
the test run's own numpy and matplotlib, from pip's cache), not the whole dependency tree.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_hosts import extract, host  # noqa: F401 (fixture)
from hidden_python import _namespace_error, run_without_python
from fmu_kit import launcher

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the self-contained FMU is built on Linux with a C compiler")

ROOT = Path(__file__).resolve().parents[1]
DEBIAN_PYTHON = "/usr/bin/python3"
MAX_FMU_BYTES = 10_000_000
# what a build imports beyond the standard library (plant_fmu.docs_page draws model.png with matplotlib)
BUILD_IMPORTS = ("pythonfmu", "numpy", "matplotlib")
# not needed to install the project; a build of its sources writes build/ and *.egg-info into the copy
NOT_COPIED = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "runs", "__pycache__", ".pytest_cache",
                                    ".hypothesis", "*.fmu", "docs", "benchmarks")
# a child that builds both FMUs into argv[1], as `cosim build` and `cosim build --controller` do
BUILD = ("import sys\n"
         "from plant_fmu.build import build_fmu\n"
         "from controller_fmu.build import build_controller_fmu\n"
         "build_fmu(sys.argv[1], 3, cross_check=False)\n"
         "build_controller_fmu(sys.argv[1], 3)\n")
PLANT, CONTROLLER = "CableFmu.fmu", "CableController.fmu"
STEPS = 2000


def _default_python() -> str:
    """The base interpreter of the first ``python3`` on the PATH that is not in a venv."""
    path = [d for d in os.environ.get("PATH", "").split(os.pathsep) if d and not (Path(d).parent / "pyvenv.cfg").is_file()]
    exe = shutil.which("python3", path=os.pathsep.join(path)) or sys.executable
    out = subprocess.run([exe, "-c", "import sys; print(sys._base_executable)"], capture_output=True, text=True)
    return out.stdout.strip() or exe


def _build_env() -> dict:
    """The user's environment without what points into this test run's installation."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


def _requirements() -> list[str]:
    import importlib.metadata as md

    return [f"{name}=={md.version(name)}" for name in BUILD_IMPORTS]


def _venv(base: str, where: Path, src: Path) -> Path:
    """A fresh venv of ``base`` with this project (``src``) and what its build imports; its python."""
    probe = subprocess.run([base, "-c", "import venv, ensurepip"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"{base} cannot make a venv with pip (Debian: apt-get install python3-venv)")
    subprocess.run([base, "-m", "venv", str(where)], check=True, capture_output=True, env=_build_env())
    python = where / "bin" / "python"
    for args in (["--no-deps", str(src)], _requirements()):
        run = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", *args],
                             capture_output=True, text=True, env=_build_env(), timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
    return python


def _build(python: str, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True)
    run = subprocess.run([python, "-c", BUILD, str(out)], capture_output=True, text=True, env=_build_env(),
                         cwd=out, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return {PLANT: out / PLANT, CONTROLLER: out / CONTROLLER}


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> dict[str, dict]:
    """Installation -> its FMUs (and the venv folder to hide), each built once."""
    tmp = tmp_path_factory.mktemp("matrix")
    src = shutil.copytree(ROOT, tmp / "src", ignore=NOT_COPIED)
    out: dict[str, dict] = {}
    legs = {"venv of /usr/bin/python3": DEBIAN_PYTHON, "venv of the default python3": _default_python()}
    for i, (leg, base) in enumerate(legs.items()):
        if not Path(base).is_file():
            out[leg] = {"skip": f"{base} is not installed"}
            continue
        try:
            python = _venv(base, tmp / f"venv{i}", src)
        except pytest.skip.Exception as e:
            out[leg] = {"skip": str(e)}
            continue
        out[leg] = {"fmus": _build(str(python), tmp / f"out{i}"), "hide": [tmp / f"venv{i}"], "base": _base(python)}
    out["the interpreter running the tests"] = {"fmus": _build(sys.executable, tmp / "out-tests"), "hide": [],
                                                "base": sys.base_prefix}
    return out


def _base(python) -> str:
    return subprocess.run([str(python), "-c", "import sys; print(sys.base_prefix)"], capture_output=True,
                          text=True, check=True).stdout.strip()


LEGS = ["venv of /usr/bin/python3", "venv of the default python3", "the interpreter running the tests"]


def _leg(builds, leg) -> dict:
    if "skip" in builds[leg]:
        pytest.skip(builds[leg]["skip"])
    return builds[leg]


def _md(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return z.read("modelDescription.xml").decode()


@pytest.mark.parametrize("leg", LEGS)
@pytest.mark.parametrize("kind", [PLANT, CONTROLLER])
def test_every_installation_builds_the_self_contained_fmu(builds, leg, kind):
    fmu = _leg(builds, leg)["fmus"][kind]
    assert 'needsExecutionTool="false"' in _md(fmu)
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        record = z.read(f"resources/{launcher.RECORD_FILE}").decode()
    assert "runtime=bundled" in record.splitlines()
    # only the platform it is self-contained on: not pythonfmu's win64 binary, which needs a Python
    assert {n.split("/")[1] for n in names if n.startswith("binaries/")} == {"linux64"}
    if kind == PLANT:
        assert fmu.stat().st_size <= MAX_FMU_BYTES


# the held input and the outputs read by the C host: plant u -> y1..y3, controller y1 -> u, sigma
HOST_VARIABLES = {PLANT: ("u", ("y1", "y2", "y3")), CONTROLLER: ("y1", ("u", "sigma"))}


def _hidden_trajectory(host, fmu: Path, dest: Path, hide) -> str:
    """sha256 of the ``t out..`` rows (``%.17g``: bit for bit) of the bare C host with every Python hidden."""
    folder = extract(fmu, dest)
    text = (folder / "modelDescription.xml").read_text()
    vr = {m[0]: m[1] for m in re.findall(r'name="([^"]+)"\s+valueReference="(\d+)"', text)}
    model = re.search(r'modelIdentifier="([^"]+)"', text).group(1)
    guid = re.search(r'guid="([^"]+)"', text).group(1)
    u, ys = HOST_VARIABLES[fmu.name]
    run, sanity = run_without_python([str(host), str(folder), model, guid, vr[u], ",".join(vr[y] for y in ys),
                                      "run", str(STEPS)], hide=hide)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    rows = [line for line in run.stdout.splitlines() if line[:1].isdigit()]
    assert len(rows) == STEPS and "terminate 0" in run.stdout
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()


def test_trajectories_are_bit_identical_across_installations_with_every_python_hidden(builds, host, tmp_path):
    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    digests = {}
    for i, (leg, built) in enumerate(builds.items()):
        if "skip" in built:
            continue
        digests[leg] = {kind: _hidden_trajectory(host, fmu, tmp_path / f"{i}-{kind}", built["hide"])
                        for kind, fmu in built["fmus"].items()}
    assert len(digests) >= 2, builds  # at least the default python3's venv and the test run's interpreter
    assert len({json.dumps(d, sort_keys=True) for d in digests.values()}) == 1, digests


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_two_builds_give_byte_identical_fmus(builds, fmu3, ctrl_fmu):
    """The test run's child build beside this process's own (conftest's): fresh folders, other process
    states (pytest's imports, hash seeds), the same bytes: plant and controller."""
    child = builds["the interpreter running the tests"]["fmus"]
    assert _sha(child[PLANT]) == _sha(fmu3)
    assert _sha(child[CONTROLLER]) == _sha(ctrl_fmu)


PYC_CHILD = ("import sys\nfrom pathlib import Path\nfrom fmu_kit import runtime_bundle\n"
             "data = runtime_bundle.compile_sources({'m.pyc': Path(sys.argv[1])}, Path(sys.argv[2]))['m.pyc']\n"
             "sys.stdout.write(data.hex())\n")


def test_one_interpreter_gives_the_same_bytes_in_a_venv_and_out_of_it(builds):
    """The venv of the default python3 beside the test run's interpreter: where both are one base
    installation, the same FMUs to the byte (nothing of the environment's paths goes in)."""
    venv, tests = builds["venv of the default python3"], builds["the interpreter running the tests"]
    if "skip" in venv or venv["base"] != tests["base"]:
        pytest.skip(f"the test run's interpreter ({sys.base_prefix}) is not the default python3's")
    assert {k: _sha(f) for k, f in venv["fmus"].items()} == {k: _sha(f) for k, f in tests["fmus"].items()}


def test_pyc_files_do_not_depend_on_the_building_process(tmp_path):
    """A module with a frozenset constant of strings, compiled by builds with other hash seeds: the same
    bytes (marshal writes a frozenset in its iteration order, which the seed changes)."""
    source = tmp_path / "m.py"
    source.write_text("def f(x):\n    return x in {'alpha', 'beta', 'gamma', 'delta', 'epsilon', 'zeta', 'eta'}\n")
    out = set()
    for seed in ("1", "2", "3"):
        run = subprocess.run([sys.executable, "-c", PYC_CHILD, str(source), str(tmp_path / seed)], cwd=ROOT,
                             capture_output=True, text=True, env={**_build_env(), "PYTHONHASHSEED": seed})
        assert run.returncode == 0, run.stderr[-2000:]
        out.add(run.stdout)
    assert len(out) == 1
