"""Instances of the self-contained FMUs stepped from several threads of one C host without Python (issue 20).

libcosim steps FMUs from a thread pool, and parallel masters call one FMU from several
threads. tests/c_host/threads.c steps each of its instances from the thread that owns it
(set every input, step, get every output) and prints a hash of every output it got, so equal
hashes mean bit-identical trajectories. Checked here: 4 plant instances on 2 threads against
the same 4 stepped by one thread, on the launcher's C fast path and on the model's Python path,
also instantiated by both threads at the same instant; the controller FMU (all Python) likewise;
and the plant and the controller FMU instantiated at the same instant on two threads, the first
instantiation of a host without Python, which starts Python (fmu_kit/launcher/lock.c).
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_hosts import BARE_ENV
from fmu_kit import launcher
from test_two_fmus import fmus  # noqa: F401 (fixture)

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the self-contained FMUs and the C host are built on Linux with a C compiler")

SOURCE = Path(__file__).parent / "c_host" / "threads.c"
STEPS = {"fast": 2000, "python": 200}
TRIALS = 4  # concurrent instantiation: a race is not hit every time (8 crashes in 10 runs before the fix)


@pytest.fixture(scope="module")
def threads_host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("threads_host") / "threads"
    subprocess.run([*launcher.find_compiler(), "-O2", "-Wall", "-pthread", "-o", str(exe), str(SOURCE), "-ldl"],
                   check=True, capture_output=True, text=True)
    return exe


def hashes(host: Path, fmu_args: list[str], *scenario: str) -> dict[int, str]:
    """Instance -> hash of its trajectory, from a run in a bare environment; fails on a crash, a hang
    (timeout) or a call that was not fmi2OK."""
    try:
        run = subprocess.run([str(host), *fmu_args, *scenario], env=BARE_ENV, capture_output=True, text=True,
                             timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{' '.join(scenario)}: the host hung (no exit in 120 s)")
    assert run.returncode == 0, (run.returncode, run.stdout[-2000:], run.stderr[-2000:])
    found = {int(m[1]): m[3] for m in re.finditer(r"^instance (\d+) steps (\d+) hash (\w+) bad 0$", run.stdout, re.M)}
    assert found, run.stdout[-2000:]
    return found


def plant_args(fmus, mode: str) -> list[str]:
    """The plant's host arguments; the Python path also gets ``k``, a parameter the fast path does not serve."""
    a = fmus["plant"].args()
    if mode == "python":
        a[4] += f",{_vr(fmus['plant'], 'k')}"
    return a


def _vr(f, name: str) -> int:
    return next(v.valueReference for v in f.md.modelVariables if v.name == name)


@pytest.mark.parametrize("mode", ["fast", "python"])
def test_plant_instances_on_two_threads_match_one_thread(threads_host, fmus, mode):
    args = plant_args(fmus, mode)
    steps = str(STEPS[mode])
    one = hashes(threads_host, args, "run", "4", "1", steps, mode)
    assert len(set(one.values())) == 4  # four different trajectories
    assert hashes(threads_host, args, "run", "4", "2", steps, mode) == one
    assert hashes(threads_host, args, "run", "4", "2", steps, mode, "concurrent") == one


def test_controller_instances_on_two_threads_match_one_thread(threads_host, fmus):
    args = fmus["controller"].args()
    args[4] += f",{_vr(fmus['controller'], 'sigma')}"
    one = hashes(threads_host, args, "run", "4", "1", "300", "fast")
    assert len(set(one.values())) == 4
    assert hashes(threads_host, args, "run", "4", "2", "300", "fast") == one
    assert hashes(threads_host, args, "run", "4", "2", "300", "fast", "concurrent") == one


def test_plant_and_controller_instantiated_at_the_same_instant(threads_host, fmus):
    """Each FMU carries its own launcher: before lock.c, both could start a Python, and one model
    could take the other launcher's share function (a segfault in 8 runs of 10)."""
    pair = [*fmus["plant"].args(), "pair", *fmus["controller"].args(), "300"]
    sequential = hashes(threads_host, pair)
    for _ in range(TRIALS):
        assert hashes(threads_host, [*pair, "concurrent"]) == sequential
