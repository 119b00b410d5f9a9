"""A robustness study from a script or a notebook: :func:`sweep`, whose table is ``summary.csv``.

:func:`sweep` and ``cosim sweep`` (:mod:`cosim.commands.sweep`) start a sweep the same way,
through :func:`plan_sweep` and :func:`open_pool`, and run it with :func:`cosim.study.execute`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from controller.checks import plain

from .arguments import (SCHEDULER, SWITCH, TIMEOUT, WORKERS, checked, given_tables, memory_budget, optional,
                        out_folder, pandas_module)
from ..errors import CosimError, ScenarioError

WORKER_TIMEOUT = 60.0  # seconds a sweep on a scheduler waits for a worker of its version


def plan_sweep(spec_path, out, *, workers=None, scheduler=None, budget=None, tables=None, text="", flag="",
               worker_timeout=None):
    """Check the pool options, plan the sweep into ``out`` and check its memory; nothing is written.

    Parameters
    ----------
    spec_path : str or os.PathLike or None
        The spec file (``None`` with ``tables``).
    out : str or os.PathLike
        The sweep folder.
    workers : int, optional
        Local worker processes (default: the number of cores).
    scheduler : str, optional
        A dask.distributed scheduler's address.
    worker_timeout : float, optional
        With ``scheduler``: seconds to wait while no worker of this version is there
        (default :data:`WORKER_TIMEOUT`).
    budget : int, optional
        The memory budget in bytes.
    tables : dict, optional
        The spec's tables, given in place of the file; ``text`` is their TOML for ``spec.toml``.
    text : str
        The spec's text, with ``tables``.
    flag : str
        What the options' names start with in messages: ``"--"`` for the command.

    Returns
    -------
    tuple of (cosim.study.Plan, int)
        The plan and the number of local workers (0 with ``scheduler``).

    Raises
    ------
    ScenarioError
        A bad option, a bad spec, runs too large for the budget, an ``out`` holding another sweep.
    """
    from ..scenario.budget import check_sweep_runs
    from ..study import plan

    name = f"{flag}worker{'-' if flag else '_'}timeout"
    workers, scheduler, worker_timeout = checked((f"{flag}workers", workers, WORKERS),
                                                 (f"{flag}scheduler", scheduler, SCHEDULER),
                                                 (name, worker_timeout, optional(TIMEOUT)))
    if workers is not None and scheduler:
        raise ScenarioError(f"{flag}workers is for the local pool; with {flag}scheduler the cluster's workers "
                            "run the sweep")
    if worker_timeout is not None and not scheduler:
        raise ScenarioError(f"{name} is for {flag}scheduler: the local pool starts its own workers")
    p = plan(spec_path, out, budget=budget, tables=tables, text=text)
    # the parent's lists and, on local workers, the largest run's arrays once per worker
    count = 0 if scheduler else (workers or os.cpu_count() or 1)
    check_sweep_runs(p.runs, p.scenarios, count, budget=budget)
    return p, count


def open_pool(scheduler, count: int, worker_timeout=None):
    """The dask.distributed pool at ``scheduler`` (waiting up to ``worker_timeout`` s for a worker of
    this version), else ``count`` local worker processes."""
    from ..study import DaskPool, LocalPool

    if not scheduler:
        return LocalPool(count)
    return DaskPool(scheduler, worker_timeout=WORKER_TIMEOUT if worker_timeout is None else float(worker_timeout))


def left_line(report, again: str) -> str:
    """Why the pool stopped, the runs left and ``again`` (how to finish): one line."""
    return f"{report.stopped}; {report.missing} runs left, {again}"


def lost_line(report, again: str) -> str:
    """One line saying how many runs lost their worker, why, and ``again`` (how to retry)."""
    reason = next(iter(report.lost.values()))
    return f"{len(report.lost)} runs lost their worker ({reason}); {again}"


def _number(text: str):
    """A number cell of ``summary.csv``: an int as written, else a float; empty is None."""
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)


def _summary_frame(p, pandas):
    """The rows of ``p``'s ``summary.csv`` in plan order, typed: the parameters as the spec gave them."""
    from ..study.store import columns

    header = columns(p.spec)
    rows = p.folder.read_rows()
    numeric = {*p.spec.metrics, "seconds"}
    records = []
    for planned in p.runs:
        row = rows.get(planned.run_id)
        if row is None:
            continue
        params = dict(planned.params)
        records.append({c: (planned.index if c == "index" else params.get(c) if c in p.spec.varied_keys
                            else _number(row[c]) if c in numeric else row[c]) for c in header})
    return pandas.DataFrame.from_records(records, columns=header)


def _toml_text(tables: dict) -> str:
    import tomli_w

    try:
        return tomli_w.dumps(tables)
    except (TypeError, ValueError):  # not TOML-ready values: spec.toml records them as JSON
        return "# the spec was given as a dict that is not TOML-ready:\n# " + json.dumps(tables, default=str) + "\n"


def sweep(spec, *, out=None, workers=None, scheduler=None, progress=False, figures=True, max_memory=None,
          worker_timeout=None):
    """Run a robustness study, as ``cosim sweep`` does, and return its ``summary.csv`` as a table.

    Parameters
    ----------
    spec : str, os.PathLike or dict
        A shipped spec's name (``"sweep-robust"``; ``cosim scenarios``), a spec file's path (a
        ``str`` holding a ``/`` or ending in ``.toml``, or any ``os.PathLike``), its TOML text,
        or its tables as a dict; in text or a dict, ``sweep.base`` is relative to the current
        folder (or a shipped scenario's name).
    out : str or os.PathLike, optional
        The sweep folder ``cosim sweep --out`` writes; an earlier sweep of the same spec
        there is resumed (only the missing runs run). ``None``: a temporary folder, removed.
    workers : int, optional
        Local worker processes (default: the number of cores).
    scheduler : str, optional
        A dask.distributed scheduler's address, e.g. ``"tcp://10.0.0.5:8786"``.
    progress : bool
        Show a progress bar.
    figures : bool
        Draw the sweep's figures into ``out`` (never with ``out=None``).
    max_memory : int or str, optional
        The memory budget in bytes, or a size such as ``"4G"`` (``--max-memory``).
    worker_timeout : float, optional
        With ``scheduler``: seconds to wait while the scheduler has no worker of this
        version (default 60); then :class:`CosimError`, the finished runs kept in ``out``.

    Returns
    -------
    pandas.DataFrame
        One row per recorded run, in plan order (column ``index``), with the columns of
        ``summary.csv``: run_id, index, status, [case,] the varied keys (with their values
        as the spec gave them), the metrics, seconds, worker, error.

    Raises
    ------
    ScenarioError
        A bad spec, option or ``out`` (one holding another spec's sweep): nothing is written.
    CosimError
        Workers were lost, the scheduler was lost or no worker came (call again with the same
        ``out`` to finish), or the folder is in use by another sweep.
    KeyboardInterrupt
        Interrupted; ``out`` holds every finished run.
    ModuleNotFoundError
        Without pandas (install the optional extra ``pandas``).
    """
    import tempfile

    from ..study import SweepLocked, execute

    pandas = pandas_module("cosim.sweep()")
    progress, figures = checked(("progress", progress, SWITCH), ("figures", figures, SWITCH))
    out = None if out is None else out_folder(out)
    max_memory = memory_budget(max_memory)
    path, tables, _ = given_tables(spec, "sweep", "sweep spec")
    if path is None and tables is None:
        raise ScenarioError("sweep: expected a path, a TOML string or a dict, got None")
    text = "" if tables is None else (spec if isinstance(spec, str) else _toml_text(plain(tables)))
    scratch = tempfile.TemporaryDirectory(prefix="cosim-sweep-") if out is None else None
    try:
        folder = Path(scratch.name) / "sweep" if scratch is not None else Path(out)
        p, count = plan_sweep(path, folder, workers=workers, scheduler=scheduler, budget=max_memory,
                              tables=tables, text=text, worker_timeout=worker_timeout)
        pool = open_pool(scheduler, count, worker_timeout)
        try:
            report = execute(p, pool, progress=progress, figures=figures and scratch is None, command="cosim.sweep()")
        except SweepLocked as e:
            raise CosimError(str(e)) from None
        finally:
            pool.close()
        if report.interrupted:
            raise KeyboardInterrupt
        again = "call cosim.sweep again with the same out to finish" if scratch is None else \
            "give out= to keep the finished runs"
        if report.stopped:
            raise CosimError(left_line(report, again))
        if report.lost:
            raise CosimError(lost_line(report, "call cosim.sweep again with the same out to retry" if scratch is None
                                       else "give out= to keep the finished runs and retry"))
        return _summary_frame(p, pandas)
    finally:
        if scratch is not None:
            scratch.cleanup()
