"""The FMU's launcher binary, which lets non-Python FMI hosts run the pythonfmu FMU.

pythonfmu's wrapper binary does not link libpython, so it loads only into a process
that already holds a Python interpreter. :func:`install` puts the launcher (the C sources
``runtime.c``, ``proxy.c``, ``fastpath.c``, ``lock.c``, see ``README.md``; compiled when the
package was built, else now, :mod:`fmu_kit.launcher.compile`) into
the FMU's ``binaries/linux64/<modelIdentifier>.so``, ships pythonfmu's wrapper beside
it as ``binaries/linux64/libpythonfmu-export.so``, and records in
``resources/python_runtime.txt`` which Python the FMU needs (see ``README.md``): by
default the one the FMU carries (:mod:`fmu_kit.runtime_bundle`), with ``light`` the
installed one it was built with. Without a launcher (none in the package, no C compiler) a
light FMU keeps pythonfmu's plain binary, and :func:`install` says why; a default build that
cannot be self-contained fails (:func:`fmu_kit.build.finish_fmu`).
"""
from __future__ import annotations

import hashlib
import logging
import platform
import site
import sys
import sysconfig
import tempfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..closure import BASE_VARS
from .compile import (SOURCES, LauncherError, compile_launcher, find_compiler, launcher_binary, provenance,
                      python_include_flags)

__all__ = ["install", "digest", "runtime_record", "bundled_record", "is_self_contained", "host_requirements",
           "find_compiler", "LauncherError",
           "compile_launcher", "python_include_flags", "INNER_LIBRARY", "RECORD_FILE"]

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
INNER_LIBRARY = "libpythonfmu-export.so"  # pythonfmu's wrapper, under its own name
RECORD_FILE = "python_runtime.txt"
PLATFORM_DIR = "binaries/linux64"


def digest(light: bool = False) -> bytes:
    """Hash of what :func:`install` puts into the FMU: sources, recorded Python, the launcher used."""
    from .. import runtime_bundle

    h = hashlib.sha256(b"light" if light else b"self-contained")
    for name in SOURCES + ("__init__.py", "compile.py"):
        h.update((HERE / name).read_bytes())
    if not light:  # the bundler and what it reads with
        for module in ("runtime_bundle.py", "closure.py", "elf.py"):
            h.update((Path(runtime_bundle.__file__).parent / module).read_bytes())
    # a light FMU records the build environment's paths; a self-contained one depends only on the
    # base installation, so that a venv, --user or --target build of one interpreter gives the same FMU
    base = f"python={platform.python_version()};base={sys.base_prefix};libpython={_libpython()}"
    h.update((runtime_record("", "") if light else base).encode())
    h.update(provenance())
    return h.digest()


def _libpython() -> str:
    """The build Python's shared libpython, resolved; '' if there is none."""
    from ..runtime_bundle import shared_libpython

    return shared_libpython()


def _module_path() -> list[str]:
    """Folders to put on the interpreter's path: the build environment's site-packages.

    The model itself needs only the standard library (pythonfmu is shipped in resources/).
    """
    seen, out = set(), []
    for e in site.getsitepackages():
        e = str(Path(e).resolve())
        if e not in seen and Path(e).is_dir():
            seen.add(e)
            out.append(e)
    return out


def runtime_record(model_identifier: str, guid: str) -> str:
    """``resources/python_runtime.txt``: the Python that the launcher starts in a host without one.

    One ``key=value`` per line (``path`` repeats), read by ``runtime.c``.
    """
    lines = [
        "# The Python this FMU was built with. A host process without Python of its own gets it",
        f"# started by binaries/linux64/{model_identifier or '<id>'}.so from these paths; edit them",
        "# to use another installation of the same Python version.",
        f"model_identifier={model_identifier}",
        f"guid={guid}",
        f"python_version={platform.python_version()}",
        f"libpython={_libpython()}",
        f"home={sys.base_prefix}",
        f"stdlib={sysconfig.get_paths(vars=BASE_VARS)['stdlib']}",
        *(f"path={p}" for p in _module_path()),
        f"built_with={sys.executable}",
    ]
    return "\n".join(lines) + "\n"


def bundled_record(model_identifier: str, guid: str, runtime, requires: str) -> str:
    """``resources/python_runtime.txt`` of a self-contained FMU: the Python it carries.

    ``runtime`` is the :class:`~fmu_kit.runtime_bundle.Runtime` that was added; its
    paths are relative to the FMU's folder, wherever the host extracts it.
    """
    lines = [
        "# The Python this FMU carries. A host process without Python of its own gets it started",
        f"# by binaries/linux64/{model_identifier}.so; paths are relative to the FMU's folder.",
        "runtime=bundled",
        f"model_identifier={model_identifier}",
        f"guid={guid}",
        f"python_version={platform.python_version()}",
        f"libpython={runtime.libpython}",
        f"home={runtime.home}",
        f"stdlib={runtime.stdlib}",
        f"path={runtime.dynload}",
        *([f"path={runtime.site}"] if runtime.site else []),
        f"requires={requires}",
        # the base installation, not the environment (venv, --user, --target): built anywhere, the same FMU
        f"built_with=Python {platform.python_version()} at {sys.base_prefix}",
    ]
    return "\n".join(lines) + "\n"


def is_self_contained(entries: dict) -> bool:
    """Whether the FMU about to be written (``entries``) carries its Python runtime."""
    return _record_of(entries).get("runtime") == "bundled"


def _record_of(entries: dict) -> dict[str, str]:
    """The keys of ``resources/python_runtime.txt`` in ``entries`` (the last of a repeated key)."""
    text = entries.get(f"resources/{RECORD_FILE}", b"").decode()
    return dict(line.split("=", 1) for line in text.splitlines() if "=" in line and not line.startswith("#"))


def host_requirements(entries: dict) -> str:
    """What a machine needs to run the FMU about to be written (plain text, for its documentation)."""
    record = _record_of(entries)
    if record.get("runtime") == "bundled":  # the only platform it carries (fmu_kit.build.finish_fmu)
        return f"Linux x86-64 with {record.get('requires', '')}; no Python needed."
    windows = "Windows 64-bit: pythonfmu's own binary, which needs an installed Python that imports the model."
    if f"{PLATFORM_DIR}/{INNER_LIBRARY}" in entries:
        return (f"Linux x86-64, in a Python host, or with the Python the FMU was built with "
                f"({record.get('python_version', '?')}, {record.get('libpython', '?')}) installed at the "
                f"paths in resources/{RECORD_FILE}. {windows}")
    return f"A Python host (fmpy, libcosimpy) on Linux x86-64. {windows}"


def _guid(entries: dict) -> str:
    md = entries.get("modelDescription.xml")
    return ET.fromstring(md).get("guid", "") if md else ""


def install(entries: dict, model_identifier: str, light: bool = False, packages: tuple[str, ...] = ()) -> str | None:
    """Put the launcher into the FMU about to be written (``entries``: zip path -> bytes).

    Moves pythonfmu's Linux binary to ``binaries/linux64/libpythonfmu-export.so`` and
    puts the compiled launcher in its place. By default the FMU then carries the Python
    runtime its model needs (:func:`fmu_kit.runtime_bundle.add_runtime`; the standard
    library, and the third-party ``packages`` the build allows, e.g. the controller FMU's
    numpy); with ``light`` it relies on the installed Python it was built with. Either way
    ``resources/python_runtime.txt`` records which Python a host without one gets.

    Returns ``None`` when the FMU got what was asked for, else why not, in one line (nothing
    is logged: the caller decides, :func:`fmu_kit.build.finish_fmu` refuses a default build
    that is not self-contained). Then ``entries`` hold the light launcher (the bundle failed:
    no shared libpython, a model that needs an unshippable module) or pythonfmu's plain binary
    (no launcher: no C compiler, not Linux x86-64, a compile error).
    """
    binary = f"{PLATFORM_DIR}/{model_identifier}.so"
    guid = _guid(entries)
    entries[f"resources/{RECORD_FILE}"] = runtime_record(model_identifier, guid).encode()
    if light and not _libpython():
        log.warning("%s has no shared libpython: the FMU will load only in Python hosts (fmpy, libcosimpy)",
                    sys.executable)
    if binary not in entries:
        return f"the FMU has no {binary}"
    try:  # not Linux x86-64 is refused here too (compile.supported)
        launcher = launcher_binary(need_pyconfig=not light)  # the package's prebuilt one, else compiled
    except LauncherError as e:
        return str(e)
    entries[f"{PLATFORM_DIR}/{INNER_LIBRARY}"] = entries[binary]
    entries[binary] = launcher
    return None if light else _bundle(entries, model_identifier, guid, packages)


def _bundle(entries: dict, model_identifier: str, guid: str, packages: tuple[str, ...] = ()) -> str | None:
    """Add the Python runtime and its record; on failure keep the light launcher and return why."""
    from .. import runtime_bundle

    try:
        # the standard library only, unless the model brings third-party packages
        runtime = runtime_bundle.add_runtime(entries, packages) if packages else runtime_bundle.add_runtime(entries)
    except runtime_bundle.BundleError as e:
        return " ".join(str(e).split())
    with tempfile.TemporaryDirectory(prefix="fmu_floor_") as tmp:
        for name, data in entries.items():
            if name.startswith(PLATFORM_DIR + "/"):
                (Path(tmp) / name).parent.mkdir(parents=True, exist_ok=True)
                (Path(tmp) / name).write_bytes(data)
        requires = runtime_bundle.describe_floor(runtime_bundle.host_floor(tmp)["all"])
    entries[f"resources/{RECORD_FILE}"] = bundled_record(model_identifier, guid, runtime, requires).encode()
    return None
