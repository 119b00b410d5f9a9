"""Ctrl-C and SIGTERM: `cosim run`, `sweep` and `validate` exit 130/143 and publish nothing.

Each run is a subprocess driven by a small driver (``DRIVER``) that runs `cosim` as the
console script does, and marks or causes the moment of the signal: in the loop (the test
sends the signal when the loop is under way), inside the FMU's own Python code (where
pythonfmu swallows the ``KeyboardInterrupt``), in the open-loop companion run, and while
the figures are written.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COSIM = [sys.executable, "-m", "cosim.cli"]
BACKENDS = ("fmpy", "libcosim", "inprocess")
SIGNALS = ("SIGINT", "SIGTERM")
# long enough that the loop is still running when the test's signal arrives (a few seconds each)
LONG_STOP = {"fmpy": "300", "libcosim": "20", "inprocess": "600"}

DRIVER = r'''
"""Run `cosim ARGS...` and send SIG to this process at PHASE (or touch MARKER and let the test send it)."""
import os, signal, sys
from pathlib import Path

phase, sig, marker, argv = sys.argv[1], getattr(signal, sys.argv[2]), Path(sys.argv[3]), sys.argv[4:]
phase, _, nth = phase.partition(":")


def fire():
    marker.touch()
    if phase != "loop":  # in the loop, the test sends the signal once it sees the marker
        os.kill(os.getpid(), sig)


import cosim.loop.runner

made = []
make_backend = cosim.loop.runner.make_backend


class Probe:
    """A backend that fires at its 100th step: the main run's in phase "loop", the companion's in "companion"."""

    def __init__(self, backend):
        self.backend, self.index = backend, len(made)

    def __getattr__(self, name):
        return getattr(self.backend, name)

    def step(self, n, t, h, u, d):
        if n == 100 and phase == ("companion" if self.index == 1 else "loop"):
            fire()
        return self.backend.step(n, t, h, u, d)


def probe(*args, **kwargs):
    made.append(Probe(make_backend(*args, **kwargs)))
    return made[-1]


cosim.loop.runner.make_backend = probe
if phase == "figures":  # the second figure: fig2 is in the staging folder, the others are being drawn
    import matplotlib.figure

    savefig, saved = matplotlib.figure.Figure.savefig, []

    def counting(self, *args, **kwargs):
        saved.append(1)
        if len(saved) == 2:
            fire()
        return savefig(self, *args, **kwargs)

    matplotlib.figure.Figure.savefig = counting
if phase == "fmu":  # the nth call of a function of the FMU's own Python (in its extracted resources/ folder)
    calls = []

    def hook(frame, event, arg):
        path = Path(frame.f_code.co_filename)
        if event == "call" and path.parent.name == "resources" and not path.is_relative_to(sys.base_prefix):
            calls.append(1)
            if len(calls) == int(nth):
                sys.setprofile(None)
                fire()

    sys.setprofile(hook)
from cosim.cli import main

sys.exit(main(argv))
'''


@pytest.fixture(scope="module")
def fmu():
    """The cached FMU, built once here, so that no run below builds it."""
    from cosim.fmu_cache import ensure_fmu

    return ensure_fmu(3)


@pytest.fixture(scope="module")
def driver(tmp_path_factory, fmu):
    path = tmp_path_factory.mktemp("driver") / "driver.py"
    path.write_text(DRIVER)
    return path


def start(driver, phase, sig, tmp_path, *args):
    marker = tmp_path / "marker"
    proc = subprocess.Popen([sys.executable, str(driver), phase, sig, str(marker), *map(str, args)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, marker


def wait_until(ready, proc, timeout=120.0) -> None:
    """Poll until ``ready()`` (the command reached the point to interrupt); ``proc`` must still run."""
    end = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "the command did not get there"
        time.sleep(0.005)


def assert_interrupted(proc, sig, tmp_path, out):
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, sig), err
    assert "Traceback" not in err
    # nothing published, nothing complete-looking anywhere, no staging folder, and neither --out nor
    # the folders above it that the run would have made are left (empty)
    assert not list(tmp_path.rglob("metrics.json"))
    assert not list(tmp_path.rglob(f".{out.name}*"))
    assert not (tmp_path / out.relative_to(tmp_path).parts[0]).exists()
    last = err.strip().splitlines()[-1]
    assert f"interrupted ({sig})" in last and "nothing was written" in last and str(out) in last, err
    return err


@pytest.mark.parametrize("sig", SIGNALS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_signal_in_the_loop_exits_130_or_143_and_publishes_nothing(driver, tmp_path, backend, sig):
    out = tmp_path / "runs" / "out"
    proc, marker = start(driver, "loop", sig, tmp_path, "run", "--backend", backend, "--stop", LONG_STOP[backend],
                         "--no-figures", "--out", out)
    wait_until(marker.exists, proc)
    proc.send_signal(getattr(signal, sig))
    assert_interrupted(proc, sig, tmp_path, out)


@pytest.mark.parametrize("sig", SIGNALS)
@pytest.mark.parametrize("nth", [100, 1000])
def test_an_interrupt_the_fmu_swallows_is_still_an_interrupt(driver, tmp_path, nth, sig):
    # the KeyboardInterrupt is raised inside the FMU's Python code, where pythonfmu catches it: at its
    # 100th function call (while it is instantiated) or its 1000th (later: in the loop, or its first step)
    out = tmp_path / "runs" / "out"
    proc, marker = start(driver, f"fmu:{nth}", sig, tmp_path, "run", "--backend", "fmpy", "--stop", "5", "--no-figures",
                         "--no-companion", "--out", out)
    proc.wait(timeout=120)
    if not marker.exists():
        pytest.skip("the FMU ran no Python code of its own: nothing in it can swallow an interrupt")
    assert_interrupted(proc, sig, tmp_path, out)


@pytest.mark.parametrize("backend, phase, sig", [
    *[(b, "companion", s) for b in BACKENDS for s in SIGNALS],
    # the backend is closed before the figures are drawn: each backend and each signal once
    ("fmpy", "figures", "SIGTERM"), ("libcosim", "figures", "SIGINT"), ("inprocess", "figures", "SIGINT"),
    ("inprocess", "figures", "SIGTERM")])
def test_a_signal_in_the_companion_run_or_the_figures_publishes_nothing(driver, tmp_path, backend, phase, sig):
    out = tmp_path / "a" / "b" / "out"  # a and b are made (beside the staging folder) only for the figures
    proc, marker = start(driver, phase, sig, tmp_path, "run", "--backend", backend, "--stop", "0.5", "--out", out,
                         *(["--no-figures"] if phase == "companion" else []))
    assert_interrupted(proc, sig, tmp_path, out)
    assert marker.exists()


def test_an_interrupted_force_run_leaves_the_earlier_run_as_it_was(driver, tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([*COSIM, "run", "--backend", "inprocess", "--stop", "0.5", "--no-figures", "--out", out],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc, _ = start(driver, "companion", "SIGINT", tmp_path, "run", "--backend", "inprocess", "--stop", "0.4",
                    "--force", "--no-figures", "--out", out)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert f"nothing was written; {out} is as it was" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not list(tmp_path.glob(".out*"))


# -- cosim sweep and cosim validate ---------------------------------------------------------
@pytest.mark.parametrize("sig", SIGNALS)
def test_an_interrupted_sweep_exits_130_or_143_and_keeps_its_rows(tmp_path, sig):
    import csv

    import tomli_w

    spec = tmp_path / "spec.toml"
    spec.write_text(tomli_w.dumps({
        "sweep": {"name": "t", "base": str(ROOT / "scenarios" / "paper.toml")},
        "set": {"simulation.backend": "inprocess", "simulation.stop": 3.0},
        "grid": [{"key": "plant.m_c", "values": [0.08 + 0.001 * i for i in range(40)]}]}))
    out = tmp_path / "out"
    proc = subprocess.Popen([*COSIM, "sweep", spec, "--out", out, "--workers", "1", "--no-progress"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    summary = out / "summary.csv"
    wait_until(lambda: summary.exists() and summary.read_bytes().count(b"\n") >= 2, proc)  # a run is recorded
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, sig), err
    assert f"interrupted ({sig})" in err and "run the same command to finish" in err
    with open(summary, newline="") as f:
        ids = [row["run_id"] for row in csv.DictReader(f)]
    assert 1 <= len(ids) < 40 and len(set(ids)) == len(ids)


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid``, from /proc."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    out, frontier = [], [pid]
    while frontier:
        frontier = [p for p, pp in parents.items() if pp in frontier]
        out += frontier
    return out


@pytest.mark.parametrize("sig", SIGNALS)
def test_an_interrupted_validate_exits_130_or_143_and_writes_no_report(tmp_path, fmu, sig):
    report = tmp_path / "report.json"
    proc = subprocess.Popen([*COSIM, "validate", fmu, "--report", report, "--jobs", "1"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until(lambda: _descendants(proc.pid), proc)  # the first dynamic check's child process is running
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + getattr(signal, sig), err
    assert f"interrupted ({sig})" in err and "Traceback" not in err
    assert "compliant" not in out  # no verdict
    assert not report.exists() and not list(tmp_path.glob(".report*"))
