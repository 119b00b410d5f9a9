"""The launcher's FMI 3.0 face: ``fmi3.c`` compiled with the FMI 2.0 launcher's own sources.

The FMI 3.0 FMU carries the FMI 2.0 FMU's model, wrapper and runtime, and one binary,
``binaries/x86_64-linux/<modelIdentifier>.so``: the launcher (``fmu_kit/launcher/*.c``, as they
are, with the platform folder ``binaries/linux64`` written as FMI 3.0 names it,
``binaries/x86_64-linux``) and ``fmi3.c``, which answers every ``fmi3*`` function through the
launcher's ``fmi2*`` ones (the fast path included). A version script exports the ``fmi3*``
functions and the launcher lock only. The launcher's files are not changed, so the FMI 2.0 FMU
and its launcher stay byte for byte what they were.

Compiled when an FMU is built (a C compiler is needed; the result is kept per process), from a
temporary folder with relative names, so that the same sources and compiler give the same bytes.
Standard library only.
"""
from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import tempfile
from pathlib import Path

from ..launcher import compile as fmi2_compile

HERE = Path(__file__).parent
FMI2_PLATFORM, FMI3_PLATFORM = "binaries/linux64", "binaries/x86_64-linux"
HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
SOURCES = ("fmi3.c",) + HEADERS
MAP_FILE = "fmi3_variables.txt"  # MAP_FILE in fmi3.c
# exported: the fmi3 functions, and the lock every launcher in the process shares (lock.c)
VERSION_SCRIPT = "{ global: fmi3*; cable_launcher_lock_v1; local: *; };\n"

_built: dict[str, bytes] = {}


def digest() -> str:
    """Hash of what goes into the FMI 3.0 launcher: its sources, the launcher's and the compile flags."""
    h = hashlib.sha256(fmi2_compile.sources_digest().encode())
    for name in SOURCES + ("__init__.py",):
        h.update(name.encode() + b"\0" + (HERE / name).read_bytes())
    return h.hexdigest()


def launcher3() -> bytes:
    """The compiled FMI 3.0 launcher; :class:`fmu_kit.launcher.LauncherError` if it cannot be compiled."""
    key = digest()
    if key in _built:
        return _built[key]
    why = fmi2_compile.supported()
    cc = fmi2_compile.find_compiler()
    if why is None and cc is None:
        why = (f"the FMI 3.0 launcher is compiled when the FMU is built, and no C compiler was found "
               f"({', '.join(fmi2_compile.COMPILERS)}; or set $CC)")
    if why is None and not fmi2_compile.python_include_flags():
        why = "Python's headers (Python.h), which the launcher is compiled with, are not installed"
    if why:
        raise fmi2_compile.LauncherError(why)
    with tempfile.TemporaryDirectory(prefix="cable-launcher3-") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        for name in fmi2_compile.SOURCES:  # the launcher's, with the FMI 3.0 platform folder
            text = (fmi2_compile.HERE / name).read_text()
            (src / name).write_text(text.replace(FMI2_PLATFORM, FMI3_PLATFORM))
        for name in SOURCES:
            shutil.copy2(HERE / name, src / name)
        (src / "fmi3.map").write_text(VERSION_SCRIPT)
        out = Path(tmp) / "launcher3.so"
        cmd = [*cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-pthread", "-Wall",
               "-Wl,-soname," + fmi2_compile.SONAME, "-Wl,--version-script=fmi3.map", "-I", ".",
               *fmi2_compile.python_include_flags(), "-o", str(out), *fmi2_compile.C_SOURCES, "fmi3.c", "-ldl"]
        returncode, stderr = fmi2_compile._run_alone(cmd, {**os.environ, "TMPDIR": tmp}, timeout=120, cwd=src)
        if returncode != 0:
            first = (stderr.strip().splitlines() or ["no output"])[0]
            raise fmi2_compile.LauncherError(f"{shlex.join(cc)} failed on the FMI 3.0 launcher (exit {returncode}): "
                                             f"{first}")
        _built[key] = out.read_bytes()
    return _built[key]
