"""The shipped scenarios and sweep specs, by name: ``robust`` is ``cosim/scenarios/robust.toml``.

They are package data, so ``cosim run robust`` works after ``pip install`` from any folder
(the repository's ``scenarios/`` is a link to the same files). The rule every command and
:func:`cosim.run`/:func:`cosim.sweep` follow: a text holding a ``/`` or ending in ``.toml``
is a file's path; any other is a shipped name, and an unknown name is refused in one line
listing the names.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import ScenarioError

# the shipped TOML files, beside this room
SHIPPED = Path(__file__).resolve().parent.parent / "scenarios"


def is_path(text: str) -> bool:
    """Whether ``text`` names a file (it holds a path separator or ends in ``.toml``), not a shipped name."""
    seps = {"/", os.sep, os.altsep} - {None}
    return any(s in text for s in seps) or text.endswith(".toml")


def names() -> list[str]:
    """The shipped names, sorted: the scenarios, then the sweep specs (``sweep-*``)."""
    found = [p.stem for p in SHIPPED.glob("*.toml") if p.is_file()]
    return sorted(found, key=lambda n: (n.startswith("sweep-"), n))


def summary(name: str) -> str:
    """The first comment line of the shipped ``name``, without its ``#``."""
    for line in (SHIPPED / f"{name}.toml").read_text(encoding="utf-8").splitlines():
        if line.startswith("#") and line.lstrip("#").strip():
            return line.lstrip("#").strip()
    return ""


def resolve(text: str, what: str = "scenario") -> Path:
    """The file ``text`` names: itself if it is a path (:func:`is_path`), else the shipped file of that name.

    Raises
    ------
    ScenarioError
        ``text`` is neither a path nor a shipped name: one line that lists the names.
    """
    if is_path(text):
        return Path(text)
    if text in names():
        # a shipped sweep spec is named sweep-*, a shipped scenario is not: the wrong kind is told in one line
        if (what == "sweep spec") != text.startswith("sweep-"):
            right = "a sweep spec: cosim sweep NAME --out DIR" if what != "sweep spec" else "a scenario: cosim run NAME"
            raise ScenarioError(f"{what} {text!r}: the shipped {text} is {right.replace('NAME', text)}")
        return SHIPPED / f"{text}.toml"
    raise ScenarioError(f"{what} {text!r}: not a shipped name, which are {', '.join(names())} "
                        f"(a file's path holds a '/' or ends in .toml, e.g. ./{text})")


def load(text: str | None, overrides: dict | None = None, **flags):
    """:func:`cosim.scenario.load.load_scenario` of the scenario ``text`` names (a path or a shipped name; None: the paper's)."""
    from .load import load_scenario

    if text is None:
        return load_scenario(None, overrides, **flags)
    return load_scenario(resolve(text), overrides, source=None if is_path(text) else text, **flags)
