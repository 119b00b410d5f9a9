"""The wheel carries the compiled launcher: an FMU built from it with no C compiler is the self-contained one (issue 20).

``pip wheel .`` compiles fmu_kit/launcher once (setup.py); the wheel is tagged for the
CPython minor version whose ``PyConfig`` layout it holds and for the glibc symbol versions the
binary needs. Installed in a fresh venv (``--no-deps``, plus the three packages a build imports)
and run with a PATH that holds no ``cc``, ``gcc`` or ``clang``, the build must give the
self-contained FMU, with the wheel's launcher, stepping bit for bit as the FMU the test session
built from the source tree (the C host of tests/c_host, with no Python in the process).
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

from fmu_hosts import N_MASSES, extract, fmu, fmu_dir, guid_of, host, md, run_host, trajectory, vr  # noqa: F401 (fixtures)
from fmu_kit import launcher, runtime_bundle
from fmu_kit.launcher import compile as launcher_compile

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the wheel's launcher is compiled on Linux with a C compiler")

ROOT = Path(__file__).parent.parent
JUNK = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
                              "runs", "*.fmu", launcher_compile.PREBUILT, launcher_compile.PREBUILT_INFO)
# what an FMU build runs besides Python: strip (binutils, the bundle) and ldconfig (libraries it may ship)
TOOLS = ("strip", "ldconfig")

BUILD = """
import json, shutil, sys
from plant_fmu.build import build_fmu
from fmu_kit import launcher
compilers = {name: shutil.which(name) for name in ("cc", "gcc", "clang")}
fmu = build_fmu(sys.argv[1], %d, cross_check=False)
print(json.dumps({"compilers": compilers, "fmu": str(fmu), "launcher": launcher.__file__}))
""" % N_MASSES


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


@pytest.fixture(scope="module")
def built_without_compiler(wheel, tmp_path_factory) -> dict:
    """The wheel in a fresh venv, an FMU built there with a PATH of no compiler: the build's report."""
    import matplotlib
    import numpy

    tmp = tmp_path_factory.mktemp("nocc")
    _run([sys.executable, "-m", "venv", tmp / "venv"])
    py = tmp / "venv" / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", "--no-deps", wheel])
    # what a build imports (numpy, pythonfmu; matplotlib draws the documentation's model.png), as the tests have it
    _run([py, "-m", "pip", "install", "-q", f"numpy=={numpy.__version__}", "pythonfmu==0.7.0",
          f"matplotlib=={matplotlib.__version__}"])
    bin_dir = tmp / "bin"
    bin_dir.mkdir()
    for tool in TOOLS:
        if shutil.which(tool):
            (bin_dir / tool).symlink_to(shutil.which(tool))
    env = {"PATH": str(bin_dir), "HOME": str(tmp)}
    run = _run([py, "-c", BUILD, tmp / "out"], env=env, cwd=tmp)
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_wheel_is_tagged_for_what_its_launcher_needs(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        binary = z.read(f"fmu_kit/launcher/{launcher_compile.PREBUILT}")
    assert f"fmu_kit/launcher/{launcher_compile.PREBUILT_INFO}" in names
    tmp = wheel.parent / "launcher.so"
    tmp.write_bytes(binary)
    needs = runtime_bundle.needed_versions(tmp)
    assert set(needs) <= {"libc.so.6"}  # glibc alone: no libpython, no libdl of its own
    glibc = max((tuple(map(int, re.findall(r"\d+", v))) for v in needs["libc.so.6"]), default=(2, 5))
    py = f"cp{sys.version_info[0]}{sys.version_info[1]}"
    assert wheel.name.endswith(f"-{py}-none-manylinux_{glibc[0]}_{glibc[1]}_x86_64.whl"), wheel.name


def test_fmu_built_from_the_wheel_without_a_compiler_is_self_contained(built_without_compiler, wheel, fmu_dir,
                                                                       host, vr, tmp_path):
    report = built_without_compiler
    assert report["compilers"] == {"cc": None, "gcc": None, "clang": None}
    assert not report["launcher"].startswith(str(ROOT))  # the installed package, not this checkout
    built = extract(Path(report["fmu"]), tmp_path / "x")
    record = (built / "resources" / launcher.RECORD_FILE).read_text()
    assert "runtime=bundled" in record.splitlines()
    assert 'needsExecutionTool="false"' in (built / "modelDescription.xml").read_text()
    with zipfile.ZipFile(wheel) as z:
        prebuilt = z.read(f"fmu_kit/launcher/{launcher_compile.PREBUILT}")
    assert (built / "binaries" / "linux64" / "CableFmu.so").read_bytes() == prebuilt
    # the same trajectory, bit for bit, as the FMU built from the source tree with a compiler
    vr_y = [vr[f"y{i + 1}"] for i in range(N_MASSES)]
    ours = run_host(host, built, guid_of(built), vr["u"], vr_y, "run")
    theirs = run_host(host, fmu_dir, guid_of(fmu_dir), vr["u"], vr_y, "run")
    assert ours.returncode == 0 and theirs.returncode == 0, (ours.stdout[-1000:], theirs.stdout[-1000:])
    a, b = trajectory(ours.stdout), trajectory(theirs.stdout)
    assert a.shape == b.shape and a.shape[0] > 1000
    assert (a == b).all()
