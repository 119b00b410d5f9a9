"""The composite controller the co-simulation master calls once per sampling step.

One step at ``t_n = t0 + n h``: estimate the velocities of the masses from the measured
positions (the observer also filters the positions), map positions and velocities to ``F, ..., F^(2N-1)`` (eqs. (15)-(20)), form
``sigma`` (eq. (24)) against the precomputed reference, and apply the law ((27), (28) or the
equivalent-control variant). The input is held over ``[t_n, t_{n+1})``.

Every stage is linear up to the law, so ``sigma`` and ``u_eq`` are precomputed as

.. math::

    \\sigma_n = \\sum_{l} \\alpha_l \\cdot y_{n-l} + r_n

for the backward differences (plain Python floats, no numpy call per step), and as one
small matrix-vector product on ``[x_hat, u_prev, 1, y_n]`` for the observer. The
composition of the module objects (:mod:`controller.flatness`, :mod:`controller.estimators`,
:mod:`controller.smc`) is kept as the reference path (``ControllerConfig(fast=False)``) and
the tests check that both agree. With ``adaptive = true`` the maps depend on the online
estimate of ``k/m_c`` and ``1/m_c`` (:mod:`controller.adaptive`) and are evaluated per step in
plain floats instead.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
import math
from array import array

import numpy as np

from plant_fmu.cable_model import CableParams

from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .estimators import BackwardDifference, KalmanObserver
from .flatness import FlatnessModel
from .smc import (
    BoundaryLayerLaw,
    EquivalentControlLaw,
    SignLaw,
    SlidingSurface,
    equivalent_control,
    kappa_from_coefficients,
    kappa_from_roots,
    kappa_printed,
    kappa_standard,
)

__all__ = ["ControllerConfig", "FlatnessController", "LAWS", "GAINS_FORMS", "ESTIMATORS"]

LAWS = ("sign", "boundary_layer", "equivalent")
GAINS_FORMS = ("printed", "standard", "roots", "coefficients")
ESTIMATORS = ("backward1", "backward2", "observer")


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
    fast : bool
        Use the precomputed linear step (default); ``False`` composes the module objects.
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
    """

    law: str = "boundary_layer"
    gains_form: str = "printed"
    omega: float = 5.0
    p: float = 5.0
    zeta: float = 1.0
    roots: tuple = ()
    coefficients: tuple = ()
    W: float = 5000.0
    mu: float = 5e-4
    W_r: float = 5000.0
    mu_r: float | None = None
    mu_r_steps: float = 2.0
    estimator: str = "backward1"
    observer_q: float = 1e-4
    observer_r: float = 1e-6
    fast: bool = True
    reach_rate: float = 0.0
    adaptive: bool = False
    adapt_tau: float = 2.0
    adapt_prior: float = 10.0
    adapt_clip: float = 4.0

    def problems(self) -> list[str]:
        """Every invalid setting, one message each (empty if valid)."""
        out = []
        for name, val, allowed in (
            ("law", self.law, LAWS),
            ("gains_form", self.gains_form, GAINS_FORMS),
            ("estimator", self.estimator, ESTIMATORS),
        ):
            if val not in allowed:
                out.append(f"controller.{name} must be one of {allowed}, got {val!r}")

        def positive(name, val, zero_ok=False):
            ok = isinstance(val, (int, float)) and math.isfinite(val) and (val >= 0 if zero_ok else val > 0)
            if not ok:
                out.append(f"controller.{name} must be finite and {'>= 0' if zero_ok else '> 0'}, got {val!r}")

        positive("W", self.W)
        positive("mu", self.mu, zero_ok=True)
        positive("W_r", self.W_r)
        if self.mu_r is not None:
            positive("mu_r", self.mu_r)
        positive("mu_r_steps", self.mu_r_steps)
        positive("observer_q", self.observer_q)
        positive("observer_r", self.observer_r)
        positive("adapt_tau", self.adapt_tau)
        positive("adapt_prior", self.adapt_prior)
        positive("reach_rate", self.reach_rate, zero_ok=True)
        if not (isinstance(self.adapt_clip, (int, float)) and math.isfinite(self.adapt_clip) and self.adapt_clip > 1):
            out.append(f"controller.adapt_clip must be finite and > 1, got {self.adapt_clip!r}")
        if self.adaptive is not False and self.adaptive is not True:
            out.append(f"controller.adaptive must be true or false, got {self.adaptive!r}")
        elif self.adaptive and self.law != "equivalent":
            out.append(f"controller.law must be 'equivalent' with adaptive = true, got {self.law!r}")
        elif self.adaptive and self.estimator == "observer":
            out.append("controller.estimator must be 'backward1' or 'backward2' with adaptive = true "
                       "(the observer is built on the nominal model), got 'observer'")
        if self.gains_form in ("printed", "standard"):
            positive("omega", self.omega)
            positive("p", self.p)
            positive("zeta", self.zeta)
        return out

    def kappa(self, n: int) -> tuple[float, ...]:
        """The surface gains for ``n`` masses, checked to be Hurwitz and of length ``2n - 1``."""
        if self.gains_form == "printed":
            kappa = kappa_printed(self.omega, self.p, self.zeta, n)
        elif self.gains_form == "standard":
            kappa = kappa_standard(self.omega, self.p, self.zeta, n)
        elif self.gains_form == "roots":
            kappa = kappa_from_roots(self.roots)
        else:
            kappa = kappa_from_coefficients(self.coefficients)
        if len(kappa) != 2 * n - 1:
            raise ValueError(
                f"controller.{self.gains_form}: expected {2 * n - 1} gains for N = {n} masses, got {len(kappa)}"
            )
        return kappa


def _rows_dot(rows: np.ndarray, w: np.ndarray, const: float, chunk: int = 1 << 16) -> array:
    """``rows @ w + const`` as an ``array('d')``: indexing gives Python floats fast, at 8 bytes a value."""
    out = array("d", bytes(8 * len(rows)))
    view = np.frombuffer(out, dtype=float)
    for i in range(0, len(rows), chunk):
        np.dot(rows[i:i + chunk], w, out=view[i:i + chunk])
    view += const
    return out


class FlatnessController:
    """Flatness-based sliding-mode controller for the N-mass cable.

    Parameters
    ----------
    config : ControllerConfig
    model : CableParams
        The controller's belief about the plant (``c`` must be 0); may differ from the plant.
    h : float
        Sampling period.
    reference : ndarray, shape (steps + 1, 2N + 1)
        ``F*, F*', ..., F*^(2N)`` on ``t_n = t0 + n h`` (e.g. ``Schedule.grid``).
    """

    def __init__(self, config: ControllerConfig, model: CableParams, h: float, reference: np.ndarray):
        problems = config.problems()
        if not (isinstance(h, (int, float, np.floating)) and math.isfinite(h) and h > 0):
            problems.append(f"h must be finite and > 0, got {h!r}")
        if problems:
            raise ValueError("; ".join(problems))
        self.config = config
        self.model = model
        self.h = h = float(h)
        self.flat = flat = FlatnessModel(model)
        n = self.n = model.n
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 2 * n + 1 or ref.shape[0] < 1:
            raise ValueError(f"reference: expected shape (steps + 1, {2 * n + 1}), got {ref.shape}")
        if not np.all(np.isfinite(ref)):
            raise ValueError("reference: every value must be finite")
        # the step-by-step path reads rows; the fast path keeps only the two terms below
        self.reference = None if config.fast else ref
        self.kappa = config.kappa(n)
        self.surface = surface = SlidingSurface(self.kappa)
        b = flat.b
        self.mu_r = config.mu_r if config.mu_r is not None else config.mu_r_steps * config.W_r * h
        if config.law == "sign":
            self.law = SignLaw(config.W, b)
        elif config.law == "boundary_layer":
            self.law = BoundaryLayerLaw(config.W, config.mu, b)
        else:
            self.law = EquivalentControlLaw(config.W_r, self.mu_r, b, config.reach_rate)
        if config.estimator == "observer":
            self.estimator = KalmanObserver(model, h, config.observer_q, config.observer_r)
        else:
            self.estimator = BackwardDifference(n, h, order=1 if config.estimator == "backward1" else 2)

        # --- precomputed linear maps: sigma = P.y + Q.v + r_n, u_eq = Pu.y + Qu.v + ru_n
        c = surface.weights  # c[i] multiplies e^(i), i = 0..2N-1
        T, gamma = flat.T, flat.gamma
        c_even, c_odd = c[0::2], c[1::2]
        P, Q = c_even @ T, c_odd @ T
        # per-step reference terms, in chunks (no full-size temporaries) into 8-byte arrays
        r_sigma = _rows_dot(ref[:, : 2 * n], -c, float(c_even @ gamma))
        # u_eq (smc.equivalent_control): b u_eq = F*^(2N) - a.F_even - d - sum_l c[l-1] e^(l)
        wdot = np.concatenate([[0.0], c[:-1]])
        ae = flat.a + wdot[0::2]
        Pu, Qu = -(ae @ T) / b, -(wdot[1::2] @ T) / b
        r_u = _rows_dot(ref, np.concatenate([wdot, [1.0]]) / b, -(flat.d + float(ae @ gamma)) / b)
        self._r_sigma = r_sigma
        self._r_u = r_u
        self._law_code = LAWS.index(config.law)
        self._w = None  # observer work vector, fast path only
        self._W_b = config.W / b
        self._mu = float(config.mu)
        self._Wr_b = config.W_r / b
        self._mu_r = float(self.mu_r)
        self._lam_b = float(config.reach_rate) / b
        self._adapt = None
        if config.adaptive:
            self._build_adaptive(ref, c)
        if config.estimator == "observer" and config.fast:
            self._build_observer(P, Q, Pu, Qu)
        elif config.estimator != "observer":
            # velocity stencils per start-up stage: v = sum_l s_l y_{n-l} / h
            if config.estimator == "backward1":
                stencils = ((), (1.0, -1.0))
            else:
                stencils = ((), (1.0, -1.0), (1.5, -2.0, 0.5))
            self._stages = []
            for st in stencils:
                depth = max(len(st), 1)
                sig = [P.tolist() if l == 0 else [0.0] * n for l in range(depth)]
                ueq = [Pu.tolist() if l == 0 else [0.0] * n for l in range(depth)]
                for l, s_l in enumerate(st):
                    sig[l] = [x + s_l / h * q for x, q in zip(sig[l], Q.tolist())]
                    ueq[l] = [x + s_l / h * q for x, q in zip(ueq[l], Qu.tolist())]
                self._stages.append((tuple(map(tuple, sig)), tuple(map(tuple, ueq))))
        self.reset(np.array(model.n * [0.0]))

    def _build_observer(self, P, Q, Pu, Qu):
        # w = [x_hat (2N), u_prev, 1, y (N)];  out = M w = [x_hat_n, sigma_n - r_n, u_eq_n - ru_n]
        est, n = self.estimator, self.n
        m = 2 * n
        IKC = np.eye(m) - est.K @ est.C
        rows = np.zeros((m, 3 * n + 2))
        rows[:, :m] = IKC @ est.Ad
        rows[:, m] = IKC @ est.Bd
        rows[:, m + 1] = IKC @ est.Gd
        rows[:, m + 2:] = est.K
        first = np.zeros_like(rows)  # first sample: correct the prior only
        first[:, :m] = IKC
        first[:, m + 2:] = est.K
        lin = np.vstack([np.concatenate([P, Q]), np.concatenate([Pu, Qu])])
        self._M = np.ascontiguousarray(np.vstack([rows, lin @ rows]))
        self._M_first = np.ascontiguousarray(np.vstack([first, lin @ first]))
        self._w = np.zeros(3 * n + 2)
        self._out = np.zeros(m + 2)

    def _build_adaptive(self, ref: np.ndarray, c: np.ndarray) -> None:
        # sigma = c.F - c.F*;  b u_eq = [F*^(2N) + sum_i c_(i-1) F*^(i)] - delta(F) - sum_i c_(i-1) F^(i)
        n, cfg = self.n, self.config
        self._adapt = ChainParameterEstimator(self.model, self.h, cfg.adapt_tau, cfg.adapt_prior, cfg.adapt_clip)
        self._aflat = AdaptiveFlatness(n, self.model.g)
        wdot = np.concatenate([[0.0], c[:-1]])
        self._r_sigma = _rows_dot(ref[:, : 2 * n], c, 0.0)
        self._r_u = _rows_dot(ref, np.concatenate([wdot, [1.0]]), 0.0)
        self._c_list = tuple(float(x) for x in c)
        self._wdot_list = tuple(float(x) for x in wdot)
        self._Wr = float(cfg.W_r)
        self._lam_r = float(cfg.reach_rate)
        self._vel_order = 1 if cfg.estimator == "backward1" else 2

    def reset(self, y0: np.ndarray, u0: float = 0.0) -> None:
        """Start a run: the cable is at rest at ``y0`` at ``t0``; ``u0`` is the input held before ``t0``.

        The first :meth:`step` afterwards estimates zero velocity (backward differences) or
        corrects the prior ``[y0, 0]`` (observer); ``u0`` only seeds :attr:`u_prev`.
        """
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (self.n,):
            raise ValueError(f"y0: expected shape ({self.n},), got {y0.shape}")
        self.estimator.reset(y0)
        self.u_prev = float(u0)
        self._stage = 0
        self._hist = [None, None]
        if self._adapt is not None:
            self._adapt.reset(y0, self.u_prev)
            self._yh = []
        if self.config.estimator == "observer" and self.config.fast:
            w = self._w
            w[: self.n] = y0
            w[self.n: 2 * self.n] = 0.0
            w[2 * self.n] = self.u_prev
            w[2 * self.n + 1] = 1.0
            self._Mcur = self._M_first

    def step(self, n: int, y: np.ndarray) -> tuple[float, float]:
        """Input to hold over ``[t_n, t_{n+1})`` and ``sigma_n`` from the positions measured at ``t_n``.

        Parameters
        ----------
        n : int
            Step index, the row of ``reference`` used.
        y : ndarray, shape (N,)
            Measured positions ``y_1..y_N`` at ``t_n``.
        """
        if self._adapt is not None:
            return self._step_adaptive(n, y)
        if not self.config.fast:
            return self._step_general(n, y)
        if self.config.estimator == "observer":
            w = self._w
            w[2 * self.n + 2:] = y
            out = self._out
            np.dot(self._Mcur, w, out=out)
            self._Mcur = self._M
            m = 2 * self.n
            w[:m] = out[:m]
            sigma = float(out[m]) + self._r_sigma[n]
            u_eq = float(out[m + 1]) + self._r_u[n]
        else:
            yl = y.tolist()
            if len(yl) != self.n:
                raise ValueError(f"y: expected {self.n} positions, got {len(yl)}")
            sig_c, ueq_c = self._stages[self._stage]
            hist = self._hist
            sigma = self._r_sigma[n]
            for a, b in zip(sig_c[0], yl):
                sigma += a * b
            if len(sig_c) > 1:
                for coeffs, yy in zip(sig_c[1:], hist):
                    for a, b in zip(coeffs, yy):
                        sigma += a * b
            if self._law_code == 2:
                u_eq = self._r_u[n]
                for a, b in zip(ueq_c[0], yl):
                    u_eq += a * b
                if len(ueq_c) > 1:
                    for coeffs, yy in zip(ueq_c[1:], hist):
                        for a, b in zip(coeffs, yy):
                            u_eq += a * b
            hist[1] = hist[0]
            hist[0] = yl
            if self._stage < len(self._stages) - 1:
                self._stage += 1
        code = self._law_code
        if code == 1:
            den = abs(sigma) + self._mu
            u = -self._W_b * sigma / den if den else 0.0
        elif code == 0:
            u = -self._W_b * ((sigma > 0.0) - (sigma < 0.0))
        else:
            s = sigma / self._mu_r
            u = u_eq - self._Wr_b * (1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
            if self._lam_b:
                u -= self._lam_b * sigma
        self.u_prev = u
        if self._w is not None:
            self._w[2 * self.n] = u
        return u, sigma

    def _step_adaptive(self, n: int, y) -> tuple[float, float]:
        """``adaptive = true``: the equivalent-control law on maps at the estimated ``(w, theta)``.

        Setting ``d sigma/dt = -W_r sat(sigma/mu_r) - lambda_r sigma`` (exponential reaching
        law, ``lambda_r = reach_rate``) in eq. (26) with (21) gives

        .. math::

            u = \\frac{1}{\\hat b}\\Big(F^{*(2N)} - \\hat\\delta
                - \\sum_{i=1}^{2N-1} \\kappa_i \\hat e^{(2N-i)}
                - W_r \\operatorname{sat}(\\hat\\sigma / \\mu_r) - \\lambda_r \\hat\\sigma\\Big),

        with ``F^(i)``, ``delta`` and ``b = w^(N-1) theta`` from
        :class:`controller.adaptive.AdaptiveFlatness` at the estimate
        ``(w, theta) = (k/m_c, 1/m_c)`` of :class:`controller.adaptive.ChainParameterEstimator`.
        """
        yl = y.tolist()
        if len(yl) != self.n:
            raise ValueError(f"y: expected {self.n} positions, got {len(yl)}")
        # velocities by backward differences (zero at the first sample: rest)
        yh, ih = self._yh, 1.0 / self.h
        if not yh:
            v = [0.0] * self.n
        elif self._vel_order == 1 or len(yh) < 2:
            v = [(a - b) * ih for a, b in zip(yl, yh[-1])]
        else:
            v = [(1.5 * a - 2.0 * b + 0.5 * c) * ih for a, b, c in zip(yl, yh[-1], yh[-2])]
        yh.append(yl)
        if len(yh) > 2:
            del yh[0]
        w, theta = self._adapt.update(yl, self.u_prev)
        af = self._aflat
        F = af.derivatives(w, yl, v)
        sigma = -self._r_sigma[n]
        for a, b in zip(self._c_list, F):
            sigma += a * b
        num = self._r_u[n] - af.delta(w, F[0::2])
        for a, b in zip(self._wdot_list, F):
            num -= a * b
        b_hat = af.b(w, theta)
        s = sigma / self._mu_r
        u = (num - self._Wr * (1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)) - self._lam_r * sigma) / b_hat
        self.u_prev = u
        return u, sigma

    def _step_general(self, n: int, y) -> tuple[float, float]:
        """The same step by composing the module objects (slow; the reference for tests)."""
        y = np.asarray(y, dtype=float)
        v = self.estimator.update(y, self.u_prev)
        F = self.flat.derivatives(self.estimator.y_hat, v)
        F_ref = self.reference[n]
        sigma = self.surface.sigma(F, F_ref)
        if isinstance(self.law, EquivalentControlLaw):
            u = self.law(sigma, equivalent_control(self.flat, self.surface, F, F_ref))
        else:
            u = self.law(sigma)
        self.u_prev = float(u)
        return float(u), float(sigma)

    def info(self) -> dict:
        """What a run used, for ``metrics.json``."""
        c = self.config
        out = {
            "law": c.law,
            "gains_form": c.gains_form,
            "kappa": list(self.kappa),
            "omega": c.omega,
            "p": c.p,
            "zeta": c.zeta,
            "W": c.W,
            "mu": c.mu,
            "estimator": c.estimator,
            "b": self.flat.b,
            "h": self.h,
            "n_masses": self.n,
            "model": asdict(self.model),
            "fast": c.fast,
        }
        if c.gains_form == "roots":
            out["roots"] = [str(complex(r)) for r in c.roots]
        if c.law == "equivalent":
            out["W_r"] = c.W_r
            out["mu_r"] = self.mu_r
            if c.reach_rate:
                out["reach_rate"] = c.reach_rate
        if self._adapt is not None:
            out["adaptive"] = True
            out["adapt_tau"] = c.adapt_tau
            out["adapt_prior"] = c.adapt_prior
            out["adapt_clip"] = c.adapt_clip
            out["k_over_m_c_estimate"] = self._adapt.w
            out["m_c_estimate"] = 1.0 / self._adapt.theta
        if c.estimator == "observer":
            out["observer_q"] = c.observer_q
            out["observer_r"] = c.observer_r
            out["observer_gain_norm"] = float(np.linalg.norm(self.estimator.K))
        return out
