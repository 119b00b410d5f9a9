"""Reading a user's text file (a scenario, a spec, a force CSV): UTF-8, no NUL, one clear error."""
from __future__ import annotations

from pathlib import Path

from .errors import ScenarioError


def read_text(path, unreadable: str, not_utf8: str, has_nul: str) -> str:
    """The UTF-8 text of ``path`` (a BOM is dropped); else one :class:`ScenarioError` line.

    The messages are format strings: ``unreadable`` gets ``{reason}``, ``not_utf8`` gets
    ``{byte}`` and ``{offset}`` (of the first bad byte), ``has_nul`` gets ``{offset}``.
    """
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise ScenarioError(unreadable.format(reason=e.strerror or e))
    except UnicodeDecodeError as e:
        raise ScenarioError(not_utf8.format(byte=f"0x{e.object[e.start]:02x}", offset=e.start))
    if "\x00" in text:
        raise ScenarioError(has_nul.format(offset=text.index("\x00")))
    return text
