"""Signals a run precomputes on its time grid: reference, disturbance forces, measurement noise."""
from __future__ import annotations

import csv
import math

import numpy as np

from .errors import ScenarioError


def time_grid(scenario) -> np.ndarray:
    """``t_n = t0 + n h`` for ``n = 0..steps``: no accumulated drift."""
    sim = scenario.simulation
    return sim["start"] + sim["step"] * np.arange(scenario.steps + 1)


def reference_grid(scenario, t: np.ndarray, chunk: int = 1 << 15) -> np.ndarray:
    """``F*, F*', ..., F*^(2N)`` on ``t``, shape ``(len(t), 2N + 1)``, evaluated in chunks."""
    from controller import Schedule

    n = scenario.n
    ref = scenario.reference
    out = np.zeros((len(t), 2 * n + 1))
    if not ref["segments"]:
        out[:, 0] = ref["F0"]
        return out
    segments, F = [], ref["F0"]
    for t0, t1, F1 in ref["segments"]:
        segments.append((t0, t1, F, F1))
        F = F1
    schedule = Schedule(tuple(segments), order=2 * n)
    for i in range(0, len(t), chunk):
        out[i:i + chunk] = schedule.evaluate(t[i:i + chunk], 2 * n)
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


def read_force_csv(path: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """A two-column CSV (time [s], force [N]) with a header row; times increasing."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise ScenarioError(f"{key}: cannot read {path!r} ({e.strerror or e})")
    try:
        data = np.array([[float(a), float(b)] for a, b, *_ in rows[1:] if a.strip()], dtype=float)
    except (ValueError, TypeError):
        raise ScenarioError(f"{key}: {path!r} must hold a header row then rows of time, force numbers")
    if data.ndim != 2 or len(data) < 1 or not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) < 0):
        raise ScenarioError(f"{key}: {path!r} must hold finite rows of time, force with time increasing")
    return data[:, 0], data[:, 1]


def noise_grid(scenario, steps: int) -> np.ndarray | None:
    """Seeded white measurement noise on every position [m]; ``None`` if ``noise.std`` is 0."""
    std = scenario.noise["std"]
    if std == 0:
        return None
    rng = np.random.default_rng(scenario.noise["seed"])
    return rng.normal(0.0, std, size=(steps + 1, scenario.n))
