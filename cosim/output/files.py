"""Files written whole or not at all, and why a folder or a file cannot be written (checked before anything runs)."""
from __future__ import annotations

import os
from pathlib import Path

from ..interrupt import INTERRUPT


def _not_writable(folder: Path) -> str:
    """Why the existing ``folder`` takes no new files."""
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return f"{folder} is on a read-only file system"
    except OSError:
        pass
    return f"{folder} is not writable (no write permission)"


def os_problem(e: OSError) -> str:
    """An OSError as a reason (``File name too long: PATH``), without its errno."""
    return f"{e.strerror or e}: {e.filename}" if e.filename is not None else str(e.strerror or e)


def folder_problem(folder: str | Path, must_exist: bool = False) -> str | None:
    """Why files cannot be written into ``folder`` (created with its parents unless ``must_exist``), or None."""
    try:
        return _folder_problem(Path(os.path.abspath(folder)), must_exist)
    except OSError as e:  # a name too long for the file system, ...
        return os_problem(e)


def _folder_problem(folder: Path, must_exist: bool) -> str | None:
    # the nearest existing path on the way up decides
    near = folder
    while not (near.exists() or near.is_symlink()) and near != near.parent:
        near = near.parent
    if near.is_symlink() and not near.exists():
        return f"{near} is a broken symbolic link"
    if not near.is_dir():
        return f"{near} is a file, not a folder"
    if near != folder and must_exist:
        return f"the folder {folder} does not exist"
    if not os.access(near, os.W_OK | os.X_OK):
        return _not_writable(near)
    return _cannot_make_in(near)


def _cannot_make_in(folder: Path) -> str | None:
    """Why nothing can be made in the existing, accessible ``folder`` (/proc, /sys: root may "write"
    there, yet no file can be made), found by making and removing an empty folder; else None."""
    import tempfile

    try:
        probe = tempfile.mkdtemp(prefix=".cosim-probe-", dir=folder)
    except OSError as e:
        return f"nothing can be made in {folder} ({e.strerror or e})"
    with INTERRUPT.deferred():
        os.rmdir(probe)
    return None


def file_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be written as a file (its folder must exist), or None."""
    path = Path(path)
    if path.is_dir():
        return "is a folder, not a file"
    problem = folder_problem(path.parent, must_exist=True)
    if problem is None and path.exists() and not os.access(path, os.W_OK):
        problem = f"{path} is not writable"
    return problem


def write_file(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` whole or not at all, durably.

    The text goes to a file beside ``path``, is fsynced, and is renamed over ``path``; the
    folder is fsynced after. An interrupt that arrived before the rename leaves ``path`` as it was.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        with INTERRUPT.deferred():
            INTERRUPT.check()
            os.replace(tmp, path)
        fsync_dir(path.parent)
    finally:
        with INTERRUPT.deferred():
            tmp.unlink(missing_ok=True)


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in the folder ``path`` durable (where the OS allows)."""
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
