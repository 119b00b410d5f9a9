"""What every command shares: the one-line error, ``--set`` overrides, printed paths, what an interrupt left."""
from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import ScenarioError
from ..interrupt import INTERRUPT


def fail(prog: str, problems, status: int = 2) -> int:
    """Print each problem as one line ``PROG: error: ...`` on stderr; returns ``status`` (2: bad usage)."""
    for p in problems:
        print(f"{prog}: error: {p}", file=sys.stderr)
    return status


def parse_overrides(items) -> dict:
    """``["controller.W=3000", ...]`` -> ``{"controller.W": 3000, ...}``: values are TOML, bare words strings."""
    from ..api.arguments import DOTTED_KEY, require
    from ..scenario.load import tomllib

    out = {}
    for text in items:
        if "=" not in text:
            raise ScenarioError(f"--set {text!r}: expected key=value, e.g. controller.W=3000")
        key, raw = (part.strip() for part in text.split("=", 1))
        require([("--set key", key, DOTTED_KEY)])
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except (ValueError, RecursionError):  # not TOML (TOMLDecodeError is a ValueError): a bare word
            out[key] = raw
    return out


def print_path(path) -> None:
    """Print ``path`` as its bytes: a name that is not UTF-8 is printed as the shell can open it."""
    try:
        print(path)
    except UnicodeEncodeError:  # stdout is strict UTF-8 (in a UTF-8 locale): the bytes, as the file system has them
        sys.stdout.flush()
        sys.stdout.buffer.write(os.fsencode(path) + b"\n")
        sys.stdout.buffer.flush()


def interrupted(prog: str, out: Path, writer) -> int:
    """Say what an interrupted run left in ``out``; the exit status 130 (SIGINT) or 143 (SIGTERM)."""
    leftovers = [] if writer is None else writer.leftovers()
    if writer is not None and writer.published:
        left = f"the run had finished: {out} holds it complete"
    elif leftovers:
        left = f"nothing was published to {out}, but {', '.join(map(str, leftovers))} is left: delete it"
    elif writer is not None and writer.existed:
        left = f"nothing was written; {out} is as it was"
    else:
        left = f"nothing was written ({out} was not made)"
    print(f"{prog}: interrupted ({INTERRUPT.name}); {left}", file=sys.stderr)
    return INTERRUPT.status
