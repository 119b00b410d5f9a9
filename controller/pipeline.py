"""The controller's stages composed into one step, in plain floats where it pays.

Each stage is one object with one step: the velocity estimator
(:mod:`controller.estimators`), the flatness maps (:mod:`controller.flatness`), the surface
and the equivalent control as :class:`controller.smc.FlatCombination`, the law
(:mod:`controller.smc`) and, for the adaptive variant, the parameter estimator
(:mod:`controller.adaptive`). With the model fixed, every stage before the law is affine,
so their composition is one affine map of the measurements: it is derived here once, from
the stages' own coefficients (as python-control's ``linflat`` derives the flat maps from
a system's matrices), and only the law is called as it stands. Three forms:

- :class:`DifferencePipeline`: backward differences, a short filter on the last samples;
- :class:`ObserverPipeline`: the Kalman observer, one matrix-vector product per step;
- :class:`AdaptivePipeline`: maps at the online estimate, not affine: the stages in turn;
- :class:`controller.robust.RobustPipeline` (``robust = true``): the joint estimator, a planned
  transition and the maps at the estimate, also in turn (its own module).

Each has ``reset(y0, u0)``, ``step(n, y) -> (u, sigma)``, ``u_prev``, the input held
before the next sample (the last ``u``), and ``applied(u_act)``, which replaces it by the
input an actuator actually held.
"""
from __future__ import annotations

from array import array
from collections import deque

import numpy as np

from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .estimators import BackwardDifference, KalmanObserver, positions
from .flatness import FlatnessModel
from .smc import FlatCombination, SlidingSurface, equivalent_control_combination

__all__ = ["DifferencePipeline", "ObserverPipeline", "AdaptivePipeline", "reference_terms"]


def reference_terms(reference: np.ndarray, on_ref: np.ndarray, constant: float, chunk: int = 1 << 16) -> array:
    """``reference[n, :len(on_ref)] . on_ref + constant`` for every row ``n``, as an ``array('d')``.

    Indexing an ``array('d')`` gives Python floats fast, at 8 bytes a value; the rows go
    through in chunks, so that no full-size temporary is made.
    """
    rows = reference[:, : len(on_ref)]
    out = array("d", bytes(8 * len(rows)))
    view = np.frombuffer(out, dtype=float)
    for i in range(0, len(rows), chunk):
        np.dot(rows[i:i + chunk], on_ref, out=view[i:i + chunk])
    view += constant
    return out


def _on_state(flat: FlatnessModel, z: FlatCombination, reference: np.ndarray):
    """``z = P . y + Q . v + r_n``: ``z`` composed with the maps (15)-(20), divided by its scale.

    Returns ``(P, Q, r)`` with ``r[n]`` the reference's part and all constants.
    """
    on_y, on_v, constant = flat.state_weights(z.on_F)
    s = z.scale
    return on_y / s, on_v / s, reference_terms(reference, z.on_ref / s, (constant + z.constant) / s)


def _filter(P: np.ndarray, Q: np.ndarray, weights: tuple) -> tuple:
    """Weights of ``y_n, y_(n-1), ...`` (concatenated) in ``P . y_n + Q . v_n``, ``v_n = sum_l weights_l y_(n-l)``."""
    n = len(P)
    rows = [P.tolist()] + [[0.0] * n for _ in weights[1:]]
    for l, w in enumerate(weights):
        rows[l] = [x + w * q for x, q in zip(rows[l], Q.tolist())]
    return tuple(x for row in rows for x in row)


def _at_estimate(surface: SlidingSurface, n: int, reference: np.ndarray):
    """``sigma``'s combination (24) and ``u_eq``'s without ``delta`` and ``b``, with their reference parts.

    The variants that evaluate the maps at an online estimate add ``delta`` and divide by
    ``b`` at every step. Returns ``(sigma, u_eq, r_sigma, r_u)``, the last two by
    :func:`reference_terms`.
    """
    sigma = surface.combination
    u_eq = equivalent_control_combination(surface, np.zeros(n), 0.0, 1.0)
    return sigma, u_eq, reference_terms(reference, sigma.on_ref, 0.0), reference_terms(reference, u_eq.on_ref, 0.0)


class _HeldInput:
    """``u_prev``, the last output (:meth:`applied` sets it), and the input the plant held before a sample.

    With ``input_delay = d > 0`` the plant holds over ``[t_n, t_n+1)`` the output of sample
    ``n - d`` (``u0`` before it): :meth:`_held` gives the one over the last period and keeps the
    ``d`` outputs not yet applied.
    """

    u_prev = 0.0
    input_delay = 0
    _pending = None  # input_delay > 0: the outputs not yet applied, oldest first

    def applied(self, u_act: float) -> None:
        """The input held after the last step was ``u_act`` (an actuator limited the command)."""
        self.u_prev = u_act

    def _start_pending(self, u0: float) -> None:
        """At reset: the plant holds ``u0`` over the first ``input_delay`` periods."""
        self._pending = deque([float(u0)] * self.input_delay) if self.input_delay else None

    def _held(self) -> float:
        """The input the plant held over ``[t_(n-1), t_n)``, at sample ``n`` (once per sample)."""
        pending = self._pending
        if pending is None:
            return self.u_prev
        pending.append(self.u_prev)
        return pending.popleft()


class DifferencePipeline(_HeldInput):
    """Backward differences, maps (15)-(20), surface (24) and equivalent control folded into filters.

    With the stencil ``s`` of the estimator's current start-up stage,

    .. math::

        \\sigma_n = r_n + \\sum_{l} \\alpha_l \\cdot y_{n-l}, \\qquad
        \\alpha_0 = P + \\frac{s_0}{h} Q, \\quad \\alpha_l = \\frac{s_l}{h} Q \\ (l \\ge 1),

    where ``P = c^even T`` and ``Q = c^odd T`` act on the positions and velocities
    (:meth:`controller.flatness.FlatnessModel.state_weights`) and
    ``r_n = -c . F*_n + c^even . gamma`` holds the reference and gravity. The first sample
    has no history (``s = ()``, zero velocity): ``alpha_0 = P``. ``u_eq``
    (:func:`controller.smc.equivalent_control_combination`) is folded the same way, divided by
    ``b``, when the law uses it. The sums run in a fixed order, term by term.
    """

    def __init__(self, estimator: BackwardDifference, flat: FlatnessModel, surface: SlidingSurface, law,
                 reference: np.ndarray):
        self.law, self.b, self.n = law, flat.b, flat.n
        outputs = [surface.combination]
        if law.uses_equivalent_control:
            outputs.append(equivalent_control_combination(surface, flat.a, flat.d, flat.b))
        folded = [_on_state(flat, z, reference) for z in outputs]
        filters = [[_filter(P, Q, weights) for weights in estimator.weights] for P, Q, _ in folded]
        # per start-up stage: the filters of sigma and of u_eq (None: the law does not use it)
        self._stages = list(zip(filters[0], filters[1] if len(filters) > 1 else [None] * len(filters[0])))
        self._sigma_ref = folded[0][2]
        self._ueq_ref = folded[1][2] if len(folded) > 1 else None
        self._keep = (len(estimator.stencils[-1]) - 1) * self.n  # past positions the filters read
        self.reset(None)

    def reset(self, y0, u0: float = 0.0) -> None:
        """Start again at the first start-up stage (no history: ``y0`` is not needed)."""
        self.u_prev = float(u0)
        self._past = [0.0] * self._keep  # read only once the start-up stages have filled it
        self._sigma_filter, self._ueq_filter = self._stages[0]
        self._startup = self._stages[:0:-1]  # the later stages, next last

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` (an array) measured at ``t_n``."""
        y = positions(y, self.n)
        window = y + self._past  # y_n, y_(n-1), ... concatenated
        sigma = self._sigma_ref[n]
        for a, x in zip(self._sigma_filter, window):
            sigma += a * x
        u_eq = 0.0
        if self._ueq_filter is not None:
            u_eq = self._ueq_ref[n]
            for a, x in zip(self._ueq_filter, window):
                u_eq += a * x
        self._past = window[: self._keep]
        if self._startup:
            self._sigma_filter, self._ueq_filter = self._startup.pop()
        u = self.law(sigma, u_eq, self.b)
        self.u_prev = u
        return u, sigma


class ObserverPipeline(_HeldInput):
    """The Kalman observer with the maps, the surface and the equivalent control: one product a step.

    With ``w_n = [x_hat_(n-1), u_(n-1), 1, y_n]`` and the observer of
    :class:`controller.estimators.KalmanObserver`,

    .. math::

        \\begin{pmatrix} \\hat x_n \\\\ \\sigma_n - r_n \\\\ u_{eq,n} - r^u_n \\end{pmatrix}
        = \\begin{pmatrix} I \\\\ \\Lambda \\end{pmatrix} M w_n, \\qquad
        M = \\big[(I - K C) A_d,\\ (I - K C) B_d,\\ (I - K C) G_d,\\ K\\big],

    where the rows ``Lambda = [[P, Q], [P_u, Q_u]]`` put ``sigma`` and ``u_eq`` on
    ``x_hat = [y_hat, v]`` (:meth:`controller.flatness.FlatnessModel.state_weights`). The
    first sample only corrects the prior ``[y0, 0]``: ``M_0 = [I - K C, 0, 0, K]``. The
    ``u_eq`` row is there for every law, so that one product serves them all.
    """

    def __init__(self, estimator: KalmanObserver, flat: FlatnessModel, surface: SlidingSurface, law,
                 reference: np.ndarray):
        self.law, self.b, self.n = law, flat.b, flat.n
        n, m = flat.n, 2 * flat.n
        P, Q, self._sigma_ref = _on_state(flat, surface.combination, reference)
        Pu, Qu, self._ueq_ref = _on_state(flat, equivalent_control_combination(surface, flat.a, flat.d, flat.b),
                                          reference)
        K, C = estimator.K, estimator.C
        correct = np.eye(m) - K @ C  # I - K C, the measurement update of a prior
        # x_hat_n = M w_n: the prediction A_d x + B_d u + G_d, corrected, plus K y_n
        predict_correct = np.zeros((m, 3 * n + 2))
        predict_correct[:, :m] = correct @ estimator.Ad
        predict_correct[:, m] = correct @ estimator.Bd
        predict_correct[:, m + 1] = correct @ estimator.Gd
        predict_correct[:, m + 2:] = K
        correct_only = np.zeros_like(predict_correct)
        correct_only[:, :m] = correct
        correct_only[:, m + 2:] = K
        on_state = np.vstack([np.concatenate([P, Q]), np.concatenate([Pu, Qu])])  # Lambda
        self._M = np.ascontiguousarray(np.vstack([predict_correct, on_state @ predict_correct]))
        self._M_first = np.ascontiguousarray(np.vstack([correct_only, on_state @ correct_only]))
        # two work vectors w used in turn: the product of one lands in the head of the other
        buffers = np.zeros((2, 3 * n + 2))
        self._pairs = ((buffers[0], buffers[1], buffers[1][: m + 2]), (buffers[1], buffers[0], buffers[0][: m + 2]))

    def reset(self, y0, u0: float = 0.0) -> None:
        """Prior ``[y0, 0]`` at the first sample, ``u0`` held before it."""
        n = self.n
        self.u_prev = float(u0)
        self._start_pending(u0)
        self._turn = 0
        w = self._pairs[0][0]
        w[:n] = y0
        w[n: 2 * n] = 0.0
        w[2 * n] = self.u_prev
        w[2 * n + 1] = 1.0
        self._M_now = self._M_first

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        m = 2 * self.n
        w, nxt, head = self._pairs[self._turn]
        try:
            if len(y) != self.n:  # numpy would broadcast one position to all
                raise ValueError
            w[m + 2:] = y
        except (TypeError, ValueError):  # a scalar, a wrong count or shape, not numbers
            positions(y, self.n)  # raises the estimators' message
            raise
        if self._pending is not None:  # the prediction's input: the one the plant held, not the last output
            w[m] = self._held()
        # nxt = [x_hat_n, sigma_n - r_n, u_eq_n - r^u_n, ...]: the last two slots become [u_n, 1] below
        np.dot(self._M_now, w, out=head)
        self._M_now = self._M
        sigma = float(nxt[m]) + self._sigma_ref[n]
        u_eq = float(nxt[m + 1]) + self._ueq_ref[n]
        u = self.law(sigma, u_eq, self.b)
        nxt[m] = u
        nxt[m + 1] = 1.0
        self._turn = 1 - self._turn
        self.u_prev = u
        return u, sigma

    def applied(self, u_act: float) -> None:
        """The input held after the last step was ``u_act``: it goes into ``w_(n+1)``'s ``u_n`` slot."""
        self._pairs[self._turn][0][2 * self.n] = u_act
        self.u_prev = u_act


class AdaptivePipeline(_HeldInput):
    """``adaptive = true``: the stages in turn, with the maps at the online estimate ``(w, theta)``.

    .. math::

        \\hat\\sigma = c \\cdot \\hat F - c \\cdot F^*, \\qquad
        \\hat u_{eq} = \\frac{1}{\\hat b}\\Big(F^{*(2N)} + \\dot c \\cdot F^* - \\dot c \\cdot \\hat F
            - \\hat\\delta\\Big),

    eq. (24) and :func:`controller.smc.equivalent_control_combination`, with ``F``,
    ``delta`` and ``b = w^(N-1) theta`` from :class:`controller.adaptive.AdaptiveFlatness` at
    the estimate ``(w, theta) = (k/m_c, 1/m_c)`` of
    :class:`controller.adaptive.ChainParameterEstimator`; then the law.
    """

    def __init__(self, estimator: BackwardDifference, adaptation: ChainParameterEstimator, maps: AdaptiveFlatness,
                 surface: SlidingSurface, law, reference: np.ndarray):
        self.estimator, self.adaptation, self.maps, self.law = estimator, adaptation, maps, law
        sigma, u_eq, self._sigma_ref, self._ueq_ref = _at_estimate(surface, maps.n, reference)
        self._sigma_on_F, self._ueq_on_F = sigma.on_F.tolist(), u_eq.on_F.tolist()
        self.u_prev = 0.0

    def reset(self, y0, u0: float = 0.0) -> None:
        """Forget the samples and the data of the estimate (back to the model's values)."""
        self.u_prev = float(u0)
        self._start_pending(u0)
        self.estimator.reset(y0)
        self.adaptation.reset(y0, self.u_prev)

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        v = self.estimator.update(y)
        y = self.estimator.y_hat
        w, theta = self.adaptation.update(y, self._held())
        maps = self.maps
        F = maps.derivatives(w, y, v)
        sigma = self._sigma_ref[n]
        for a, x in zip(self._sigma_on_F, F):
            sigma += a * x
        b = maps.input_gain(w, theta)
        u_eq = self._ueq_ref[n] - maps.delta(w, F[0::2])
        for a, x in zip(self._ueq_on_F, F):
            u_eq += a * x
        u = self.law(sigma, u_eq / b, b)
        self.u_prev = u
        return u, sigma
