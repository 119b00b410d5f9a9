"""The launcher's FMI 3.0 face: ``fmi3.c`` compiled with the FMI 2.0 launcher's own sources.

The FMI 3.0 FMU carries the FMI 2.0 FMU's model, wrapper and runtime, and one binary,
``binaries/x86_64-linux/<modelIdentifier>.so``: the launcher (``fmu_kit/launcher/*.c``, as they
are, with the platform folder ``binaries/linux64`` written as FMI 3.0 names it,
``binaries/x86_64-linux``) and ``fmi3.c``, which answers every ``fmi3*`` function through the
launcher's ``fmi2*`` ones (the fast path included). A version script exports the ``fmi3*``
functions and the launcher lock only. The launcher's files are not changed, so the FMI 2.0 FMU
and its launcher stay byte for byte what they were.

The binary is compiled when the package is built (``pip wheel .``, ``pip install .``: ``setup.py``
puts it into the package as ``cable-launcher3.so``, beside the FMI 2.0 launcher's ``cable-launcher.so``),
so that building the FMI 3.0 FMU needs no C compiler; where the package carries none that fits (a
source checkout, an editable install, another Python) it is compiled when the FMU is built (kept per
process), from a temporary folder with relative names, so that the same sources and compiler give the
same bytes (:mod:`fmu_kit.fmi3.compile`). Standard library only.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from ..launcher import compile as fmi2_compile
from .compile import FMI2_PLATFORM, FMI3_PLATFORM, HEADERS, SOURCES, compile_launcher3, digest, prebuilt

__all__ = ["FMI2_PLATFORM", "FMI3_PLATFORM", "HEADERS", "SOURCES", "MAP_FILE", "digest", "launcher3"]

MAP_FILE = "fmi3_variables.txt"  # MAP_FILE in fmi3.c

_built: dict[str, bytes] = {}


def launcher3() -> bytes:
    """The FMI 3.0 launcher's bytes: the package's prebuilt one, else compiled now;
    :class:`fmu_kit.launcher.LauncherError` with one line if there is none and it cannot be compiled."""
    key = digest()
    if key not in _built:
        why = fmi2_compile.supported()
        if why:
            raise fmi2_compile.LauncherError(why)
        binary = prebuilt()
        if binary:
            _built[key] = binary.read_bytes()
        else:
            with tempfile.TemporaryDirectory(prefix="cable-launcher3-out-") as tmp:
                out = Path(tmp) / "launcher3.so"
                compile_launcher3(out)
                _built[key] = out.read_bytes()
    return _built[key]
