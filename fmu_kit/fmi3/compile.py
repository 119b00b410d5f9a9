"""Compiling the FMI 3.0 launcher: once when the package is built (``setup.py``), else when an FMU is built.

As the FMI 2.0 launcher (:mod:`fmu_kit.launcher.compile`): ``pip wheel .`` and ``pip install .``
compile it into the package as :data:`PREBUILT`, with :data:`PREBUILT_INFO` beside it
(``python=3.11``, ``sources=<sha256>`` of :func:`digest`), and :func:`prebuilt` gives it when it
fits the running Python and the sources beside it. The binary is the launcher's C sources, with
the platform folder ``binaries/linux64`` written ``binaries/x86_64-linux``, and ``fmi3.c``,
compiled in a temporary folder with relative names: the wheel's binary and one compiled from a
checkout are the same bytes (same compiler, same headers).

Standard library only: ``setup.py`` loads this file by its path (after the launcher's
``compile.py``, as ``_cable_launcher_compile``), before the package is installed.
"""
from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

try:
    from ..launcher import compile as fmi2_compile
except ImportError:  # loaded by its path (setup.py): the launcher's compile.py, loaded the same way
    fmi2_compile = sys.modules["_cable_launcher_compile"]

HERE = Path(__file__).parent
FMI2_PLATFORM, FMI3_PLATFORM = "binaries/linux64", "binaries/x86_64-linux"
HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
SOURCES = ("fmi3.c",) + HEADERS
# exported: the fmi3 functions, and the lock every launcher in the process shares (lock.c)
VERSION_SCRIPT = "{ global: fmi3*; cable_launcher_lock_v1; local: *; };\n"
PREBUILT = "cable-launcher3.so"  # a data file of the package, as the FMI 2.0 launcher's cable-launcher.so
PREBUILT_INFO = "cable-launcher3.txt"


def digest(src: Path = HERE, launcher_src: Path = fmi2_compile.HERE) -> str:
    """Hash of what goes into the FMI 3.0 launcher: its sources, the launcher's and the compile steps."""
    h = hashlib.sha256(fmi2_compile.sources_digest(launcher_src).encode())
    for name in SOURCES + ("__init__.py", "compile.py"):
        h.update(name.encode() + b"\0" + (src / name).read_bytes())
    return h.hexdigest()


def unavailable() -> str | None:
    """Why the FMI 3.0 launcher cannot be compiled here (not Linux x86-64, no compiler, no headers), or None."""
    why = fmi2_compile.supported()
    if why is None and fmi2_compile.find_compiler() is None:
        why = (f"the package carries no FMI 3.0 launcher compiled for Python {fmi2_compile._python()} (install it "
               f"from its wheel, `pip wheel .`) and no C compiler was found "
               f"({', '.join(fmi2_compile.COMPILERS)}; or set $CC)")
    if why is None and not fmi2_compile.python_include_flags():
        why = (f"the package carries no FMI 3.0 launcher compiled for Python {fmi2_compile._python()} and Python's "
               f"headers (Python.h), which the launcher is compiled with, are not installed")
    return why


def compile_launcher3(out: Path, src: Path = HERE, launcher_src: Path = fmi2_compile.HERE) -> None:
    """Compile the FMI 3.0 launcher into ``out``; raise :class:`fmu_kit.launcher.LauncherError` with one line."""
    why = unavailable()
    if why:
        raise fmi2_compile.LauncherError(why)
    cc = fmi2_compile.find_compiler()
    with tempfile.TemporaryDirectory(prefix="cable-launcher3-") as tmp:
        work = Path(tmp) / "src"
        work.mkdir()
        for name in fmi2_compile.SOURCES:  # the launcher's, with the FMI 3.0 platform folder
            text = (launcher_src / name).read_text()
            (work / name).write_text(text.replace(FMI2_PLATFORM, FMI3_PLATFORM))
        for name in SOURCES:
            shutil.copy2(src / name, work / name)
        (work / "fmi3.map").write_text(VERSION_SCRIPT)
        built = Path(tmp) / "launcher3.so"
        cmd = [*cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-pthread", "-Wall",
               "-Wl,-soname," + fmi2_compile.SONAME, "-Wl,--version-script=fmi3.map", "-I", ".",
               *fmi2_compile.python_include_flags(), "-o", str(built), *fmi2_compile.C_SOURCES, "fmi3.c", "-ldl"]
        returncode, stderr = fmi2_compile._run_alone(cmd, {**os.environ, "TMPDIR": tmp}, timeout=120, cwd=work)
        if returncode != 0:
            first = (stderr.strip().splitlines() or ["no output"])[0]
            raise fmi2_compile.LauncherError(f"{shlex.join(cc)} failed on the FMI 3.0 launcher (exit {returncode}): "
                                             f"{first}")
        shutil.copyfile(built, out)


def _info(src: Path = HERE) -> str:
    """What :data:`PREBUILT_INFO` holds for a launcher of these sources and this Python minor version."""
    return f"python={fmi2_compile._python()}\nsources={digest(src)}\n"


def build_prebuilt(dest: Path) -> str | None:
    """Compile the package's FMI 3.0 launcher into ``dest`` (``setup.py``); None when done, else why not."""
    why = unavailable()
    if why:
        return why
    dest.mkdir(parents=True, exist_ok=True)
    compile_launcher3(dest / PREBUILT)
    (dest / PREBUILT_INFO).write_text(_info())
    return None


def prebuilt(src: Path = HERE) -> Path | None:
    """The package's compiled FMI 3.0 launcher, if it is there and was built for this Python and these sources."""
    binary, info = src / PREBUILT, src / PREBUILT_INFO
    fits = binary.is_file() and info.is_file() and info.read_text() == _info(src)
    return binary if fits else None
