"""Issue 21, interrupts at the edges: while `cosim` imports, inside the API's `cosim.run(out=...)`, and
while the FMU's launcher compiles. Each leaves one line (or the signal's own exit) and nothing behind.

Each case runs a child process that marks or causes the moment of the signal: an import hook
that signals the child when a module is first imported, a step of writing the run folder that
signals it, or the test itself once the C compiler has made its first temporary file.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

QUICK = ["--backend", "inprocess", "--stop", "0.3", "--no-figures", "--no-companion"]

# `cosim ARGS...` as the console script runs it, signalling itself with SIG as MODULE is first imported
IMPORT_DRIVER = r'''
import importlib.abc, os, signal, sys

sig, module, argv = getattr(signal, sys.argv[1]), sys.argv[2], sys.argv[3:]


class Hook(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == module:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), sig)
        return None


sys.meta_path.insert(0, Hook())
from cosim.cli import main

sys.exit(main(argv))
'''

# cosim.run(out=OUT) (or Run.save(OUT)) in a plain Python process, SIGTERM sent to it at WHERE
API_DRIVER = r'''
import os, signal, sys

import cosim
import cosim.output.figures
import cosim.output.run_folder

where, out = sys.argv[1], sys.argv[2]


def signalled(f):
    def call(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        return f(*args, **kwargs)
    return call


if where == "csv":
    cosim.output.run_folder.write_csv = signalled(cosim.output.run_folder.write_csv)
elif where == "publish":
    cosim.output.run_folder.RunWriter.publish = signalled(cosim.output.run_folder.RunWriter.publish)
elif where == "figures":
    cosim.output.figures.save = signalled(cosim.output.figures.save)
if where == "save":
    run = cosim.run(backend="inprocess", stop=0.3, companion=False)
    cosim.output.figures.save = signalled(cosim.output.figures.save)
    run.save(out)
else:
    cosim.run(backend="inprocess", stop=0.3, out=out)
print("not stopped")
'''


@pytest.mark.parametrize("sig, module", [
    ("SIGINT", "numpy"),
    ("SIGTERM", "numpy"),
    ("SIGINT", "cosim.loop.backends"),
    ("SIGTERM", "cosim.scenario.budget"),
    ("SIGTERM", "cosim.commands.export"),
])
def test_a_signal_while_cosim_imports_is_one_line(tmp_path, sig, module):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", IMPORT_DRIVER, sig, module, "run", *QUICK, "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 128 + getattr(signal, sig), (r.returncode, r.stderr)
    assert r.stderr.strip().splitlines() == [f"cosim run: interrupted ({sig}); nothing was written"], r.stderr
    assert r.stdout == "" and not out.exists()


@pytest.mark.parametrize("where", ["csv", "figures", "publish", "save"])
def test_sigterm_inside_the_api_leaves_no_staging_folder(tmp_path, where):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", API_DRIVER, where, str(out)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == -signal.SIGTERM, (r.returncode, r.stdout, r.stderr)  # ended by the signal, as it was sent
    assert "not stopped" not in r.stdout and "Traceback" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "a staging folder or a run folder was left"


def _compiler_files(tmp: Path) -> list[str]:
    """gcc's temporary files (ccXXXXXX.s, .o, ...) anywhere below ``tmp`` (folders may vanish meanwhile)."""
    return [name for _, _, files in os.walk(tmp) for name in files if name.startswith("cc")]


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_an_interrupted_fmu_build_leaves_no_temporary_files_and_no_empty_out(tmp_path, sig):
    from fmu_kit.launcher import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler: the launcher is not compiled")
    tmp, out = tmp_path / "tmp", tmp_path / "bb"
    tmp.mkdir()
    # from the source tree (cwd), which carries no prebuilt launcher: the build compiles it (an installed
    # wheel's package would not, and there would be no compiler to interrupt)
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "build", "--out", str(out)], cwd=ROOT,
                            env={**os.environ, "TMPDIR": str(tmp)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not _compiler_files(tmp):  # the compiler is at work
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < end, "the compiler never started"
            time.sleep(0.005)
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, sig), stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    time.sleep(0.5)  # what a compiler left running would still write
    assert sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*")) == []
    assert not out.exists()
    shutil.rmtree(tmp)
