"""The files a sweep's runs need, read once by the client and sent with the tasks.

Today that is each ``[[disturbance]] kind = "csv"`` file. The client reads and checks each
file once, before anything is written (a bad one is one line, exit 2); each task carries the
text of the files its run names, and the worker reads them from the task only
(:func:`cosim.loop.signals.given_files`), never from a disk it may not share with the client.
The fingerprint of the sweep covers each file's content (:func:`digests`): a file changed
between two invocations of one sweep is refused, naming it.
"""
from __future__ import annotations

import hashlib


def names(scenario) -> list[tuple[str, str]]:
    """``(path, key)`` of every file ``scenario``'s run reads."""
    return [(d.file, f"disturbance[{i}].file") for i, d in enumerate(scenario.disturbance) if d.kind == "csv"]


def read_files(scenarios) -> dict[str, str]:
    """Path -> text of every file the runs of ``scenarios`` read, each read and checked once."""
    from ..loop.signals import force_csv_text, read_force_csv

    texts: dict[str, str] = {}
    for s in scenarios:
        for path, key in names(s):
            if path not in texts:
                texts[path] = force_csv_text(path, key)
                read_force_csv(path, key, texts[path])  # a bad file is refused here, before any run
    return texts


def digests(texts: dict[str, str]) -> dict[str, str]:
    """Path -> SHA-256 of the content read."""
    return {path: hashlib.sha256(text.encode("utf-8")).hexdigest() for path, text in sorted(texts.items())}


def carried(scenario, texts: dict[str, str]) -> tuple[tuple[str, str], ...]:
    """The ``(path, text)`` pairs a task of ``scenario`` carries."""
    return tuple((path, texts[path]) for path, _ in names(scenario))


def changed(old: object, new: dict[str, str]) -> str | None:
    """The first file whose digest in a manifest's ``files`` (``old``) differs from ``new``; ``None`` if none."""
    if not isinstance(old, dict):
        return None
    for path, digest in new.items():
        if path in old and old[path] != digest:
            return path
    return None
