"""A transition from the state the cable is in onto the reference, planned once on the flat output.

The paper starts the cable at rest at positions that are close to the nominal model's
equilibrium, not to the plant's: with ``m_c`` 30 % heavier and ``k`` 30 % softer, ``y_1`` is
2.4 m from where that plant would rest. A feedback that removes this error along the
surface's dynamics (25) spends 20 N to 150 N in the first second (docs/robustness.md).
Flatness gives the alternative: every trajectory of the plant is a trajectory of ``F``, so
from the estimated flat state at ``t_s`` a new reference ``F* + epsilon`` is planned that
starts exactly where the plant is and joins ``F*``, choosing among all such ``epsilon`` the
one whose input has the smallest peak.

With ``s = t - t_s`` on ``[0, T]`` and ``epsilon = sum_j c_j T_j(2 s / T - 1)`` (Chebyshev
polynomials of degree ``<= D``), the input along ``F* + epsilon`` is affine in ``c``
(eq. (21) at the estimate):

.. math::

    u(s) = u^*(s) + \\frac{1}{\\hat b}\\Big(\\epsilon^{(2N)}(s) - \\sum_{j=0}^{N-1} \\hat a_j\\,
        \\epsilon^{(2j)}(s)\\Big),
    \\tag{T1}

``u*`` the flat feedforward of ``F*`` at the estimate. The plan solves

.. math::

    \\min_c\\ \\max_s |u(s)| + \\rho \\int_{s \\ge t_b - t_s} \\epsilon^2 \\,ds
    \\quad \\text{s.t.} \\quad \\epsilon^{(i)}(0) = e_i,\\ \\epsilon^{(i)}(T) = 0,\\ i = 0..2N,
    \\tag{T2}

``e_i = \\hat F^{(i)}(t_s) - F^{*(i)}(t_s)`` (``e_{2N}`` makes ``u`` continuous at ``t_s``) and
``t_b`` the time from which ``F`` must follow ``F*``. The max-norm is reached by Lawson's
iteration: weighted least squares with the equality constraints (a KKT system), each
weight multiplied by its ``|u|`` and renormalised,

.. math::

    c_{k+1} = \\arg\\min_c \\sum_m \\omega_{k,m} u_m(c)^2 + \\rho\\, \\Delta s \\sum_{m \\in \\text{band}}
        \\epsilon_m(c)^2, \\qquad
    \\omega_{k+1,m} = \\frac{\\omega_{k,m} |u_m(c_{k+1})|}{\\sum_l \\omega_{k,l} |u_l(c_{k+1})|},
    \\tag{T3}

on ``M`` points of ``[0, T]``. It is solved once, at the end of the warm-up, with no threaded
BLAS or LAPACK call (:func:`_product`, :func:`_solve`): no OpenBLAS thread to wait for on a
loaded machine, and the same plan whatever ``OPENBLAS_NUM_THREADS``.
"""
from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial import chebyshev

from .adaptive import AdaptiveFlatness
from .checks import COUNT, NON_NEGATIVE, POSITIVE, require

__all__ = ["plan_transition"]


def _product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` by ``np.einsum`` (numpy's own loop, never BLAS: numpy >= 2 hands even a strided view's
    matrix product to a threaded ``gemm``, whose threads a shared 2-core machine makes it wait for)."""
    return np.einsum("ij,jk->ik" if B.ndim == 2 else "ij,j->i", A, B)


#: OpenBLAS's ``gesv`` runs on one thread below this many matrix entries (``m n < 10000``, interface/lapack/gesv.c)
SINGLE_THREAD_SOLVE = 10_000


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` of the KKT system of (T3) (``8N + 15`` unknowns) without waiting for BLAS threads.

    LAPACK's ``gesv`` where OpenBLAS runs it on the calling thread (up to N = 10; 20-35 us a solve
    at N = 3); above, Gaussian elimination with partial pivoting in element-wise numpy operations
    (about 20 us a row). ``LinAlgError`` if ``A`` is singular.
    """
    if A.size < SINGLE_THREAD_SOLVE:
        return np.linalg.solve(A, b)
    M = np.column_stack([A, b]).astype(float)
    n = len(M)
    for k in range(n):
        p = k + int(np.argmax(np.abs(M[k:, k])))
        if M[p, k] == 0.0:
            raise np.linalg.LinAlgError("transition: the KKT system of (T3) is singular")
        if p != k:
            M[[k, p]] = M[[p, k]]
        M[k + 1:, k:] -= (M[k + 1:, k] / M[k, k])[:, None] * M[k, k:]
    x = np.zeros(n)
    for k in range(n - 1, -1, -1):
        x[k] = (M[k, n] - (M[k, k + 1:n] * x[k + 1:]).sum()) / M[k, k]
    return x


@functools.lru_cache(maxsize=8)
def _chebyshev_derivative_matrix(degree: int) -> np.ndarray:
    """``D`` with ``chebder(c) = D @ c`` on ``[-1, 1]`` (padded to ``degree + 1`` coefficients); read-only, built once."""
    out = np.zeros((degree + 1, degree + 1))
    for j in range(1, degree + 1):
        unit = np.zeros(degree + 1)
        unit[j] = 1.0
        out[:degree, j] = chebyshev.chebder(unit)
    out.flags.writeable = False
    return out


def _bases(x: np.ndarray, degree: int, order: int, T: float) -> list:
    """``[B_0 .. B_order]``: ``B_i c`` are the ``i``-th ``s``-derivatives of ``epsilon`` at ``s = (x + 1) T / 2``."""
    V = chebyshev.chebvander(x, degree)
    D = _chebyshev_derivative_matrix(degree) * (2.0 / T)
    out, Di = [V], np.eye(degree + 1)
    for _ in range(order):
        Di = _product(D, Di)
        out.append(_product(V, Di))
    return out


def plan_transition(maps: AdaptiveFlatness, w: float, theta: float, accel, error, reference: np.ndarray,
                    h: float, settle_steps: int, iterations: int = 40, points: int = 800,
                    band_weight: float = 1e8, rate_scale: float = 0.0) -> np.ndarray:
    """``epsilon, epsilon', ..., epsilon^(2N)`` on the samples of the transition, eqs. (T1)-(T3).

    Parameters
    ----------
    maps : AdaptiveFlatness
        The maps (15)-(21), evaluated at the estimate ``(w, theta, accel)``.
    w, theta : float
        Estimates of ``k/m_c`` and ``1/m_c``.
    accel : sequence of float
        Estimated constant acceleration of each mass (gravity plus disturbance).
    error : sequence of float, length 2N + 1
        ``e_i``, the estimated flat state minus the reference's at ``t_s``.
    reference : ndarray, shape (K + 1, 2N + 1)
        ``F*, ..., F*^(2N)`` on the ``K + 1`` samples ``t_s, t_s + h, ...`` of the transition
        (``T = K h``).
    h : float
        Sampling period.
    settle_steps : int
        ``(t_b - t_s) / h``: from this sample on, ``epsilon`` is penalised by ``rho``.
    iterations, points, band_weight : int, int, float
        Lawson's iterations, ``M`` and ``rho`` [N^2/m^2] of (T3).
    rate_scale : float
        ``tau`` [s]: when positive, the input's rate joins the max-norm, ``max_s max(|u|, tau |u'|)``
        (a rate-limited actuator: ``tau = u_max / du_max`` weighs both bounds alike); 0: ``|u|`` alone.

    Returns
    -------
    ndarray, shape (K + 1, 2N + 1)
        Add it to ``reference``: the planned ``F* + epsilon``; its last row is zero.
    """
    require([("h", h, POSITIVE), ("settle_steps", settle_steps, COUNT), ("iterations", iterations, COUNT),
             ("band_weight", band_weight, POSITIVE), ("rate_scale", rate_scale, NON_NEGATIVE)], prefix="transition ")
    n = maps.n
    order = 2 * n
    reference = np.asarray(reference, dtype=float)
    K = reference.shape[0] - 1
    error = np.asarray(error, dtype=float)
    if K < 1 or reference.shape[1] != order + 1 or error.shape != (order + 1,):
        raise ValueError(f"transition: expected a reference of shape (>= 2, {order + 1}) and {order + 1} "
                         f"errors, got {reference.shape} and {error.shape}")
    T = K * h
    degree = 2 * (order + 1) + 10
    # the collocation points and the reference's rows nearest to them
    s = np.linspace(0.0, T, points)
    rows = reference[np.minimum(np.rint(s / h).astype(int), K)]
    B = _bases(2.0 * s / T - 1.0, degree, order + (rate_scale > 0), T)
    b = maps.input_gain(w, theta)
    # eq. (T1): u = u* + du @ c; the linear part of eq. (21) is delta at zero acceleration
    no_accel = [0.0] * n
    du = (B[order] - maps.delta(w, B[0:order:2], no_accel)) / b
    u_ref = (rows[:, order] - maps.delta(w, [rows[:, 2 * j] for j in range(n)], accel)) / b
    if rate_scale > 0:
        # tau u' = tau (u*' + du' @ c): the rows of the rate, u*' by central differences on the samples
        u_all = (reference[:, order] - maps.delta(w, [reference[:, 2 * j] for j in range(n)], accel)) / b
        rate_ref = np.gradient(u_all, h)[np.minimum(np.rint(s / h).astype(int), K)]
        du = np.vstack([du, rate_scale * (B[order + 1] - maps.delta(w, B[1:order:2], no_accel)) / b])
        u_ref = np.concatenate([u_ref, rate_scale * rate_ref])
    band = s >= settle_steps * h
    ds = s[1] - s[0]
    ends = _bases(np.array([-1.0, 1.0]), degree, order, T)
    C_eq = np.vstack([Bi[0] for Bi in ends] + [Bi[1] for Bi in ends])
    d_eq = np.concatenate([error, np.zeros(order + 1)])
    penalty = np.sqrt(band_weight * ds) * B[0][band]
    m_c = degree + 1
    kkt = np.zeros((m_c + len(d_eq), m_c + len(d_eq)))
    kkt[:m_c, m_c:] = C_eq.T
    kkt[m_c:, :m_c] = C_eq
    rhs = np.zeros(m_c + len(d_eq))
    rhs[m_c:] = d_eq
    weights = np.full(len(u_ref), 1.0 / len(u_ref))
    # the band's part of the normal matrix does not change with the weights
    banded = _product(penalty.T, penalty)
    for _ in range(max(1, iterations)):
        # eq. (T3): weighted least squares under the end conditions
        weighted = du * np.sqrt(weights)[:, None]
        kkt[:m_c, :m_c] = _product(weighted.T, weighted) + banded
        rhs[:m_c] = -_product(du.T, weights * u_ref)
        c = _solve(kkt, rhs)[:m_c]
        weights = weights * np.abs(u_ref + _product(du, c))
        weights /= weights.sum()
    # on the samples: the Chebyshev series of each derivative, D^i c, in one product
    D = _chebyshev_derivative_matrix(degree) * (2.0 / T)
    series = [c]
    for _ in range(order):
        series.append(_product(D, series[-1]))
    out = _product(chebyshev.chebvander(np.linspace(-1.0, 1.0, K + 1), degree), np.column_stack(series))
    out[-1] = 0.0
    return out
