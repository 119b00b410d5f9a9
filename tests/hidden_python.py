"""A machine without Python, simulated: a mount namespace (``unshare -m``) hiding every Python
installation of this machine, for the C host and other programs that must run without one.

Shared by tests/test_self_contained.py, tests/test_controller_fmu.py, tests/test_two_fmus.py and
tests/test_build_matrix.py.
"""
from __future__ import annotations

import functools
import glob
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from fmu_hosts import BARE_ENV


def _interpreters() -> list[str]:
    """Every Python interpreter on the PATH, the C host's and the tests' (and the one running them)."""
    found = {sys.executable}
    for folder in BARE_ENV["PATH"].split(":") + os.environ.get("PATH", "").split(":"):
        if folder and Path(folder).is_dir():
            found |= {str(p) for p in Path(folder).iterdir() if re.fullmatch(r"python[0-9.]*", p.name)}
    return sorted(found)


PROBE = ("import sys, sysconfig, site; print(sys.prefix); print(sys.base_prefix); "
         "print('\\n'.join(sysconfig.get_paths()[k] for k in ('stdlib', 'platstdlib', 'purelib', 'platlib'))); "
         "print('\\n'.join(site.getsitepackages())); print(sysconfig.get_config_var('LIBDIR') or '')")
SYSTEM_DIRS = {"/", "/usr", "/usr/local", "/usr/lib", "/usr/lib64", "/lib", "/lib64", "/usr/local/lib",
               "/usr/lib/x86_64-linux-gnu", "/lib/x86_64-linux-gnu"}


@functools.lru_cache(maxsize=1)  # probing every interpreter takes seconds; the machine does not change
def python_installations() -> tuple[list[str], list[str]]:
    """Folders and libpython files of every Python on this machine: what the namespace hides.

    Folders: each interpreter's prefixes, standard library and site-packages (not system
    folders such as /usr, whose Python parts are listed instead), any virtual environment,
    Debian's python3* library folders. Files: every libpython in those interpreters'
    LIBDIR, in ``ldconfig -p`` and in the system library folders.
    """
    folders, libdirs = set(), set()
    for exe in _interpreters():
        try:
            out = subprocess.run([exe, "-c", PROBE], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if out.returncode != 0:
            continue
        *paths, libdir = out.stdout.splitlines()
        folders |= {p for p in paths if p}
        libdirs.add(libdir)
    folders |= {sys.prefix, sys.base_prefix, os.environ.get("VIRTUAL_ENV", "")}
    folders |= set(glob.glob("/usr/lib/python3*") + glob.glob("/usr/local/lib/python3*"))
    folders = {str(Path(f).resolve()) for f in folders if f and Path(f).is_dir()} - SYSTEM_DIRS
    # the outermost folders only: a mount over a folder hides what is below it
    folders = {f for f in folders if not any(f != g and f.startswith(g + "/") for g in folders)}
    files = set()
    ldconfig = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    files |= set(re.findall(r"=> (\S*libpython\S*)", ldconfig))
    for folder in libdirs | {"/usr/lib", "/usr/local/lib", "/usr/lib/x86_64-linux-gnu", "/lib/x86_64-linux-gnu"}:
        files |= set(glob.glob(f"{folder}/libpython*"))
    files = {str(Path(f).resolve()) for f in files if Path(f).exists()}
    files = {f for f in files if not any(f.startswith(g + "/") for g in folders)}
    return sorted(folders), sorted(files)


def _namespace_error() -> str | None:
    if os.geteuid() != 0:
        return "hiding Python needs root (a mount namespace with tmpfs mounts)"
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is not installed"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs none /mnt"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"mount namespaces are not allowed here: {probe.stderr.strip()}"
    return None


def run_without_python(argv: list[str], hide=(), timeout: float = 300) -> tuple[subprocess.CompletedProcess, list]:
    """``argv`` run with only PATH in its environment, in a mount namespace where every Python of this
    machine (:func:`python_installations`) and the folders ``hide`` (e.g. the venvs a test made) are hidden.

    Returns the run and, as a sanity check, ``(interpreter, exit status)`` of each interpreter of this
    machine trying to import encodings there first (none must succeed).
    """
    folders, files = python_installations()
    assert folders and files  # this machine has Python: the run hides something
    folders = sorted(set(folders) | {str(Path(f).resolve()) for f in hide})
    interpreters = _interpreters()
    script = ["set -e"]
    script += [f"mount --bind /dev/null '{f}'" for f in files]
    script += [f"mount -t tmpfs none '{d}'" for d in folders]
    script += ["set +e"]
    script += [f"'{exe}' -c 'import encodings' >/dev/null 2>&1; echo \"encodings {exe} $?\"" for exe in interpreters]
    script += ["python3 -c 'import encodings' >/dev/null 2>&1; echo \"encodings python3 $?\""]
    script += [f"exec env -i PATH='{BARE_ENV['PATH']}' " + " ".join(f"'{a}'" for a in argv)]
    run = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", "\n".join(script)],
                         capture_output=True, text=True, timeout=timeout)
    sanity = re.findall(r"^encodings (\S+) (\d+)$", run.stdout, re.M)
    assert len(sanity) == len(interpreters) + 1, run.stdout[-2000:] + run.stderr[-2000:]
    return run, sanity
