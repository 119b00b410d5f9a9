"""The composite controller the co-simulation master calls once per sampling step.

One step at ``t_n = t0 + n h``: estimate the velocities of the masses from the measured
positions (the observer also filters the positions), map positions and velocities to
``F, ..., F^(2N-1)`` (eqs. (15)-(20)), form ``sigma`` (eq. (24)) against the precomputed
reference, and apply the law ((27), (28) or the equivalent-control variant). The input is
held over ``[t_n, t_{n+1})``.

:class:`FlatnessController` builds one object per stage from :class:`ControllerConfig`
and hands them to the pipeline of :mod:`controller.pipeline` that composes them: the
backward differences or the observer with the nominal maps, or the maps at the online
estimate with ``adaptive = true``.
"""
from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from plant_fmu.cable_model import CableParams

from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .checks import POSITIVE, problems
from .config import ControllerConfig
from .estimators import BackwardDifference, KalmanObserver
from .flatness import FlatnessModel
from .ordered import norm
from .pipeline import AdaptivePipeline, DifferencePipeline, ObserverPipeline
from .reference import Schedule
from .robust import robust_pipeline
from .smc import BoundaryLayerLaw, EquivalentControlLaw, SignLaw, SlidingSurface

__all__ = ["FlatnessController"]


def _law(config: ControllerConfig, mu_r: float):
    """The law object of ``config.law``."""
    if config.law == "sign":
        return SignLaw(config.W)
    if config.law == "boundary_layer":
        return BoundaryLayerLaw(config.W, config.mu)
    return EquivalentControlLaw(config.W_r, mu_r, config.reach_rate)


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
    bounds : (float, float)
        The actuator's ``u_max`` [N] and ``du_max`` [N/s] (:class:`controller.Actuator`); only the
        robust variant plans with them (docs/robust.md), the other laws ignore them.
    t0 : float
        The time of ``reference``'s first row (the robust variant's stretched plan needs it).
    schedule : Schedule, optional
        The :class:`controller.Schedule` that ``reference`` samples. The robust variant plans on
        its moves, on a grid that covers the whole schedule (stretched) and the transition, so
        that the plan is the same whatever the number of rows of ``reference`` (a run's stop
        time); without it, the moves are found from the rows, and the last row is held on.

    Attributes
    ----------
    estimator, flat, surface, law : the stages (:mod:`controller.estimators`,
        :class:`controller.flatness.FlatnessModel` at ``model``, :mod:`controller.smc`).
    adaptation : ChainParameterEstimator or None
        The online estimate of ``k/m_c`` and ``1/m_c`` with ``adaptive = true``.
    """

    def __init__(self, config: ControllerConfig, model: CableParams, h: float, reference: np.ndarray,
                 bounds: tuple = (math.inf, math.inf), t0: float = 0.0, schedule: Schedule | None = None):
        found = config.problems() + problems([("h", h, POSITIVE)])
        if found:
            raise ValueError("; ".join(found))
        self.config = config
        self.model = model
        self.h = h = float(h)
        self.flat = FlatnessModel(model)
        n = self.n = model.n
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 2 * n + 1 or ref.shape[0] < 1:
            raise ValueError(f"reference: expected shape (steps + 1, {2 * n + 1}), got {ref.shape}")
        if not np.all(np.isfinite(ref)):
            raise ValueError("reference: every value must be finite")
        if schedule is not None and not isinstance(schedule, Schedule):
            raise ValueError(f"schedule: expected a controller.Schedule or None, got {type(schedule).__name__}")
        self._given_rows = len(ref)
        self.kappa = config.kappa(n)
        self.surface = SlidingSurface(self.kappa)
        self.mu_r = config.mu_r if config.mu_r is not None else config.mu_r_steps * config.W_r * h
        self.law = _law(config, self.mu_r)
        self.adaptation = None
        delay = config.input_delay or 0
        if config.robust:
            self._pipeline = robust_pipeline(config, model, h, self.surface, self.law, ref, bounds, t0, schedule)
            self.estimator = self._pipeline.estimator
        elif config.estimator == "observer":
            self.estimator = KalmanObserver(model, h, config.observer_q, config.observer_r)
            self._pipeline = ObserverPipeline(self.estimator, self.flat, self.surface, self.law, ref, delay)
        else:
            self.estimator = BackwardDifference(n, h, order=1 if config.estimator == "backward1" else 2)
            if config.adaptive:
                self.adaptation = ChainParameterEstimator(model, h, config.adapt_tau, config.adapt_prior,
                                                          config.adapt_clip)
                self._pipeline = AdaptivePipeline(self.estimator, self.adaptation, AdaptiveFlatness(n, model.g),
                                                  self.surface, self.law, ref, delay)
            else:
                self._pipeline = DifferencePipeline(self.estimator, self.flat, self.surface, self.law, ref, delay)
        self.reset(np.zeros(n))

    @property
    def u_prev(self) -> float:
        """The input held before the last sample (``u0`` of :meth:`reset` before the first step)."""
        return self._pipeline.u_prev

    @property
    def v_hat(self) -> list:
        """The velocities (``N`` floats) the controller estimated at the last sample; zero after :meth:`reset`.

        Those its law used: the backward differences, the observer's or the joint estimate's
        (:class:`controller.interface.Pipeline`).
        """
        return self._pipeline.v_hat

    @property
    def planned_reference(self) -> np.ndarray | None:
        """``F_r``, the flat output's reference actually planned (one value a row), where it is not the given one.

        The robust variant replans (a transition, a stretch within the actuator's bound); the
        others return ``None``.
        """
        planned = getattr(self._pipeline, "planned", None)
        if planned is None or planned is self._pipeline.reference:
            return None
        return planned[:self._given_rows, 0].copy()

    @property
    def rows(self) -> int:
        """The rows :meth:`step` reads: those of ``reference``, or the robust variant's longer planning grid."""
        planned = getattr(self._pipeline, "planned", None)
        return self._given_rows if planned is None else len(planned)

    def planned_value(self, n: int) -> float | None:
        """``F_r`` at row ``n`` of the reference the robust variant planned; ``None`` for the other laws (the given one)."""
        planned = getattr(self._pipeline, "planned", None)
        return None if planned is None else float(planned[n, 0])

    def reset(self, y0: np.ndarray, u0: float = 0.0) -> None:
        """Start a run: the cable is at rest at ``y0`` at ``t0``; ``u0`` is the input held before ``t0``.

        The first :meth:`step` afterwards estimates zero velocity (backward differences) or
        corrects the prior ``[y0, 0]`` (observer); ``u0`` only seeds :attr:`u_prev`.
        """
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (self.n,):
            raise ValueError(f"y0: expected shape ({self.n},), got {y0.shape}")
        self._pipeline.reset(y0, u0)

    def step(self, n: int, y: np.ndarray) -> tuple[float, float]:
        """Input to hold over ``[t_n, t_{n+1})`` and ``sigma_n`` from the positions measured at ``t_n``.

        Parameters
        ----------
        n : int
            Step index, the row of ``reference`` used.
        y : ndarray, shape (N,)
            Measured positions ``y_1..y_N`` at ``t_n``.
        """
        return self._pipeline.step(n, y)

    def applied(self, u_act: float) -> None:
        """Tell the controller the input ``u_act`` actually held over ``[t_n, t_{n+1})`` after its :meth:`step`.

        An actuator (:class:`controller.Actuator`) may have limited the command. ``u_act``
        becomes :attr:`u_prev`, the input the estimators (the observer's prediction, the
        adaptive estimate) take as held before the next sample, so that they do not wind up.
        Without this call they take the command.
        """
        self._pipeline.applied(float(u_act))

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
            "estimator": "joint" if c.robust else c.estimator,
            "b": self.flat.b,
            "h": self.h,
            "n_masses": self.n,
            "model": asdict(self.model),
        }
        if c.gains_form == "roots":
            out["roots"] = [str(complex(r)) for r in c.roots]
        if c.law == "equivalent":
            out["W_r"] = c.W_r
            out["mu_r"] = self.mu_r
            if c.reach_rate:
                out["reach_rate"] = c.reach_rate
        if self.adaptation is not None:
            out["adaptive"] = True
            out["adapt_tau"] = c.adapt_tau
            out["adapt_prior"] = c.adapt_prior
            out["adapt_clip"] = c.adapt_clip
            out["k_over_m_c_estimate"] = self.adaptation.w
            out["m_c_estimate"] = 1.0 / self.adaptation.theta
        if c.robust:
            out.update(self._pipeline.info())
        elif c.estimator == "observer":
            out["observer_q"] = c.observer_q
            out["observer_r"] = c.observer_r
            out["observer_gain_norm"] = norm(self.estimator.K)
        return out
