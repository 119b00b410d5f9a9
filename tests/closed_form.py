"""An independent closed form of the undamped cable, for checking the exact step.

A test oracle, kept beside the tests and out of the wheel. It shares no code with the
model under test (:mod:`plant_fmu.cable_core` and its numpy front
:mod:`plant_fmu.cable_model`) but the parameter record: the chain is written out from
eqs. (1)-(3) and solved by its normal modes, so agreement checks the state-space
matrices, the augmented ZOH exponential and the step together.
"""
from __future__ import annotations

import numpy as np

from plant_fmu.cable_model import CableParams

__all__ = ["modal_solution", "zoh_longdouble"]


def modal_solution(p: CableParams, y0, v0, schedule):
    """Undamped chain under a piecewise-constant input, by its normal modes.

    ``m_c y'' = k L y + m_c g 1 + u e_1`` with ``L`` symmetric negative definite, so
    ``y = y_s + Q q`` with ``q_i(t) = q_i(0) cos(w_i t) + q_i'(0) sin(w_i t) / w_i``.
    Written without the state-space matrices of the model under test.
    """
    n = p.n
    L = np.diag([-2.0] * (n - 1) + [-1.0]) + np.diag([1.0] * (n - 1), 1) + np.diag([1.0] * (n - 1), -1)
    K = p.k / p.m_c * L
    lam, Q = np.linalg.eigh(K)
    w = np.sqrt(-lam)
    y, v = np.array(y0, float), np.array(v0, float)
    out = [y.copy()]
    for u, h in schedule:
        f = np.full(n, p.g)
        f[0] += u / p.m_c
        ys = -np.linalg.solve(K, f)
        q, qd = Q.T @ (y - ys), Q.T @ v
        c, s = np.cos(w * h), np.sin(w * h)
        y = ys + Q @ (q * c + qd * s / w)
        v = Q @ (-q * w * s + qd * c)
        out.append(y.copy())
    return np.array(out)


def zoh_longdouble(p: CableParams, y0, v0, schedule):
    """The same piecewise-constant-input solution, propagated in 80-bit long double.

    The undamped chain's ODE is written out again here (not taken from the model under
    test), its augmented exponential is summed as a Taylor series with scaling and
    squaring in long double, and the state is propagated in long double: a reference
    whose own rounding is some 2000 times smaller than float64's over 10^5 steps.
    """
    ld = np.longdouble
    n = p.n
    m = 2 * n
    k_m = ld(p.k) / ld(p.m_c)
    A = np.zeros((m + 2, m + 2), dtype=ld)
    for i in range(n):
        A[i, n + i] = 1
        A[n + i, i] = -2 * k_m if i < n - 1 else -k_m
        if i > 0:
            A[n + i, i - 1] = k_m
        if i < n - 1:
            A[n + i, i + 1] = k_m
        A[n + i, m + 1] = ld(p.g)
    A[n, m] = 1 / ld(p.m_c)
    cache = {}
    z = np.zeros(m + 2, dtype=ld)
    z[:n] = np.asarray(y0, dtype=ld)
    z[n:m] = np.asarray(v0, dtype=ld)
    z[m + 1] = 1
    out = [z[:n].copy()]
    for u, h in schedule:
        E = cache.get(h)
        if E is None:
            X = A * ld(h)
            s = max(0, int(np.ceil(np.log2(max(float(np.abs(X).sum(axis=0).max()), 1e-300) / 0.25))))
            X = X / ld(2.0 ** s)
            E = term = np.eye(m + 2, dtype=ld)
            for j in range(1, 40):
                term = term @ X / ld(j)
                E = E + term
            for _ in range(s):
                E = E @ E
            cache[h] = E
        z[m] = ld(u)
        z = E @ z
        out.append(z[:n].copy())
    return np.array(out, dtype=float)
