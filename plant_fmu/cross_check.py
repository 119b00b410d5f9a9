"""The FMI cross-check files of the cable FMU: the documented input and the model's reference.

The pure model (:class:`plant_fmu.cable_model.CableModel`) is simulated under the
documented input (:data:`CROSS_CHECK_CHANGES`) and written, beside the FMU that
:func:`plant_fmu.build.build_fmu` builds, as ``<model>_in.csv``, ``<model>_ref.csv``,
``<model>_ref.opt`` and ``ReadMe.txt`` (fmi-cross-check rules, version 4.1).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .cable_model import CableModel, CableParams, equilibrium

# the documented cross-check input, as changes (input, time [s], value [N]) from the start:
# u relative to the input that holds the start equilibrium, "dN" the force on the last mass.
# Every change lies strictly inside a communication step (see cross_check_rows).
CROSS_CHECK_CHANGES = (("u", 1.0005, 1.0), ("u", 3.0005, -0.5), ("u", 5.0005, 0.0),
                       ("dN", 7.0005, 0.2), ("dN", 8.0005, 0.0))
CROSS_CHECK_STOP, CROSS_CHECK_STEP = 10.0, 1e-3
# _ref.csv: time and at most REF_OUTPUTS positions (the rules: at most 10 variables), to
# REF_DIGITS significant digits (about 90 bytes a row), so that it stays under 1 MB for every N
REF_OUTPUTS, REF_DIGITS = 8, 7


def cross_check_input(n_masses: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The documented cross-check input in force at times ``t``: ``u`` and ``d`` (``len(t) x N``) [N].

    :data:`CROSS_CHECK_CHANGES` applied to the start: ``u`` holds the start equilibrium
    (``y_N = 6`` m) until its first change, every ``d_i`` is 0. A change at ``t_c`` is in
    force from ``t_c`` on, so a master sampling at ``t_n = n h`` holds over
    ``[t_n, t_n+1)`` the value in force at ``t_n``.
    """
    p = CableParams(n=n_masses)
    u_eq = equilibrium(p, 6.0)[1]
    t = np.asarray(t, dtype=float)
    u = np.full(t.shape, u_eq)
    d = np.zeros(t.shape + (n_masses,))
    for name, t_c, value in CROSS_CHECK_CHANGES:
        later = t >= t_c
        if name == "u":
            u[later] = u_eq + value
        else:  # "dN", the last mass
            d[later, n_masses - 1] = value
    return u, d


def cross_check_rows(n_masses: int, stop: float = CROSS_CHECK_STOP, step: float = CROSS_CHECK_STEP):
    """Header and rows of ``_in.csv``: time, u and d1..dN, one row per breakpoint.

    Each change becomes a ramp inside the communication step ``(t_n, t_n+1)`` that holds it,
    from ``t_n + h/4`` (the old values) to ``t_n + 3h/4`` (the new ones). Read with linear
    interpolation (the cross-check rules), or as a hold of the last row, the file gives at
    every ``t_n`` the input of :func:`cross_check_input`, even when ``t_n`` is accumulated with
    rounding (the Compliance Checker). A jump (two rows at one time) would instead be an
    input event: fmpy, since the FMU can vary its step, steps to it and applies it mid-step.
    """
    names = ["u", *[f"d{i + 1}" for i in range(n_masses)]]
    # (breakpoint, the communication point whose input it carries)
    points = [(0.0, 0.0)]
    for _, t_c, _ in CROSS_CHECK_CHANGES:
        n = int(np.floor(t_c / step))
        if not (n * step < t_c < (n + 1) * step < stop) or (n + 0.25) * step <= points[-1][0]:
            raise ValueError(f"cross-check change at t = {t_c} s must lie strictly between two communication "
                             f"points (step {step} s), one change per step, before the stop time {stop} s")
        points += [(round((n + 0.25) * step, 12), n * step), (round((n + 0.75) * step, 12), (n + 1) * step)]
    points.append((stop, stop))
    u, d = cross_check_input(n_masses, [at for _, at in points])
    rows = [(t, float(u[i]), *map(float, d[i])) for i, (t, _) in enumerate(points)]
    return names, rows


def reference_outputs(n_masses: int) -> list[int]:
    """The masses ``i`` whose ``y_i`` go into ``_ref.csv``: all, or y1, yN and evenly spaced ones between."""
    if n_masses <= REF_OUTPUTS:
        return list(range(1, n_masses + 1))
    return [int(i) for i in np.unique(np.rint(np.linspace(1, n_masses, REF_OUTPUTS)))]


def reference_trajectory(n_masses: int, stop: float = CROSS_CHECK_STOP, step: float = CROSS_CHECK_STEP):
    """Times ``t_n = n h``, inputs ``u``, ``d`` and positions ``y`` of the pure model under the cross-check input.

    The exact zero-order-hold response: ``u_n, d_n`` (in force at ``t_n``) held over ``[t_n, t_n+1)``.
    """
    p = CableParams(n=n_masses)
    model = CableModel(p, equilibrium(p, 6.0)[0])
    steps = int(round(stop / step))
    t = np.arange(steps + 1) * step
    u, d = cross_check_input(n_masses, t)
    y = np.empty((steps + 1, n_masses))
    y[0] = model.positions
    for i in range(steps):
        model.step(float(u[i]), step, d[i])
        y[i + 1] = model.positions
    return t, u, d, y


def write_cross_check(out_dir: Path, n_masses: int, model_name: str) -> None:
    """FMI cross-check files of the FMU ``model_name`` for the documented input (fmi-cross-check rules, version 4.1).

    ``_in.csv`` holds every input (:func:`cross_check_rows`); ``_ref.csv`` time and at most
    :data:`REF_OUTPUTS` positions (:func:`reference_outputs`) at every communication point,
    to :data:`REF_DIGITS` significant digits: under the rules' 10 variables and 1 MB for any N.
    """
    names, rows = cross_check_rows(n_masses)
    text = ",".join(f'"{c}"' for c in ["time", *names]) + "\n"
    text += "".join(",".join(f"{v!r}" for v in row) + "\n" for row in rows)
    _atomic_write(out_dir / f"{model_name}_in.csv", text)
    t, u, _, y = reference_trajectory(n_masses)
    keep = reference_outputs(n_masses)
    columns = np.column_stack([y[:, i - 1] for i in keep])
    text = ",".join(f'"{c}"' for c in ["time", *[f"y{i}" for i in keep]]) + "\n"
    text += "".join(f"{t[n]:.12g}," + ",".join(f"{v:.{REF_DIGITS}g}" for v in columns[n]) + "\n"
                    for n in range(len(t)))
    _atomic_write(out_dir / f"{model_name}_ref.csv", text)
    _atomic_write(out_dir / f"{model_name}_ref.opt",
                  f"StartTime, 0.0\nStopTime, {CROSS_CHECK_STOP}\nStepSize, {CROSS_CHECK_STEP}\nRelTol, 1e-6\n")
    h = CROSS_CHECK_STEP
    changes = "; ".join(_change_text(*change, n_masses) for change in CROSS_CHECK_CHANGES)
    _atomic_write(out_dir / "ReadMe.txt",
                  f"{model_name} ({n_masses} masses), FMI 2.0 co-simulation cross-check.\n"
                  f"Start at the default equilibrium (y{n_masses} = 6 m), step {h} s to {CROSS_CHECK_STOP} s.\n"
                  f"Input ({model_name}_in.csv: u and d1..d{n_masses}): u = u_eq = {float(u[0])!r} N (the input that "
                  f"holds the start equilibrium) and every d_i = 0, then {changes}.\n"
                  f"Each change is a linear ramp inside one communication step (from t_n + h/4 to t_n + 3h/4, "
                  f"h = {h} s), so every importer that samples the inputs at the communication points "
                  f"(with linear interpolation, as the rules ask) holds the new value from the next point on.\n"
                  f"The reference ({model_name}_ref.csv: {', '.join(f'y{i}' for i in keep)}, {REF_DIGITS} significant "
                  f"digits) is the exact zero-order-hold solution: the inputs in force at t_n held over "
                  f"[t_n, t_n + h).\n")


def _change_text(name: str, t_c: float, value: float, n_masses: int) -> str:
    """One change of :data:`CROSS_CHECK_CHANGES` in words: "u = u_eq + 1.0 N from t = 1.0005 s"."""
    if name == "u":
        what = "u = u_eq" + (f" {'+-'[value < 0]} {abs(value)} N" if value else "")
    else:
        what = f"d{n_masses} = {value} N"
    return f"{what} from t = {t_c} s"


def _atomic_write(path: Path, text: str) -> None:
    part = path.with_name("." + path.name + ".part")
    part.write_text(text)
    os.replace(part, path)
