"""Joint estimation of the cable's state, its parameters and the disturbances, from sampled positions.

The robust variant (:mod:`controller.robust`) needs, at every sample, the velocities of
the masses, the ratio ``w = k/m_c`` and ``theta = 1/m_c`` of the plant (not of the model),
and the force that pushes each mass besides its springs and the input, which may vary
slowly. All are states of one model, eqs. (1)-(3) with an acceleration ``a_i`` on each mass
(a force ``f_i`` on mass ``i`` gives ``a_i = f_i / m_c``) that moves at a rate ``r_i``:

.. math::

    \\dot y = v, \\qquad \\dot v = w L y + g \\mathbf 1 + a + \\theta u e_1, \\qquad
    \\dot w = \\dot\\theta = 0, \\qquad \\dot a = r, \\qquad \\dot r = \\nu_r ,
    :label: joint-model

with ``L`` the chain pattern (:attr:`controller.flatness.FlatnessModel.stiffness` at
``k = m_c = 1``) and ``nu_r`` white noise of intensity ``q_r``: each force is an integrated
random walk, so that steps, ramps and slow sines (docs/robust.md, section 1) are all tracked.
With ``z = [y, v, w, theta, a, r]`` (``4N + 2`` states) and ``C = [I 0 ...]``,
:class:`JointEstimator` is the extended Kalman filter of (joint-model), eq. (J1)-(J4) below.

The noise model comes from the measurement-noise std ``s`` alone (``R = s^2 I``). Per mass,
``y, v, a, r`` form a quadruple integrator measured in white noise of spectral density
``s^2 h``; its steady-state Kalman filter has its poles on a circle of radius

.. math::

    \\omega_b = \\Big(\\frac{q_r}{s^2 h}\\Big)^{1/8}
    \\quad\\Longrightarrow\\quad q_r = s^2 h\\, \\omega_b^8 ,
    :label: bandwidth

so ``q_r`` is set from the asked bandwidth ``omega_b`` and ``s``: the gains on the state
and the disturbances do not depend on ``s``, but how fast the data outweigh the prior on
``(w, theta)`` does (the information grows as ``1/s^2``).

The band model (``band = (Omega_0, omega_s)``, docs/robust.md, section 1) makes each force a ramp
plus a sine of ``Omega_0``: ``a' = r``, ``r' = a'' + nu_r``, ``a'''' = -Omega_0^2 a'' + nu_s``, with
``z = [y, v, w, theta, a, r, a'', a''']`` and ``q_s = s^2 h omega_s^12``:

.. math::

    \\ddddot a = -\\Omega_0^2 \\ddot a + \\nu_s, \\qquad q_s = s^2 h\\, \\omega_s^{12} .
    :label: band

Once ``w`` and ``theta`` are held (:meth:`JointEstimator.hold_parameters`), (joint-model) is
linear and time-invariant in ``x = [y, v, a, r]``: its Kalman gain converges to the steady
gain of the discrete Riccati equation, which :meth:`JointEstimator.steady_filter` computes
once (eq. (J5)), so that from then on the filter is one fixed matrix (:mod:`controller.robust`).
"""
from __future__ import annotations

import numpy as np

from .adaptive import unit_maps
from .checks import POSITIVE, above, require

__all__ = ["JointEstimator", "NOISE_FLOOR", "observer_matrix"]

#: smallest measurement-noise std [m] the filter assumes: a noise-free scenario still has
#: the rounding of the sampled model, and ``R`` must stay positive definite
NOISE_FLOOR = 1e-6


def _expm(E: np.ndarray, terms: int = 24) -> np.ndarray:
    """``exp(E)`` by its Taylor series, for the small ``|E|`` of one sampling period (``|E| < 0.5``)."""
    out = term = np.eye(len(E))
    for k in range(1, terms):
        term = term @ E / k
        out = out + term
    return out


def observer_matrix(Ad: np.ndarray, Bd: np.ndarray, Gd: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``M`` of eq. (J5), ``x_n = M [x_(n-1), y_n, u_(n-1), 1]``, from :meth:`JointEstimator.steady_filter`:
    ``M = [(I - K C) A_d, K, (I - K C) B_d, (I - K C) G_d]``, ``C = [I 0 ...]``."""
    m, n = K.shape
    correct = np.eye(m) - K @ np.eye(n, m)
    return np.hstack([correct @ Ad, K, (correct @ Bd)[:, None], (correct @ Gd)[:, None]])


class JointEstimator:
    """Extended Kalman filter on ``z = [y, v, w, theta, a, r]`` of (joint-model), current-estimate form.

    Prediction over one sampling period with the input ``u`` held (eq. (J1)): with ``f`` the
    vector field of (joint-model) and ``J`` its Jacobian at the estimate, ``w``, ``theta`` and
    ``u`` stay constant along the flow, so the column of ``J`` on ``w`` (``L y``) only ever
    multiplies ``w' = 0`` and ``d^k z / dt^k = J^(k-1) f`` exactly:

    .. math::

        z^- = z + \\sum_{k=1}^{6} \\frac{h^k}{k!} J^{k-1} f
        \\tag{J1}

    (the neglected terms are below ``(omega h)^7 / 5040`` of ``z``). The covariance goes through
    the Jacobian ``J`` of (joint-model) at the estimate,

    .. math::

        \\Phi = I + J h + \\frac{(J h)^2}{2} + \\frac{(J h)^3}{6}, \\qquad
        P^- = \\Phi P \\Phi^\\top + Q h, \\qquad Q = \\operatorname{diag}(0, \\dots, 0, q_r I),
        \\tag{J2}

    and the positions measured at the sample correct both, one position at a time (``R`` is
    diagonal, so this is eq. (J3)-(J4) exactly, with scalar innovations):

    .. math::

        K_i = \\frac{P e_i}{P_{ii} + s^2}, \\qquad \\hat z \\mathrel{+}= K_i (y_i - \\hat z_i), \\qquad
        P \\mathrel{-}= K_i (P e_i)^\\top, \\qquad i = 1..N.
        \\tag{J3}

    The prior at the first sample is ``[y0, 0, w_0, theta_0, 0, 0]`` (rest, the model's
    parameters, no disturbance) with standard deviations ``s``, ``v_std``, ``param_std``
    (relative to ``w_0``, ``theta_0``), ``a_std`` and ``r_std``; the first sample only corrects it.

    Parameters
    ----------
    model : CableParams
        The controller's model: ``w_0 = k/m_c``, ``theta_0 = 1/m_c``, ``g`` and ``N``.
    h : float
        Sampling period [s].
    noise_std : float
        ``s``, the measurement-noise std [m]; raised to :data:`NOISE_FLOOR`.
    bandwidth : float
        ``omega_b`` of (bandwidth) [rad/s].
    param_std : float
        Prior std of ``w`` and ``theta``, relative to the model's values.
    a_std, r_std : float
        Prior std of each disturbance acceleration [m/s^2] and of its rate [m/s^3].
    v_std : float
        Prior std of each velocity [m/s].
    clip : float
        ``w`` and ``theta`` stay within ``[model / clip, model * clip]`` (> 1): data that no
        cable explains (a sensor stuck, a plant far outside the box) cannot make them negative.
    band : (float, float) or None
        ``(Omega_0, omega_s)`` [rad/s] of the band model, eq. (band): ``a''`` and ``a'''`` are states
        too (``4N + 2`` states become ``6N + 2``; their prior std is ``r_std``). ``None``: ramps only.
        :meth:`retune` moves ``Omega_0`` (:attr:`band`); :attr:`configured_band` keeps this one.
    """

    def __init__(self, model, h: float, noise_std: float, bandwidth: float, param_std: float = 0.5,
                 a_std: float = 0.01, v_std: float = 0.01, clip: float = 4.0, r_std: float = 0.01,
                 band: tuple | None = None):
        require([("h", h, POSITIVE), ("bandwidth", bandwidth, POSITIVE), ("param_std", param_std, POSITIVE),
                 ("a_std", a_std, POSITIVE), ("v_std", v_std, POSITIVE), ("clip", clip, above(1.0)),
                 ("r_std", r_std, POSITIVE)], prefix="joint estimator ")
        if band is not None:
            require([("band frequency", band[0], POSITIVE), ("band bandwidth", band[1], POSITIVE)],
                    prefix="joint estimator ")
        self.n = n = model.n
        self.h = h = float(h)
        self.g = float(model.g)
        self.w0 = model.k / model.m_c
        self.theta0 = 1.0 / model.m_c
        self.noise_std = max(float(noise_std), NOISE_FLOOR)
        self._box = ((self.w0 / clip, self.w0 * clip), (self.theta0 / clip, self.theta0 * clip))
        self.bandwidth = float(bandwidth)
        self.r = r = self.noise_std ** 2
        # q_r of eq. (bandwidth): the intensity of the random walk of the forces' rates
        self.q_r = r * h * self.bandwidth ** 8
        self.L = np.array(unit_maps(n).stiffness)
        # K derivatives of each force are states: a, r (K = 2), and with the band model a'', a''' (K = 4)
        self.band = self.configured_band = None if band is None else (float(band[0]), float(band[1]))
        self.force_order = K = 2 if band is None else 4
        m = self.m = (K + 2) * n + 2
        self._force = [slice((2 + i) * n + 2, (3 + i) * n + 2) for i in range(K)]
        self._a, self._r = self._force[0], self._force[1]
        self.Qh = np.zeros((m, m))
        self.Qh[self._r, self._r] = self.q_r * h * np.eye(n)
        self._P0 = np.diag(np.concatenate([
            np.full(n, r), np.full(n, float(v_std) ** 2),
            [(param_std * self.w0) ** 2, (param_std * self.theta0) ** 2], np.full(n, float(a_std) ** 2),
            np.full((K - 1) * n, float(r_std) ** 2)]))
        # the Jacobian's constant blocks: d y'/d v = I, d v'/d a = I, d a'/d r = I (with the band model also
        # d r'/d a'' = I and d (a'')'/d a''' = I)
        self._J = np.zeros((m, m))
        self._J[:n, n:2 * n] = np.eye(n)
        self._J[n:2 * n, self._a] = np.eye(n)
        for lower, upper in zip(self._force, self._force[1:]):
            self._J[lower, upper] = np.eye(n)
        # eq. (band): a'''' = -Omega_0^2 a'' + nu_s, nu_s of intensity q_s = s^2 h omega_s^12
        self._band = 0.0
        if band is not None:
            omega0, omega_s = self.band
            self._band = -omega0 ** 2
            self._J[self._force[3], self._force[2]] = self._band * np.eye(n)
            self.q_s = r * h * omega_s ** 12
            self.Qh[self._force[3], self._force[3]] = self.q_s * h * np.eye(n)
        self._eye = np.eye(m)
        self._f = np.zeros(m)
        self.held = False
        self.reset(np.zeros(n))

    def reset(self, y0, u0: float = 0.0) -> None:
        """Prior ``[y0, 0, w_0, theta_0, 0, 0]`` at the first sample."""
        n = self.n
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (n,):
            raise ValueError(f"y0: expected shape ({n},), got {y0.shape}")
        if self.band != self.configured_band:  # retuned: the configured band again
            self.retune(self.configured_band[0])
        self.z = np.concatenate([y0, np.zeros(n), [self.w0, self.theta0], np.zeros(self.force_order * n)])
        self._started = False
        self.held = False
        # the band part (a'', a''') stays out of the filter until the hold (no force acts before it,
        # docs/robust.md, section 1): until then the filter is the ramp-only one on the leading states
        # (whose covariance P is then the (4N + 2)-square array it has, contiguous, as the ramp-only filter's)
        self._live = k = self.m if self.band is None else 4 * self.n + 2
        self.P = self._P0[:k, :k].copy()
        self._f[:] = 0.0  # the band part's rows of the vector field stay zero until the hold

    def _predict(self, u: float) -> None:
        """Eqs. (J1)-(J2): the estimate and its covariance one sampling period on, ``u`` held."""
        n, h, z = self.n, self.h, self.z
        w, theta = z[2 * n], z[2 * n + 1]
        Ly = self.L @ z[:n]  # also the Jacobian's column of w
        # the vector field of (joint-model) and its Jacobian J at the estimate
        f = self._f
        f[:n] = z[n:2 * n]
        f[n:2 * n] = w * Ly + self.g + z[self._a]
        f[n] += theta * u
        f[self._a] = z[self._r]
        k = self._live
        if k == self.m and self.band is not None:  # (before the hold the band part is zero and out of the filter)
            f[self._r] = z[self._force[2]]
            f[self._force[2]] = z[self._force[3]]
            f[self._force[3]] = self._band * z[self._force[2]]
        J = self._J
        J[n:2 * n, :n] = w * self.L
        J[n:2 * n, 2 * n] = Ly
        J[n, 2 * n + 1] = u
        # the band model before the hold: the ramp-only filter on the leading k states (all of them otherwise)
        Jh = J[:k, :k] * h
        Jh2 = Jh @ Jh
        fk = f[:k]
        # eq. (J1): along the flow w, theta and u are constant, so d^k z/dt^k = J^(k-1) f exactly
        # and z(h) = z + h (f + Jh f / 2 + Jh^2 f / 6 + ...), here to the (Jh)^5 term
        g1 = Jh @ fk
        g2 = Jh2 @ fk
        g3 = Jh @ g2
        g4 = Jh2 @ g2
        g5 = Jh @ g4
        z[:k] += h * (fk + g1 * 0.5 + g2 * (1.0 / 6.0) + g3 * (1.0 / 24.0) + g4 * (1.0 / 120.0) + g5 * (1.0 / 720.0))
        # eq. (J2)
        Phi = self._eye[:k, :k] + Jh + Jh2 * 0.5 + (Jh2 @ Jh) * (1.0 / 6.0)
        self.P = Phi @ self.P @ Phi.T + self.Qh[:k, :k]  # P is k square (reset, hold_parameters)

    def update(self, y, u_prev: float) -> np.ndarray:
        """Add the positions ``y`` measured at a sample; ``u_prev`` was held over the period before it.

        Returns the estimate ``z = [y, v, w, theta, a, r]`` (the estimator's own array: do not modify).
        """
        n = self.n
        y = np.asarray(y, dtype=float)
        if self._started:
            self._predict(float(u_prev))
        self._started = True
        k = self._live
        P, z, r = self.P, self.z[:k], self.r
        # eq. (J3): one position at a time
        for i in range(n):
            Pi = P[:, i].copy()
            K = Pi / (Pi[i] + r)
            z += K * (y[i] - z[i])
            P -= np.multiply.outer(K, Pi)
        # w and theta within the clip box around the model
        for i, (lo, hi) in enumerate(self._box, start=2 * n):
            z[i] = min(max(z[i], lo), hi)
        self.P = (P + P.T) * 0.5
        return self.z

    def hold_parameters(self) -> None:
        """Keep ``w`` and ``theta`` at their estimate from now on (a disturbance must not move them).

        At rest ``w`` and ``a`` are confounded (``w (L y)_i + a_i`` is all the data show), so
        their errors are correlated and a force appearing later would move ``w`` too. Zeroing
        the rows and columns of ``(w, theta)`` in ``P`` removes them from the filter: they
        have no process noise, so those rows stay zero and eq. (J3) no longer corrects them.
        """
        n = self.n
        if self._live < self.m:  # the band part joins the filter, with its prior
            k = self._live
            P = np.zeros((self.m, self.m))
            P[:k, :k], P[k:, k:] = self.P, self._P0[k:, k:]
            self.P, self._live = P, self.m
        self.P[2 * n:2 * n + 2, :] = 0.0
        self.P[:, 2 * n:2 * n + 2] = 0.0
        self.held = True

    @property
    def reduced(self) -> list:
        """The indices in ``z`` of ``x = [y, v, a, r, ...]``, the state once ``w`` and ``theta`` are held."""
        n = self.n
        return list(range(2 * n)) + list(range(2 * n + 2, self.m))

    def steady_filter(self, tol: float = 1e-12, max_iter: int = 60) -> tuple:
        """``(A_d, B_d, G_d, K, P^-)``: one period of the held model and its steady Kalman gain at the held
        ``(w, theta)`` (:func:`observer_matrix` folds them into eq. (J5)'s ``M``).

        With ``w, theta`` held, ``x = [y, v, a, r]`` obeys ``x' = A_c x + B u + G`` exactly
        (``A_c`` the rows of (joint-model), ``B = theta e_(v_1)``, ``G = g`` on each ``v_i``),
        so one period is ``x^- = A_d x + B_d u + G_d`` with ``[A_d B_d G_d] = exp(E h)`` of the
        augmented matrix. The steady prediction covariance ``P^-`` solves the discrete Riccati
        equation of the pair ``(A_d, C)`` with ``Q h`` and ``R``, found by the doubling algorithm
        (until it moves by less than ``tol`` of its largest entry), ``K = P^- C^T (C P^- C^T + R)^(-1)``;

        .. math::

            x_n = (I - K C)(A_d x_{n-1} + B_d u_{n-1} + G_d) + K y_n .
            \\tag{J5}
        """
        n = self.n
        keep = self.reduced
        m = len(keep)
        Ad, Bd, Gd = self.transition()
        C = np.zeros((n, m))
        C[:, :n] = np.eye(n)
        Qh = self.Qh[np.ix_(keep, keep)]
        # the prediction covariance P^- solves the DARE; the structure-preserving doubling algorithm on its
        # dual (A = A_d^T, G = C^T R^-1 C, H = Q h) converges quadratically: H_k -> P^-
        A, G, H, eye = Ad.T.copy(), C.T @ C / self.r, Qh.copy(), np.eye(m)
        for _ in range(max_iter):
            Wi = np.linalg.inv(eye + G @ H)
            A, G, H_new = A @ Wi @ A, G + A @ Wi @ G @ A.T, H + A.T @ H @ Wi @ A
            done = np.max(np.abs(H_new - H)) <= tol * np.max(np.abs(H_new))
            H = (H_new + H_new.T) * 0.5
            if done:
                break
        K = np.linalg.solve(H[:n, :n] + self.r * np.eye(n), H[:n, :]).T
        return Ad, Bd, Gd, K, H

    def transition(self, omega: float | None = None) -> tuple:
        """``(A_d, B_d, G_d)``: one period of the held model, ``x^- = A_d x + B_d u + G_d`` (eq. (J5)), exactly:
        ``[A_d B_d G_d] = exp(E h)`` of the augmented matrix at the held ``(w, theta)``. ``omega``: of the band model
        with that frequency [rad/s] in place of its ``Omega_0`` (:class:`controller.onset.SineFrequency`)."""
        n, h = self.n, self.h
        m = len(self.reduced)
        E = np.zeros((m + 2, m + 2))
        E[:n, n:2 * n] = np.eye(n)
        E[n:2 * n, :n] = self.w * self.L
        for i in range(1, self.force_order + 1):  # v' on a, then each force derivative on the next
            E[i * n:(i + 1) * n, (i + 1) * n:(i + 2) * n] = np.eye(n)
        if self.band is not None:
            E[5 * n:6 * n, 4 * n:5 * n] = (self._band if omega is None else -float(omega) ** 2) * np.eye(n)
        E[n, m] = self.theta
        E[n:2 * n, m + 1] = self.g
        F = _expm(E * h)
        return F[:m, :m], F[:m, m], F[:m, m + 1]

    def retune(self, omega: float) -> None:
        """The band model's frequency ``Omega_0`` [rad/s] from now on (its bandwidth stays); :meth:`reset` restores
        the configured one."""
        if self.band is None:
            raise ValueError("joint estimator: retune needs the band model")
        require([("band frequency", omega, POSITIVE)], prefix="joint estimator ")
        self.band = (float(omega), self.band[1])
        self._band = -self.band[0] ** 2
        self._J[self._force[3], self._force[2]] = self._band * np.eye(self.n)

    @property
    def w(self) -> float:
        """The estimate of ``k/m_c``."""
        return float(self.z[2 * self.n])

    @property
    def theta(self) -> float:
        """The estimate of ``1/m_c``."""
        return float(self.z[2 * self.n + 1])

    @property
    def forces(self) -> np.ndarray:
        """The estimated disturbance force on each mass [N], ``a_i / theta``."""
        return self.z[self._a] / self.theta

    def forcing(self, force, count: int) -> list:
        """``[a, a', ..., a^(count-1)]`` (arrays of ``N``) from ``force = [a, a', ..., a^(K-1)]`` (one array).

        Beyond the states, the derivatives follow the model: zero for ``K = 2``, and with the band
        model ``a^(k) = -Omega_0^2 a^(k-2)`` for ``k >= 4``.
        """
        n = self.n
        out = [force[i * n:(i + 1) * n] for i in range(self.force_order)]
        for k in range(self.force_order, count):
            out.append(self._band * out[k - 2])
        return out[:count]

    @property
    def force_rates(self) -> np.ndarray:
        """The estimated rate of each disturbance force [N/s], ``r_i / theta``."""
        return self.z[self._r] / self.theta
