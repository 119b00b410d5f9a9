"""The wheel carries the compiled launchers: FMUs built from it with no C compiler are the self-contained ones.

``pip wheel .`` compiles fmu_kit/launcher once (setup.py, issue 20), and the FMI 3.0 launcher,
the same sources with fmu_kit/fmi3/fmi3.c (issue 26); the wheel is tagged for the CPython minor
version whose ``PyConfig`` layout they hold and for the glibc symbol versions the binaries need.
Installed in fresh venvs (of Debian's /usr/bin/python3 and of the default python3; ``--no-deps``,
plus the three packages a build imports) and run with a PATH that holds no ``cc``, ``gcc`` or
``clang``, ``cosim build`` and ``cosim build --fmi 3`` must give the self-contained FMUs with the
wheel's launchers, stepping bit for bit as the FMUs the test session built from the source tree
(the C hosts of tests/c_host, with no Python in the process); the FMI 3.0 launcher in the wheel is
the one a compiler gives from the sources, and from the default python3's venv ``CableFmu3.fmu``
is the test session's build byte for byte.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_hosts import BARE_ENV, N_MASSES, extract, fmu, fmu_dir, guid_of, host, md, run_host, trajectory, vr  # noqa: F401 (fixtures)
from fmu_kit import launcher, runtime_bundle
from fmu_kit.fmi3 import compile as launcher3_compile
from fmu_kit.launcher import compile as launcher_compile
from hidden_python import _namespace_error, run_without_python
from test_build_matrix import DEBIAN_PYTHON, _default_python
from test_fmi3 import _host_args, host3  # noqa: F401 (fixture)

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the wheel's launcher is compiled on Linux with a C compiler")

ROOT = Path(__file__).parent.parent
JUNK = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
                              "runs", "*.fmu", "cable-launcher*")
# what an FMU build runs besides Python: strip (binutils, the bundle) and ldconfig (libraries it may ship)
TOOLS = ("strip", "ldconfig")

BUILD = """
import json, shutil, sys
from plant_fmu.build import build_fmu
from plant_fmu.fmi3_build import build_fmu3
from fmu_kit import launcher
compilers = {name: shutil.which(name) for name in ("cc", "gcc", "clang")}
fmu = build_fmu(sys.argv[1], %d, cross_check=False)
fmu3 = build_fmu3(sys.argv[1], %d, cross_check=False)
print(json.dumps({"compilers": compilers, "fmu": str(fmu), "fmu3": str(fmu3), "launcher": launcher.__file__,
                  "base": sys.base_prefix}))
""" % (N_MASSES, N_MASSES)
# the users' installations: a venv of Debian's python3 and one of the default python3 (the tests' own base)
LEGS = {"venv of /usr/bin/python3": DEBIAN_PYTHON, "venv of the default python3": _default_python()}
NO_COMPILER = {"cc": None, "gcc": None, "clang": None}


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    run = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, **kw)
    assert run.returncode == 0, (cmd, run.stdout[-2000:], run.stderr[-2000:])
    return run


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``pip wheel`` of a copy of the source tree (build isolation, as users run it)."""
    tmp = tmp_path_factory.mktemp("wheel")
    shutil.copytree(ROOT, tmp / "src", ignore=JUNK)
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", tmp / "dist", tmp / "src"])
    (found,) = (tmp / "dist").glob("*.whl")
    return found


@pytest.fixture(scope="module", params=list(LEGS))
def built_without_compiler(request, wheel, tmp_path_factory) -> dict:
    """The wheel in a fresh venv, both FMUs built there with a PATH of no compiler: the build's report."""
    import matplotlib
    import numpy

    base = LEGS[request.param]
    probe = subprocess.run([base, "-c", "import venv, ensurepip"], capture_output=True, text=True) \
        if Path(base).is_file() else None
    if probe is None or probe.returncode != 0:
        pytest.skip(f"{base} cannot make a venv with pip (Debian: apt-get install python3-venv)")
    tmp = tmp_path_factory.mktemp("nocc")
    _run([base, "-m", "venv", tmp / "venv"])
    py = tmp / "venv" / "bin" / "python"
    # the wheel, and what a build imports (numpy, pythonfmu; matplotlib draws the documentation's model.png), as
    # the tests have them (no .pyc: a build ships only the standard library, compiled by itself)
    _run([py, "-m", "pip", "install", "-q", "--no-compile", "--disable-pip-version-check", "--no-deps", wheel])
    _run([py, "-m", "pip", "install", "-q", "--no-compile", "--disable-pip-version-check",
          f"numpy=={numpy.__version__}", "pythonfmu==0.7.0", f"matplotlib=={matplotlib.__version__}"])
    bin_dir = tmp / "bin"
    bin_dir.mkdir()
    for tool in TOOLS:
        if shutil.which(tool):
            (bin_dir / tool).symlink_to(shutil.which(tool))
    env = {"PATH": str(bin_dir), "HOME": str(tmp)}
    run = _run([py, "-c", BUILD, tmp / "out"], env=env, cwd=tmp)
    return {**json.loads(run.stdout.strip().splitlines()[-1]), "venv": str(tmp / "venv")}


@pytest.fixture(scope="module")
def session_fmu3(tmp_path_factory) -> Path:
    """``CableFmu3.fmu`` built by the test session from the source tree (its launcher compiled, or the
    installed package's)."""
    from plant_fmu.fmi3_build import build_fmu3

    return build_fmu3(tmp_path_factory.mktemp("fmu3_session"), N_MASSES, cross_check=False)


def _wheel_file(wheel: Path, name: str) -> bytes:
    with zipfile.ZipFile(wheel) as z:
        return z.read(name)


@pytest.mark.parametrize("folder, module", [("launcher", launcher_compile), ("fmi3", launcher3_compile)])
def test_wheel_is_tagged_for_what_its_launchers_need(wheel, folder, module):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    assert f"fmu_kit/{folder}/{module.PREBUILT_INFO}" in names
    floors = []
    for name in (f"fmu_kit/launcher/{launcher_compile.PREBUILT}", f"fmu_kit/fmi3/{launcher3_compile.PREBUILT}"):
        tmp = wheel.parent / Path(name).name
        tmp.write_bytes(_wheel_file(wheel, name))
        needs = runtime_bundle.needed_versions(tmp)
        assert set(needs) <= {"libc.so.6"}  # glibc alone: no libpython, no libdl of its own
        floors.append(max((tuple(map(int, re.findall(r"\d+", v))) for v in needs["libc.so.6"]), default=(2, 5)))
    glibc = max(floors)
    py = f"cp{sys.version_info[0]}{sys.version_info[1]}"
    assert wheel.name.endswith(f"-{py}-none-manylinux_{glibc[0]}_{glibc[1]}_x86_64.whl"), wheel.name


def test_the_wheels_fmi3_launcher_is_what_a_compiler_gives(wheel, tmp_path):
    """The prebuilt FMI 3.0 launcher and one compiled now from this checkout: the same bytes."""
    launcher3_compile.compile_launcher3(tmp_path / "now.so")
    assert _wheel_file(wheel, f"fmu_kit/fmi3/{launcher3_compile.PREBUILT}") == (tmp_path / "now.so").read_bytes()


def test_fmu_built_from_the_wheel_without_a_compiler_is_self_contained(built_without_compiler, wheel, fmu_dir,
                                                                       host, vr, tmp_path):
    report = built_without_compiler
    assert report["compilers"] == NO_COMPILER
    assert not report["launcher"].startswith(str(ROOT))  # the installed package, not this checkout
    built = extract(Path(report["fmu"]), tmp_path / "x")
    record = (built / "resources" / launcher.RECORD_FILE).read_text()
    assert "runtime=bundled" in record.splitlines()
    assert 'needsExecutionTool="false"' in (built / "modelDescription.xml").read_text()
    prebuilt = _wheel_file(wheel, f"fmu_kit/launcher/{launcher_compile.PREBUILT}")
    assert (built / "binaries" / "linux64" / "CableFmu.so").read_bytes() == prebuilt
    # the same trajectory, bit for bit, as the FMU built from the source tree with a compiler
    vr_y = [vr[f"y{i + 1}"] for i in range(N_MASSES)]
    ours = run_host(host, built, guid_of(built), vr["u"], vr_y, "run")
    theirs = run_host(host, fmu_dir, guid_of(fmu_dir), vr["u"], vr_y, "run")
    assert ours.returncode == 0 and theirs.returncode == 0, (ours.stdout[-1000:], theirs.stdout[-1000:])
    a, b = trajectory(ours.stdout), trajectory(theirs.stdout)
    assert a.shape == b.shape and a.shape[0] > 1000
    assert (a == b).all()


def test_fmi3_fmu_built_from_the_wheel_without_a_compiler_is_the_compiled_one(built_without_compiler, wheel,
                                                                             session_fmu3, host3, tmp_path):
    from fmpy import read_model_description

    report = built_without_compiler
    assert report["compilers"] == NO_COMPILER and not report["launcher"].startswith(str(ROOT))
    fmu3 = Path(report["fmu3"])
    built = extract(fmu3, tmp_path / "x")
    assert "runtime=bundled" in (built / "resources" / launcher.RECORD_FILE).read_text().splitlines()
    prebuilt = _wheel_file(wheel, f"fmu_kit/fmi3/{launcher3_compile.PREBUILT}")
    assert (built / "binaries" / "x86_64-linux" / "CableFmu3.so").read_bytes() == prebuilt
    if report["base"] == sys.base_prefix:  # one base installation: the same FMU, byte for byte
        assert fmu3.read_bytes() == session_fmu3.read_bytes()
        return  # which tests/test_fmi3.py runs with every Python hidden
    # another base: with every Python hidden (and the venv), the C host steps it as the session's build, bit for bit
    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    run, sanity = run_without_python(_host_args(host3, built, read_model_description(str(fmu3)), "run", "2000"),
                                     hide=[report["venv"]])
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    folder = extract(session_fmu3, tmp_path / "s")
    theirs = subprocess.run(_host_args(host3, folder, read_model_description(str(session_fmu3)), "run", "2000"),
                            env=BARE_ENV, capture_output=True, text=True, timeout=120)
    a, b = trajectory(run.stdout), trajectory(theirs.stdout)
    assert a.shape == b.shape and a.shape[0] == 2000
    assert (a == b).all()
