"""The controller's settings: one frozen dataclass whose fields carry their own rules.

Each field's ``metadata["rule"]`` is the :class:`controller.checks.Rule` its value must meet
(``None``: checked where it is used, e.g. the roots when the gains are built); the rules
that tie fields together are in :meth:`ControllerConfig.problems`. A scenario file's
``[controller]`` values are checked against the same rules when the file is read.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

from .checks import FLAG, NON_NEGATIVE, POSITIVE, Rule, above, integer, is_finite, one_of, problems
from .smc import kappa_from_coefficients, kappa_from_roots, kappa_printed, kappa_standard

__all__ = ["ControllerConfig", "LAWS", "GAINS_FORMS", "ESTIMATORS"]

LAWS = ("sign", "boundary_layer", "equivalent")
GAINS_FORMS = ("printed", "standard", "roots", "coefficients")
ESTIMATORS = ("backward1", "backward2", "observer")
# the gains forms built from omega, p and zeta (eq. (31))
_SHAPED = ("printed", "standard")
# the kappa of eq. (31) for each gains form, from the settings and N
_KAPPA = {
    "printed": lambda c, n: kappa_printed(c.omega, c.p, c.zeta, n),
    "standard": lambda c, n: kappa_standard(c.omega, c.p, c.zeta, n),
    "roots": lambda c, n: kappa_from_roots(c.roots),
    "coefficients": lambda c, n: kappa_from_coefficients(c.coefficients),
}


def _setting(default, rule: Rule | None = None, shaped_only: bool = False):
    """A field with its rule; ``shaped_only``: checked only for the gains forms of eq. (31)."""
    return field(default=default, metadata={"rule": rule, "shaped_only": shaped_only})


@dataclass(frozen=True)
class ControllerConfig:
    """Controller settings; defaults are the paper's (section 4).

    Attributes
    ----------
    law : {"sign", "boundary_layer", "equivalent"}
        Eq. (27), eq. (28), or the equivalent-control variant
        (:class:`controller.smc.EquivalentControlLaw`).
    gains_form : {"printed", "standard", "roots", "coefficients"}
        ``kappa`` from eq. (31) as printed, ``(s+p)(s^2 + zeta omega s + omega^2)^(N-1)``; from
        the usual ``2 zeta omega`` form; from ``roots``; or ``coefficients`` ``kappa_1..``.
    omega, p, zeta : float
        Parameters of eq. (31).
    roots, coefficients : tuple
        Used by the ``"roots"`` and ``"coefficients"`` forms (``2N - 1`` entries).
    W, mu : float
        Gain and boundary layer of eqs. (27)-(28).
    W_r : float
        Switching gain of the equivalent-control variant. It must still dominate the
        unmodelled part of eq. (26) (the paper's condition (30)); chattering is removed by the
        layer ``mu_r`` sized to the sampling, not by a small ``W_r``.
    mu_r : float or None
        Its layer width; ``None`` means ``mu_r_steps * W_r * h``.
    mu_r_steps : float
        Layer width in units of the per-step motion ``W_r h`` when ``mu_r`` is ``None``.
    estimator : {"backward1", "backward2", "observer"}
        Velocity estimator (:mod:`controller.estimators`).
    observer_q, observer_r : float
        Process (per-step velocity variance) and measurement (position variance) noise of the
        steady-state Kalman observer.
    reach_rate : float
        ``law = "equivalent"``: ``lambda_r`` [1/s] of the exponential reaching law
        ``d sigma/dt = -W_r sat(sigma/mu_r) - lambda_r sigma`` (0: the plain variant). It
        shortens the reaching phase when the plant starts far from its own equilibrium, as a
        plant that differs from ``model`` does.
    adaptive : bool
        ``law = "equivalent"``: rebuild the flatness maps (15)-(21) at every step from online
        estimates of ``k/m_c`` and ``1/m_c`` (:mod:`controller.adaptive`) instead of
        ``model``'s values; this removes the steady error of a plant whose mass or stiffness
        differs from ``model``. Needs a backward-difference estimator.
    adapt_tau : float
        ``adaptive``: forgetting time constant [s] of the parameter estimator
        (:class:`controller.adaptive.ChainParameterEstimator`).
    adapt_prior : float
        ``adaptive``: weight of the model's parameters, in samples of data.
    adapt_clip : float
        ``adaptive``: estimates stay within ``[model / clip, model * clip]``.
    robust : bool
        ``law = "equivalent"``: the robust variant (:mod:`controller.robust`, docs/robust.md):
        state, ``k/m_c``, ``1/m_c`` and a force on each mass estimated jointly from the
        positions (an extended Kalman filter, :mod:`controller.joint`), a warm-up, a planned
        transition onto the reference and the law at the estimate; ``estimator`` is not used.
    robust_noise : float or None
        ``robust``: std [m] of the measurement noise the filter is built for (``R = s^2 I``,
        raised to 1e-6 m). ``None``: the scenario's ``noise.std`` (set when the scenario is
        read; 1e-6 m outside a scenario).
    robust_bandwidth : float
        ``robust``: ``omega_b`` [rad/s], the bandwidth of the disturbance estimate, from which
        the filter's process noise follows (``q_a = s^2 h omega_b^6``).
    warmup : float
        ``robust``: seconds after ``t0`` during which the input holds the model's equilibrium
        input of ``F*(t0)`` while the estimates converge; then the transition is planned.
    learn : float
        ``robust``: seconds after ``t0`` from which ``k/m_c`` and ``1/m_c`` are held (>= ``warmup``).
    transition : float
        ``robust``: length [s] of the planned transition onto the reference.
    settle : float
        ``robust``: seconds after ``t0`` from which the transition must be back on ``F*``.
    robust_gain_exponent : float
        ``robust``: ``q``; from the end of the warm-up the roots of (25) are those of ``kappa``
        times ``(b_hat / b_0)^q``, ``b`` the input gain of eq. (21) at the estimate and at the model,
        where ``b_hat >= b_0`` (a cable lighter or stiffer than the model).
    robust_gain_exponent_low : float or None
        ``robust``: that ``q`` where ``b_hat < b_0`` (a heavier or softer cable); ``None``: ``robust_gain_exponent``.
    robust_root_scale_max : float
        ``robust``: the largest factor ``(b_hat / b_0)^q`` may put on the roots of (25).
    robust_input_filter : float
        ``robust``: corner ``omega_u`` [rad/s] of the first-order smoothing of the law's input
        after the warm-up (``inf``: none).
    robust_force_band : float
        ``robust``: ``f_0`` [Hz] of the force model's band (docs/robust.md, section 1): each force is
        a ramp plus a sine of ``Omega_0 = 2 pi f_0``, ``a'''' = -Omega_0^2 a''``, both slowly varying;
        ``0`` (the default): a ramp only (``a'' = 0``); ``scenarios/robust.toml`` sets 0.5.
    robust_band_bandwidth : float
        ``robust``, with ``robust_force_band``: ``omega_s`` [rad/s], from which the band part's process
        noise follows (``q_s = s^2 h omega_s^12``): how fast a sine's amplitude and phase are learnt.
    robust_onset_test : bool
        ``robust``, with ``robust_force_band``: find a sine's onset in the filter's innovations and correct
        the estimate at once (:mod:`controller.onset`, docs/robust.md, section 1).
    input_delay : int or None
        Samples from the controller's output to the plant's input that its estimators account
        for: they take the input held over ``[t_(n-1), t_n)`` to be the one output ``input_delay``
        samples earlier (the observer's prediction, the adaptive and the robust variants'
        estimates; backward differences use no input). ``None``: the scenario's
        ``simulation.input_delay`` (set when the scenario is read; 0 outside a scenario).
    """

    law: str = _setting("boundary_layer", one_of(LAWS))
    gains_form: str = _setting("printed", one_of(GAINS_FORMS))
    omega: float = _setting(5.0, POSITIVE, shaped_only=True)
    p: float = _setting(5.0, POSITIVE, shaped_only=True)
    zeta: float = _setting(1.0, POSITIVE, shaped_only=True)
    roots: tuple = _setting(())
    coefficients: tuple = _setting(())
    W: float = _setting(5000.0, POSITIVE)
    mu: float = _setting(5e-4, NON_NEGATIVE)
    W_r: float = _setting(5000.0, POSITIVE)
    mu_r: float | None = _setting(None, POSITIVE)
    mu_r_steps: float = _setting(2.0, POSITIVE)
    estimator: str = _setting("backward1", one_of(ESTIMATORS))
    observer_q: float = _setting(1e-4, POSITIVE)
    observer_r: float = _setting(1e-6, POSITIVE)
    reach_rate: float = _setting(0.0, NON_NEGATIVE)
    adaptive: bool = _setting(False, FLAG)
    adapt_tau: float = _setting(2.0, POSITIVE)
    adapt_prior: float = _setting(10.0, POSITIVE)
    adapt_clip: float = _setting(4.0, above(1.0))
    robust: bool = _setting(False, FLAG)
    robust_noise: float | None = _setting(None, NON_NEGATIVE)
    robust_bandwidth: float = _setting(15.0, POSITIVE)
    warmup: float = _setting(0.1, NON_NEGATIVE)
    learn: float = _setting(1.0, NON_NEGATIVE)
    transition: float = _setting(3.0, POSITIVE)
    settle: float = _setting(2.0, NON_NEGATIVE)
    robust_gain_exponent: float = _setting(0.25, NON_NEGATIVE)
    robust_gain_exponent_low: float | None = _setting(None, NON_NEGATIVE)
    robust_root_scale_max: float = _setting(1.3, POSITIVE)
    robust_input_filter: float = _setting(70.0, above(0.0, inf_ok=True))
    robust_force_band: float = _setting(0.0, NON_NEGATIVE)
    robust_band_bandwidth: float = _setting(3.5, POSITIVE)
    robust_onset_test: bool = _setting(True, FLAG)
    input_delay: int | None = _setting(None, integer(0, unit="steps"))

    def problems(self) -> list[str]:
        """Every invalid setting, one message each (empty if valid)."""
        shaped = self.gains_form in _SHAPED
        out = problems(
            ((f.name, getattr(self, f.name), f.metadata["rule"]) for f in fields(self)
             if f.metadata["rule"] is not None and (shaped or not f.metadata["shaped_only"])
             and not (f.default is None and getattr(self, f.name) is None)),
            prefix="controller.",
        )
        # the adaptive variant is the equivalent-control law on backward differences
        if self.adaptive is True and self.law != "equivalent":
            out.append(f"controller.law must be 'equivalent' with adaptive = true, got {self.law!r}")
        elif self.adaptive is True and self.estimator == "observer":
            out.append("controller.estimator must be 'backward1' or 'backward2' with adaptive = true "
                       "(the observer is built on the nominal model), got 'observer'")
        # the robust variant is the equivalent-control law on its own estimator
        if self.robust is True and self.law != "equivalent":
            out.append(f"controller.law must be 'equivalent' with robust = true, got {self.law!r}")
        elif self.robust is True and self.adaptive is True:
            out.append("controller.adaptive must be false with robust = true (the robust variant estimates "
                       "k/m_c and 1/m_c itself), got true")
        if self.robust is True and all(is_finite(x) for x in (self.warmup, self.learn)) \
                and self.learn < self.warmup:
            out.append(f"controller.learn must be >= controller.warmup = {self.warmup!r} (the transition is "
                       f"planned from the estimates at the end of the warm-up), got {self.learn!r}")
        return out

    def kappa(self, n: int) -> tuple[float, ...]:
        """The surface gains for ``n`` masses, checked to be Hurwitz and of length ``2n - 1``."""
        kappa = _KAPPA[self.gains_form](self, n)
        if len(kappa) != 2 * n - 1:
            raise ValueError(
                f"controller.{self.gains_form}: expected {2 * n - 1} gains for N = {n} masses, got {len(kappa)}"
            )
        return kappa
