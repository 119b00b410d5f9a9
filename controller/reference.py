"""Rest-to-rest reference trajectories for the flat output (section 2.2 and 4).

A move from ``F_from`` to ``F_to`` over ``[t_start, t_end]`` follows

.. math::

    F^*(t) = F_{from} + (F_{to} - F_{from})\\, \\psi_r(\\tau), \\qquad
    \\tau = \\frac{t - t_{start}}{t_{end} - t_{start}},

with the rest-to-rest ("smoothstep") polynomial of degree ``2r + 1`` whose derivatives of
order ``1..r`` vanish at both ends,

.. math::

    \\psi_r(\\tau) = \\tau^{r+1} \\sum_{j=0}^{r} \\binom{r+j}{j} \\binom{2r+1}{r-j} (-\\tau)^j .

The input depends on ``F^(2N)`` (eq. (10)), so the schedule uses ``r = 2N``; for ``N = 3``
this is ``psi(tau) = tau^7 (1716 - 9009 tau + 20020 tau^2 - 24024 tau^3 + 16380 tau^4
- 6006 tau^5 + 924 tau^6)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import comb, isfinite

import numpy as np
from numpy.polynomial import polynomial as P

from .checks import COUNT, require

__all__ = ["rest_to_rest_coefficients", "Segment", "Schedule", "paper_schedule"]


def rest_to_rest_coefficients(order: int) -> np.ndarray:
    """Coefficients (lowest degree first) of ``psi_r`` on ``[0, 1]``.

    Parameters
    ----------
    order : int
        ``r``: the number of derivatives that vanish at ``tau = 0`` and ``tau = 1``.

    Returns
    -------
    ndarray, shape (2r + 2,)
        ``psi_r(0) = 0``, ``psi_r(1) = 1``, ``psi_r^(i)(0) = psi_r^(i)(1) = 0`` for ``1 <= i <= r``.
    """
    require([("order", order, COUNT)])
    r = int(order)
    c = np.zeros(2 * r + 2)
    for j in range(r + 1):
        c[r + 1 + j] = comb(r + j, j) * comb(2 * r + 1, r - j) * (-1) ** j
    return c


@dataclass(frozen=True)
class Segment:
    """One rest-to-rest move of the flat output from ``F_from`` to ``F_to`` over ``[t_start, t_end]``."""

    t_start: float
    t_end: float
    F_from: float
    F_to: float


@dataclass(frozen=True)
class Schedule:
    """Piecewise reference: holds, with rest-to-rest moves (:class:`Segment`) in between.

    Before the first segment ``F* = F_from`` of that segment, between segments and after the
    last one ``F*`` holds the previous ``F_to``. Segments must be sorted, must not overlap
    and must start where the previous one ended (``F_from == previous F_to``).

    Parameters
    ----------
    segments : sequence of Segment or of (t_start, t_end, F_from, F_to)
    order : int
        Number of derivatives that vanish at the ends of each move (``2N``; 6 for the paper).
    """

    segments: tuple
    order: int = 6
    _coef: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        segs = tuple(s if isinstance(s, Segment) else Segment(*map(float, s)) for s in self.segments)
        problems = []
        if not segs:
            problems.append("segments: expected at least one segment, got none")
        for i, s in enumerate(segs):
            vals = (s.t_start, s.t_end, s.F_from, s.F_to)
            if not all(isfinite(v) for v in vals):
                problems.append(f"segments[{i}]: values must be finite, got {vals}")
            elif not s.t_end > s.t_start:
                problems.append(f"segments[{i}]: t_end must be > t_start, got [{s.t_start}, {s.t_end}]")
            if i > 0:
                prev = segs[i - 1]
                if s.t_start < prev.t_end:
                    problems.append(
                        f"segments[{i}]: t_start = {s.t_start} must be >= t_end of segments[{i - 1}] "
                        f"= {prev.t_end} (sorted, not overlapping)"
                    )
                if s.F_from != prev.F_to:
                    problems.append(
                        f"segments[{i}]: F_from = {s.F_from} must equal F_to of segments[{i - 1}] = {prev.F_to}"
                    )
        try:
            coef = rest_to_rest_coefficients(self.order)
        except ValueError as exc:
            problems.append(str(exc))
            coef = None
        if problems:
            raise ValueError("Schedule: " + "; ".join(problems))
        object.__setattr__(self, "segments", segs)
        # derivatives of psi (in tau), lowest degree first
        derivs = [coef]
        for _ in range(2 * self.order + 2):
            derivs.append(P.polyder(derivs[-1]) if derivs[-1].size > 1 else np.zeros(1))
        object.__setattr__(self, "_coef", tuple(derivs))

    def evaluate(self, t, n_derivs: int) -> np.ndarray:
        """``F*, F*', ..., F*^(n_derivs)`` on a time grid.

        .. math::

            F^{*(i)}(t) = \\frac{F_{to} - F_{from}}{(t_{end} - t_{start})^i}\\, \\psi_r^{(i)}(\\tau)
            \\quad (i \\ge 1) \\text{ inside a move, } 0 \\text{ on holds.}

        Parameters
        ----------
        t : array_like, shape (M,) or scalar
        n_derivs : int
            Highest derivative returned.

        Returns
        -------
        ndarray, shape (M, n_derivs + 1)
        """
        require([("n_derivs", n_derivs, COUNT)])
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t: expected a 1-D array, got shape {t.shape}")
        out = np.zeros((t.size, n_derivs + 1))
        out[:, 0] = self.segments[0].F_from
        for s in self.segments:
            out[t >= s.t_end, 0] = s.F_to
            inside = (t > s.t_start) & (t < s.t_end)
            if not inside.any():
                continue
            dur = s.t_end - s.t_start
            tau = (t[inside] - s.t_start) / dur
            # psi(tau) = 1 - psi(1 - tau): evaluate near the closer end (no cancellation)
            upper = tau > 0.5
            x = np.where(upper, 1.0 - tau, tau)
            for i in range(n_derivs + 1):
                c = self._coef[i] if i < len(self._coef) else np.zeros(1)
                psi = P.polyval(x, c)
                psi = np.where(upper, (1.0 - psi) if i == 0 else (-1.0) ** (i + 1) * psi, psi)
                val = (s.F_to - s.F_from) * psi / dur ** i
                out[inside, i] = val + (s.F_from if i == 0 else 0.0)
        return out

    def grid(self, t0: float, h: float, steps: int, n_derivs: int) -> np.ndarray:
        """:meth:`evaluate` on ``t_n = t0 + n h`` for ``n = 0..steps``, shape ``(steps+1, n_derivs+1)``."""
        return self.evaluate(t0 + h * np.arange(steps + 1), n_derivs)


def paper_schedule(order: int = 6) -> Schedule:
    """The reference of section 4: 6 m, to 2 m over [1, 4] s, hold, back to 6 m over [5, 8] s."""
    return Schedule(((1.0, 4.0, 6.0, 2.0), (5.0, 8.0, 2.0, 6.0)), order=order)


def moves_of(reference: np.ndarray, t0: float, h: float) -> list:
    """The rest-to-rest moves ``(t_start, t_end, F_from, F_to)`` of a reference grid, found from its rows.

    A move is a run of rows where some derivative of ``F*`` is not zero; it starts at the row
    before and ends at the row after (exact when the moves start and end on samples, as the
    paper's do; otherwise within ``h``).
    """
    moving = np.any(reference[:, 1:] != 0.0, axis=1)
    out, n, rows = [], 0, len(reference)
    while n < rows:
        if not moving[n]:
            n += 1
            continue
        start = n
        while n < rows and moving[n]:
            n += 1
        a, b = max(start - 1, 0), min(n, rows - 1)
        out.append((t0 + a * h, t0 + b * h, float(reference[a, 0]), float(reference[b, 0])))
    return out


def stretch_moves(moves, factor: float, after: float) -> list:
    """``moves`` ``(t_start, t_end, F_from, F_to)`` with every one that starts at or after ``after`` ``factor`` times longer.

    The holds between moves keep their length (later moves start later by what the earlier ones
    gained); moves under way at ``after`` keep their timing.
    """
    out, shift = [], 0.0
    for t_start, t_end, F_from, F_to in moves:
        start = t_start + shift
        if t_start >= after - 1e-12:
            end = start + (t_end - t_start) * factor
            shift = end - t_end
        else:
            end = t_end + shift
        out.append((start, end, F_from, F_to))
    return out


def moves_grid(moves, F0: float, t0: float, h: float, steps: int, order: int) -> np.ndarray:
    """``F*, ..., F*^(order)`` of the schedule of ``moves`` on ``t_n = t0 + n h``, ``n = 0..steps``.

    ``F0`` is the value held when there is no move (:meth:`Schedule.grid` otherwise).
    """
    if not moves:
        out = np.zeros((steps + 1, order + 1))
        out[:, 0] = F0
        return out
    with np.errstate(over="ignore"):  # Schedule also differentiates past 2N (unused), overflowing for large N
        return Schedule(tuple(moves), order=order).grid(t0, h, steps, order)
