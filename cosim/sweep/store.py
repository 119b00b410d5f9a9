"""The sweep folder: what is written, when, and how a later run resumes from it.

Only the parent process writes here, so rows never interleave. Layout of ``DIR``:

``sweep.json``
    The manifest: spec (normalised), fingerprint, project version, columns, run count.
    Written (atomically) before any run starts; it marks ``DIR`` as a sweep folder.
``spec.toml``
    A verbatim copy of the spec file.
``runs.csv``
    Every planned run: id, index, parameters and the ``--set`` overrides that repeat it
    with ``cosim run``.
``summary.csv``
    One row per finished run, appended, flushed and fsynced as each run finishes. A row is
    always one physical line (line breaks and NULs in a cell are written as spaces), so the
    file is read line by line and each line is checked on its own (:meth:`SweepFolder.read_rows`).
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
import re
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import ScenarioError

MANIFEST = "sweep.json"
SPEC_COPY = "spec.toml"
PLAN = "runs.csv"
SUMMARY = "summary.csv"
DAMAGED = "summary.damaged.csv"
LOCK = ".lock"
FORMAT = 1
STATUSES = ("ok", "failed")
LISTED = 10  # damaged line numbers named in the repair message
_RUN_ID = re.compile(rb"(?=([0-9a-f]{12}))")  # every 12-hex-digit window of a line: a run id may be among them


class SweepLocked(RuntimeError):
    """Another ``cosim sweep`` holds the folder."""


def project_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cable-cosim")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


def columns(spec) -> list[str]:
    """The header of ``summary.csv``."""
    head = ["run_id", "index", "status"] + (["case"] if spec.cases else [])
    return head + list(spec.varied_keys) + list(spec.metrics) + ["seconds", "worker", "error"]


def fingerprint(spec, runs, scenarios) -> str:
    """SHA-256 of what the results depend on: the columns and every run's resolved scenario.

    A spec whose comments, name, description or figure options changed keeps its
    fingerprint; one that changes any run (or the base scenario behind it) does not.
    """
    import hashlib

    body = {"columns": columns(spec),
            "runs": [[r.run_id, s.to_dict()] for r, s in zip(runs, scenarios)]}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cell(value) -> str:
    """A CSV cell: floats round-trip exactly, ``None`` is empty."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def unbroken(text: str) -> str:
    """``text`` with line breaks and NULs as spaces: a cell of ``summary.csv`` never spans lines."""
    return text.replace("\r", " ").replace("\n", " ").replace("\x00", " ")


def csv_line(values) -> str:
    """One CSV record as the sweep's writer spells it (minimal quoting), ending in a newline."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def header_line(names) -> str:
    """A CSV header with every name quoted."""
    return ",".join(f'"{c}"' for c in names) + "\n"


def _is_number(text: str) -> bool:
    """Whether ``text`` is a number as :func:`cell` writes one: ``repr`` of a float, or an int."""
    try:
        return text == repr(float(text)) or text == str(int(text))
    except ValueError:
        return False


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a fsynced temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@dataclass
class _Scan:
    """``summary.csv`` read line by line."""

    rows: dict          # run_id -> row of its first good line
    good: list          # the good lines, in file order, as text with their newline
    damaged: list       # (line number, the line's bytes, why)
    canonical: bool     # the file is exactly the header and the good lines: nothing to repair


def _fields(line: bytes) -> list[str] | None:
    """The fields of one physical line read as exactly one CSV record; ``None`` if it is not one."""
    if b"\x00" in line:
        return None
    try:
        return next(csv.reader([line.decode("utf-8")], strict=True), [])
    except (UnicodeDecodeError, csv.Error):
        return None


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


class SweepFolder:
    """``DIR`` of one sweep: checked read-only first, then opened, locked and appended to."""

    def __init__(self, out: str | Path, spec, spec_text: str, runs, fp: str):
        self.out = Path(out)
        self.spec, self.spec_text, self.runs, self.fp = spec, spec_text, runs, fp
        self.header = columns(spec)
        self._planned = {r.run_id: self._identity(r) for r in runs}
        self.repaired = ""   # the one-line note of the last repair of summary.csv, if any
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
        if out.exists() and not out.is_dir():
            raise ScenarioError(f"--out {out}: exists and is not a folder")
        if not out.exists() or not any(not p.name.startswith(".") for p in out.iterdir()):
            return True
        mpath = out / MANIFEST
        if not mpath.is_file():
            raise ScenarioError(f"--out {out}: exists and is not a sweep folder (no {MANIFEST}); "
                                "choose a new or empty folder")
        try:
            old = json.loads(mpath.read_text())
            old_fp, old_spec = old["fingerprint"], old["spec"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ScenarioError(f"--out {out}: {MANIFEST} cannot be read ({e}); choose a new folder")
        version = project_version()
        if old.get("project_version") != version:
            raise ScenarioError(f"--out {out}: written by cable-cosim {old.get('project_version')}, "
                                f"this is {version}; results of two versions are not mixed, choose a new --out")
        if old_fp != self.fp:
            a, b = _flatten(old_spec), _flatten(self.spec.to_dict())
            ignore = ("name", "description", "base") + tuple(k for k in a if k.startswith("figures."))
            diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k) and k not in ignore]
            what = (f"differs in {', '.join(diff[:6])}" + (" ..." if len(diff) > 6 else "")) if diff else \
                "resolves to different runs (the base scenario or the project's defaults changed)"
            raise ScenarioError(f"--out {out}: holds sweep {old_spec.get('name')!r} from another spec; this spec "
                                f"{what}. Resume with the original (copied to {out / SPEC_COPY}) "
                                "or choose a new --out")
        if (out / SUMMARY).exists():
            self._scan()  # a header that is not this sweep's is refused before anything runs
        return False

    # -- writing -----------------------------------------------------------------------
    def open(self, command: str = "") -> dict[str, dict]:
        """Create or reopen ``DIR``, take its lock, repair ``summary.csv``; the rows already there."""
        new = self.check()
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock()
        if new or not (self.out / MANIFEST).is_file():
            write_atomic(self.out / SPEC_COPY, self.spec_text)
            write_atomic(self.out / PLAN, self._plan_csv())
            manifest = {"format": FORMAT, "name": self.spec.name, "description": self.spec.description,
                        "fingerprint": self.fp, "project_version": project_version(),
                        "spec_file": self.spec.source, "spec": self.spec.to_dict(), "runs": len(self.runs),
                        "columns": self.header, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                        "command": command}
            write_atomic(self.out / MANIFEST, json.dumps(manifest, indent=2, default=str) + "\n")
        path = self.out / SUMMARY
        if not path.is_file():
            write_atomic(path, header_line(self.header))
        rows = self.read_rows(repair=True)
        self._summary = open(path, "a", newline="", encoding="utf-8")
        return rows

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
        scan = self._scan()
        if repair and not scan.canonical:
            self._repair(scan)
        return scan.rows

    def _scan(self) -> "_Scan":
        """Read ``summary.csv`` line by line and sort its lines into good and damaged."""
        path = self.out / SUMMARY
        try:
            data = path.read_bytes()
        except OSError as e:
            raise ScenarioError(f"{path}: cannot be read ({e.strerror or e}); choose a new --out") from None
        expected = header_line(self.header)
        # physical lines, each with its newline; a torn last line has none
        parts = data.split(b"\n")
        lines = [x + b"\n" for x in parts[:-1]] + ([parts[-1]] if parts[-1] else [])
        if not lines:  # an empty file: nothing to lose, the header is written again
            return _Scan({}, [], [], canonical=False)
        if lines[0] != expected.encode() and _fields(lines[0].rstrip(b"\n")) != self.header:
            got = lines[0][:60].decode("utf-8", "replace").rstrip("\n")
            raise ScenarioError(f"{path}, line 1: expected the header of this sweep's {len(self.header)} columns "
                                f"({expected[:50].rstrip()}...), got {got!r}; refusing to guess which rows are "
                                f"whose: move the file away to re-run every run, or choose a new --out")
        rows, good, damaged, first = {}, [], [], {}
        for number, raw in enumerate(lines[1:], start=2):
            row, why = self._row(raw)
            if row is not None and row["run_id"] in rows:
                row, why = None, f"run_id {row['run_id']} again (first on line {first[row['run_id']]})"
            if row is None:
                damaged.append((number, raw, why))
                continue
            rows[row["run_id"]], first[row["run_id"]] = row, number
            good.append(raw.decode("utf-8"))
        return _Scan(rows, good, damaged, canonical=not damaged and lines[0] == expected.encode())

    def _row(self, raw: bytes) -> tuple[dict | None, str]:
        """One line of ``summary.csv`` as a row, or ``None`` and why it is damaged."""
        if not raw.endswith(b"\n"):
            return None, "torn last line (no newline at its end)"
        values = _fields(raw[:-1])
        if values is None:
            return None, "not one CSV record of UTF-8 text without NUL"
        if csv_line(values).encode() != raw:
            return None, "bad quoting (a stray quote, or a quoted field that does not end on its line)"
        if len(values) != len(self.header):
            return None, f"{len(values)} fields, expected {len(self.header)}"
        row = dict(zip(self.header, values))
        planned = self._planned.get(row["run_id"])
        if planned is None:
            return None, f"run_id {row['run_id']!r} is not one of this sweep's runs ({PLAN})"
        for c, v in planned.items():
            if row[c] != v:
                return None, f"{c} = {row[c]!r}, but run {row['run_id']} has {v!r} ({PLAN})"
        if row["status"] not in STATUSES:
            return None, f"status = {row['status']!r}, expected one of {', '.join(STATUSES)}"
        for c in (*self.spec.metrics, "seconds"):
            if (row[c] or c == "seconds") and not _is_number(row[c]):
                return None, f"{c} = {row[c]!r} is not a number"
        if not row["worker"] or (row["status"] == "ok") == bool(row["error"]):
            return None, f"status = {row['status']!r} with worker = {row['worker']!r} and error = {row['error']!r}"
        return row, ""

    def _repair(self, scan: "_Scan") -> None:
        """Move the damaged lines to ``summary.damaged.csv``, then rewrite ``summary.csv`` atomically."""
        path = self.out / SUMMARY
        if scan.damaged:
            # the damaged lines are safe in summary.damaged.csv before summary.csv loses them
            with open(self.out / DAMAGED, "ab") as f:
                stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
                f.write(f"# {stamp}: {len(scan.damaged)} damaged lines moved from {SUMMARY}\n".encode())
                for number, raw, why in scan.damaged:
                    f.write(f"# line {number}: {why}\n".encode() + raw + (b"" if raw.endswith(b"\n") else b"\n"))
                f.flush()
                os.fsync(f.fileno())
            _fsync_dir(self.out)
        write_atomic(path, header_line(self.header) + "".join(scan.good))
        if not scan.damaged:  # only the header's spelling or an empty file: nothing was lost
            return
        n = len(scan.damaged)
        numbers = ", ".join(str(number) for number, _, _ in scan.damaged[:LISTED]) + (", ..." if n > LISTED else "")
        # the planned runs named anywhere in a damaged line (a torn row may hold the next one) and not kept
        ids = {m.group(1).decode() for _, raw, _ in scan.damaged for m in _RUN_ID.finditer(raw)}
        rerun = len((ids & set(self._planned)) - set(scan.rows))
        self.repaired = (f"repaired {path}: {n} damaged row{'s' if n != 1 else ''} (line{'s' if n != 1 else ''} "
                         f"{numbers}) moved to {DAMAGED}; {rerun} run{'s' if rerun != 1 else ''} will be re-run")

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
