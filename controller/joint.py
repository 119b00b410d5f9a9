"""Joint estimation of the cable's state, its parameters and the disturbances, from sampled positions.

The robust variant (:mod:`controller.robust`) needs, at every sample, the velocities of
the masses, the ratio ``w = k/m_c`` and ``theta = 1/m_c`` of the plant (not of the model),
and the force that pushes each mass besides its springs and the input. All three are
states of one model, eqs. (1)-(3) with an unknown constant acceleration ``a_i`` on each
mass (a step force ``f_i`` on mass ``i`` gives ``a_i = f_i / m_c``):

.. math::

    \\dot y = v, \\qquad \\dot v = w L y + g \\mathbf 1 + a + \\theta u e_1, \\qquad
    \\dot w = \\dot\\theta = 0, \\qquad \\dot a = \\nu_a ,
    :label: joint-model

with ``L`` the chain pattern (:attr:`controller.flatness.FlatnessModel.stiffness` at
``k = m_c = 1``) and ``nu_a`` white noise of intensity ``q_a``: the disturbances are random
walks. With ``z = [y, v, w, theta, a]`` (``3N + 2`` states) and ``C = [I 0 0 0 0]``,
:class:`JointEstimator` is the extended Kalman filter of (joint-model), eq. (J1)-(J4) below.
It needs no backward difference, so the measurement noise reaches the controller filtered.

The noise model comes from the measurement-noise std ``s`` alone (``R = s^2 I``). Per mass,
``y, v, a`` form a triple integrator measured in white noise of spectral density
``s^2 h``; its steady-state Kalman filter has its poles on a circle of radius

.. math::

    \\omega_b = \\Big(\\frac{q_a}{s^2 h}\\Big)^{1/6}
    \\quad\\Longrightarrow\\quad q_a = s^2 h\\, \\omega_b^6 ,
    :label: bandwidth

so ``q_a`` is set from the asked bandwidth ``omega_b`` and ``s``: the gains on the state
and the disturbances do not depend on ``s``, but how fast the data outweigh the prior on
``(w, theta)`` does (the information grows as ``1/s^2``).
"""
from __future__ import annotations

import numpy as np

from .adaptive import unit_maps
from .checks import POSITIVE, above, require

__all__ = ["JointEstimator", "NOISE_FLOOR"]

#: smallest measurement-noise std [m] the filter assumes: a noise-free scenario still has
#: the rounding of the sampled model, and ``R`` must stay positive definite
NOISE_FLOOR = 1e-6


class JointEstimator:
    """Extended Kalman filter on ``z = [y, v, w, theta, a]`` of (joint-model), current-estimate form.

    Prediction over one sampling period with the input ``u`` held (eq. (J1)): for frozen
    ``w, theta, a`` the positions and velocities obey ``x' = A x + c`` with
    ``A = [[0, I], [w L, 0]]`` and ``c = [0, g 1 + a + theta u e_1]``, whose exact flow is

    .. math::

        x^- = x + \\sum_{k=1}^{5} \\frac{h^k}{k!} A^{k-1} (A x + c)
        \\tag{J1}

    (the neglected terms are below ``(omega h)^6 / 720`` of ``x``). The covariance goes through
    the Jacobian ``J`` of (joint-model) at the estimate,

    .. math::

        \\Phi = I + J h + \\frac{(J h)^2}{2} + \\frac{(J h)^3}{6}, \\qquad
        P^- = \\Phi P \\Phi^\\top + Q h, \\qquad Q = \\operatorname{diag}(0, 0, 0, 0, q_a I),
        \\tag{J2}

    and the positions measured at the sample correct both (eqs. (J3)-(J4), Joseph form):

    .. math::

        K = P^- C^\\top (C P^- C^\\top + R)^{-1}, \\qquad \\hat z = z^- + K (y - C z^-),
        \\tag{J3}

    .. math::

        P = (I - K C) P^- (I - K C)^\\top + K R K^\\top .
        \\tag{J4}

    The prior at the first sample is ``[y0, 0, w_0, theta_0, 0]`` (rest, the model's
    parameters, no disturbance) with standard deviations ``s``, ``v_std``, ``param_std``
    (relative to ``w_0``, ``theta_0``) and ``a_std``; the first sample only corrects it.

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
    a_std : float
        Prior std of each disturbance acceleration [m/s^2].
    v_std : float
        Prior std of each velocity [m/s].
    clip : float
        ``w`` and ``theta`` stay within ``[model / clip, model * clip]`` (> 1): data that no
        cable explains (a sensor stuck, a plant far outside the box) cannot make them negative.
    """

    def __init__(self, model, h: float, noise_std: float, bandwidth: float, param_std: float = 0.5,
                 a_std: float = 0.01, v_std: float = 0.01, clip: float = 4.0):
        require([("h", h, POSITIVE), ("bandwidth", bandwidth, POSITIVE), ("param_std", param_std, POSITIVE),
                 ("a_std", a_std, POSITIVE), ("v_std", v_std, POSITIVE), ("clip", clip, above(1.0))],
                prefix="joint estimator ")
        self.n = n = model.n
        self.h = h = float(h)
        self.g = float(model.g)
        self.w0 = model.k / model.m_c
        self.theta0 = 1.0 / model.m_c
        self.noise_std = max(float(noise_std), NOISE_FLOOR)
        self._box = ((self.w0 / clip, self.w0 * clip), (self.theta0 / clip, self.theta0 * clip))
        self.bandwidth = float(bandwidth)
        r = self.noise_std ** 2
        # q_a of eq. (bandwidth): the disturbances' random-walk intensity
        self.q_a = r * h * self.bandwidth ** 6
        self.L = np.array(unit_maps(n).stiffness)
        m = self.m = 3 * n + 2
        self.R = r * np.eye(n)
        self.Qh = np.zeros((m, m))
        self.Qh[2 * n + 2:, 2 * n + 2:] = self.q_a * h * np.eye(n)
        self._P0 = np.diag(np.concatenate([
            np.full(n, r), np.full(n, float(v_std) ** 2),
            [(param_std * self.w0) ** 2, (param_std * self.theta0) ** 2], np.full(n, float(a_std) ** 2)]))
        # the Jacobian's constant blocks: d y'/d v = I, d v'/d a = I
        self._J = np.zeros((m, m))
        self._J[:n, n:2 * n] = np.eye(n)
        self._J[n:2 * n, 2 * n + 2:] = np.eye(n)
        self._eye = np.eye(m)
        self.reset(np.zeros(n))

    def reset(self, y0, u0: float = 0.0) -> None:
        """Prior ``[y0, 0, w_0, theta_0, 0]`` at the first sample."""
        n = self.n
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (n,):
            raise ValueError(f"y0: expected shape ({n},), got {y0.shape}")
        self.z = np.concatenate([y0, np.zeros(n), [self.w0, self.theta0], np.zeros(n)])
        self.P = self._P0.copy()
        self._started = False

    def _predict(self, u: float) -> None:
        """Eqs. (J1)-(J2): the estimate and its covariance one sampling period on, ``u`` held."""
        n, h, z = self.n, self.h, self.z
        y, v, w, theta, a = z[:n], z[n:2 * n], z[2 * n], z[2 * n + 1], z[2 * n + 2:]
        L = self.L
        # eq. (J1): x + sum_k h^k/k! A^(k-1) (A x + c), A [p, q] = [q, w L p]
        force = self.g + a
        force[0] += theta * u
        Ly = L @ y  # also the Jacobian's column of w below
        term_y, term_v = v * h, (w * Ly + force) * h
        new_y, new_v = y + term_y, v + term_v
        for k in range(2, 6):
            term_y, term_v = term_v * (h / k), (w * (L @ term_y)) * (h / k)
            new_y += term_y
            new_v += term_v
        # eq. (J2): the Jacobian at the estimate before the step
        J = self._J
        J[n:2 * n, :n] = w * L
        J[n:2 * n, 2 * n] = Ly
        J[n, 2 * n + 1] = u
        Jh = J * h
        Jh2 = Jh @ Jh
        Phi = self._eye + Jh + Jh2 * 0.5 + (Jh2 @ Jh) * (1.0 / 6.0)
        self.P = Phi @ self.P @ Phi.T + self.Qh
        z[:n], z[n:2 * n] = new_y, new_v

    def update(self, y, u_prev: float) -> np.ndarray:
        """Add the positions ``y`` measured at a sample; ``u_prev`` was held over the period before it.

        Returns the estimate ``z = [y, v, w, theta, a]`` (the estimator's own array: do not modify).
        """
        n = self.n
        y = np.asarray(y, dtype=float)
        if self._started:
            self._predict(float(u_prev))
        self._started = True
        P = self.P
        # eq. (J3): gain and correction by the innovation
        S = P[:n, :n] + self.R
        K = np.linalg.solve(S, P[:n, :]).T
        z = self.z
        z += K @ (y - z[:n])
        # w and theta within the clip box around the model
        for i, (lo, hi) in enumerate(self._box, start=2 * n):
            z[i] = min(max(z[i], lo), hi)
        # eq. (J4), Joseph form, kept symmetric
        IKC = self._eye.copy()
        IKC[:, :n] -= K
        P = IKC @ P @ IKC.T + K @ self.R @ K.T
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
        self.P[2 * n:2 * n + 2, :] = 0.0
        self.P[:, 2 * n:2 * n + 2] = 0.0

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
        return self.z[2 * self.n + 2:] / self.theta
