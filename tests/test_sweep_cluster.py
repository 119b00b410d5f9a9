"""A sweep on a dask cluster that changes under it (issue 23): one version, waiting for workers, faults in one line.

Each test starts its own scheduler and workers as processes on loopback (``dask scheduler``,
``dask worker``), as a user does on a cluster, and runs ``cosim sweep --scheduler``:

- a worker whose copy of the project differs in one source line is refused, named in one line,
  and the sweep completes on the matching worker;
- a killed worker group, with a new group joining 2 s later: the sweep completes, nothing cancelled;
- no worker: one line, then exit 1 after ``--worker-timeout``; a worker joining within it: completes;
- a killed scheduler: one line, exit 1, no traceback.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from test_sweep import ROOT, SMOKE, SMOKE_RUNS, cosim, rows, start, wait_for_rows
from test_sweep_data import client_folder

pytest.importorskip("distributed")

PACKAGES = ("fmu_kit", "plant_fmu", "controller", "controller_fmu", "cosim")


def spawn(*args, env=None):
    """A dask command (scheduler, worker) in a session of its own: killed as one group."""
    return subprocess.Popen([sys.executable, "-m", *args], cwd="/", env={**os.environ, **(env or {})},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


@pytest.fixture
def scheduler(tmp_path):
    """A ``dask scheduler`` on loopback: (address, process)."""
    info = tmp_path / "scheduler.json"
    proc = spawn("distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                 "--scheduler-file", str(info))
    end = time.monotonic() + 60
    while not info.exists() or not info.read_text():
        assert proc.poll() is None and time.monotonic() < end, "the scheduler did not start"
        time.sleep(0.05)
    time.sleep(0.1)
    yield json.loads(info.read_text())["address"], proc
    stop(proc)


def worker(address, *args, code=ROOT, cache=None):
    """``dask worker ADDRESS`` running the project at ``code`` (its own FMU cache if ``cache``); one
    worker is the process itself (no nanny), a group (``--nworkers``) has its nannies."""
    env = {"PYTHONPATH": str(code), **({"CABLE_COSIM_CACHE": str(cache)} if cache else {})}
    alone = () if "--nworkers" in args else ("--no-nanny",)
    return spawn("distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard", *alone, *args, env=env)


def workers_of(address, n, timeout=60):
    """Wait for ``n`` workers: their address -> pid."""
    import distributed

    with distributed.Client(address, timeout="30s") as client:
        client.wait_for_workers(n, timeout=timeout)
        return client.run(os.getpid)


def sweep(spec, out, address, *args):
    return cosim("sweep", spec, "--out", out, "--scheduler", address, "--no-progress", "--no-figures", *args)


def test_a_worker_of_other_sources_is_refused_and_the_sweep_completes_on_the_others(tmp_path, scheduler):
    address, _ = scheduler
    other = tmp_path / "other"  # a second installation: the project with one line changed
    for name in PACKAGES:
        shutil.copytree(ROOT / name, other / name, ignore=shutil.ignore_patterns("__pycache__"))
    smc = other / "controller" / "smc.py"
    smc.write_text(smc.read_text().replace("\n", "  # patched\n", 1))
    spec = client_folder(tmp_path / "client")
    good, bad = worker(address), worker(address, code=other)
    try:
        pids = workers_of(address, 2)
        bad_address = next(a for a, pid in pids.items() if pid == bad.pid)
        r = sweep(spec, tmp_path / "out", address)
        stop(good)
        alone = sweep(spec, tmp_path / "alone", address, "--worker-timeout", "0.5")  # no worker of ours is left
    finally:
        stop(good), stop(bad)
    assert r.returncode == 0, r.stderr
    got = rows(tmp_path / "out")
    assert len(got) == 3 and {x["status"] for x in got} == {"ok"}
    assert {x["worker"].split(":")[1] for x in got} == {str(good.pid)}
    ours = {x["worker_fingerprint"] for x in got}
    assert len(ours) == 1 and len(next(iter(ours))) == 64
    refused = [line for line in r.stderr.splitlines() if "refused" in line]
    assert len(refused) == 1, r.stderr
    assert f"refused the worker {bad_address} (cable-cosim" in refused[0]
    assert f"ours cable-cosim" in refused[0] and f"sources {next(iter(ours))[:12]}" in refused[0]
    assert refused[0].count("sources ") == 2 and len(set(refused[0].split("sources ")[1:])) == 2
    why = refused[0].split(f"refused the worker {bad_address} (", 1)[1].split("); its runs")[0]
    assert alone.returncode == 1 and alone.stderr.splitlines()[-1] == (
        f"cosim sweep: no worker of this version joined {address} in 0.5 s: refused {bad_address} ({why}); "
        "3 runs left, run the same command to finish")


@pytest.mark.parametrize("args, expected", [
    (["--worker-timeout", "0", "--scheduler", "tcp://127.0.0.1:1"], "--worker-timeout must be finite and > 0 [s], got 0.0"),
    (["--worker-timeout", "5"], "--worker-timeout is for --scheduler: the local pool starts its own workers")])
def test_a_bad_worker_timeout_is_one_line_and_exit_2(tmp_path, args, expected):
    r = cosim("sweep", client_folder(tmp_path / "client"), "--out", tmp_path / "out", *args)
    assert r.returncode == 2 and r.stderr == f"cosim sweep: error: {expected}\n" and not (tmp_path / "out").exists()


def test_a_killed_worker_group_and_a_new_one_2_s_later_finish_the_sweep(tmp_path, scheduler, monkeypatch):
    address, _ = scheduler
    monkeypatch.setenv("PYTHONFAULTHANDLER", "1")  # should the sweep hang, SIGABRT shows where (below)
    out = tmp_path / "out"
    first = worker(address, "--nworkers", "2", cache=tmp_path / "cache1")
    second = None
    try:
        workers_of(address, 2)
        proc = start("sweep", SMOKE, "--out", out, "--scheduler", address, "--no-progress", "--no-figures")
        wait_for_rows(out, 1, proc, timeout=120)
        stop(first)  # the whole group, nannies and workers, at once
        time.sleep(2)
        second = worker(address, "--nworkers", "2", cache=tmp_path / "cache2")
        try:
            _, err = proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:  # seen once in CI (2026-12-22), not reproduced: keep the threads' stacks
            proc.send_signal(signal.SIGABRT)
            _, err = proc.communicate(timeout=60)
            pytest.fail("the sweep hung after its worker group was replaced; its threads:\n" + err[-8000:])
    finally:
        stop(first)
        if second is not None:
            stop(second)
    assert proc.returncode == 0, err
    got = rows(out)
    assert len({x["run_id"] for x in got}) == len(got) == SMOKE_RUNS
    assert {x["status"] for x in got} == {"ok"}
    assert "lost" not in err and "cancel" not in err.lower() and "Traceback" not in err
    assert list((tmp_path / "cache2").glob("CableFmu-*.fmu"))  # the FMU reached the new group, by name


def test_no_worker_waits_for_the_timeout_and_one_that_joins_in_time_runs_the_sweep(tmp_path, scheduler):
    address, _ = scheduler
    spec = client_folder(tmp_path / "client")
    out = tmp_path / "out"
    r = sweep(spec, out, address, "--worker-timeout", "1")
    assert r.returncode == 1
    assert r.stderr.splitlines()[1:] == [f"cosim sweep: waiting for workers on {address}",
                                         f"cosim sweep: no worker joined {address} in 1 s; 3 runs left, "
                                         "run the same command to finish"]
    assert rows(out) == []
    proc = start("sweep", spec, "--out", out, "--scheduler", address, "--no-progress", "--no-figures")
    assert "runs, on dask scheduler" in proc.stderr.readline()
    assert proc.stderr.readline() == f"cosim sweep: waiting for workers on {address}\n"
    late = worker(address)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        stop(late)
    assert proc.returncode == 0, err
    assert len(rows(out)) == 3 and {x["status"] for x in rows(out)} == {"ok"}


def test_a_lost_scheduler_is_one_line_and_exit_1(tmp_path, scheduler):
    address, sched = scheduler
    out = tmp_path / "out"
    w = worker(address)
    try:
        workers_of(address, 1)
        proc = start("sweep", SMOKE, "--out", out, "--scheduler", address, "--no-progress", "--no-figures")
        wait_for_rows(out, 1, proc, timeout=120)
        stop(sched)
        _, err = proc.communicate(timeout=120)
    finally:
        stop(w)
    assert proc.returncode == 1, err
    left = SMOKE_RUNS - len(rows(out))
    assert left > 0
    assert err.splitlines()[1:] == [f"cosim sweep: lost the scheduler {address}; {left} runs left, "
                                    "run the same command to finish"], err


def test_a_finished_batch_whose_rows_cannot_be_fetched_is_sent_again_not_waited_for():
    """A batch that finished on a worker which then died: its result is recomputed by the scheduler
    on the workers the batch was restricted to, all gone, so fetching it would wait forever (the
    hang seen once in CI). The fetch is bounded; the batch goes back to the queue, the future is
    cancelled."""
    from collections import deque

    from cosim.study import cluster

    class Lost:
        status = "finished"
        cancelled = False

        def result(self, timeout=None):
            assert timeout is not None, "an unbounded wait for a result whose worker is gone"
            raise TimeoutError

        def cancel(self):
            self.cancelled = True

    pool = object.__new__(cluster.DaskPool)
    f, queue, batch = Lost(), deque(["later"]), ("a", "b")
    assert list(pool._outcomes(f, batch, queue, deque(), ("0.1.0", "x"))) == []
    assert list(queue) == ["a", "b", "later"] and f.cancelled
