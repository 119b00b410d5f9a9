"""Robustness studies over many closed-loop runs, resumable, nothing lost.

The machinery of ``cosim sweep`` and of :func:`cosim.sweep` (so named apart from that function).

:mod:`~cosim.study.spec` parses a spec into frozen dataclasses, :mod:`~cosim.study.expand`
turns it into a deterministic list of runs with stable ids, :mod:`~cosim.study.pools`
runs them in a local process pool, :mod:`~cosim.study.cluster` on a dask.distributed cluster,
:mod:`~cosim.study.store` records each finished run durably in ``DIR/summary.csv`` and
:mod:`~cosim.study.figures` draws the results.
"""
from .driver import Plan, Report, execute, plan
from .cluster import DaskPool, PoolStopped
from .pools import LocalPool, Task, run_one
from .expand import Run, expand, resolve, run_id
from .spec import METRICS, Axis, Case, Distribution, FigureSpec, SweepSpec, load_spec, parse_spec
from .store import SUMMARY, SweepFolder, SweepLocked

__all__ = [
    "Axis", "Case", "DaskPool", "Distribution", "FigureSpec", "LocalPool", "METRICS", "Plan", "PoolStopped", "Report", "Run",
    "SUMMARY", "SweepFolder", "SweepLocked", "SweepSpec", "Task", "execute", "expand", "load_spec", "parse_spec",
    "plan", "resolve", "run_id", "run_one",
]
