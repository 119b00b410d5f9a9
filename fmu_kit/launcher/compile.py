"""Compiling the launcher: once when the package is built (``setup.py``), else when an FMU is built.

The launcher links no Python (every C-API call goes through ``dlsym``), but ``runtime.c``
takes the layout of ``PyConfig`` from the build Python's headers, so one binary serves one
Python minor version. ``pip wheel .`` and ``pip install .`` compile it into the package as
:data:`PREBUILT`, with :data:`PREBUILT_INFO` beside it (``python=3.11``, ``sources=<sha256>``);
:func:`launcher_binary` uses it when it fits the running Python and the sources beside it,
and otherwise compiles (a source checkout, an editable install). No compiler and no prebuilt
launcher is one line of :class:`LauncherError`.

Standard library only: ``setup.py`` loads this file by its path, before the package is installed.
"""
from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
C_SOURCES = ("log.c", "runtime.c", "record.c", "proxy.c", "states.c", "fastpath.c", "lock.c")
SOURCES = C_SOURCES + ("launcher.h", "log.h", "fmi2.h")
SONAME = "libcable-cosim-launcher.so.1"  # LAUNCHER_SONAME in launcher.h
PREBUILT = "cable-launcher.so"  # not importable (the hyphen): a data file of the package
PREBUILT_INFO = "cable-launcher.txt"
COMPILERS = ("cc", "gcc", "clang")


class LauncherError(RuntimeError):
    """The launcher could not be compiled, or there is none for this Python."""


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


def python_include_flags() -> list[str]:
    """``-I`` for the build Python's headers, which give runtime.c the layout of ``PyConfig``
    (it calls no Python function directly); empty if the headers are not installed."""
    include = sysconfig.get_config_var("INCLUDEPY") or sysconfig.get_paths()["include"]
    return ["-I", include] if (Path(include) / "Python.h").is_file() else []


def compile_launcher(cc: list[str], out: Path, src: Path = HERE) -> None:
    """Compile the launcher's C sources in ``src`` into the shared library ``out``; raise :class:`LauncherError`.

    ``-ffp-contract=off``: the fast path's step must round exactly as ``cable_core.step_into``
    (no fused multiply-add). Compiled in ``src`` with relative names, so that the binary does
    not depend on where the sources lie: the wheel's launcher and one compiled from a
    checkout are the same bytes (same compiler, same headers).
    """
    cmd = [*cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-pthread", "-Wall",
           "-Wl,-soname," + SONAME, "-I", ".", *python_include_flags(), "-o", str(Path(out).resolve()),
           *C_SOURCES, "-ldl"]
    # the compiler's temporary files go to a folder of our own, removed also when we are interrupted
    tmp = Path(tempfile.mkdtemp(prefix="cable-launcher-cc-"))
    try:
        returncode, stderr = _run_alone(cmd, {**os.environ, "TMPDIR": str(tmp)}, timeout=120, cwd=src)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise LauncherError(f"{shlex.join(cmd)} failed: {e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if returncode != 0:
        first = (stderr.strip().splitlines() or ["no output"])[0]
        raise LauncherError(f"{shlex.join(cc)} failed on the launcher (exit {returncode}): {first}")


def _run_alone(cmd: list[str], env: dict, timeout: float, cwd: Path) -> tuple[int, str]:
    """``(exit status, stderr)`` of ``cmd`` in a process group of its own, all of which is killed if we are
    interrupted or it times out (gcc's cc1, as and ld too: none goes on writing after we cleaned up)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd,
                            start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout)
    except BaseException:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:
            pass
        proc.wait()
        raise
    return proc.returncode, stderr


def sources_digest(src: Path = HERE) -> str:
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode() + b"\0" + (src / name).read_bytes())
    return h.hexdigest()


def _python() -> str:
    return f"{sys.version_info[0]}.{sys.version_info[1]}"


def supported() -> str | None:
    """Why this machine cannot build or run the launcher, or None."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        return f"the launcher is built for Linux x86-64 only, not {sys.platform} {platform.machine()}"
    if sys.implementation.name != "cpython":
        return f"the launcher starts CPython, not {sys.implementation.name}"
    return None


def build_prebuilt(dest: Path) -> str | None:
    """Compile the package's launcher into ``dest`` (``setup.py``); None when done, else why not."""
    why = supported()
    cc = find_compiler()
    if why is None and cc is None:
        why = f"no C compiler found on the PATH ({', '.join(COMPILERS)}; or set $CC)"
    if why is None and not python_include_flags():
        why = f"Python's headers (Python.h) are not in {sysconfig.get_config_var('INCLUDEPY')}"
    if why:
        return why
    dest.mkdir(parents=True, exist_ok=True)
    compile_launcher(cc, dest / PREBUILT)
    (dest / PREBUILT_INFO).write_text(f"python={_python()}\nsources={sources_digest()}\n")
    return None


def prebuilt(src: Path = HERE) -> Path | None:
    """The package's compiled launcher, if it is there and was built for this Python and these sources."""
    binary, info = src / PREBUILT, src / PREBUILT_INFO
    if not (binary.is_file() and info.is_file()):
        return None
    keys = dict(line.split("=", 1) for line in info.read_text().splitlines() if "=" in line)
    if keys.get("python") != _python() or keys.get("sources") != sources_digest(src):
        return None
    return binary


def provenance() -> bytes:
    """What :func:`launcher_binary` would give, for the FMU cache's key and the content GUID.

    The package's prebuilt launcher and one compiled now are the same: these sources for this
    Python minor version (:func:`prebuilt` checks both), so an FMU built from a wheel and one
    built from a checkout get the same key and GUID. What changes them is whether there is a
    launcher at all.
    """
    if prebuilt() is not None or (find_compiler() is not None and python_include_flags()):
        return f"launcher for python {_python()}".encode()
    return b"no launcher"


def launcher_binary(need_pyconfig: bool = True) -> bytes:
    """The launcher's bytes: the package's prebuilt one, else compiled now. ``need_pyconfig``:
    it must be able to start a bundled Python (compiled with Python's headers).
    Raises :class:`LauncherError` with one line."""
    why = supported()
    if why:
        raise LauncherError(why)
    binary = prebuilt()
    if binary:
        return binary.read_bytes()
    cc = find_compiler()
    if cc is None:
        cc_env = os.environ.get("CC", "").strip()
        raise LauncherError(f"CC={cc_env} is not found" if cc_env else
                            f"the package carries no launcher compiled for Python {_python()} (install it from "
                            f"its wheel, `pip wheel .`) and no C compiler was found ({', '.join(COMPILERS)}; "
                            f"or set $CC)")
    if need_pyconfig and not python_include_flags():
        raise LauncherError(f"the package carries no launcher compiled for Python {_python()} (install it from "
                            f"its wheel, `pip wheel .`) and Python's headers (Python.h) are not in "
                            f"{sysconfig.get_config_var('INCLUDEPY')}")
    with tempfile.TemporaryDirectory(prefix="fmu_launcher_") as tmp:
        out = Path(tmp) / "launcher.so"
        compile_launcher(cc, out)
        return out.read_bytes()
