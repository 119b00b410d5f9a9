"""The robust variant's reference, planned at the end of the warm-up within the actuator's bound, and its
loop's back-off after a saturation (eqs. (R6), (R7); docs/robust.md, section 2).

:class:`PlannedReference` is the part of :class:`controller.robust.RobustPipeline` that plans:
the transition ``epsilon`` of :func:`controller.transition.plan_transition` on the reference, whose
moves are stretched by the smallest factor for which the planned input stays within the bounds.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .reference import moves_grid, moves_of, stretch_moves
from .smc import SlidingSurface
from .transition import plan_transition

__all__ = ["PlannedReference", "planning_grid", "BOUND_MARGIN", "MAX_ROOT_SCALE", "MAX_STRETCH", "STRETCH_STEP",
           "SATURATED", "BACK_OFF_EVERY", "BACK_OFF", "OVER"]

#: share of the actuator's bound the plan leaves to the feedback (eq. (R6))
BOUND_MARGIN = 0.03
#: the largest factor eq. (R3) puts on the surface's roots (a light, stiff cable: noise in u)
MAX_ROOT_SCALE = 1.3
#: samples of a command beyond u_max after which the loop backs off (eq. (R7)), and the least time between two [s]
SATURATED, BACK_OFF_EVERY = 20, 1.5
#: a command counts as saturated beyond this multiple of u_max (one just beyond it is clipped, and recovers)
OVER = 1.1
#: the factor eq. (R7) puts on the loop's poles (the surface's roots and W_r) at each saturated episode
BACK_OFF = 0.6
#: the largest stretch the plan tries, and the step of its coarse scan
MAX_STRETCH, STRETCH_STEP = 3.0, 0.1


def planning_grid(reference: np.ndarray, moves, t0: float, h: float, warmup_steps: int,
                  transition_steps: int) -> tuple[list, np.ndarray]:
    """``(moves, grid)``: the reference's moves and the rows the plan is made on, whatever the run's length.

    The plan (eq. (R6)) compares the planned input over every move of the schedule, and a
    transition or a stretched move may end after the run's last sample; a grid cut at the stop
    time would make the plan depend on it (a 3 s transition squeezed into 0.4 s). So the grid
    covers the whole schedule stretched by ``MAX_STRETCH`` and the longest transition, from the
    last given row; it has at least the rows of ``reference``.

    ``moves`` ``(t_start, t_end, F_from, F_to)`` are the schedule's (exact); ``None``: those of
    :func:`controller.reference.moves_of` on ``reference``, which then must end on a hold (it is held on).
    """
    order = reference.shape[1] - 1
    given = moves is None
    moves = moves_of(reference, t0, h) if given else [tuple(float(v) for v in m) for m in moves]
    t_s = t0 + warmup_steps * h
    ends = [t_s + MAX_STRETCH * transition_steps * h] + [m[1] for m in stretch_moves(moves, MAX_STRETCH, t_s)]
    rows = max(len(reference), math.ceil((max(ends) - t0) / h - 1e-9) + 1) + 1
    if given:
        grid = np.empty((rows, order + 1))
        grid[:len(reference)] = reference
        grid[len(reference):] = reference[-1]
    else:
        grid = moves_grid(moves, float(reference[0, 0]), t0, h, rows - 1, order)
    return moves, grid


class PlannedReference:
    """The planning stage of :class:`controller.robust.RobustPipeline` (a mixin: it uses the pipeline's
    estimator, maps, bounds, reference (the rows of :func:`planning_grid`), moves and surfaces)."""

    def _planned_input(self, rows: np.ndarray, w: float, b: float, accel) -> np.ndarray:
        """The flat feedforward ``(F_r^(2N) - delta(F_r)) / b`` of eq. (21) on reference ``rows``, at the estimate."""
        n = self.n
        return (rows[:, 2 * n] - self.maps.delta(w, [rows[:, 2 * j] for j in range(n)], accel)) / b

    def _plan_for(self, n: int, z, factor: float, iterations: int):
        """The reference stretched by ``factor`` from sample ``n``, ``epsilon`` on it, and the planned input's peak ratio."""
        F, accel, w, b, _ = self._flat_state(z)
        h = self.estimator.h
        base = self.reference if factor == 1.0 else moves_grid(
            stretch_moves(self.moves, factor, self.t0 + n * h), float(self.reference[0, 0]), self.t0, h,
            len(self.reference) - 1, 2 * self.n)
        # F^(2N) with the held input, eq. (21), makes the planned input continuous at t_s
        top = b * self.u_hold + self.maps.delta(w, F[0::2], accel)
        end = min(n + int(round(self.transition_steps * factor)), len(base) - 1)
        if end <= n:
            return base, None, 0.0, None
        error = np.append(F, top) - base[n]
        settle = max(0, int(round(self.settle_steps * factor)) - n)
        u_max, du_max = self.bounds
        scale = 0.0
        if math.isfinite(du_max):
            # the rate joins the max-norm, max(|u| / u_max, |u'| / du_max), from the held input on (eq. (R6)); without
            # u_max, |u| is free: twice the reference's own peak input keeps the rate well within its bound
            bound = u_max if math.isfinite(u_max) else 2.0 * float(np.max(np.abs(
                self._planned_input(base[n:end + 1], w, b, accel))))
            scale = bound / du_max
        eps = plan_transition(self.maps, w, float(z[2 * self.n + 1]), accel, error, base[n:end + 1], h,
                              settle, iterations=iterations, rate_scale=scale)
        planned = base.copy()
        planned[n:end + 1] += eps
        u = self._planned_input(planned[n:], w, b, accel)
        peak = float(np.max(np.abs(u)))
        ratio = peak / u_max if math.isfinite(u_max) else 0.0
        if math.isfinite(du_max) and len(u) > 1:
            ratio = max(ratio, float(np.max(np.abs(np.diff(u)))) / (du_max * h))
        return planned, (n, eps), ratio, peak

    def _plan(self, n: int, z) -> None:
        """Eqs. (T1)-(T3) from the estimate at sample ``n``, the input ``u_hold`` held; stretched by eq. (R6)."""
        b = self._flat_state(z)[3]
        # eq. (R3): the surface's roots scaled by lambda = (b_hat / b_0)^q
        lam = self._root_scale(b)
        limit = 1.0 - BOUND_MARGIN
        planned, plan, ratio, peak = self._plan_for(n, z, 1.0, 25)
        if ratio > limit:
            # eq. (R6): the smallest stretch within the bound: the first of a coarse scan that fits, then bisection
            lo = hi = 1.0
            while hi < MAX_STRETCH and ratio > limit:
                lo, hi = hi, min(hi + STRETCH_STEP, MAX_STRETCH)
                ratio = self._plan_for(n, z, hi, 15)[2]
            self.feasible = ratio <= limit
            for _ in range(4 if self.feasible else 0):
                mid = 0.5 * (lo + hi)
                if self._plan_for(n, z, mid, 15)[2] <= limit:
                    hi = mid
                else:
                    lo = mid
            self.stretch = hi
            planned, plan, ratio, peak = self._plan_for(n, z, hi, 25)
        self.planned_peak = peak
        if plan is None:
            return
        self.planned, self.plan = planned, plan
        self._use_surface(SlidingSurface(tuple(k * lam ** (i + 1) for i, k in enumerate(self.surface0.kappa))))

    def _back_off(self) -> None:
        """Eq. (R7): after ``SATURATED`` samples of a command beyond ``OVER u_max``, a slower loop.

        The cable is a chain of undamped oscillators driven through relative degree 2N, and a
        fast linear feedback of such a chain, clipped, is not stable: the error grows while the
        input is held at the bound and the surface then asks for more than the bound the other way
        (a growing, bang-bang limit cycle; issue 25 measured 173 m). A slower feedback asks for less
        for the same error, and low-gain feedback keeps a bounded input's loop stable (the
        low-gain design for null-controllable plants). So each saturated episode multiplies
        the surface's roots and the switching gain ``W_r`` (the rate of ``sigma``'s own dynamics,
        eq. (R2)) by :data:`BACK_OFF`, at most once per ``BACK_OFF_EVERY`` seconds: the loop's six poles
        move towards the origin together. The reference stays the one planned. (A command just
        beyond the bound is clipped and recovers at full speed; re-planning the transition from the
        clipped state instead, as this stage did before, planned inputs at the bound itself, and
        the light cables' loop then left the plan by metres.)
        """
        self._sync()
        self.surface_scale *= BACK_OFF
        self._use_surface(SlidingSurface(tuple(k * BACK_OFF ** (i + 1) for i, k in enumerate(self.surface.kappa))))
        self.law = dataclasses.replace(self.law, W_r=self.law.W_r * BACK_OFF)
        self.back_offs += 1
        if self._fold is not None:
            self._build_fold()
