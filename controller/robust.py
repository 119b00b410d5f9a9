"""The robust variant: joint estimate, warm-up, a planned transition, and the law at the estimate.

``robust = true`` composes four stages (docs/robust.md):

1. :class:`controller.joint.JointEstimator`: the state, ``w = k/m_c``, ``theta = 1/m_c``
   and a constant acceleration ``a_i`` on each mass, from the sampled positions (an EKF);
   ``w`` and ``theta`` are held from ``t0 + learn`` on, the ``a_i`` keep being estimated.
2. Warm-up: over ``[t0, t0 + warmup)`` the input holds the model's equilibrium input of
   ``F*(t0)``, eq. (14), while the estimator converges: no input is spent on identification.
3. :func:`controller.transition.plan_transition`: at ``t0 + warmup`` the reference becomes
   ``F* + epsilon``, which starts at the estimated flat state and joins ``F*`` with the
   smallest input peak.
4. The maps (15)-(21) at the estimate (:class:`controller.adaptive.AdaptiveFlatness`, with
   ``g + a_i`` as each mass's acceleration), the surface (24) and the equivalent-control law
   (:class:`controller.smc.EquivalentControlLaw`) with the switching gain and layer scaled by
   ``(w_hat / w_0)^N`` (eq. (R2)).
"""
from __future__ import annotations

import math

import numpy as np

from .adaptive import AdaptiveFlatness
from .estimators import positions
from .joint import JointEstimator
from .flatness import FlatnessModel
from .interface import Pipeline
from .pipeline import at_estimate
from .smc import SlidingSurface
from .transition import plan_transition

__all__ = ["RobustPipeline"]


class RobustPipeline(Pipeline):
    """``robust = true``: the stages in turn (see the module docstring).

    After the warm-up, with ``F_r = F* + epsilon`` and the estimate
    ``(y, v, w, theta, a)`` of :class:`controller.joint.JointEstimator`,

    .. math::

        \\hat F = \\mathcal F(\\hat w, \\hat y, \\hat v, g \\mathbf 1 + \\hat a), \\qquad
        \\hat\\sigma = c \\cdot (\\hat F - F_r), \\qquad
        \\hat u_{eq} = \\frac{1}{\\hat b}\\Big(F_r^{(2N)} + \\dot c \\cdot (F_r - \\hat F) - \\hat\\delta\\Big),
        \\tag{R1}

    eqs. (15)-(21) and (24), :func:`controller.smc.equivalent_control_combination`, with
    ``hat b = w^(N-1) theta`` and ``hat delta`` of eq. (21) at the estimate. The law is

    .. math::

        u = \\hat u_{eq} - \\frac{s W_r}{\\hat b} \\operatorname{sat}\\Big(\\frac{\\hat\\sigma}{s \\mu_r}\\Big)
            - \\frac{\\lambda_r}{\\hat b} \\hat\\sigma, \\qquad s = \\Big(\\frac{\\hat w}{w_0}\\Big)^N,
        \\tag{R2}

    the equivalent-control law called as ``law(sigma / s, u_eq, b / s)``: the part of
    eq. (26) the estimate misses scales like the coefficients ``a_j`` of eq. (21), i.e.
    like ``w^N``, so the gain that dominates it (condition (30)) does too.

    Parameters
    ----------
    estimator : JointEstimator
    maps : AdaptiveFlatness
    surface : SlidingSurface
    law : controller.smc.EquivalentControlLaw
    reference : ndarray, shape (steps + 1, 2N + 1)
    u_hold : float
        The input of the warm-up.
    warmup_steps, learn_steps, settle_steps, transition_steps : int
        ``warmup / h``, ``learn / h``, ``settle / h`` and ``transition / h``.
    gain_exponent, input_filter : float
        ``q`` of eq. (R3) and the corner ``omega_u`` of eq. (R4).
    input_delay : int
        Steps from the output to the plant's input (:class:`controller.interface.Pipeline`).
    """

    def __init__(self, estimator: JointEstimator, maps: AdaptiveFlatness, surface: SlidingSurface, law,
                 reference: np.ndarray, u_hold: float, warmup_steps: int, learn_steps: int, settle_steps: int,
                 transition_steps: int, gain_exponent: float = 0.0, input_filter: float = math.inf,
                 input_delay: int = 0):
        super().__init__(input_delay)
        self.estimator, self.maps, self.law = estimator, maps, law
        self.n = maps.n
        self.reference = reference
        self.u_hold = float(u_hold)
        self.warmup_steps, self.learn_steps = warmup_steps, learn_steps
        self.settle_steps, self.transition_steps = settle_steps, transition_steps
        self.surface0 = surface
        self.gain_exponent = float(gain_exponent)
        # alpha of eq. (R4) for the corner omega_u (1: no smoothing)
        self.smoothing = 1.0 - math.exp(-input_filter * estimator.h)
        self.w0 = estimator.w0
        self.b0 = maps.input_gain(estimator.w0, estimator.theta0)
        self._use_surface(surface)
        self.plan = None  # (first sample, epsilon on the samples of the transition), once planned
        self.u_prev = self._u_ref_prev = 0.0

    def _use_surface(self, surface: SlidingSurface) -> None:
        """The combinations of sigma (24) and u_eq (without delta and b) on ``surface``, and their reference parts."""
        self.surface = surface
        sigma, u_eq, self._sigma_ref, self._ueq_ref = at_estimate(surface, self.n, self.reference)
        self._sigma_on_F, self._ueq_on_F = sigma.on_F.tolist(), u_eq.on_F.tolist()
        self._sigma_on_ref, self._ueq_on_ref = sigma.on_ref, u_eq.on_ref

    def reset(self, y0, u0: float = 0.0) -> None:
        """Back to the prior of the estimator and the configured surface; the next transition is planned again."""
        self.u_prev = self._u_ref_prev = float(u0)  # u_r of eq. (R4) at the last sample
        self._start_pending(u0)
        self.estimator.reset(y0, self.u_prev)
        self.plan = None
        if self.surface is not self.surface0:
            self._use_surface(self.surface0)

    @property
    def v_hat(self) -> list:
        """The velocities of the joint estimate ``z = [y, v, w, theta, a]`` at the last sample."""
        return self.estimator.z[self.n:2 * self.n].tolist()

    def _flat_state(self, z) -> tuple[list, list, float, float]:
        """``F_hat .. F_hat^(2N-1)``, each mass's acceleration ``g + a``, ``w`` and ``b`` at the estimate ``z``."""
        n = self.n
        w, theta = float(z[2 * n]), float(z[2 * n + 1])
        accel = (self.maps.g + z[2 * n + 2:]).tolist()
        F = self.maps.derivatives(w, z[:n].tolist(), z[n:2 * n].tolist(), accel)
        return F, accel, w, self.maps.input_gain(w, theta)

    def _plan(self, n: int, z) -> None:
        """Eqs. (T1)-(T3) from the estimate at sample ``n``, the input ``u_hold`` held."""
        F, accel, w, b = self._flat_state(z)
        # F^(2N) with the held input, eq. (21), makes the planned input continuous at t_s
        top = b * self.u_hold + self.maps.delta(w, F[0::2], accel)
        end = min(n + self.transition_steps, len(self.reference) - 1)
        if end <= n:
            return
        error = np.append(F, top) - self.reference[n]
        # eq. (R3): the surface's roots scaled by lambda = (b_hat / b_0)^q
        lam = (b / self.b0) ** self.gain_exponent
        if lam != 1.0:
            self._use_surface(SlidingSurface(tuple(k * lam ** (i + 1) for i, k in enumerate(self.surface0.kappa))))
        self.plan = (n, plan_transition(self.maps, w, float(z[2 * self.n + 1]), accel, error,
                                        self.reference[n:end + 1], self.estimator.h,
                                        max(0, self.settle_steps - n)))

    def _epsilon(self, n: int):
        """The planned ``epsilon, ..., epsilon^(2N)`` at sample ``n`` (``None`` outside the transition)."""
        if self.plan is not None and self.plan[0] <= n < self.plan[0] + len(self.plan[1]):
            return self.plan[1][n - self.plan[0]]
        return None

    def _feedforward(self, n: int, eps, w: float, b: float, accel) -> float:
        """The flat feedforward of ``F_r`` at the estimate, eq. (21): ``(F_r^(2N) - delta(F_r)) / b``."""
        row = self.reference[n] if eps is None else self.reference[n] + eps
        return (float(row[2 * self.n]) - self.maps.delta(w, row[0:2 * self.n:2].tolist(), accel)) / b

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        y = positions(y, self.n)
        est = self.estimator
        z = est.update(y, self._held())
        if n == self.learn_steps:
            est.hold_parameters()
        if n == self.warmup_steps and self.plan is None:
            self._plan(n, z)
        F, accel, w, b = self._flat_state(z)
        sigma = self._sigma_ref[n]
        u_eq = self._ueq_ref[n] - self.maps.delta(w, F[0::2], accel)
        eps = self._epsilon(n)
        if eps is not None:
            # the planned part epsilon of F_r = F* + epsilon
            sigma += float(self._sigma_on_ref @ eps[:len(self._sigma_on_ref)])
            u_eq += float(self._ueq_on_ref @ eps[:len(self._ueq_on_ref)])
        for a, x in zip(self._sigma_on_F, F):
            sigma += a * x
        for a, x in zip(self._ueq_on_F, F):
            u_eq += a * x
        if n < self.warmup_steps:
            u = self._u_ref_prev = self.u_hold
        else:
            # eq. (R2): the law with its switching gain and layer scaled by s = (w / w_0)^N
            scale = (w / self.w0) ** self.n
            u = self.law(sigma / scale, u_eq / b, b / scale)
            # eq. (R4): the part of u beyond the planned feedforward, smoothed from the one last held
            u_ref = self._feedforward(n, eps, w, b, accel)
            held = self.u_prev - self._u_ref_prev
            u = u_ref + held + self.smoothing * (u - u_ref - held)
            self._u_ref_prev = u_ref
        self.u_prev = u
        return u, sigma

    def info(self) -> dict:
        """The variant's settings and its estimates at the last sample, for ``metrics.json``."""
        est = self.estimator
        return {
            "robust": True,
            "robust_noise": est.noise_std,
            "robust_bandwidth": est.bandwidth,
            "warmup": self.warmup_steps * est.h,
            "learn": self.learn_steps * est.h,
            "transition": self.transition_steps * est.h,
            "settle": self.settle_steps * est.h,
            "u_hold": self.u_hold,
            "k_over_m_c_estimate": est.w,
            "m_c_estimate": 1.0 / est.theta,
            "force_estimate": est.forces.tolist(),
        }


def robust_pipeline(config, model, h: float, surface: SlidingSurface, law, reference: np.ndarray) -> RobustPipeline:
    """The stages of ``robust = true`` from :class:`controller.config.ControllerConfig` (times in steps of ``h``)."""
    noise = config.robust_noise if config.robust_noise is not None else 0.0
    estimator = JointEstimator(model, h, noise, config.robust_bandwidth)
    # eq. (14): the model's equilibrium input for F*(t0), held over the warm-up
    u_hold = FlatnessModel(model).equilibrium(float(reference[0, 0]))[1]

    def steps(seconds: float) -> int:
        return int(round(seconds / h))

    return RobustPipeline(estimator, AdaptiveFlatness(model.n, model.g), surface, law, reference, u_hold,
                          steps(config.warmup), steps(config.learn), steps(config.settle), steps(config.transition),
                          config.robust_gain_exponent, config.robust_input_filter, config.input_delay or 0)
