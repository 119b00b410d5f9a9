"""Writing a run's folder: results.csv, metrics.json, the resolved scenario and figures.

A run folder is published whole or not at all: its files are written into a staging
folder beside it and the staging folder is then renamed into place, so a folder with a
``metrics.json`` always holds one complete run, and an interrupted or failed run leaves
nothing. Where the folder is checked (before any simulation) and how it is replaced:
:class:`RunWriter`.
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import time
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from ..interrupt import INTERRUPT
from .files import folder_problem, os_problem


def _run_metrics(path: Path) -> bool:
    """A run's metrics.json: a JSON object (of at most 1 MiB) holding steps, backend and version."""
    if not _starts_with(path, b"{"):
        return False
    try:
        with open(path, "rb") as f:
            metrics = json.loads(f.read(2**20))
    except (OSError, ValueError):
        return False
    return isinstance(metrics, dict) and {"steps", "backend", "version"} <= metrics.keys()


# what a run writes into its folder, each by the bytes it starts with (metrics.json by its keys); `cosim run
# --force` clears these and nothing else (and a staging folder .partial-<pid> of these files, which an
# interrupted older version left)
_CSV, _PNG = b'"time","y1",', b"\x89PNG\r\n\x1a\n"
RUN_FILES = {"results.csv": _CSV, "results_open_loop.csv": _CSV, "metrics.json": _run_metrics, "scenario.toml":
             b"# Resolved scenario of a cosim run", "fig2_open_loop.png": _PNG, "fig3_4a_tracking.png": _PNG,
             "fig4b_error.png": _PNG, "fig5a_input.png": _PNG, "fig5b_sigma.png": _PNG}
STAGE = ".partial-"


def default_out_dir(root: str | Path = "runs") -> Path:
    """A new folder under ``./runs/`` named by date and time."""
    root = Path(root)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        cand = root / (stamp if i == 0 else f"{stamp}-{i}")
        if not cand.exists():
            return cand
    raise RuntimeError(f"no free run folder under {root}")


def csv_columns(result) -> dict:
    """The columns of ``results.csv`` by name, in order: time, y1..yN, v1..vN, F_ref, u, [u_cmd,] sigma, e.

    ``u`` is the input held over ``[t_n, t_n+1)``; a closed-loop run adds ``u_cmd``, the
    controller's command, which the actuator and the input delay turn into ``u``.
    """
    n = result.n
    cmd = {} if result.u_cmd is None else {"u_cmd": result.u_cmd}
    return {"time": result.t, **{f"y{i + 1}": result.x[:, i] for i in range(n)},
            **{f"v{i + 1}": result.x[:, n + i] for i in range(n)}, "F_ref": result.F_ref, "u": result.u, **cmd,
            "sigma": result.sigma, "e": result.error}


def write_csv(path: Path, result) -> None:
    """Quoted header, time first, one row per communication point (FMI cross-check style): :func:`csv_columns`."""
    columns = csv_columns(result)
    data = np.column_stack(list(columns.values()))
    with open(path, "w") as f:
        f.write(",".join(f'"{c}"' for c in columns) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.17g")


def _starts_with(path: Path, head: bytes) -> bool:
    """A regular file (not a link) whose first bytes are ``head``."""
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return False
        with open(path, "rb") as f:
            return f.read(len(head)) == head
    except OSError:
        return False


def zip_holding(name: str, text: bytes = b""):
    """A test of a file: a zip archive (a regular file) with the entry ``name``, whose first 1 MiB holds ``text``."""
    def check(path: Path) -> bool:
        import zipfile

        if not _starts_with(path, b"PK\x03\x04"):
            return False
        try:
            with zipfile.ZipFile(path) as z, z.open(name) as f:
                return text in f.read(2**20)
        except Exception:  # not a zip, no such entry, damaged: not ours
            return False
    return check


def is_stage(name: str) -> bool:
    """``.partial-<pid>``: the name of a staging folder inside a run folder."""
    return name.startswith(STAGE) and name[len(STAGE):].isdigit()


def _is_run_file(path: Path, files: dict = RUN_FILES) -> bool:
    """What a run wrote: a file of ``files`` with its first bytes, or a staging folder holding only such names.

    A staging folder's files may be cut short (the run was interrupted): their names and kind are checked.
    """
    if path.name in files:
        check = files[path.name]  # the bytes it starts with, or a test of the file
        return check(path) if callable(check) else _starts_with(path, check)
    return is_stage(path.name) and _holds_run_files(path, files)


def _holds_run_files(path: Path, files: dict) -> bool:
    """A folder (not a link) whose entries are all regular files named as ``files`` (an interrupted run's stage)."""
    if path.is_symlink() or not path.is_dir():
        return False
    try:
        return all(p.name in files and stat.S_ISREG(os.lstat(p).st_mode) for p in path.iterdir())
    except OSError:
        return False


def _in_the_way(stage: Path, files: dict) -> str | None:
    """Why the staging folder ``stage`` cannot be made (something that is not a run's stage is there), or None."""
    if not (stage.exists() or stage.is_symlink()) or _holds_run_files(stage, files):
        return None
    what = "a link" if stage.is_symlink() else "a folder holding other files" if stage.is_dir() else "a file"
    return f"{stage}, where the run stages its files, is taken by {what}; move it away"


class RunWriter:
    """Check a run folder now, stage its files later, and publish them together.

    Made before the simulation, it checks ``out_dir``: a folder that is empty, or that
    does not exist below a writable folder, or, with ``force``, one that holds only what
    an earlier run wrote (:data:`RUN_FILES`, each checked by its first bytes; metrics.json by its keys).
    Otherwise it raises
    :class:`~cosim.errors.ScenarioError` with one line naming the path and the reason.

    :meth:`open` makes the staging folder ``.<name>.partial-<pid>`` beside ``out_dir``;
    :meth:`publish` renames it to ``out_dir`` (an earlier run is renamed aside first and
    deleted after). Where ``out_dir`` cannot or should not be renamed (a mount point, the
    current folder, or a folder whose parent is not writable) the staging folder is
    ``out_dir/.partial-<pid>``, and its files are moved in one by one, ``metrics.json``
    last (an earlier run's ``metrics.json`` is deleted first). :meth:`discard` removes the
    staging folder and the parents :meth:`open` made.

    A subclass writing other files sets :attr:`files` (what ``force`` may clear) and
    :attr:`last` (the file that marks the folder complete).
    """

    files = RUN_FILES
    last = "metrics.json"

    def __init__(self, out_dir: str | Path, force: bool = False):
        self.out = Path(out_dir)
        self.force = force
        try:
            self.target = Path(os.path.realpath(self.out))
            self.existed = self.target.is_dir()
        except OSError as e:  # a name too long for the file system
            raise ScenarioError(f"--out {self.out}: {os_problem(e)}") from None
        self.stage: Path | None = None
        self.published = False
        self._made: list[Path] = []
        # a folder that is a mount point, the current folder (or holds it), or sits in an unwritable folder stays
        self.beside = not self.existed or (os.access(self.target.parent, os.W_OK | os.X_OK)
                                           and not os.path.ismount(self.target)
                                           and not Path.cwd().resolve().is_relative_to(self.target))
        self.check()

    @property
    def planned_stage(self) -> Path:
        """Where :meth:`open` stages the files: ``.<name>.partial-<pid>`` beside ``out``, or ``out/.partial-<pid>``."""
        if self.beside:
            return self.target.parent / f".{self.target.name}.partial-{os.getpid()}"
        return self.target / f"{STAGE}{os.getpid()}"

    def check(self) -> None:
        """Raise :class:`~cosim.errors.ScenarioError` unless a run can be published to ``out``."""
        where = f"--out {self.out}"
        problem = folder_problem(self.target)
        if problem is not None:
            raise ScenarioError(f"{where}: {problem}")
        names = sorted(n for n in (os.listdir(self.target) if self.target.is_dir() else [])
                       if self.stage is None or self.target / n != self.stage)
        if names and not self.force:
            raise ScenarioError(f"{where}: the folder is not empty (it holds {names[0]}); give --force to replace "
                                f"an earlier run there, or choose another folder")
        # a name a run never writes first, then a file of a run's name that a run did not write
        other = sorted((n for n in names if not _is_run_file(self.target / n, self.files)),
                       key=lambda n: (n in self.files, n))
        if other:
            raise ScenarioError(f"{where}: --force clears only what a run writes ({', '.join(self.files)}, "
                                f"as a run writes them), but the folder also holds {other[0]}")
        try:
            problem = None if self.stage is not None else _in_the_way(self.planned_stage, self.files)
        except OSError as e:  # .NAME.partial-<pid> too long where NAME is not
            problem = os_problem(e)
        if problem is not None:
            raise ScenarioError(f"{where}: {problem}")

    def open(self) -> Path:
        """Make the staging folder (and the missing parents of ``out``); returns it."""
        if self.beside:
            missing = [p for p in self.target.parents if not p.exists()]
            for p in reversed(missing):
                p.mkdir()
                self._made.append(p)
        stage = self.planned_stage
        problem = _in_the_way(stage, self.files)  # checked before the run; something may have come since
        if problem is not None:
            raise ScenarioError(f"--out {self.out}: {problem}")
        if stage.is_dir():  # an interrupted run's files, of a process that had our pid
            shutil.rmtree(stage)
        stage.mkdir()
        self.stage = stage
        return self.stage

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_text(self, name: str, text: str) -> Path:
        p = self.path(name)
        p.write_text(text, encoding="utf-8")
        return p

    def write_json(self, name: str, obj) -> Path:
        return self.write_text(name, json.dumps(obj, indent=2, sort_keys=True) + "\n")

    def publish(self) -> Path:
        """Put the staged run in place of ``out``, unless an interrupt arrived (then ``KeyboardInterrupt``)."""
        # signals are only recorded from here on: the folder is never left half-replaced
        with INTERRUPT.deferred():
            INTERRUPT.check()
            self.check()  # nothing but an earlier run may have appeared in the meantime
            if not self.beside:
                self._publish_inside()
            elif self.target.is_dir() and os.listdir(self.target):
                old = self.target.parent / f".{self.target.name}.old-{os.getpid()}"
                os.rename(self.target, old)
                os.rename(self.stage, self.target)
                shutil.rmtree(old, ignore_errors=True)
            else:  # a new folder, or over an empty one
                os.rename(self.stage, self.target)
            self.published = True
            self._made.clear()
            self.out = self._reaching()
        return self.out

    def _reaching(self) -> Path:
        """``out`` as given if it leads to the folder written, else that folder's real path.

        ``a/../b/../c`` with ``b`` missing names ``c`` for :func:`os.path.realpath`, but no shell can open it.
        """
        try:
            if os.path.samefile(self.out, self.target):
                return self.out
        except OSError:
            pass
        return self.target

    def _publish_inside(self) -> None:
        # an earlier run's metrics.json (self.last) goes first, ours comes last
        earlier = sorted((n for n in os.listdir(self.target) if n != self.stage.name),
                         key=lambda n: n != self.last)
        for name in earlier:
            p = self.target / name
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        names = sorted(os.listdir(self.stage), key=lambda n: n == self.last)
        for name in names:
            os.replace(self.stage / name, self.target / name)
        self.stage.rmdir()

    def discard(self) -> None:
        """Remove the staging folder and the parents :meth:`open` made; ``out`` stays as it was."""
        with INTERRUPT.deferred():
            if self.stage is not None and not self.published:
                shutil.rmtree(self.stage, ignore_errors=True)
            for p in reversed(self._made):
                try:
                    p.rmdir()
                except OSError:
                    break
            self._made.clear()

    def leftovers(self) -> list[Path]:
        """What a failed or interrupted run left that was not there before (the staging folder, if removing it failed)."""
        if self.published or self.stage is None:
            return []
        return [p for p in (self.stage, *self._made) if p.exists()]
