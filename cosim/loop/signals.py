"""Signals a run precomputes on its time grid: reference, disturbance forces, measurement noise."""
from __future__ import annotations

import contextlib
import csv
import functools
import io
import math

import numpy as np

from ..errors import ScenarioError, WorkerUnfit
from ..textfile import read_text


def time_grid(scenario) -> np.ndarray:
    """``t_n = t0 + n h`` for ``n = 0..steps``: no accumulated drift."""
    sim = scenario.simulation
    return sim.start + sim.step * np.arange(scenario.steps + 1)


def reference_grid(scenario, t: np.ndarray, chunk: int = 1 << 15) -> np.ndarray:
    """``F*, F*', ..., F*^(2N)`` on ``t``, shape ``(len(t), 2N + 1)``, evaluated in chunks.

    Each chunk is evaluated on the moves that overlap it only (before and after them ``F*``
    holds), so the cost grows with ``len(t)`` plus the number of segments, not their product.
    """
    from controller import Schedule

    n = scenario.n
    ref = scenario.reference
    out = np.zeros((len(t), 2 * n + 1))
    if not ref.segments:
        out[:, 0] = ref.F0
        return out
    segments = _moves(scenario)
    starts = np.array([s[0] for s in segments])
    ends = np.array([s[1] for s in segments])
    for i in range(0, len(t), chunk):
        tc = t[i:i + chunk]
        # the moves with t_end > t_first and t_start < t_last; none: F* holds the last F_to
        j0 = int(np.searchsorted(ends, tc[0], side="right"))
        j1 = max(j0, int(np.searchsorted(starts, tc[-1], side="left")))
        if j0 == j1:
            out[i:i + chunk, 0] = segments[j0 - 1][3] if j0 > 0 else ref.F0
            continue
        with np.errstate(over="ignore"):  # Schedule also differentiates past 2N (unused), overflowing for large N
            schedule = Schedule(tuple(segments[j0:j1]), order=2 * n)
        out[i:i + chunk] = schedule.evaluate(tc, 2 * n)
    return out


def _moves(scenario) -> list:
    """``reference.segments`` as moves ``(t_start, t_end, F_from, F_to)``, each from where the last ended."""
    segments, F = [], scenario.reference.F0
    for t0, t1, F1 in scenario.reference.segments:
        segments.append((t0, t1, F, F1))
        F = F1
    return segments


def reference_schedule(scenario):
    """The :class:`controller.Schedule` of the whole reference (not cut at ``simulation.stop``); ``None`` if it holds."""
    from controller import Schedule

    if not scenario.reference.segments:
        return None
    with np.errstate(over="ignore"):  # Schedule also differentiates past 2N (unused), overflowing for large N
        return Schedule(tuple(_moves(scenario)), order=2 * scenario.n)


def reference_bounds(scenario) -> np.ndarray:
    """Bounds of ``|F*|, |F*'|, ..., |F*^(2N)|`` over the whole reference, shape ``(2N + 1,)``.

    A move of ``Delta F`` over ``T`` seconds has ``|F*^(i)| = |Delta F| |psi^(i)(tau)| / T^i``
    (:mod:`controller.reference`); ``max |psi^(i)|`` is taken on 257 points of one unit move.
    Raises :class:`ScenarioError` naming the first move whose bound is not a finite float64.
    """
    order = 2 * scenario.n
    ref = scenario.reference
    out = np.zeros(order + 1)
    out[0] = max([abs(ref.F0)] + [abs(s[2]) for s in ref.segments])
    if not ref.segments:
        return out
    psi = _psi_peaks(order)
    seg = np.asarray(ref.segments, dtype=float)
    with np.errstate(all="ignore"):
        dur = seg[:, 1] - seg[:, 0]
        dF = np.abs(np.diff(seg[:, 2], prepend=ref.F0))
        for i in range(1, order + 1):
            bound = np.where(dF == 0.0, 0.0, dF * psi[i] / dur ** i)
            bad = ~np.isfinite(bound)
            if bad.any():
                j = int(np.argmax(bad))
                raise ScenarioError(
                    f"reference.segments[{j}] = {list(ref.segments[j])!r} is out of range: F*^({i}) of this move "
                    f"({dF[j]:g} m over {dur[j]:g} s) is not a finite float64; expected a longer or smaller move")
            out[i] = bound.max()
    return out


@functools.lru_cache(maxsize=None)
def _psi_peaks(order: int) -> np.ndarray:
    """``max |psi^(i)|`` on ``[0, 1]`` for ``i = 0..order``: one unit move, on 257 points."""
    from controller import Schedule

    with np.errstate(over="ignore"):  # Schedule also differentiates past 2N (unused), overflowing for large N
        unit = Schedule(((0.0, 1.0, 0.0, 1.0),), order=order)
    peaks = np.abs(unit.evaluate(np.linspace(0.0, 1.0, 257), order)).max(axis=0)
    peaks.flags.writeable = False
    return peaks


def disturbance_bounds(scenario) -> np.ndarray | None:
    """The largest force each mass can get, ``sum |amplitude|`` or ``max |force|`` of a CSV; ``None`` if none."""
    if not scenario.disturbance:
        return None
    out = np.zeros(scenario.n)
    for i, d in enumerate(scenario.disturbance):
        if d.kind == "csv":
            out[d.mass - 1] += np.max(np.abs(read_force_csv(d.file, f"disturbance[{i}].file")[1]))
        else:
            out[d.mass - 1] += abs(d.amplitude)
    return out


def disturbance_grid(scenario, t: np.ndarray) -> np.ndarray | None:
    """External forces on each mass, sampled at ``t`` and held over each step; ``None`` if there are none."""
    if not scenario.disturbance:
        return None
    out = np.zeros((len(t), scenario.n))
    for i, d in enumerate(scenario.disturbance):
        on = (t >= d.start) & (t < d.stop)
        if d.kind == "step":
            force = np.where(on, d.amplitude, 0.0)
        elif d.kind == "sine":
            force = np.where(on, d.amplitude * np.sin(2 * math.pi * d.frequency * (t - d.start) + d.phase), 0.0)
        else:
            times, values = read_force_csv(d.file, f"disturbance[{i}].file")
            force = np.where(on, np.interp(t, times, values), 0.0)
        out[:, d.mass - 1] += force
    return out


_GIVEN: dict | None = None  # path -> the text the client read, while a sweep's task runs (given_files)


@contextlib.contextmanager
def given_files(files):
    """While inside, :func:`read_force_csv` takes each file of ``files`` ((path, text) pairs) from memory and
    reads no file at all: a sweep's task carries the content the client read and checked."""
    global _GIVEN
    before, _GIVEN = _GIVEN, dict(files)
    try:
        yield
    finally:
        _GIVEN = before


def force_csv_text(path: str, key: str) -> str:
    """The text of a disturbance CSV file, as :func:`read_force_csv` reads it."""
    return read_text(path, f"{key}: cannot read {path!r} ({{reason}})",
                     f"{key}: {path!r} is not UTF-8 text (byte {{byte}} at offset {{offset}}); "
                     "expected a CSV text file of time, force",
                     f"{key}: {path!r} is not a CSV text file (a NUL character at offset {{offset}}); "
                     "expected rows of time, force")


def read_force_csv(path: str, key: str, text: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A two-column CSV (time [s], force [N]) with a header row; times increasing.

    Its ``text`` if given, else the one :func:`given_files` holds, else the file's.
    """
    if text is None and _GIVEN is not None:
        text = _GIVEN.get(path)
        if text is None:
            raise WorkerUnfit(f"{key}: {path!r} did not travel with the task")  # the worker reads no file
    if text is None:
        text = force_csv_text(path, key)
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as e:
        raise ScenarioError(f"{key}: {path!r} is not a CSV text file ({e}); expected rows of time, force")
    try:
        data = np.array([[float(a), float(b)] for a, b, *_ in rows[1:] if a.strip()], dtype=float)
    except (ValueError, TypeError):
        raise ScenarioError(f"{key}: {path!r} must hold a header row then rows of time, force numbers")
    if data.ndim != 2 or len(data) < 1 or not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) < 0):
        raise ScenarioError(f"{key}: {path!r} must hold finite rows of time, force with time increasing")
    return data[:, 0], data[:, 1]


def noise_grid(scenario, steps: int) -> np.ndarray | None:
    """Seeded white measurement noise on every position [m]; ``None`` if ``noise.std`` is 0."""
    std = scenario.noise.std
    if std == 0:
        return None
    rng = np.random.default_rng(scenario.noise.seed)
    return rng.normal(0.0, std, size=(steps + 1, scenario.n))
