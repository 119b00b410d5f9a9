"""One invocation of a sweep: plan, check the folder, run what is missing, record, draw."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..loop.backends import needs_fmu
from ..textfile import read_bytes
from .data import carried, digests, read_files
from .expand import Run, expand, resolve
from .sources import identity
from .spec import SweepSpec, load_spec, parse_spec
from .store import SweepFolder, fingerprint


@dataclass
class Plan:
    """A checked sweep bound to its output folder; nothing has been written yet."""

    spec: SweepSpec
    runs: tuple[Run, ...]
    scenarios: list
    folder: SweepFolder
    fresh: bool          # the folder is new
    files: dict = field(default_factory=dict)   # path -> text of every file a run reads, read once here


@dataclass
class Report:
    total: int
    before: int = 0                     # rows already in summary.csv
    ok: int = 0                         # finished in this invocation
    failed: int = 0
    lost: dict = field(default_factory=dict)   # run id -> why its worker was lost
    interrupted: bool = False
    figures: list = field(default_factory=list)
    repaired: str = ""                  # what the repair of a damaged summary.csv moved, if any
    stopped: str = ""                   # why the pool could not go on (the scheduler lost, no worker came)

    @property
    def missing(self) -> int:
        return self.total - self.before - self.ok - self.failed


def plan(spec_path: str | Path | None, out: str | Path, budget: int | None = None, tables: dict | None = None,
         text: str = "") -> Plan:
    """Parse, expand and resolve the spec, and check ``out`` against it (read-only).

    ``tables`` (TOML tables, with their ``text`` for ``spec.toml``) is a spec given in place
    of the file at ``spec_path`` (:func:`cosim.sweep`); its ``base`` is relative to the current folder.
    Raises :class:`~cosim.errors.ScenarioError` for a bad spec, a spec whose runs would not
    fit in the memory ``budget`` (:func:`cosim.scenario.budget.default_budget` if ``None``; checked
    before it is expanded), or an ``out`` that holds another sweep.
    """
    if tables is None:
        spec_path = Path(spec_path)
        spec = load_spec(spec_path, budget=budget)
        text = read_bytes(spec_path).decode("utf-8", "replace")  # checked by load_spec: a regular file, UTF-8
    else:
        spec = parse_spec(tables, source="spec tables", base_dir=Path.cwd(), budget=budget)
    runs = expand(spec)
    scenarios = resolve(spec, runs)
    files = read_files(scenarios)
    digest = digests(files)
    folder = SweepFolder(out, spec, text, runs, fingerprint(spec, runs, scenarios, digest), digest)
    fresh = folder.check()
    return Plan(spec, runs, scenarios, folder, fresh, files)


def execute(p: Plan, pool, progress: bool = True, figures: bool = True, command: str = "") -> Report:
    """Run every run of ``p`` that ``summary.csv`` lacks on ``pool``; append each row as it comes.

    ``KeyboardInterrupt`` (Ctrl-C, or SIGTERM turned into it by the CLI) stops the pool and
    leaves ``summary.csv`` holding every finished run; the report says ``interrupted``.
    """
    from .cluster import PoolStopped
    from .pools import Task

    folder = p.folder
    done = folder.open(command=command)  # the good rows only: damaged ones are moved out and re-run
    report = Report(total=len(p.runs), before=len(done), repaired=folder.repaired)
    for note in (folder.restored, report.repaired):
        if note:
            print(f"cosim sweep: {note}", file=sys.stderr)
    try:
        missing = [(r, s) for r, s in zip(p.runs, p.scenarios) if r.run_id not in done]
        fmus = _fmus([s for _, s in missing])
        version, sources = identity()
        tasks = [Task(r.run_id, s, p.spec.metrics, fmus.get(s.n) if needs_fmu(s.simulation.backend) else None,
                      carried(s, p.files), version, sources) for r, s in missing]
        by_id = {r.run_id: r for r, _ in missing}
        bar = _bar(report, progress)
        results = pool.results(tasks) if tasks else iter(())
        try:
            for outcome in results:
                if outcome.row is None:
                    report.lost[outcome.run_id] = outcome.lost
                    continue
                run = by_id[outcome.run_id]
                row = dict(outcome.row, index=run.index, case=run.case, **{k: v for k, v in run.params})
                folder.append(row)
                if row["status"] == "ok":
                    report.ok += 1
                else:
                    report.failed += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(failed=report.failed, refresh=False)
        except KeyboardInterrupt:
            report.interrupted = True
        except PoolStopped as e:  # the runs not done stay missing: the same command finishes them
            report.stopped = str(e)
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                try:
                    close()
                except KeyboardInterrupt:  # a second Ctrl-C while the pool stops
                    report.interrupted = True
            if bar is not None:
                bar.close()
        if figures and not report.interrupted and not report.stopped:
            from .figures import make_figures

            report.figures = make_figures(p.spec, list(folder.read_rows().values()), folder.out)
    finally:
        folder.close()
    return report


def _fmus(scenarios) -> dict:
    """Build or find the cached FMU once per number of masses, in the parent, before dispatching."""
    from ..fmu_cache import ensure_fmu

    out = {}
    for s in scenarios:
        if needs_fmu(s.simulation.backend) and s.n not in out:
            out[s.n] = str(ensure_fmu(s.n, allow_light=True))
    return out


def _bar(report: Report, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=report.total, initial=report.before, unit="run", desc="sweep", file=sys.stderr,
                mininterval=0.5, smoothing=0.1, dynamic_ncols=True)
