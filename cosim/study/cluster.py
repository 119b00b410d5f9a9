"""A sweep's runs on a dask.distributed cluster: one version, batched tasks, waiting for workers.

:class:`DaskPool` gives back one :class:`~cosim.study.pools.Outcome` per task, as the local
pool does. How it keeps a sweep whole on a cluster that changes under it:

- **One version.** Each worker is admitted before it takes a task: it reports its cable-cosim
  version and the fingerprint of its installed sources (:mod:`cosim.study.sources`, computed
  once per worker process). A worker that differs from the client is refused, named in one
  line; the tasks go only to admitted workers (dask's worker restrictions), and a batch also
  checks again on the worker, so a worker that changed under the same address is refused too.
- **Nothing scattered.** An admitted worker that lacks the client's FMU in its cache gets it,
  by name (the name carries the hash of the plant's sources), once; a task names the file. No
  task depends on data held by a worker, so losing workers cancels nothing: their batches
  run again on the others, or on those that join.
- **Waiting for workers.** With no admitted worker the pool says ``waiting for workers on
  ADDRESS`` once and waits up to ``worker_timeout`` seconds; then :class:`PoolStopped`.
- **Faults in one line.** A lost scheduler is :class:`PoolStopped` (no traceback: dask's own
  loggers are silenced while the pool is open).
- **Batches and streaming.** Runs travel in batches of about :data:`BATCH_SECONDS` of work
  (sized from the runs done so far), at most two batches per worker thread in flight, each
  batch's rows yielded as it finishes: the client holds no future of a finished batch.
"""
from __future__ import annotations

import logging
import math
import sys
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Iterator

from ..errors import CosimError
from .pools import Outcome, Task, keep_fmu, one_line, outcome, run_one
from .sources import described, identity

BATCH_SECONDS = 0.2       # the work a task carries, once the cost of a run is known
LOOK = 0.25               # seconds between two looks at the scheduler's workers
TRIES = 3                 # a batch cancelled under us is sent again this many times
RESULT_WAIT = 20.0        # seconds to fetch a finished batch's rows before it is sent again
QUIET = ("distributed", "tornado", "asyncio")   # their tracebacks are replaced by our one line


class PoolStopped(CosimError):
    """The pool cannot go on (the scheduler is lost, no worker came in time); the message says why."""


# -- on a worker ----------------------------------------------------------------------------
def report(names: tuple) -> tuple:
    """This worker's ``(version, fingerprint)`` and which of the FMUs ``names`` its cache lacks."""
    from ..fmu_cache import cache_dir

    folder = cache_dir()
    return identity(), tuple(n for n in names if not (folder / n).is_file())


def store(blobs: tuple) -> None:
    """Keep each ``(name, bytes)`` FMU in this worker's cache."""
    for name, data in blobs:
        keep_fmu(name, data)


def run_batch(tasks: tuple, sources: str) -> tuple:
    """Run ``tasks`` here: ``("rows", address, rows)``, or ``("refused", address, identity)`` when this
    worker's sources are not ``sources`` (nothing is run)."""
    from distributed import get_worker

    address = get_worker().address
    if identity()[1] != sources:
        return "refused", address, identity()
    return "rows", address, [run_one(t) for t in tasks]


# -- the client -----------------------------------------------------------------------------
class DaskPool:
    """The runs on the dask.distributed scheduler at ``address`` (``distributed.Client``)."""

    def __init__(self, address: str, worker_timeout: float = 60.0, timeout: float = 10.0):
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover
            raise CosimError("--scheduler needs dask.distributed: pip install distributed") from None
        self.address, self.worker_timeout = address, worker_timeout
        loud = [name for name in logging.root.manager.loggerDict if name.split(".")[0] in QUIET]
        self._levels = {name: logging.getLogger(name).level for name in {*QUIET, *loud}}
        for name in self._levels:  # dask's configuration gives some of them a level of their own
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        try:
            self.client = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except (OSError, TimeoutError) as e:
            self._loud()
            raise CosimError(f"--scheduler {address}: cannot reach a dask scheduler ({one_line(e)})") from None
        self.good: dict[str, int] = {}       # admitted worker -> its threads
        self.refused: dict[str, str] = {}    # refused worker -> why

    def describe(self) -> str:
        workers = self.client.scheduler_info(n_workers=-1).get("workers", {})
        threads = sum(w.get("nthreads", 1) for w in workers.values())
        return f"dask scheduler {self.address} ({len(workers)} workers, {threads} threads)"

    def results(self, tasks: list[Task]) -> Iterator[Outcome]:
        ours = identity()
        fmus = {Path(t.fmu_path).name: t.fmu_path for t in tasks if t.fmu_path}
        queue, singles = deque(tasks), deque()     # singles: runs of a batch that failed, one per task now
        flight: dict = {}                          # future -> (batch, the workers it may run on)
        self._tries: dict[str, int] = {}           # run id -> times its batch was cancelled under us
        per_run, done_runs, waiting, look, token, count = 0.0, 0, None, 0.0, uuid.uuid4().hex[:8], 0
        try:
            while queue or singles or flight:
                now = time.monotonic()
                if now >= look:
                    self._look(fmus, ours)
                    look = now + LOOK
                if not self.good:
                    if waiting is None:
                        waiting = now
                        print(f"cosim sweep: waiting for workers on {self.address}", file=sys.stderr)
                    elif now - waiting > self.worker_timeout:
                        raise PoolStopped(self._none_left())
                else:
                    waiting = None
                for f, (batch, allowed) in list(flight.items()):
                    if not allowed & self.good.keys():  # every worker it could run on is gone: send it again
                        f.cancel()
                        del flight[f]
                        queue.extendleft(reversed(batch))
                threads = sum(self.good.values())
                while (queue or singles) and threads and len(flight) < 2 * threads:
                    if singles:
                        batch = (singles.popleft(),)
                    else:
                        size = _size(per_run, len(queue), threads)
                        batch = tuple(queue.popleft() for _ in range(size))
                    count += 1
                    f = self.client.submit(run_batch, batch, ours[1], key=f"cosim-sweep-{token}-{count}",
                                           workers=sorted(self.good), allow_other_workers=False, pure=False)
                    flight[f] = (batch, frozenset(self.good))
                if not flight:
                    time.sleep(LOOK)
                    continue
                for f in self._finished(flight):
                    batch, _ = flight.pop(f)
                    for o in self._outcomes(f, batch, queue, singles, ours):
                        if o.row is not None and o.row.get("status") == "ok":
                            done_runs += 1
                            per_run += (float(o.row.get("seconds") or 0.0) - per_run) / done_runs
                        yield o
        finally:
            try:
                self.client.cancel(list(flight))
            except Exception:  # the scheduler is gone: nothing to cancel
                pass

    def _finished(self, flight: dict) -> list:
        """The futures of ``flight`` done within :data:`LOOK` seconds (none if none)."""
        from distributed import wait

        try:
            with self.client.as_current():  # wait() takes the current client: ours is not made the default
                return list(wait(list(flight), timeout=LOOK, return_when="FIRST_COMPLETED").done)
        except TimeoutError:
            return []
        except Exception:
            self._check()
            raise

    def _outcomes(self, f, batch, queue, singles, ours) -> Iterator[Outcome]:
        """What a finished batch gives: its rows, or it goes back to the queue."""
        if f.status == "finished":
            try:
                # a bounded wait: a result whose worker died after it finished is recomputed by the
                # scheduler on the workers the batch was restricted to, which may all be gone
                kind, address, payload = f.result(timeout=RESULT_WAIT)
            except Exception:  # lost between its status and its result
                kind = "again"
                try:
                    f.cancel()
                except Exception:  # the scheduler is gone: the next look says so
                    pass
            if kind == "rows":
                for t, row in zip(batch, payload):
                    yield outcome(t.run_id, row)
                return
            if kind == "refused":
                self._refuse(address, f"{described(payload)}, ours {described(ours)}")
            queue.extendleft(reversed(batch))
            return
        if f.status == "cancelled":  # not by us: the scheduler went away, or dropped the task
            self._check()
            tries = max(self._tries.get(t.run_id, 0) for t in batch) + 1
            if tries <= TRIES:
                self._tries.update((t.run_id, tries) for t in batch)
                queue.extendleft(reversed(batch))
                return
        try:
            reason = one_line(f.exception())
        except Exception as e:  # cancelled
            reason = one_line(e)
        if len(batch) > 1:  # one of its runs may be what kills the workers: each alone now
            singles.extend(batch)
            return
        yield Outcome(batch[0].run_id, None, lost=reason)  # cancelled again and again, or its worker died each time

    def _check(self) -> None:
        """Raise :class:`PoolStopped` if the scheduler is gone."""
        if self.client.status != "running":
            raise PoolStopped(f"lost the scheduler {self.address}")

    def _look(self, fmus: dict, ours: tuple) -> None:
        """Forget the workers that left; admit or refuse the ones that joined."""
        self._check()
        try:
            workers = self.client.scheduler_info(n_workers=-1).get("workers", {})
        except Exception:
            raise PoolStopped(f"lost the scheduler {self.address}") from None
        for gone in set(self.good) - set(workers):
            del self.good[gone]
        new = sorted(a for a in workers if a not in self.good and a not in self.refused)
        if not new:
            return
        try:
            got = self.client.run(report, tuple(fmus), workers=new, on_error="return")
        except Exception:  # one of them left meanwhile: the next look asks again
            return
        for address, answer in got.items():
            if isinstance(answer, BaseException):
                self._refuse(address, f"cannot say its version ({one_line(answer, 200)})")
                continue
            theirs, lacking = answer
            if tuple(theirs) != ours:
                self._refuse(address, f"{described(theirs)}, ours {described(ours)}")
                continue
            if lacking:
                blobs = tuple((name, Path(fmus[name]).read_bytes()) for name in lacking)
                sent = self.client.run(store, blobs, workers=[address], on_error="return").get(address)
                if isinstance(sent, BaseException):
                    self._refuse(address, f"cannot keep the FMU ({one_line(sent, 200)})")
                    continue
            self.good[address] = int(workers[address].get("nthreads", 1))

    def _refuse(self, address: str, why: str) -> None:
        self.good.pop(address, None)
        if address not in self.refused:
            self.refused[address] = why
            print(f"cosim sweep: refused the worker {address} ({why}); its runs go to the other workers",
                  file=sys.stderr)

    def _none_left(self) -> str:
        waited = f"in {self.worker_timeout:g} s"
        if not self.refused:
            return f"no worker joined {self.address} {waited}"
        (address, why), *more = self.refused.items()
        others = f" and {len(more)} more" if more else ""
        return f"no worker of this version joined {self.address} {waited}: refused {address} ({why}){others}"

    def _loud(self) -> None:
        for name, level in self._levels.items():
            logging.getLogger(name).setLevel(level)

    def close(self):
        try:
            self.client.close(timeout=5)
        except Exception:  # the scheduler went away
            pass
        self._loud()


def _size(per_run: float, left: int, threads: int) -> int:
    """Runs in the next batch: about :data:`BATCH_SECONDS` of work, and enough batches for every thread."""
    if per_run <= 0.0:
        return 1
    fair = math.ceil(left / (2 * threads))
    return max(1, min(int(BATCH_SECONDS / per_run), fair, left))
