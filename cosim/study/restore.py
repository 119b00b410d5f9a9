"""What a resume puts back in a sweep folder: ``spec.toml`` and ``runs.csv``, from the manifest and the plan.

``spec.toml`` is the spec's text with its ``base`` made absolute (:func:`spec_copy`), so the
copy resumes the sweep from any folder, as the refusal of a changed spec advises. ``runs.csv``
is rewritten when it is missing or no longer holds the plan's rows; one saved by a spreadsheet
(CRLF line endings, a UTF-8 BOM, the header unquoted) holds the same rows and is left as it is.
"""
from __future__ import annotations

import csv
import io
import json
import re

from .summary import BOM, plain_line

# a `base = "..."` or `base = '...'` line: the value is what spec_copy replaces
_BASE = re.compile(r"""^([ \t]*base[ \t]*=[ \t]*)("(?:[^"\\\n]|\\.)*"|'[^'\n]*')""", re.M)


def _tables(text: str) -> dict | None:
    try:
        import tomllib
    except ImportError:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        tables = tomllib.loads(text)
    except (ValueError, RecursionError):
        return None
    return tables if isinstance(tables.get("sweep"), dict) else None


def spec_copy(text: str, base: str | None) -> str:
    """``text`` of a spec whose ``sweep.base`` resolved to the absolute path ``base``, with that path written
    in place of the one given: the one line of ``base`` changes, comments and layout stay.

    A spec whose ``base`` cannot be found on its own line (a dotted key, an inline table) is
    written as TOML from its tables; text that is not a TOML spec is returned as it is.
    """
    tables = _tables(text)
    if base is None or tables is None or tables["sweep"].get("base") in (None, base):
        return text
    wanted = {**tables, "sweep": {**tables["sweep"], "base": base}}
    quoted = json.dumps(base, ensure_ascii=False)  # a JSON string is a TOML basic string
    for m in _BASE.finditer(text):
        new = text[:m.start(2)] + quoted + text[m.end(2):]
        if _tables(new) == wanted:
            return new
    import tomli_w

    try:
        return "# the spec of this sweep, its base made absolute\n" + tomli_w.dumps(wanted)
    except (TypeError, ValueError):  # pragma: no cover - TOML read back is TOML-ready
        return text


def records(data: bytes) -> list[list[str]] | None:
    """The CSV records of ``data``, read with CRLF or LF line endings and without a UTF-8 BOM;
    ``None`` if it is not UTF-8 CSV."""
    lines = [plain_line(x) for x in data.removeprefix(BOM).split(b"\n")]
    lines = [x + b"\n" for x in lines[:-1]] + lines[-1:]
    try:
        return list(csv.reader(io.StringIO(b"".join(lines).decode("utf-8")), strict=True))
    except (UnicodeDecodeError, csv.Error):
        return None


def same_rows(data: bytes, text: str) -> bool:
    """Whether the bytes of a file read as the same CSV records as ``text`` (and quoted fields as unquoted)."""
    got = records(data)
    return got is not None and got == records(text.encode("utf-8"))
