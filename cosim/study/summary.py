"""``summary.csv`` of a sweep folder: how a row is written, and how the file is read back and repaired.

A row is always one physical line (line breaks and NULs in a cell are written as
spaces), so the file is read line by line and each line is checked on its own
(:meth:`SummaryCsv.scan`); a resume moves the damaged lines to ``summary.damaged.csv``
(:meth:`SummaryCsv.repair`). The folder around it: :mod:`cosim.study.store`.
"""
from __future__ import annotations

import csv
import io
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import ScenarioError
from ..output.files import fsync_dir, write_file

SUMMARY = "summary.csv"
DAMAGED = "summary.damaged.csv"
PLAN = "runs.csv"
STATUSES = ("ok", "failed")
PROVENANCE = "worker_fingerprint"  # the column a store written before it lacks
LISTED = 10  # damaged line numbers named in the repair message
BOM = b"\xef\xbb\xbf"  # the UTF-8 byte order mark a spreadsheet may put first: not part of the header
_RUN_ID = re.compile(rb"(?=([0-9a-f]{12}))")  # every 12-hex-digit window of a line: a run id may be among them


def plain_line(raw: bytes) -> bytes:
    """One physical line as the sweep writes it: a CRLF ending (a spreadsheet's) read as LF.

    A cell never holds a carriage return (:func:`unbroken`), so one before the newline ends the line.
    """
    return raw[:-2] + b"\n" if raw.endswith(b"\r\n") else raw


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


@dataclass
class Scan:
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


class SummaryCsv:
    """``summary.csv`` in ``folder``: rows of ``header``, one per planned run.

    ``planned`` maps each planned run id to the cells that say which run it is (index,
    case, parameters, as the writer spells them); ``metrics`` are the columns that
    hold numbers, besides ``seconds``. ``legacy`` is the header of the same sweep's store
    before :data:`PROVENANCE`: its rows are read with that column empty.
    """

    def __init__(self, folder: Path, header: list[str], planned: dict[str, dict[str, str]], metrics,
                 legacy: list[str] | None = None):
        self.folder, self.header, self.planned, self.metrics = Path(folder), header, planned, tuple(metrics)
        self.legacy = legacy or header
        self.path = self.folder / SUMMARY

    def _header_of(self, first: bytes) -> list[str] | None:
        """Which header the first line (plain, with its newline) is: ours, the legacy one, or ``None``."""
        for header in (self.header, self.legacy):
            if first == header_line(header).encode() or _fields(first.rstrip(b"\n")) == header:
                return header
        return None

    def _read(self, first_line: bool = False) -> bytes:
        """The bytes of ``summary.csv`` (only its first line with ``first_line``)."""
        try:
            with open(self.path, "rb") as f:
                return f.readline() if first_line else f.read()
        except OSError as e:
            raise ScenarioError(f"{self.path}: cannot be read ({e.strerror or e}); choose a new --out") from None

    def check_header(self, first: bytes | None = None) -> None:
        """Refuse a ``summary.csv`` whose first line is not this sweep's header (an empty file passes).

        ``first`` is the first line, with its newline; read from the file if ``None``.
        """
        first = self._read(first_line=True) if first is None else first
        first = plain_line(first.removeprefix(BOM))
        expected = header_line(self.header)
        if first and self._header_of(first) is None:
            got = first[:60].decode("utf-8", "replace").rstrip("\n")
            raise ScenarioError(f"{self.path}, line 1: expected the header of this sweep's {len(self.header)} columns "
                                f"({expected[:50].rstrip()}...), got {got!r}; refusing to guess which rows are "
                                f"whose: move the file away to re-run every run, or choose a new --out")

    def scan(self) -> Scan:
        """Read ``summary.csv`` line by line and sort its lines into good and damaged."""
        data = self._read()
        expected = header_line(self.header)
        plain = not data.startswith(BOM)  # nothing to rewrite: no BOM, no CRLF, the header as written
        data = data.removeprefix(BOM)
        # physical lines, each with its newline; a torn last line has none
        parts = data.split(b"\n")
        lines = [x + b"\n" for x in parts[:-1]] + ([parts[-1]] if parts[-1] else [])
        if not lines:  # an empty file: nothing to lose, the header is written again
            return Scan({}, [], [], canonical=False)
        self.check_header(lines[0])
        header = self._header_of(plain_line(lines[0]))
        plain = plain and header is self.header
        rows, good, damaged, first = {}, [], [], {}
        for number, raw in enumerate(lines[1:], start=2):
            line = plain_line(raw)
            plain = plain and line is raw
            row, why = self.row(line, header)
            if row is not None and row["run_id"] in rows:
                row, why = None, f"run_id {row['run_id']} again (first on line {first[row['run_id']]})"
            if row is None:
                damaged.append((number, raw, why))
                continue
            rows[row["run_id"]], first[row["run_id"]] = row, number
            if header is not self.header:  # a legacy row: the column it lacks, empty
                row = rows[row["run_id"]] = {c: row.get(c, "") for c in self.header}
                line = csv_line(row.values()).encode()
            good.append(line.decode("utf-8"))
        return Scan(rows, good, damaged, canonical=plain and not damaged and lines[0] == expected.encode())

    def row(self, raw: bytes, header: list[str] | None = None) -> tuple[dict | None, str]:
        """One line of ``summary.csv`` (of ``header``, ours by default) as a row, or ``None`` and why it is damaged."""
        header = header or self.header
        if not raw.endswith(b"\n"):
            return None, "torn last line (no newline at its end)"
        values = _fields(raw[:-1])
        if values is None:
            return None, "not one CSV record of UTF-8 text without NUL"
        if csv_line(values).encode() != raw:
            return None, "bad quoting (a stray quote, or a quoted field that does not end on its line)"
        if len(values) != len(header):
            return None, f"{len(values)} fields, expected {len(header)}"
        row = dict(zip(header, values))
        planned = self.planned.get(row["run_id"])
        if planned is None:
            return None, f"run_id {row['run_id']!r} is not one of this sweep's runs ({PLAN})"
        for c, v in planned.items():
            if row[c] != v:
                return None, f"{c} = {row[c]!r}, but run {row['run_id']} has {v!r} ({PLAN})"
        if row["status"] not in STATUSES:
            return None, f"status = {row['status']!r}, expected one of {', '.join(STATUSES)}"
        for c in (*self.metrics, "seconds"):
            if (row[c] or c == "seconds") and not _is_number(row[c]):
                return None, f"{c} = {row[c]!r} is not a number"
        if not row["worker"] or (row["status"] == "ok") == bool(row["error"]):
            return None, f"status = {row['status']!r} with worker = {row['worker']!r} and error = {row['error']!r}"
        return row, ""

    def repair(self, scan: Scan) -> str:
        """Move the damaged lines to ``summary.damaged.csv``, then rewrite ``summary.csv`` atomically.

        Returns the one-line note of what was moved, or ``""`` if nothing was lost.
        """
        path = self.path
        if scan.damaged:
            # the damaged lines are safe in summary.damaged.csv before summary.csv loses them
            with open(self.folder / DAMAGED, "ab") as f:
                stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
                f.write(f"# {stamp}: {len(scan.damaged)} damaged lines moved from {SUMMARY}\n".encode())
                for number, raw, why in scan.damaged:
                    f.write(f"# line {number}: {why}\n".encode() + raw + (b"" if raw.endswith(b"\n") else b"\n"))
                f.flush()
                os.fsync(f.fileno())
            fsync_dir(self.folder)
        write_file(path, header_line(self.header) + "".join(scan.good))
        if not scan.damaged:  # only the header's spelling or an empty file: nothing was lost
            return ""
        n = len(scan.damaged)
        numbers = ", ".join(str(number) for number, _, _ in scan.damaged[:LISTED]) + (", ..." if n > LISTED else "")
        # the planned runs named anywhere in a damaged line (a torn row may hold the next one) and not kept
        ids = {m.group(1).decode() for _, raw, _ in scan.damaged for m in _RUN_ID.finditer(raw)}
        rerun = len((ids & set(self.planned)) - set(scan.rows))
        return (f"repaired {path}: {n} damaged row{'s' if n != 1 else ''} (line{'s' if n != 1 else ''} "
                f"{numbers}) moved to {DAMAGED}; {rerun} run{'s' if rerun != 1 else ''} will be re-run")
