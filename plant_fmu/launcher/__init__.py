"""The FMU's launcher binary, which lets non-Python FMI hosts run the pythonfmu FMU.

pythonfmu's wrapper binary does not link libpython, so it loads only into a process
that already holds a Python interpreter. :func:`install` compiles ``launcher.c`` into
the FMU's ``binaries/linux64/<modelIdentifier>.so``, ships pythonfmu's wrapper beside
it as ``binaries/linux64/libpythonfmu-export.so``, and records in
``resources/python_runtime.txt`` which Python the FMU needs (see ``README.md``).
Without a C compiler the FMU keeps pythonfmu's plain binary.
"""
from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import platform
import shlex
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["install", "digest", "runtime_record", "find_compiler", "compile_launcher",
           "INNER_LIBRARY", "RECORD_FILE"]

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
SOURCES = ("launcher.c", "fmi2.h")
INNER_LIBRARY = "libpythonfmu-export.so"  # pythonfmu's wrapper, under its own name
RECORD_FILE = "python_runtime.txt"
PLATFORM_DIR = "binaries/linux64"
# modules the model imports from the build environment (pythonfmu is shipped in resources/)
MODULES = ("numpy",)


class LauncherError(RuntimeError):
    """The launcher could not be compiled."""


def digest() -> bytes:
    """Hash of what :func:`install` puts into the FMU: sources, recorded Python, compiler found."""
    h = hashlib.sha256()
    for name in SOURCES + ("__init__.py",):
        h.update((HERE / name).read_bytes())
    h.update(runtime_record("", "").encode())
    h.update(b"cc" if find_compiler() else b"no cc")
    return h.digest()


COMPILERS = ("cc", "gcc", "clang")


def find_compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` if set (``None`` if it is not found), else the first
    of ``cc``, ``gcc``, ``clang`` on the PATH."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        argv = shlex.split(cc)
        return argv if shutil.which(argv[0]) else None
    for name in COMPILERS:
        path = shutil.which(name)
        if path:
            return [path]
    return None


def compile_launcher(cc: list[str], out: Path) -> None:
    """Compile ``launcher.c`` into the shared library ``out``; raise :class:`LauncherError`."""
    cmd = [*cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-pthread", "-Wall",
           "-I", str(HERE), "-o", str(out), str(HERE / "launcher.c"), "-ldl"]
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise LauncherError(f"{shlex.join(cmd)} failed: {e}") from None
    if run.returncode != 0:
        first = (run.stderr.strip().splitlines() or ["no output"])[0]
        raise LauncherError(f"{shlex.join(cc)} failed on launcher.c (exit {run.returncode}): {first}")


def _libpython() -> str:
    """The shared libpython of the running interpreter, resolved; '' if there is none.

    The versioned name (``libpython3.11.so.1.0``) comes first: runtime-only installs keep
    only that one. Distributions whose ``python3`` is linked statically (Debian, Ubuntu)
    may still ship the same build as a shared library in the multiarch folder.
    """
    var = sysconfig.get_config_var
    stem = f"libpython{var('LDVERSION') or sysconfig.get_python_version()}"
    names = [n for n in (var("INSTSONAME"), var("LDLIBRARY")) if n and ".so" in n]
    names += [f"{stem}.so.1.0", f"{stem}.so"]
    libdir = Path(var("LIBDIR") or sys.base_prefix + "/lib")
    folders = [libdir]
    if var("MULTIARCH"):
        folders += [libdir / var("MULTIARCH"), Path("/usr/lib") / var("MULTIARCH")]
    for folder in folders:
        for name in names:
            if (folder / name).is_file():
                return str((folder / name).resolve())
    return ""


def _module_path() -> list[str]:
    """Folders to put on the interpreter's path: the modules' own, then site-packages."""
    entries = []
    for module in MODULES:
        spec = importlib.util.find_spec(module)
        if spec and spec.submodule_search_locations:
            entries.append(str(Path(list(spec.submodule_search_locations)[0]).parent))
    entries += site.getsitepackages()
    seen, out = set(), []
    for e in entries:
        e = str(Path(e).resolve())
        if e not in seen and Path(e).is_dir():
            seen.add(e)
            out.append(e)
    return out


def runtime_record(model_identifier: str, guid: str) -> str:
    """``resources/python_runtime.txt``: the Python that the launcher starts in a host without one.

    One ``key=value`` per line (``path`` repeats), read by ``launcher.c``.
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
        f"stdlib={sysconfig.get_paths()['stdlib']}",
        *(f"path={p}" for p in _module_path()),
        f"built_with={sys.executable}",
    ]
    return "\n".join(lines) + "\n"


def _guid(entries: dict) -> str:
    md = entries.get("modelDescription.xml")
    return ET.fromstring(md).get("guid", "") if md else ""


def install(entries: dict, model_identifier: str) -> str | None:
    """Put the launcher into the FMU about to be written (``entries``: zip path -> bytes).

    Records the Python in ``resources/python_runtime.txt``, moves pythonfmu's Linux
    binary to ``binaries/linux64/libpythonfmu-export.so`` and puts the compiled launcher
    in its place. When that cannot be done (no C compiler, not Linux x86-64, compile
    error), the FMU keeps pythonfmu's binary; the reason is logged as one warning line
    and returned. Returns ``None`` when the launcher was installed.
    """
    binary = f"{PLATFORM_DIR}/{model_identifier}.so"
    entries[f"resources/{RECORD_FILE}"] = runtime_record(model_identifier, _guid(entries)).encode()
    if not _libpython():
        log.warning("%s has no shared libpython: the FMU will load only in Python hosts (fmpy, libcosimpy)",
                    sys.executable)
    if binary not in entries:
        return _fallback(f"the FMU has no {binary}")
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        return _fallback(f"the launcher is built for Linux x86-64 only, not {sys.platform} {platform.machine()}")
    cc = find_compiler()
    if cc is None:
        cc_env = os.environ.get("CC", "").strip()
        return _fallback(f"CC={cc_env} is not found" if cc_env
                         else f"no C compiler found on the PATH ({', '.join(COMPILERS)}; or set $CC)")
    with tempfile.TemporaryDirectory(prefix="fmu_launcher_") as tmp:
        out = Path(tmp) / f"{model_identifier}.so"
        try:
            compile_launcher(cc, out)
        except LauncherError as e:
            return _fallback(str(e))
        launcher = out.read_bytes()
    entries[f"{PLATFORM_DIR}/{INNER_LIBRARY}"] = entries[binary]
    entries[binary] = launcher
    return None


def _fallback(reason: str) -> str:
    message = (f"{reason}: the FMU keeps pythonfmu's plain binary, which loads only in Python hosts "
               f"(fmpy, libcosimpy), not in C hosts")
    log.warning(message)
    return message
