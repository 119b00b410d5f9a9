"""The sweep folder: what is written, when, and how a later run resumes from it.

Only the parent process writes here, so rows never interleave. Layout of ``DIR``:

``sweep.json``
    The manifest: spec (normalised), fingerprint, project version, columns, run count.
    Written (atomically) before any run starts; it marks ``DIR`` as a sweep folder.
``spec.toml``
    A copy of the spec file, its ``base`` made absolute so that it resumes from anywhere
    (:func:`cosim.study.restore.spec_copy`); the manifest holds the same text, and a resume
    restores a missing copy from it.
``runs.csv``
    Every planned run: id, index, parameters and the ``--set`` overrides that repeat it
    with ``cosim run``; a resume restores it when it is missing or does not hold the plan's rows.
``summary.csv``
    One row per finished run, appended, flushed and fsynced as each run finishes; its
    ``worker_fingerprint`` is the fingerprint of the sources the run's worker ran
    (:mod:`cosim.study.sources`; empty in rows of a store written before it). A row is
    always one physical line (line breaks and NULs in a cell are written as spaces), so the
    file is read line by line and each line is checked on its own (:meth:`SweepFolder.read_rows`,
    :mod:`cosim.study.summary`).
``summary.damaged.csv``
    The damaged lines a resume moved out of ``summary.csv``, verbatim, each after a
    ``# line N: why`` note; appended to, never read.
``*.png``
    The figures, remade from ``summary.csv`` at the end of each invocation.
"""
from __future__ import annotations

import csv
import io
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path

from controller.checks import shown
from fmu_kit.build import package_version

from ..errors import ScenarioError
from ..output.files import folder_problem, os_problem, write_file
from ..textfile import read_bytes
from .data import changed
from .restore import same_rows, spec_copy
from .summary import PLAN, PROVENANCE, SUMMARY, SummaryCsv, cell, csv_line, header_line, unbroken

MANIFEST = "sweep.json"
SPEC_COPY = "spec.toml"
LOCK = ".lock"
FORMAT = 1
# the fields of sweep.json a resume reads, and the JSON type each must have
MANIFEST_FIELDS = {"fingerprint": (str, "a string"), "project_version": (str, "a string"), "spec": (dict, "an object")}


class SweepLocked(RuntimeError):
    """Another ``cosim sweep`` holds the folder."""


def columns(spec, provenance: bool = True) -> list[str]:
    """The header of ``summary.csv``; without ``provenance``, the header of a store written before
    :data:`~cosim.study.summary.PROVENANCE` (such a store is read, and rewritten with it, on resume)."""
    head = ["run_id", "index", "status"] + (["case"] if spec.cases else [])
    return head + list(spec.varied_keys) + list(spec.metrics) + ["seconds"] + ([PROVENANCE] if provenance else []) + \
        ["worker", "error"]


def fingerprint(spec, runs, scenarios, files: dict | None = None) -> str:
    """SHA-256 of what the results depend on: the columns, every run's resolved scenario, and the
    content of the files the runs read (``files``: path -> digest, :func:`cosim.study.data.digests`).

    A spec whose comments, name, description or figure options changed keeps its
    fingerprint; one that changes any run (or the base scenario behind it) does not.
    """
    import hashlib

    # the bytes of json.dumps({"columns": ..., "files": ..., "runs": [[id, scenario], ...]}, sort_keys=True,
    # compact), hashed run by run: the text of 50 000 runs is never held at once
    def dumps(value) -> bytes:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()

    h = hashlib.sha256(b'{"columns":' + dumps(columns(spec, provenance=False)))  # which worker ran it: not in it
    if files:  # none: the fingerprint of a sweep that reads no file is the one it always had
        h.update(b',"files":' + dumps(files))
    h.update(b',"runs":[')
    for i, (r, s) in enumerate(zip(runs, scenarios)):
        h.update((b"," if i else b"") + dumps([r.run_id, s.to_dict()]))
    h.update(b"]}")
    return h.hexdigest()


def read_manifest(path: Path) -> dict:
    """``sweep.json`` at ``path`` as a dict whose :data:`MANIFEST_FIELDS` have their types; else one
    :class:`ScenarioError` line (a damaged manifest is never resumed)."""
    def damaged(why: str) -> ScenarioError:
        return ScenarioError(f"--out {path.parent}: {MANIFEST} cannot be read ({why}); choose a new folder")

    try:
        old = json.loads(read_bytes(path).decode("utf-8"))
    except OSError as e:
        raise damaged(e.strerror or e) from None
    except (ValueError, RecursionError) as e:  # not UTF-8, not JSON, nested too deeply, an int of > 4300 digits
        raise damaged(f"not JSON: {shown(str(e))}") from None
    if not isinstance(old, dict):
        raise damaged(f"expected a JSON object, got {type(old).__name__} {shown(old)}")
    for key, (kind, what) in MANIFEST_FIELDS.items():
        if key not in old:
            raise damaged(f"no field {key!r}")
        if not isinstance(old[key], kind):
            raise damaged(f"field {key!r} must be {what}, got {shown(old[key])}")
    return old


def _flatten(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(d, list) and d and all(isinstance(v, dict) for v in d):
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}[{i}]"))
        out[f"{prefix}#"] = len(d)
    else:
        out[prefix] = d
    return out


class _Identities(Mapping):
    """Run id -> the cells that say which run a row is, made when a row is checked: a sweep of 50 000
    runs does not hold 50 000 dicts of cells from the start."""

    def __init__(self, runs: dict, identity):
        self._runs, self._identity = runs, identity

    def __getitem__(self, run_id):
        return self._identity(self._runs[run_id])

    def __iter__(self):
        return iter(self._runs)

    def __len__(self):
        return len(self._runs)


class SweepFolder:
    """``DIR`` of one sweep: checked read-only first, then opened, locked and appended to."""

    def __init__(self, out: str | Path, spec, spec_text: str, runs, fp: str, files: dict | None = None):
        self.out = Path(out)
        self.spec, self.spec_text, self.runs, self.fp = spec, spec_text, runs, fp
        self.files = dict(files or {})   # path -> digest of each file the runs read
        self.header = columns(spec)
        planned = _Identities({r.run_id: r for r in runs}, self._identity)
        self.summary = SummaryCsv(self.out, self.header, planned, spec.metrics, columns(spec, provenance=False))
        self.repaired = ""   # the one-line note of the last repair of summary.csv, if any
        self.restored = ""   # the one-line note of the files a resume restored, if any
        self.copy = spec_copy(spec_text, spec.base)   # the text of spec.toml
        self._old = None     # the manifest of a resumed folder
        self._summary = None
        self._lock_fd = None

    def _identity(self, run) -> dict[str, str]:
        """The cells that say which run a row is, besides its run_id, as :meth:`append` writes them."""
        params = dict(run.params)
        cells = {"index": str(run.index), **({"case": run.case} if self.spec.cases else {}),
                 **{k: cell(params.get(k)) for k in self.spec.varied_keys}}
        return {c: unbroken(v) for c, v in cells.items()}

    # -- before anything is written ----------------------------------------------------
    def check(self) -> bool:
        """Whether ``DIR`` is new (``True``) or this sweep's folder (``False``); raise otherwise."""
        out = self.out
        try:
            there = out.exists()
        except OSError as e:  # a name too long for the file system
            raise ScenarioError(f"--out {out}: {os_problem(e)}") from None
        if there and not out.is_dir():
            raise ScenarioError(f"--out {out}: exists and is not a folder")
        problem = folder_problem(out)  # /proc/x, under a file, a broken link: before anything is written
        if problem is not None:
            raise ScenarioError(f"--out {out}: {problem}")
        if not there or not any(not p.name.startswith(".") for p in out.iterdir()):
            return True
        mpath = out / MANIFEST
        if not mpath.is_file():
            raise ScenarioError(f"--out {out}: exists and is not a sweep folder (no {MANIFEST}); "
                                "choose a new or empty folder")
        old = self._old = read_manifest(mpath)
        old_fp, old_spec = old["fingerprint"], old["spec"]
        version = package_version()
        if old["project_version"] != version:
            raise ScenarioError(f"--out {out}: written by cable-cosim {shown(old['project_version'])}, "
                                f"this is {version}; results of two versions are not mixed, choose a new --out")
        if old_fp != self.fp:
            path = changed(old.get("files"), self.files)
            if path is not None:
                raise ScenarioError(f"--out {out}: {path} changed since this sweep began; its rows were computed "
                                    "with the old content: restore the file, or choose a new --out")
            a, b = _flatten(old_spec), _flatten(self.spec.to_dict())
            ignore = ("name", "description", "base") + tuple(k for k in a if k.startswith("figures."))
            diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k) and k not in ignore]
            what = (f"differs in {', '.join(diff[:6])}" + (" ..." if len(diff) > 6 else "")) if diff else \
                "resolves to different runs (the base scenario or the project's defaults changed)"
            raise ScenarioError(f"--out {out}: holds sweep {shown(old_spec.get('name'))} from another spec; this spec "
                                f"{what}. Resume with the original (copied to {out / SPEC_COPY}) "
                                "or choose a new --out")
        if (out / SUMMARY).exists():
            self.summary.check_header()  # another sweep's rows are refused before anything runs; read in open()
        return False

    # -- writing -----------------------------------------------------------------------
    def open(self, command: str = "") -> dict[str, dict]:
        """Create or reopen ``DIR``, take its lock, repair ``summary.csv``; the rows already there."""
        new = self.check()
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock()
        if new or not (self.out / MANIFEST).is_file():
            write_file(self.out / SPEC_COPY, self.copy)
            write_file(self.out / PLAN, self._plan_csv())
            manifest = {"format": FORMAT, "name": self.spec.name, "description": self.spec.description,
                        "fingerprint": self.fp, "project_version": package_version(),
                        "spec_file": self.spec.source, "spec": self.spec.to_dict(), "runs": len(self.runs),
                        "columns": self.header, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                        "command": command, "spec_text": self.copy, "files": self.files}
            write_file(self.out / MANIFEST, json.dumps(manifest, indent=2, default=str) + "\n")
        else:
            self._restore()
        path = self.out / SUMMARY
        if not path.is_file():
            write_file(path, header_line(self.header))
        rows = self.read_rows(repair=True)
        self._summary = open(path, "a", newline="", encoding="utf-8")
        return rows

    def _restore(self) -> None:
        """Put back a missing ``spec.toml`` (the manifest's text; this spec's for an older manifest) and a
        ``runs.csv`` that is missing or holds other rows than the plan's; :attr:`restored` says which."""
        restored = []
        if not (self.out / SPEC_COPY).exists():
            text = (self._old or {}).get("spec_text")
            write_file(self.out / SPEC_COPY, text if isinstance(text, str) else self.copy)
            restored.append(f"{SPEC_COPY} (missing)")
        plan, path = self._plan_csv(), self.out / PLAN
        try:
            why = "" if same_rows(read_bytes(path), plan) else "not the plan's rows"
        except OSError as e:
            why = "missing" if not path.exists() else e.strerror or str(e)
        if why:
            write_file(path, plan)
            restored.append(f"{PLAN} ({why})")
        if restored:
            self.restored = f"restored {' and '.join(restored)} in {self.out}"

    def _lock(self):
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows: no lock
            return
        fd = os.open(self.out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise SweepLocked(f"--out {self.out}: another cosim sweep is writing this folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def _plan_csv(self) -> str:
        buf = io.StringIO()
        keys = list(self.spec.varied_keys)
        head = ["run_id", "index"] + (["case"] if self.spec.cases else []) + keys + ["overrides"]
        buf.write(header_line(head))
        w = csv.writer(buf, lineterminator="\n")
        for r in self.runs:
            p = dict(r.params)
            w.writerow([r.run_id, r.index] + ([r.case] if self.spec.cases else [])
                       + [cell(p.get(k)) for k in keys] + [" ".join(f"--set {o}" for o in r.overrides)])
        return buf.getvalue()

    def read_rows(self, repair: bool = False) -> dict[str, dict]:
        """The good rows of ``summary.csv`` by run id, each planned run at most once.

        Every line after the header must be one complete CSV record, quoted as the writer
        quotes, with one field per column, a planned ``run_id`` whose index, case and
        parameters are the plan's, a known status, numbers in the metric and ``seconds``
        columns, and a ``run_id`` not seen on an earlier good line (the first good row of a
        run wins: rows are appended as runs finish, so a later one is a copy). With
        ``repair``, the other lines are appended verbatim to ``summary.damaged.csv`` and
        ``summary.csv`` is rewritten atomically with the good rows only; :attr:`repaired`
        then says what was moved. A first line that is not this sweep's header is refused.
        """
        scan = self.summary.scan()
        if repair and not scan.canonical:
            self.repaired = self.summary.repair(scan) or self.repaired
        return scan.rows

    def append(self, row: dict) -> None:
        """Append one finished run as one line, durably (flushed and fsynced before returning)."""
        self._summary.write(csv_line([unbroken(cell(row.get(c))) for c in self.header]))
        self._summary.flush()
        os.fsync(self._summary.fileno())

    def close(self) -> None:
        if self._summary is not None:
            self._summary.close()
            self._summary = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
