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

import functools
import reprlib

import numpy as np

from plant_fmu.cable_model import CableParams, ZohStepper

from .checks import POSITIVE, one_of, require
from .ordered import inv, matmul, solve

__all__ = ["VelocityEstimator", "BackwardDifference", "KalmanObserver", "STENCILS", "backward_sum", "positions",
           "solve_discrete_are"]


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


# v_n = (1/h) sum_l s_l y_(n-l): the stencils (s_0, s_1, ...) the k-th sample after reset uses,
# the last one from then on. The first sample has no history (rest: zero velocity).
STENCILS = {
    1: ((), (1.0, -1.0)),
    2: ((), (1.0, -1.0), (1.5, -2.0, 0.5)),
}


def positions(y, n: int) -> list:
    """The measured positions as a list of ``n`` floats (``ValueError`` if there are not ``n``)."""
    try:
        out = (y.tolist() if y.ndim == 1 else None) if isinstance(y, np.ndarray) else [float(v) for v in y]
    except (TypeError, ValueError):  # a scalar, or items that are not numbers
        out = None
    if out is None or len(out) != n:
        raise ValueError(f"y: expected {n} positions, got {reprlib.repr(y) if out is None else len(out)}")
    return out


def backward_sum(weights: tuple, samples, n: int) -> list:
    """``v = sum_l weights[l] samples[l]`` per mass, term by term in ``l``, in plain floats.

    ``(w_0 y_n + w_1 y_(n-1)) + w_2 y_(n-2) + ...`` with ``samples`` the positions newest first
    (lists of ``n``); no weights (the first sample: no history) gives zero velocity. The one
    place the velocity of a backward difference is summed (:class:`BackwardDifference`,
    :attr:`controller.pipeline.DifferencePipeline.v_hat`).
    """
    if not weights:
        return [0.0] * n
    w0, w1 = weights[0], weights[1]
    v = [w0 * a + w1 * b for a, b in zip(samples[0], samples[1])]
    for wl, earlier in zip(weights[2:], samples[2:]):
        v = [acc + wl * b for acc, b in zip(v, earlier)]
    return v


class BackwardDifference(VelocityEstimator):
    """Backward differences of each mass's sampled position, in plain floats.

    .. math::

        v_n = \\frac{1}{h} \\sum_l s_l\\, y_{n-l}: \\quad
        v_n = \\frac{y_n - y_{n-1}}{h} \\ (\\text{order } 1), \\qquad
        v_n = \\frac{1.5\\, y_n - 2 y_{n-1} + 0.5\\, y_{n-2}}{h} \\ (\\text{order } 2, \\text{ BDF2}),

    with the stencils ``s`` of :data:`STENCILS` (the only place they are written).

    Parameters
    ----------
    n : int
        Number of masses.
    h : float
        Sampling period.
    order : {1, 2}
    """

    def __init__(self, n: int, h: float, order: int = 1):
        require([("order", order, one_of((1, 2), "1 or 2")), ("h", h, POSITIVE)])
        self.n = int(n)
        self.h = float(h)
        self.order = order
        self.stencils = STENCILS[order]
        #: ``s_l / h`` per start-up stage: v_n = sum_l weights[l] y_(n-l)
        self.weights = tuple(tuple(s / self.h for s in stencil) for stencil in self.stencils)
        # how many past samples the last stencil reads
        self._keep = len(self.stencils[-1]) - 1
        self._past: list[list] = []  # the last samples, newest first

    def reset(self, y0=None) -> None:
        """Forget the history; the next update returns zero velocity."""
        self._past = []

    def update(self, y, u_prev: float = 0.0) -> list:
        """Velocities (a list of floats) at the sample of ``y`` (``u_prev`` is ignored)."""
        y = positions(y, self.n)
        past = self._past
        v = backward_sum(self.weights[min(len(past), self._keep)], [y] + past, self.n)
        past.insert(0, y)
        del past[self._keep:]
        return v

    @property
    def y_hat(self) -> list:
        """The last measured positions (finite differences do not filter them; do not modify)."""
        return self._past[0]


def solve_discrete_are(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, max_iter: int = 100) -> np.ndarray:
    """The stabilising solution ``X`` of the discrete algebraic Riccati equation, numpy only.

    .. math::

        X = a^T X a - a^T X b\\, (r + b^T X b)^{-1} b^T X a + q,

    as ``scipy.linalg.solve_discrete_are(a, b, q, r)``, by the structure-preserving doubling
    algorithm (Chu, Fan, Lin and Wang, 2004): with ``A_0 = a``, ``G_0 = b r^{-1} b^T``,
    ``H_0 = q`` and ``W_k = I + G_k H_k``,

    .. math::

        A_{k+1} = A_k W_k^{-1} A_k, \\quad G_{k+1} = G_k + A_k W_k^{-1} G_k A_k^T, \\quad
        H_{k+1} = H_k + A_k^T H_k W_k^{-1} A_k,

    ``H_k`` converges quadratically to ``X`` when ``(a, b)`` is stabilisable and ``(q, a)``
    detectable. It stops when ``H`` changes by less than an ulp of its norm.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``H`` diverges or has not converged after ``max_iter`` doublings (no stabilising
        solution), as scipy's does.
    """
    A = np.array(a, dtype=float)
    b = np.asarray(b, dtype=float)
    G = matmul(b, solve(r, b.T))
    H = np.array(q, dtype=float)
    eye = np.eye(A.shape[0])
    for _ in range(max_iter):
        W = eye + matmul(G, H)
        # W^-1 A and W^-1 G, then the three updates from the old A, G, H (in a fixed order: issue 27)
        try:
            WA, WG = solve(W, A), solve(W, G)
        except np.linalg.LinAlgError:
            break
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging H is refused below
            H_next = H + matmul(matmul(A.T, H), WA)
            G = G + matmul(matmul(A, WG), A.T)
            A = matmul(A, WA)
        if not (np.all(np.isfinite(H_next)) and np.all(np.isfinite(G)) and np.all(np.isfinite(A))):
            break
        # symmetric by construction: keep the rounding symmetric too
        H_next, G = (H_next + H_next.T) / 2, (G + G.T) / 2
        converged = np.abs(H_next - H).sum(axis=0).max() <= 1e-15 * np.abs(H_next).sum(axis=0).max()
        H = H_next
        if converged:
            return H
    raise np.linalg.LinAlgError("solve_discrete_are: no convergence (the pair is not stabilisable or not detectable: "
                     "there is no stabilising solution)")


@functools.lru_cache(maxsize=32)
def _steady_state(params: CableParams, h: float, q: float, r: float) -> tuple[np.ndarray, ...]:
    """``(Ad, Bd, Gd, K)`` of :class:`KalmanObserver`, read-only; kept for the models used last.

    A sweep builds the same observer for every run of one model: the Riccati doubling in fixed
    order (a few ms) is done once.
    """
    n = params.n
    # (Ad, Bd, ..., Gd): the first two and the last blocks of the exact ZOH step
    mats = ZohStepper(params).matrices(h)
    Ad, Bd, Gd = mats[0].copy(), mats[1].copy(), mats[-1].copy()
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    Q = np.zeros((2 * n, 2 * n))
    Q[n:, n:] = q * np.eye(n)
    R = r * np.eye(n)
    # predicted-error covariance P solves the filter DARE; K = P C^T (C P C^T + R)^-1
    Pp = solve_discrete_are(Ad.T, C.T, Q, R)
    K = matmul(matmul(Pp, C.T), inv(matmul(matmul(C, Pp), C.T) + R))
    for a in (Ad, Bd, Gd, K):
        a.setflags(write=False)
    return Ad, Bd, Gd, K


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
        require([("h", h, POSITIVE), ("observer q", q, POSITIVE), ("observer r", r, POSITIVE)])
        h = float(h)
        n = params.n
        self.n = n
        self.h = h
        self.q = float(q)
        self.r = float(r)
        Ad, Bd, Gd, K = _steady_state(params, h, self.q, self.r)
        self.Ad, self.Bd, self.Gd, self.K = Ad.copy(), Bd.copy(), Gd.copy(), K.copy()
        self.C = np.hstack([np.eye(n), np.zeros((n, n))])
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
            x_prior = matmul(self.Ad, self._x) + self.Bd * u_prev + self.Gd
        else:
            x_prior = self._x
            self._started = True
        self._x = x_prior + matmul(self.K, y - x_prior[: self.n])
        return self._x[self.n:].copy()

    @property
    def y_hat(self) -> np.ndarray:
        """Filtered positions at the last sample."""
        return self._x[: self.n].copy()

    @property
    def state(self) -> np.ndarray:
        """Current estimate ``[y_1..y_N, v_1..v_N]``."""
        return self._x.copy()
