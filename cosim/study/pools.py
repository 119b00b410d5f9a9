"""Running a sweep's runs: in a local process pool, or on a dask.distributed cluster (:mod:`cosim.study.cluster`).

Both pools take the same :class:`Task` objects and give back one :class:`Outcome` per
task as it finishes. A run that raises (diverges, a bad FMU, ...) comes back as a row
with ``status = "failed"`` and its error; a lost worker (killed process, broken pool,
lost cluster) or one that cannot do its part (an import error, no FMU, data that did not
travel: :class:`~cosim.errors.WorkerUnfit`) gives an outcome without a row, and that run
stays missing, to be run again by the next invocation. A task carries the text of every
file its run reads (:mod:`cosim.study.data`): workers read no file of the client's.
"""
from __future__ import annotations

import functools
import logging
import os
import socket
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, NamedTuple

from ..errors import WorkerUnfit

log = logging.getLogger("cosim.study")

MAX_POOL_RESTARTS = 3


class Task(NamedTuple):
    """What a worker needs for one run: the resolved scenario travels, not the spec file.

    A named tuple: a sweep of 50 000 runs holds as many, at about 100 bytes each (a dataclass
    instance with its ``__dict__`` takes four times that).
    """

    run_id: str
    scenario: Any
    metrics: tuple
    fmu_path: str | None = None
    files: tuple = ()         # (path, text) of every file the run reads: the worker reads none of the client's
    version: str = ""         # the client's cable-cosim version: a worker of another one loses the run
    sources: str = ""         # the fingerprint of the client's sources (cosim.study.sources): the same


@dataclass(frozen=True)
class Outcome:
    run_id: str
    row: dict | None          # None: the worker was lost, the run is still missing
    lost: str = ""


def one_line(e: BaseException, limit: int = 400) -> str:
    text = f"{type(e).__name__}: {e}".replace("\r", " ").replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run_one(task: Task, fmu_blob: tuple | None = None) -> dict:
    """Run one task in this worker process (its own FMU instance) and return its summary row.

    A run whose own computation fails (diverges, the FMU rejects it) is ``failed``; one this
    worker cannot do (an import error, no FMU, data that did not travel) is ``lost``: its
    outcome has no row (:func:`outcome`), and a resume runs it again.
    """
    begin = time.perf_counter()
    row = {"run_id": task.run_id, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        from ..loop.master import metrics
        from ..loop.runner import run_scenario
        from ..loop.signals import given_files
        from .sources import SHOWN, fingerprint

        row["worker_fingerprint"] = fingerprint()
        if task.version and task.version != _version():
            raise WorkerUnfit(f"this worker runs cable-cosim {_version()}, the client {task.version}")
        if task.sources and task.sources != fingerprint():
            raise WorkerUnfit(f"this worker's sources are {fingerprint()[:SHOWN]}, the client's {task.sources[:SHOWN]}")
        try:
            fmu = _fmu_for(task, fmu_blob)
        except Exception as e:
            raise WorkerUnfit(f"no FMU on this worker: {one_line(e)}") from None
        with warnings.catch_warnings(), given_files(task.files):
            warnings.simplefilter("ignore")  # overflow warnings of a diverging run: the error says it
            m = metrics(run_scenario(task.scenario, fmu_path=fmu))
        row.update(status="ok", error="")
        row.update({k: m.get(k) for k in task.metrics})
    except (ImportError, WorkerUnfit) as e:  # not the run's fault: another worker, or a resume, runs it
        row.update(status="lost", error=one_line(e))
    except Exception as e:  # recorded, and the sweep goes on
        row.update(status="failed", error=one_line(e))
    row["seconds"] = round(time.perf_counter() - begin, 6)
    return row


@functools.lru_cache(maxsize=1)
def _version() -> str:
    """This worker's cable-cosim version (read once per process)."""
    from fmu_kit.build import package_version

    return package_version()


def outcome(run_id: str, row: dict) -> Outcome:
    """The outcome of a row from :func:`run_one`: a ``lost`` one has no row, its run stays missing."""
    if row.get("status") == "lost":
        return Outcome(run_id, None, lost=f"{row.get('worker')}: {row.get('error')}")
    return Outcome(run_id, row)


def _fmu_for(task: Task, blob: tuple | None) -> str | None:
    """The FMU this worker uses: the parent's path if it sees it, else the shipped copy, else a build."""
    from ..loop.backends import needs_fmu

    if not needs_fmu(task.scenario.simulation.backend):
        return None
    if task.fmu_path and Path(task.fmu_path).is_file():
        return task.fmu_path
    from ..fmu_cache import cache_dir, ensure_fmu

    if blob is not None:
        return str(keep_fmu(*blob))
    if task.fmu_path and (cache_dir() / Path(task.fmu_path).name).is_file():  # the client's, kept here by name
        return str(cache_dir() / Path(task.fmu_path).name)
    return str(ensure_fmu(task.scenario.n, allow_light=True))


def keep_fmu(name: str, data: bytes) -> Path:
    """The FMU ``name`` in this worker's cache, written (atomically) from ``data`` if it is not there."""
    from ..fmu_cache import cache_dir

    target = cache_dir() / name
    if not target.is_file():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, target)
    return target


def _init_worker(parent_pid: int):
    """Worker initializer: leave Ctrl-C to the parent, and exit if the parent dies.

    Ctrl-C reaches the whole process group; only the parent acts on it (it ends the
    workers). A parent killed outright (SIGKILL) cannot, so each worker watches it.
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    import multiprocessing as mp

    parent = mp.parent_process()  # its sentinel is a pipe that ends when the parent exits (also as a zombie)

    def watch():
        if parent is not None:
            parent.join()
            os._exit(1)
        while True:  # pragma: no cover - no sentinel: poll the pid
            time.sleep(0.5)
            try:
                os.kill(parent_pid, 0)
            except OSError:
                os._exit(1)

    threading.Thread(target=watch, name="cosim-parent-watch", daemon=True).start()


# -- the local process pool ---------------------------------------------------------------
class LocalPool:
    """``concurrent.futures.ProcessPoolExecutor`` with ``workers`` processes.

    Workers are forked from a clean forkserver (spawned where there is none), so they hold
    none of the parent's open files or threads, and never import the parent's ``__main__``
    (:mod:`cosim.study.workers`): a script without a main guard is not run again in them. If a worker process dies, the pool is
    rebuilt and the runs in flight are submitted again, up to :data:`MAX_POOL_RESTARTS` times.
    """

    def __init__(self, workers: int):
        self.workers = workers

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' if self.workers != 1 else ''}"

    def _make(self):
        from concurrent.futures import ProcessPoolExecutor

        from .workers import worker_context

        ctx = worker_context(["cosim.study.pools", "cosim.loop.runner", "cosim.loop.master", "controller", "fmpy"])
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(os.getpid(),))

    def results(self, tasks: list[Task]) -> Iterator[Outcome]:
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        pending = {t.run_id: t for t in tasks}
        restarts = 0
        while pending:
            pool = self._make()
            broken = ""
            try:
                futures = {pool.submit(run_one, t): rid for rid, t in pending.items()}
                for f in as_completed(futures):
                    rid = futures[f]
                    try:
                        row = f.result()
                    except BrokenProcessPool as e:
                        broken = one_line(e)
                        continue
                    del pending[rid]
                    yield outcome(rid, row)
            finally:
                _stop(pool)
            if pending:
                restarts += 1
                if restarts > MAX_POOL_RESTARTS:
                    for rid in list(pending):
                        yield Outcome(rid, None, lost=f"worker processes died {restarts} times ({broken})")
                    return
                print(f"cosim sweep: a worker process died ({broken}); restarting the pool for the "
                      f"{len(pending)} runs not done", file=sys.stderr)

    def close(self):
        pass


def _stop(pool) -> None:
    """Shut the pool down now: drop queued runs and end the worker processes."""
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)
        if p.is_alive():  # pragma: no cover - a worker stuck in C code
            p.kill()
            p.join(timeout=5)
