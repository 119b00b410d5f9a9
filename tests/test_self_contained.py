"""The self-contained FMU (issue 11): it carries its Python and runs where no Python is installed.

What the build puts in (fmu_kit/runtime_bundle.py), what it keeps out, the host floor
its binaries need, the ``--light`` build beside it, and the FMU run by the C host in a
mount namespace where every Python installation of this machine is hidden.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_kit import launcher, runtime_bundle
from plant_fmu.build import MODEL_NAME, NotSelfContained, build_fmu
from fmu_hosts import BARE_ENV, H, N_MASSES, STEPS, extract, log_lines, run_host, statuses, trajectory
from fmu_hosts import fmpy_reference, fmu, fmu_dir, host, md, vr  # noqa: F401 (fixtures)
from test_launcher import _record
from hidden_python import _namespace_error, run_without_python

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the self-contained FMU is built on Linux with a C compiler")

MAX_FMU_BYTES = 10_000_000  # the FMI cross-check repository's limit, 10 MB (the stricter reading: not MiB)
FLOOR = {"GLIBC": "2.35", "GLIBCXX": "3.4.30"}  # Ubuntu 22.04, Debian 12
RUNTIME = "binaries/linux64/python{0}.{1}".format(*sys.version_info[:2])
NUMPY_SLAVE = '''
import numpy
from pythonfmu import Fmi2Slave


class NeedsNumpy(Fmi2Slave):
    def do_step(self, current_time, step_size):
        return True
'''


def _names(fmu: Path) -> list[str]:
    with zipfile.ZipFile(fmu) as z:
        return z.namelist()


def _md_text(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return z.read("modelDescription.xml").decode()


def _key(version: str) -> tuple[int, ...]:
    return tuple(int(x) for x in version.split("."))


@pytest.fixture(scope="session")
def light_fmu(fmu3_light) -> Path:
    return fmu3_light


# -- what the FMU carries ----------------------------------------------------------------------

def test_default_fmu_carries_its_runtime(fmu, fmu_dir):
    assert 'needsExecutionTool="false"' in _md_text(fmu)
    rec = _record(fmu_dir)
    assert rec["runtime"] == ["bundled"]
    soname = Path(runtime_bundle.shared_libpython()).name
    # paths relative to the FMU's folder, and there
    assert rec["libpython"] == [f"binaries/linux64/{soname}"]
    assert rec["home"] == [RUNTIME]
    assert rec["stdlib"] == [f"{RUNTIME}/stdlib.zip"]
    assert rec["path"] == [f"{RUNTIME}/lib-dynload"]
    for key in ("libpython", "stdlib", "path"):
        assert (fmu_dir / rec[key][0]).exists(), key
    assert rec["requires"] == [runtime_bundle.describe_floor(runtime_bundle.host_floor(fmu_dir)["all"])]


def test_stdlib_zip_holds_the_closure_and_every_encoding_only(fmu_dir):
    with zipfile.ZipFile(fmu_dir / RUNTIME / "stdlib.zip") as z:
        infos = z.infolist()
    names = {i.filename for i in infos}
    assert all(i.compress_type == zipfile.ZIP_STORED for i in infos)  # zipimport without zlib
    assert all(n.endswith(".pyc") for n in names)
    # every codec, whatever the host's locale
    encodings = Path(sysconfig.get_paths()["stdlib"]) / "encodings"
    assert {f"encodings/{p.stem}.pyc" for p in encodings.glob("*.py")} <= names
    # what the model and pythonfmu's slave import ...
    for module in ("json/__init__.pyc", "xml/etree/ElementTree.pyc", "uuid.pyc", "struct.pyc"):
        assert module in names
    # ... and not numpy, ctypes, pythonfmu's build-time modules, or anything that starts programs
    top = {n.split("/")[0].removesuffix(".pyc") for n in names}
    assert not top & {"numpy", "ctypes", "zipfile", "argparse", "tempfile", "subprocess", "site", "unittest"}


def test_extension_modules_need_glibc_only(fmu_dir):
    soname = Path(runtime_bundle.shared_libpython()).name
    shipped = sorted((fmu_dir / RUNTIME / "lib-dynload").glob("*.so"))
    assert {p.name.split(".")[0] for p in shipped} >= {"math", "_struct", "_json"}
    for path in shipped:
        assert set(runtime_bundle.needed_libraries(path)) <= runtime_bundle.GLIBC_LIBRARIES | {soname}, path.name
    # binascii needs libz, _uuid libuuid: left out, and the model runs without them (check_bundle)
    assert not {p.name.split(".")[0] for p in shipped} & {"binascii", "zlib", "_uuid", "_ctypes"}


def test_launcher_loads_without_python(fmu_dir):
    """No Python symbol is linked: the launcher loads (RTLD_NOW) where there is no libpython."""
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("objdump (binutils) is not installed")
    table = subprocess.run([objdump, "-T", str(fmu_dir / f"binaries/linux64/{MODEL_NAME}.so")],
                           capture_output=True, text=True, check=True).stdout
    undefined = [line.split()[-1] for line in table.splitlines() if "*UND*" in line]
    assert undefined and not [s for s in undefined if s.startswith(("Py", "_Py"))]


@pytest.mark.parametrize("n_masses", [3, 40])
def test_fmu_is_at_most_10_mb(fmu3, tmp_path, n_masses):
    fmu = fmu3 if n_masses == 3 else build_fmu(tmp_path, n_masses, cross_check=False)
    assert any(n.endswith("stdlib.zip") for n in _names(fmu))
    assert fmu.stat().st_size <= MAX_FMU_BYTES


def test_light_fmu_relies_on_the_installed_python(light_fmu, fmu3):
    assert 'needsExecutionTool="true"' in _md_text(light_fmu)
    names = _names(light_fmu)
    assert not [n for n in names if "/libpython3" in n or n.endswith("stdlib.zip")]
    with zipfile.ZipFile(light_fmu) as z:
        record = z.read(f"resources/{launcher.RECORD_FILE}").decode()
    assert "runtime=bundled" not in record
    assert f"libpython={runtime_bundle.shared_libpython()}\n" in record  # absolute
    assert light_fmu.stat().st_size < fmu3.stat().st_size / 4


# -- the host floor ----------------------------------------------------------------------------

def test_host_floor_is_glibc_2_35_and_gcc_12(fmu_dir):
    floor = runtime_bundle.host_floor(fmu_dir)
    binaries = {name.split("/")[-1].split(".")[0] for name in floor if name != "all"}
    assert {MODEL_NAME, "libpythonfmu-export", "libpython3", "math"} <= binaries
    for name, versions in floor.items():
        for prefix, limit in FLOOR.items():
            if prefix in versions:
                assert _key(versions[prefix]) <= _key(limit), (name, prefix, versions[prefix])
    # pythonfmu's wrapper is the C++ one
    assert "GLIBCXX" in floor["binaries/linux64/libpythonfmu-export.so"]
    assert set(floor["all"]) == {"GLIBC", "GLIBCXX"}


def test_host_floor_agrees_with_objdump(fmu_dir):
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("objdump (binutils) is not installed")
    floor = runtime_bundle.host_floor(fmu_dir)
    for name, versions in floor.items():
        if name == "all":
            continue
        table = subprocess.run([objdump, "-T", str(fmu_dir / name)], capture_output=True, text=True,
                               check=True).stdout
        seen = {}
        for prefix, number in re.findall(r"\b(GLIBC|GLIBCXX)_(\d[\d.]*)\b", table):
            if prefix not in seen or _key(number) > _key(seen[prefix]):
                seen[prefix] = number
        assert versions == seen, name


# -- closure and fallbacks ---------------------------------------------------------------------

def test_closure_of_the_model_is_standard_library_only(fmu_dir):
    modules = runtime_bundle.import_closure(fmu_dir / "resources")
    assert {"cable_fmu", "cable_core", "pythonfmu", "json"} <= set(modules)
    assert not {"numpy", "ctypes", "scipy"} & {m.split(".")[0] for m in modules}


@pytest.fixture(scope="session")
def numpy_slave_entries(tmp_path_factory) -> dict:
    from pythonfmu import FmuBuilder

    tmp = tmp_path_factory.mktemp("needs_numpy")
    (tmp / "needs_numpy.py").write_text(NUMPY_SLAVE)
    saved = list(sys.path)
    try:
        raw = Path(FmuBuilder.build_FMU(tmp / "needs_numpy.py", dest=tmp / "raw"))
    finally:
        sys.path[:] = saved
        sys.modules.pop("needs_numpy", None)
    with zipfile.ZipFile(raw) as z:
        return {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}


def test_model_that_needs_numpy_is_refused_by_name(numpy_slave_entries):
    entries = dict(numpy_slave_entries)
    with pytest.raises(runtime_bundle.BundleError, match=r"numpy"):
        runtime_bundle.add_runtime(entries)
    assert entries == numpy_slave_entries  # nothing half-added


def test_unbundlable_model_keeps_the_light_launcher_and_install_says_why(numpy_slave_entries, caplog):
    entries = dict(numpy_slave_entries)
    with caplog.at_level("WARNING", logger="fmu_kit.launcher"):
        message = launcher.install(entries, "NeedsNumpy")
    assert "numpy" in message and "\n" not in message
    assert caplog.records == []  # the caller decides: a default build refuses (tests/test_never_light.py)
    assert not launcher.is_self_contained(entries)
    assert f"binaries/linux64/{launcher.INNER_LIBRARY}" in entries  # the launcher is still there


def test_a_build_whose_bundle_fails_raises_and_writes_nothing(tmp_path, monkeypatch):
    def refuse(entries):
        raise runtime_bundle.BundleError("no runtime today")

    monkeypatch.setattr(runtime_bundle, "add_runtime", refuse)
    with pytest.raises(NotSelfContained, match=r"no runtime today; build with --light"):
        build_fmu(tmp_path, 3)
    assert list(tmp_path.iterdir()) == []  # neither a light FMU nor cross-check files


def test_light_fmu_keeps_the_win64_binary_the_default_only_linux64(fmu3, fmu3_light):
    def platforms(fmu):
        return {n.split("/")[1] for n in _names(fmu) if n.startswith("binaries/")}

    assert platforms(fmu3) == {"linux64"}
    assert platforms(fmu3_light) == {"linux64", "win64"}


# -- bundled files missing -----------------------------------------------------------------------

@pytest.mark.parametrize("missing", ["stdlib.zip", "libpython", "lib-dynload"])
def test_missing_bundled_file_gives_one_clear_message(host, fmu_dir, md, vr, tmp_path, missing):
    copy = shutil.copytree(fmu_dir, tmp_path / "fmu")
    rec = _record(copy)
    relative = {"stdlib.zip": rec["stdlib"][0], "libpython": rec["libpython"][0], "lib-dynload": rec["path"][0]}[missing]
    path = copy / relative
    # delete inside the copy only (a --light record holds absolute paths: the build's own Python)
    assert not Path(relative).is_absolute() and path.resolve().is_relative_to(copy.resolve()), relative
    shutil.rmtree(path) if path.is_dir() else path.unlink()
    run = run_host(host, copy, md.guid, vr["u"], [vr["y1"]], "missing")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "instantiate NULL" in run.stdout
    log = log_lines(run.stdout)
    assert len(log) == 1, log
    assert log[0].startswith("LOG 3 ") and f"{path} is missing" in log[0] and "bundled Python" in log[0]


# -- on a machine without Python -----------------------------------------------------------------

def test_runs_in_a_c_host_on_a_machine_without_python(host, fmu_dir, md, vr, fmpy_reference):
    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    vr_y = ",".join(str(vr[f"y{i + 1}"]) for i in range(N_MASSES))
    run, sanity = run_without_python([str(host), str(fmu_dir), MODEL_NAME, md.guid, str(vr["u"]), vr_y, "run",
                                      str(STEPS)])
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    rows = trajectory(run.stdout)
    assert rows.shape == (STEPS, 1 + N_MASSES)
    assert statuses(run.stdout)["terminate"] == 0
    assert np.max(np.abs(rows - fmpy_reference)) <= 1e-12
    assert np.ptp(rows[:, 1]) > 1e-3  # the held force moves the cable


def test_bundled_python_reads_no_environment_variable(host, fmu_dir, md, vr):
    """The isolated start ignores PYTHON* variables: each of these would stop a normal start."""
    env = {**BARE_ENV, "PYTHONHOME": "/nonexistent", "PYTHONPATH": "/nonexistent", "PYTHONHASHSEED": "bad",
           "PYTHONIOENCODING": "no-such-codec", "PYTHONMALLOC": "no-such-allocator"}
    args = [str(host), str(fmu_dir), MODEL_NAME, md.guid, str(vr["u"]), str(vr["y1"]), "run", "10"]
    run = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert trajectory(run.stdout).shape == (10, 2) and statuses(run.stdout)["terminate"] == 0


def test_cosim_build_light_flag(tmp_path, capsys):
    from cosim.cli import main

    assert main(["build", "--light", "--masses", "2", "--out", str(tmp_path)]) == 0
    fmu = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert 'needsExecutionTool="true"' in _md_text(fmu)
    assert not launcher.is_self_contained({f"resources/{launcher.RECORD_FILE}":
                                           zipfile.ZipFile(fmu).read(f"resources/{launcher.RECORD_FILE}")})


# -- validators and other hosts --------------------------------------------------------------------

def test_cosim_validate_passes(fmu, capsys):
    from cosim.cli import main

    assert main(["validate", str(fmu)]) == 0


def test_fmpy_validate_finds_no_problem(fmu):
    run = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu)],
                         capture_output=True, text=True, timeout=120)
    assert "No problems found" in run.stdout, run.stdout + run.stderr


def test_pyfmi_loads_and_steps(fmu, vr):
    """PyFMI refuses needsExecutionTool="true"; the self-contained FMU says "false"."""
    pyfmi = pytest.importorskip("pyfmi")
    model = pyfmi.load_fmu(str(fmu))
    model.setup_experiment(start_time=0.0)
    model.enter_initialization_mode()
    model.exit_initialization_mode()
    model.set_real([vr["u"]], [0.5])
    y0 = model.get_real([vr["y1"]])[0]
    for i in range(100):
        assert model.do_step(i * H, H) == 0
    assert model.get_real([vr["y1"]])[0] != y0
    model.terminate()
