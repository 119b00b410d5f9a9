"""Adaptive flatness maps: estimate ``k/m_c`` and ``1/m_c`` online and use them in (15)-(21).

With a plant whose ``m_c`` or ``k`` differs from the controller's model, the flatness maps
(15)-(20) built from the nominal ratio ``w = k/m_c`` give biased ``F''`` and ``F^(4)`` (at rest
``F'' = w (y_2 - y_3) + g`` is not zero unless ``w`` is the plant's), and the laws settle
with a steady error of tenths of a metre (issue 7). Both parameters can be identified from
the measurements the controller already has, at every instant and without excitation,
because gravity keeps every spring stretched. Each mass obeys

.. math::

    \\ddot y_i - g = w\\,(L y)_i + \\theta\\, u\\, \\delta_{i1}, \\qquad
    w = \\frac{k}{m_c}, \\quad \\theta = \\frac{1}{m_c},

(eqs. (1)-(3) with ``k y_0 = u``; ``L`` is the chain pattern, the position block of the plant's
``A`` at ``k = m_c = 1``, :attr:`controller.flatness.FlatnessModel.stiffness`),
linear in ``(w, theta)`` with a regressor that never vanishes: at rest
``(L y)_N = y_{N-1} - y_N = -g/w``. :class:`ChainParameterEstimator` solves it by
exponentially weighted least squares on sampled data. :class:`AdaptiveFlatness` then
rebuilds the maps from the estimate at every step; they are polynomial in ``w``:

.. math::

    F^{(2j)} = w^j \\ell_j \\cdot y + g\\, w^{j-1} c_j, \\qquad F^{(2j+1)} = w^j \\ell_j \\cdot v,
    \\qquad \\ell_j = e_N^\\top L^j, \\ c_j = e_N^\\top L^{j-1} \\mathbf 1 \\ (c_0 = 0),

and eq. (21) has ``a_j = \\alpha_j w^{N-j}``, ``d = g\\, \\delta_0 w^{N-1}``, ``b = w^{N-1} \\theta``
with ``alpha``, ``delta_0`` the values of ``a``, ``d / g`` at ``w = 1``.
"""
from __future__ import annotations

import math

from plant_fmu.cable_model import CableParams

from .checks import POSITIVE, above, require
from .flatness import FlatnessModel

__all__ = ["ChainParameterEstimator", "AdaptiveFlatness", "unit_maps"]


def unit_maps(n: int) -> FlatnessModel:
    """The flatness maps at ``k = m_c = g = 1``: ``T_j = ell_j``, ``gamma_j = c_j``, ``stiffness = L``."""
    return FlatnessModel(CableParams(n=n, m_c=1.0, k=1.0, g=1.0, c=0.0))


def _nonzero_terms(matrix) -> tuple:
    """The nonzero entries ``(column, value)`` of each row of ``matrix``, the terms a row's sum needs."""
    return tuple(tuple((j, float(x)) for j, x in enumerate(row) if x != 0.0) for row in matrix)


class ChainParameterEstimator:
    """Exponentially weighted least squares of ``(w, theta) = (k/m_c, 1/m_c)`` from sampled positions.

    At sample ``n`` (positions ``y_n``; ``u_{n-1}`` held over ``[t_{n-1}, t_n)``) the second
    difference around ``t_{n-1}`` is an exact weighted mean of the acceleration,
    ``(y_n - 2 y_{n-1} + y_{n-2}) / h^2 = \\int_{-h}^{h} (h - |s|) \\ddot y(t_{n-1} + s) ds / h^2``,
    so each mass gives one equation

    .. math::

        z_i = \\frac{y_{i,n} - 2 y_{i,n-1} + y_{i,n-2}}{h^2} - g
            = w\\, \\frac{(L y)_{i,n-2} + 10 (L y)_{i,n-1} + (L y)_{i,n}}{12}
              + \\theta\\, \\frac{u_{n-2} + u_{n-1}}{2} \\delta_{i1},

    exact in the input term (the input is held) and of error ``O(h^4)`` in the position term.
    With ``phi_i`` the regressor of equation ``i`` and ``beta = exp(-h / tau)``,

    .. math::

        R_n = \\beta R_{n-1} + \\sum_i \\phi_i \\phi_i^\\top, \\quad
        s_n = \\beta s_{n-1} + \\sum_i \\phi_i z_i, \\quad
        \\hat\\vartheta_n = (R_n + \\epsilon R_p)^{-1} (s_n + \\epsilon R_p \\vartheta_0),

    started from ``R_0 = R_p``, ``s_0 = R_p vartheta_0``: the model's values
    ``vartheta_0 = (w_0, 1/m_0)`` count as ``rho`` samples of a typical regressor,
    ``R_p = rho diag(N (g/w_0)^2, (m_0 g)^2)``, and are forgotten like data. The floor
    ``epsilon R_p`` (``epsilon = 1e-4``) keeps the estimate defined when the input carries no
    information on ``theta`` (``u = 0`` throughout); it biases the estimate by about
    ``epsilon rho h / tau``. Each estimate is clipped to ``[vartheta_0 / clip, vartheta_0 clip]``.

    Parameters
    ----------
    model : CableParams
        The controller's model: ``w_0 = k/m_c``, ``theta_0 = 1/m_c``, ``g`` and ``N``.
    h : float
        Sampling period.
    tau : float
        Forgetting time constant [s] (> 0).
    prior : float
        ``rho``, weight of the model's values in samples (> 0).
    clip : float
        Factor bounding the estimates around the model's values (> 1).
    """

    def __init__(self, model: CableParams, h: float, tau: float = 2.0, prior: float = 10.0, clip: float = 4.0):
        require([("h", h, POSITIVE), ("tau", tau, POSITIVE), ("prior", prior, POSITIVE), ("clip", clip, above(1.0))],
                prefix="estimator ")
        self.n = n = model.n
        # (L y)_i = sum_j L_ij y_j over the nonzero L_ij of each row
        self._chain_rows = _nonzero_terms(unit_maps(n).stiffness)
        self.h = float(h)
        self.g = float(model.g)
        self.w0 = model.k / model.m_c
        self.theta0 = 1.0 / model.m_c
        self.beta = math.exp(-h / tau)
        self.clip = float(clip)
        self.rw = float(prior) * n * (self.g / self.w0) ** 2
        self.ru = float(prior) * (model.m_c * self.g) ** 2
        self.epsilon = 1e-4
        # plain-float constants of the update: 1/h^2, the floor eps R_p and eps R_p vartheta_0, the clip box
        e = self.epsilon
        self._inv_h2 = 1.0 / (self.h * self.h)
        self._floor = (e * self.rw, e * self.ru, e * self.rw * self.w0, e * self.ru * self.theta0)
        self._box = (self.w0 / self.clip, self.w0 * self.clip, self.theta0 / self.clip, self.theta0 * self.clip)
        self.reset()

    def reset(self, y0=None, u0: float = 0.0) -> None:
        """Forget the data; the estimate is the model's until two more samples have arrived."""
        self._R = [self.rw, 0.0, self.ru]  # R11 (w, w), R12 (w, theta), R22 (theta, theta)
        self._s = [self.rw * self.w0, self.ru * self.theta0]
        self._y = []  # the last two position samples
        self._Ly = []  # and their L y
        self._u1 = float(u0)  # u_{n-2}
        self.w = self.w0
        self.theta = self.theta0

    def _chain(self, y: list) -> list:
        """``L y`` without the ``y_0`` term (the input's, in ``theta u``)."""
        out = []
        for row in self._chain_rows:
            acc = 0.0
            for j, c in row:
                acc += c * y[j]
            out.append(acc)
        return out

    def update(self, y, u_prev: float) -> tuple[float, float]:
        """Add the sample ``y`` (list of ``N`` floats) with the input ``u_prev`` held before it.

        Returns ``(w_hat, theta_hat)``.
        """
        Ly = self._chain(y)
        past_y, past_Ly = self._y, self._Ly
        if len(past_y) == 2:
            b = self.beta
            R, s = self._R, self._s
            r11, r12, r22 = b * R[0], b * R[1], b * R[2]
            s1, s2 = b * s[0], b * s[1]
            y1, y2 = past_y  # y_{n-2}, y_{n-1}
            L1, L2 = past_Ly  # and their L y
            inv_h2, g = self._inv_h2, self.g
            for i in range(self.n):
                z = (y[i] - 2.0 * y2[i] + y1[i]) * inv_h2 - g
                p = (L1[i] + 10.0 * L2[i] + Ly[i]) / 12.0
                r11 += p * p
                s1 += p * z
                if i == 0:  # the input acts on mass 1 only, by its mean over [t_(n-2), t_n]
                    q = 0.5 * (self._u1 + u_prev)
                    r12 += p * q
                    r22 += q * q
                    s2 += q * z
            R[0], R[1], R[2] = r11, r12, r22
            s[0], s[1] = s1, s2
            # (R + eps R_p) theta = s + eps R_p theta_0, 2 x 2
            f11, f22, f1, f2 = self._floor
            a11, a22 = r11 + f11, r22 + f22
            c1, c2 = s1 + f1, s2 + f2
            det = a11 * a22 - r12 * r12
            w = (a22 * c1 - r12 * c2) / det
            th = (a11 * c2 - r12 * c1) / det
            w_lo, w_hi, th_lo, th_hi = self._box
            self.w = w_lo if w < w_lo else (w_hi if w > w_hi else w)
            self.theta = th_lo if th < th_lo else (th_hi if th > th_hi else th)
            past_y[0], past_y[1] = y2, y
            past_Ly[0], past_Ly[1] = L2, Ly
        else:
            past_y.append(y)
            past_Ly.append(Ly)
        self._u1 = float(u_prev)
        return self.w, self.theta


class AdaptiveFlatness:
    """The flatness maps (15)-(21) as polynomials in ``w = k/m_c`` (see the module docstring).

    Parameters
    ----------
    n : int
        Number of masses.
    g : float
        Gravity.
    """

    def __init__(self, n: int, g: float):
        # the maps at w = 1 and g = 1: T_j = ell_j, gamma_j = c_j, a_j = alpha_j, d = delta_0
        unit = unit_maps(n)
        self.n = n
        self.g = float(g)
        self.ell = tuple(tuple(float(x) for x in row) for row in unit.T)
        # the nonzero entries (index, value) of each ell_j: the terms the sums need
        self._ell_terms = _nonzero_terms(self.ell)
        self.c = tuple(float(x) for x in unit.gamma)
        self.alpha = tuple(float(x) for x in unit.a)
        self.delta0 = float(unit.d)
        # d of eq. (21) per unit of each mass's constant acceleration: ell_(N-1) - sum_(j>=1) alpha_j ell_(j-1)
        # (it sums to delta0: gravity is the same acceleration g on every mass)
        self.delta0_per_mass = tuple(
            float(x) for x in unit.T[n - 1] - sum(unit.a[j] * unit.T[j - 1] for j in range(1, n)))
        # and per unit of its 2m-th derivative (eq. (delta-forced)): delta_m = ell_(N-1-m) - sum_(j>m) alpha_j ell_(j-1-m)
        self.delta_per_mass = tuple(
            tuple(float(x) for x in unit.T[n - 1 - m] - sum(unit.a[j] * unit.T[j - 1 - m] for j in range(m + 1, n)))
            for m in range(n))

    def derivatives(self, w: float, y, v, accel=None, rate=None, higher=()) -> list:
        """``F, F', ..., F^(2N-1)`` from positions, velocities (lists of floats) and ``w``.

        ``accel``: the acceleration of each mass besides its springs and the input (gravity
        plus a disturbance, :mod:`controller.robust`); ``None``: ``g`` on every mass. Then
        ``F^(2j) = w^j ell_j . y + w^(j-1) ell_(j-1) . accel``. ``rate``: that acceleration's
        rate of change (its second derivative taken as zero); then
        ``F^(2j+1) = w^j ell_j . v + w^(j-1) ell_(j-1) . rate``. ``higher``: its further
        derivatives ``(A^(2), A^(3), ...)`` (lists; those not given are zero), eq. (maps-forced):
        ``F^(2j) = w^j ell_j . y + sum_(i<j) w^i ell_i . A^(2(j-1-i))`` and
        ``F^(2j+1) = w^j ell_j . v + sum_(i<j) w^i ell_i . A^(2(j-1-i)+1)``, with ``A = accel``.
        """
        if accel is not None:
            if len(higher):
                rate = rate if rate is not None else [0.0] * self.n
                return self._derivatives_forced(w, y, v, [accel, rate, *higher])
            return self._derivatives_accel(w, y, v, accel, rate)
        out = []
        w_power = 1.0
        g_over_w = self.g / w  # g w^(j-1) c_j = (g / w) c_j w^j, and c_0 = 0
        for terms, c in zip(self._ell_terms, self.c):
            py = pv = 0.0  # ell_j . y and ell_j . v
            for i, a in terms:
                py += a * y[i]
                pv += a * v[i]
            out.append(w_power * (py + g_over_w * c))
            out.append(w_power * pv)
            w_power *= w
        return out

    def _derivatives_accel(self, w: float, y, v, accel, rate=None) -> list:
        """:meth:`derivatives` with the acceleration ``accel`` (and its ``rate``) of each mass in place of ``g``."""
        out = []
        w_power = 1.0
        on_accel = on_rate = 0.0  # w^(j-1) ell_(j-1) . accel and . rate (0 for j = 0)
        rate = rate if rate is not None else [0.0] * self.n
        for terms in self._ell_terms:
            py = pv = pa = pr = 0.0  # ell_j . y, ell_j . v, ell_j . accel and ell_j . rate
            for i, a in terms:
                py += a * y[i]
                pv += a * v[i]
                pa += a * accel[i]
                pr += a * rate[i]
            out.append(w_power * py + on_accel)
            out.append(w_power * pv + on_rate)
            on_accel, on_rate = w_power * pa, w_power * pr
            w_power *= w
        return out

    def _derivatives_forced(self, w: float, y, v, forcing) -> list:
        """:meth:`derivatives` with ``forcing = [A, A^(1), A^(2), ...]``, eq. (maps-forced)."""
        out = []
        on_forcing = []  # on_forcing[i][k] = w^i ell_i . A^(k), for the ell_i before the current one
        w_power = 1.0
        for j, terms in enumerate(self._ell_terms):
            even = odd = 0.0  # ell_j . y and ell_j . v
            for i, a in terms:
                even += a * y[i]
                odd += a * v[i]
            even, odd = w_power * even, w_power * odd
            for i in range(j):
                k = 2 * (j - 1 - i)
                if k < len(forcing):
                    even += on_forcing[i][k]
                if k + 1 < len(forcing):
                    odd += on_forcing[i][k + 1]
            out.append(even)
            out.append(odd)
            on_forcing.append([w_power * sum(a * A[i] for i, a in terms) for A in forcing])
            w_power *= w
        return out

    def delta(self, w: float, F_even, accel=None, higher=()) -> float:
        """``sum_j a_j F^(2j) + d`` of eq. (21) at ``w``: ``a_j = alpha_j w^(N-j)``, ``d = g delta_0 w^(N-1)``.

        With ``accel`` (see :meth:`derivatives`), ``d = w^(N-1) sum_i delta0_per_mass_i accel_i``;
        with ``higher = (A^(2), A^(3), ...)`` too, ``d = sum_m w^(N-1-m) delta_m . A^(2m)``,
        eq. (delta-forced) (``delta_0`` is ``delta0_per_mass``).
        """
        n = self.n
        if accel is None:
            out = self.g * self.delta0 * w ** (n - 1)
        else:
            out = w ** (n - 1) * sum(c * a for c, a in zip(self.delta0_per_mass, accel))
            for m in range(1, n):  # A^(2m) is higher[2m - 2]
                if 2 * m - 2 < len(higher):
                    out += w ** (n - 1 - m) * sum(c * a for c, a in zip(self.delta_per_mass[m], higher[2 * m - 2]))
        w_power = 1.0
        for j in range(n - 1, -1, -1):
            w_power *= w
            out += self.alpha[j] * w_power * F_even[j]
        return out

    def input_gain(self, w: float, theta: float) -> float:
        """Input gain of eq. (21), ``b = k^(N-1)/m_c^N = w^(N-1) theta``."""
        return w ** (self.n - 1) * theta
