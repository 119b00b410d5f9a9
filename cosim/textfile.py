"""Reading a user's file (a scenario, a spec, a force CSV, a cross-check CSV): one clear error.

Only a regular file is read, and at most :data:`MAX_BYTES` of it: ``/dev/zero``, a FIFO
(which would block until a writer comes) or a folder is refused before a byte is read.
What a message quotes of a user's value is cut by :func:`shown`.
"""
from __future__ import annotations

import os
import stat

from .errors import ScenarioError

MAX_BYTES = 16 * 2**20   # the largest file a user names that is read [bytes]
SHOWN = 80               # characters of a value quoted in a message

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class Refused(OSError):
    """The file is not read: ``strerror`` says why (not a regular file, larger than the bound, ...)."""


def read_bytes(path, limit: int = MAX_BYTES) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them; else :class:`OSError`.

    Opened without blocking (a FIFO would wait for a writer), then checked with ``fstat``
    on what was opened, so the file cannot be swapped between the check and the read;
    the read stops one byte past ``limit`` (a file in /proc says its size is 0).
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
            raise Refused(f"{kind}, not a regular file")
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(2**20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    finally:
        os.close(fd)
    if size > limit:
        raise Refused(f"larger than the {limit // 2**20} MiB a file may have here")
    return b"".join(chunks)


def read_text(path, unreadable: str, not_utf8: str, has_nul: str) -> str:
    """The UTF-8 text of ``path`` (a BOM is dropped, :func:`read_bytes`); else one :class:`ScenarioError` line.

    The messages are format strings: ``unreadable`` gets ``{reason}``, ``not_utf8`` gets
    ``{byte}`` and ``{offset}`` (of the first bad byte), ``has_nul`` gets ``{offset}``.
    """
    try:
        text = read_bytes(path).decode("utf-8-sig")
    except OSError as e:
        raise ScenarioError(unreadable.format(reason=e.strerror or e))
    except UnicodeDecodeError as e:
        raise ScenarioError(not_utf8.format(byte=f"0x{e.object[e.start]:02x}", offset=e.start))
    except ValueError as e:  # a NUL in the path
        raise ScenarioError(unreadable.format(reason=e))
    if "\x00" in text:
        raise ScenarioError(has_nul.format(offset=text.index("\x00")))
    return text


def shown(value, limit: int = SHOWN) -> str:
    """``repr(value)``, cut to about ``limit`` characters with how long it was (a key may be megabytes long)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text):,} characters)"

