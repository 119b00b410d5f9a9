"""Velocity estimators fed with sampled positions (the "finite-difference derivative estimator").

The flatness maps need only the first derivative of each measured position: eqs. (16),
(18), (20) give the odd derivatives of ``F`` from the velocities of the masses. So an
estimator here returns the velocity of every mass at the current sample. It never
differentiates ``y_N`` several times (that loop is unstable, see the paper notes).

Every estimator has the same small interface:

``reset(y0)``
    forget the history; ``y0`` is the position at the first sample (the cable is assumed at
    rest there);
``update(y, u_prev) -> v``
    the velocity estimate at the sample where ``y`` was measured; ``u_prev`` is the input
    held over the step that ended at this sample (ignored by finite differences);
``y_hat``
    the positions the flatness maps should use at that sample (the measurement itself for
    finite differences, the filtered positions for the observer).

Start-up (documented behaviour): the first ``update`` after ``reset`` returns zero velocity
(no history: rest is assumed); ``BackwardDifference(order=2)`` uses the first-order
difference on the second update and the three-point formula from the third on.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

from plant_fmu.cable_model import CableParams, ZohStepper

__all__ = ["VelocityEstimator", "BackwardDifference", "KalmanObserver"]


class VelocityEstimator:
    """Interface of the velocity estimators (see the module docstring)."""

    n: int

    def reset(self, y0) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def update(self, y, u_prev: float = 0.0) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def y_hat(self) -> np.ndarray:  # pragma: no cover - interface
        """The positions to feed the flatness maps at the last sample."""
        raise NotImplementedError


def _check_h(h: float) -> float:
    if not (isinstance(h, (int, float, np.floating)) and np.isfinite(h) and h > 0):
        raise ValueError(f"h must be finite and > 0, got {h!r}")
    return float(h)


class BackwardDifference(VelocityEstimator):
    """Backward differences of each mass's sampled position.

    .. math::

        v_n = \\frac{y_n - y_{n-1}}{h} \\quad (\\text{order } 1), \\qquad
        v_n = \\frac{3 y_n - 4 y_{n-1} + y_{n-2}}{2 h} \\quad (\\text{order } 2, \\text{ BDF2}).

    Parameters
    ----------
    n : int
        Number of masses.
    h : float
        Sampling period.
    order : {1, 2}
    """

    def __init__(self, n: int, h: float, order: int = 1):
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order!r}")
        self.n = int(n)
        self.h = _check_h(h)
        self.order = order
        self._hist: list[np.ndarray] = []

    def reset(self, y0=None) -> None:
        """Forget the history; the next update returns zero velocity."""
        self._hist = []

    def update(self, y, u_prev: float = 0.0) -> np.ndarray:
        """Velocity at the sample of ``y`` (``u_prev`` is ignored)."""
        y = np.array(y, dtype=float)
        if y.shape != (self.n,):
            raise ValueError(f"y: expected shape ({self.n},), got {y.shape}")
        hist = self._hist
        if not hist:
            v = np.zeros(self.n)
        elif self.order == 1 or len(hist) < 2:
            v = (y - hist[-1]) / self.h
        else:
            v = (3.0 * y - 4.0 * hist[-1] + hist[-2]) / (2.0 * self.h)
        hist.append(y)
        del hist[:-2]
        return v

    @property
    def y_hat(self) -> np.ndarray:
        """The last measured positions (finite differences do not filter them)."""
        return self._hist[-1].copy()


class KalmanObserver(VelocityEstimator):
    """Steady-state Kalman filter on the exact ZOH model of the cable (current-estimate form).

    .. math::

        \\hat x_n^- = A_d \\hat x_{n-1} + B_d u_{n-1} + G_d, \\qquad
        \\hat x_n = \\hat x_n^- + K (y_n - C \\hat x_n^-),

    with ``x = [y_1..y_N, v_1..v_N]``, all positions measured (``C = [I 0]``) and ``K`` the
    steady-state gain for process noise ``q I`` on the velocities per step and measurement
    noise ``r I``. The prior at the first sample is ``[y0, 0]`` (rest); the first update only
    corrects it.

    Parameters
    ----------
    params : CableParams
        The model the observer believes in.
    h : float
        Sampling period.
    q : float
        Process-noise variance on each velocity per step, (m/s)^2; larger is faster.
    r : float
        Measurement-noise variance of each position, m^2.
    """

    def __init__(self, params: CableParams, h: float, q: float = 1e-4, r: float = 1e-6):
        problems = params.problems()
        if problems:
            raise ValueError("params: " + "; ".join(problems))
        h = _check_h(h)
        for name, val in (("q", q), ("r", r)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"observer {name} must be finite and > 0, got {val!r}")
        n = params.n
        self.n = n
        self.h = h
        self.q = float(q)
        self.r = float(r)
        # (Ad, Bd, ..., Gd): the first two and the last blocks of the exact ZOH step
        mats = ZohStepper(params).matrices(h)
        Ad, Bd, Gd = mats[0], mats[1], mats[-1]
        self.Ad, self.Bd, self.Gd = Ad.copy(), Bd.copy(), Gd.copy()
        C = np.hstack([np.eye(n), np.zeros((n, n))])
        Q = np.zeros((2 * n, 2 * n))
        Q[n:, n:] = self.q * np.eye(n)
        R = self.r * np.eye(n)
        # predicted-error covariance P solves the filter DARE; K = P C^T (C P C^T + R)^-1
        Pp = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, R)
        self.K = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + R)
        self.C = C
        self._x = np.zeros(2 * n)
        self._started = False

    def reset(self, y0) -> None:
        """Prior ``[y0, 0]`` at the first sample."""
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (self.n,):
            raise ValueError(f"y0: expected shape ({self.n},), got {y0.shape}")
        self._x = np.concatenate([y0, np.zeros(self.n)])
        self._started = False

    def update(self, y, u_prev: float = 0.0) -> np.ndarray:
        """Estimated velocities at the sample of ``y``."""
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n,):
            raise ValueError(f"y: expected shape ({self.n},), got {y.shape}")
        if self._started:
            x_prior = self.Ad @ self._x + self.Bd * u_prev + self.Gd
        else:
            x_prior = self._x
            self._started = True
        self._x = x_prior + self.K @ (y - x_prior[: self.n])
        return self._x[self.n:].copy()

    @property
    def y_hat(self) -> np.ndarray:
        """Filtered positions at the last sample."""
        return self._x[: self.n].copy()

    @property
    def state(self) -> np.ndarray:
        """Current estimate ``[y_1..y_N, v_1..v_N]``."""
        return self._x.copy()
