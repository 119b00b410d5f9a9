"""``cosim sweep``: argument parsing only; the work is in :mod:`cosim.study`."""
from __future__ import annotations

import argparse
import os
import sys

from .common import fail

PROG = "cosim sweep"
SWEEP_HELP = """\
Run a robustness study: many closed-loop runs from a sweep spec (a grid and/or seeded
Monte Carlo samples over any scenario key, on top of a base scenario), on local cores
or on a dask.distributed cluster. See `cosim scenarios` (the shipped sweep-* specs) and docs/sweep.md.

Writes to --out DIR (created if missing):
  sweep.json    manifest: the spec (normalised), its fingerprint, the project version, columns
  spec.toml     a copy of the spec file, its base made absolute (it resumes the sweep from anywhere)
  runs.csv      every planned run: run_id, parameters, the --set overrides that repeat it with cosim run
  summary.csv   one row per finished run (run_id, index, status, parameters, metrics, seconds,
                worker, error), appended and fsynced as each run finishes
  error_vs_<key>.png, heatmap.png, pareto.png   figures, remade from summary.csv at the end

Resuming: run the same command again after an interruption (Ctrl-C, SIGTERM, a killed
worker); only the runs missing from summary.csv run, no row is ever written twice.
A DIR that holds another spec's sweep is refused. A run that fails (diverges, raises)
is recorded with status "failed" and its error; the others go on.

With --scheduler, each worker must run this very version (its sources' fingerprint is
checked; another is refused, named in one line); with none there, the sweep waits
--worker-timeout seconds for one.

Exit status: 0 all runs recorded (some may have failed), 1 runs left missing (lost
workers or scheduler, no worker came; rerun to finish), 2 bad input (nothing written), 130 interrupted by Ctrl-C,
143 by SIGTERM.
"""


def add_parser(sub) -> None:
    from ..scenario.budget import add_max_memory

    p = sub.add_parser("sweep", help="robustness study: many runs, local cores or a dask cluster",
                       description=SWEEP_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=cmd_sweep)
    p.add_argument("spec", help="sweep spec TOML file, or a shipped spec's name such as sweep-mismatch "
                   "(`cosim scenarios`)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if it holds this sweep)")
    p.add_argument("--workers", type=int, metavar="N",
                   help=f"local worker processes (default: the number of cores, here {os.cpu_count()})")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a dask.distributed cluster, e.g. tcp://10.0.0.5:8786 (see `dask scheduler`)")
    p.add_argument("--worker-timeout", type=float, metavar="S",
                   help="with --scheduler: seconds to wait while no worker of this version is there (default 60)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_max_memory(p)


def cmd_sweep(args) -> int:
    from ..api.sweeps import left_line, lost_line, open_pool, plan_sweep
    from ..errors import CosimError, ScenarioError
    from ..interrupt import INTERRUPT
    from ..study import SweepLocked, execute
    from ..study.store import SUMMARY
    from ..scenario.named import resolve

    try:
        # the options, the spec, --out and the memory, checked before anything is written
        p, workers = plan_sweep(resolve(args.spec, "sweep spec"), args.out, workers=args.workers,
                                scheduler=args.scheduler, budget=args.max_memory, flag="--",
                                worker_timeout=args.worker_timeout)
    except ScenarioError as e:
        return fail(PROG, e.problems)
    try:
        pool = open_pool(args.scheduler, workers, args.worker_timeout)
    except CosimError as e:
        return fail(PROG, [str(e)], status=1)
    report = None  # stays None if an interrupt ends execute() outside its loop over the runs
    try:
        todo = len(p.runs)
        print(f"cosim sweep: {p.spec.name}: {todo} runs, on {pool.describe()}, into {args.out}", file=sys.stderr)
        command = " ".join(["cosim", *sys.argv[1:]])
        report = execute(p, pool, progress=not args.no_progress, figures=not args.no_figures, command=command)
    except ScenarioError as e:
        return fail(PROG, e.problems)
    except SweepLocked as e:
        return fail(PROG, [str(e)], status=1)
    except KeyboardInterrupt:  # the CLI's SIGINT/SIGTERM handlers (cosim.interrupt)
        pass
    finally:
        pool.close()
    summary = os.path.join(args.out, SUMMARY)
    if report is not None:
        print(f"{report.total} runs: {report.before} already in {summary}, {report.ok} ok and {report.failed} failed "
              f"now, {report.missing} missing")
    if report is None or report.interrupted or INTERRUPT.pending:
        print(f"cosim sweep: interrupted ({INTERRUPT.name}); {summary} holds every finished run, run the same "
              f"command to finish", file=sys.stderr)
        return INTERRUPT.status
    if report.stopped:
        print(f"cosim sweep: {left_line(report, 'run the same command to finish')}", file=sys.stderr)
        return 1
    if report.lost:
        print(f"cosim sweep: {lost_line(report, 'run the same command to retry')}", file=sys.stderr)
        return 1
    for path in report.figures:
        print(f"  {path}")
    print(args.out)
    return 0
