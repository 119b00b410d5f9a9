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

Each declares the interface of :class:`controller.interface.Pipeline`: ``reset(y0, u0)``,
``step(n, y) -> (u, sigma)``, ``applied(u_act)``, ``u_prev`` and ``v_hat``, the velocities
estimated at the last sample; ``input_delay`` is given at construction.
"""
from __future__ import annotations

from array import array

import numpy as np

from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .estimators import BackwardDifference, KalmanObserver, backward_sum, positions
from .flatness import FlatnessModel
from .interface import Pipeline
from .ordered import lane_dot, matmul, ordered_view
from .smc import FlatCombination, SlidingSurface, equivalent_control_combination

__all__ = ["DifferencePipeline", "ObserverPipeline", "AdaptivePipeline", "at_estimate", "reference_terms"]


def reference_terms(reference: np.ndarray, on_ref: np.ndarray, constant: float, chunk: int = 1 << 16) -> array:
    """``reference[n, :len(on_ref)] . on_ref + constant`` for every row ``n``, as an ``array('d')``.

    Summed in the fixed order of :func:`controller.ordered.lane_dot` (four interleaved partial
    sums, the order of a 4-wide SIMD dot product), with element-wise numpy only, so the same
    on every CPU (``np.dot`` is BLAS's, whose kernel the CPU picks: issue 27). Indexing an
    ``array('d')`` gives Python floats fast, at 8 bytes a value; the rows go through in
    chunks, so that no full-size temporary is made.
    """
    on_ref = np.asarray(on_ref, dtype=float)
    rows = reference[:, : len(on_ref)]
    out = array("d", bytes(8 * len(rows)))
    view = np.frombuffer(out, dtype=float)
    for i in range(0, len(rows), chunk):
        view[i:i + chunk] = lane_dot(rows[i:i + chunk], on_ref)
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


def at_estimate(surface: SlidingSurface, n: int, reference: np.ndarray):
    """``sigma``'s combination (24) and ``u_eq``'s without ``delta`` and ``b``, with their reference parts.

    The variants that evaluate the maps at an online estimate add ``delta`` and divide by
    ``b`` at every step. Returns ``(sigma, u_eq, r_sigma, r_u)``, the last two by
    :func:`reference_terms`.
    """
    sigma = surface.combination
    u_eq = equivalent_control_combination(surface, np.zeros(n), 0.0, 1.0)
    return sigma, u_eq, reference_terms(reference, sigma.on_ref, 0.0), reference_terms(reference, u_eq.on_ref, 0.0)


class DifferencePipeline(Pipeline):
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
                 reference: np.ndarray, input_delay: int = 0):
        super().__init__(input_delay)  # finite differences do not use the held input
        self.law, self.b, self.n = law, flat.b, flat.n
        outputs = [surface.combination]
        if law.uses_equivalent_control:
            outputs.append(equivalent_control_combination(surface, flat.a, flat.d, flat.b))
        folded = [_on_state(flat, z, reference) for z in outputs]
        filters = [[_filter(P, Q, weights) for weights in estimator.weights] for P, Q, _ in folded]
        # per start-up stage: the filters of sigma and of u_eq (None: the law does not use it), the velocity's weights
        self._stages = list(zip(filters[0], filters[1] if len(filters) > 1 else [None] * len(filters[0]),
                                estimator.weights))
        self._sigma_ref = folded[0][2]
        self._ueq_ref = folded[1][2] if len(folded) > 1 else None
        self._keep = (len(estimator.stencils[-1]) - 1) * self.n  # past positions the filters read
        self._shape = (self.n,)
        self.reset(None)

    def reset(self, y0, u0: float = 0.0) -> None:
        """Start again at the first start-up stage (no history: ``y0`` is not needed)."""
        self.u_prev = float(u0)
        self._past = [0.0] * self._keep  # read only once the start-up stages have filled it
        self._sigma_filter, self._ueq_filter, self._v_weights = self._stages[0]
        self._startup = self._stages[:0:-1]  # the later stages, next last
        self._window, self._v_used = None, ()  # the last step's samples and velocity weights (v_hat)

    @property
    def v_hat(self) -> list:
        """The backward difference of the last step's samples, as :class:`BackwardDifference` sums it."""
        n, window = self.n, self._window
        rows = [window[i:i + n] for i in range(0, len(window), n)] if window else ()
        return backward_sum(self._v_used, rows, n)

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` (an array) measured at ``t_n``."""
        # the master's row of N positions as a list, without a call; anything else as positions() says
        y = y.tolist() if type(y) is np.ndarray and y.shape == self._shape else positions(y, self.n)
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
        self._window, self._v_used = window, self._v_weights
        if self._startup:
            self._sigma_filter, self._ueq_filter, self._v_weights = self._startup.pop()
        u = self.law(sigma, u_eq, self.b)
        self.u_prev = u
        return u, sigma


class ObserverPipeline(Pipeline):
    r"""The Kalman observer with the maps, the surface and the equivalent control: one product a step.

    With ``w_n = [x_hat_(n-1), y_n, u_(n-1), 1]`` and the observer of
    :class:`controller.estimators.KalmanObserver`,

    .. math::

        \begin{pmatrix} \hat x_n \\ \sigma_n - r_n \\ u_{eq,n} - r^u_n \end{pmatrix}
        = \begin{pmatrix} I \\ \Lambda \end{pmatrix} M w_n, \qquad
        M = \big[(I - K C) A_d,\ K,\ (I - K C) B_d,\ (I - K C) G_d\big],

    where the rows ``Lambda = [[P, Q], [P_u, Q_u]]`` put ``sigma`` and ``u_eq`` on
    ``x_hat = [y_hat, v]`` (:meth:`controller.flatness.FlatnessModel.state_weights`). The
    first sample only corrects the prior ``[y0, 0]``: ``M_0 = [I - K C, K, 0, 0]``. The
    ``u_eq`` row is there for every law, so that one product serves them all.

    The product is square, ``w_(n+1) = S w_n``: below the rows of ``x_hat``, ``sigma`` and
    ``u_eq`` land in the slots of ``y`` and ``u``, which the next step writes over, and a last
    row keeps the ``1``. It is summed in order, the same on every CPU: ``S`` is kept as a
    strided view, which numpy's ``matmul`` multiplies with its own loop
    (``out_i = 0 + S_i0 w_0 + S_i1 w_1 + ...``, no fused multiply-add), never with BLAS, whose
    kernel the CPU picks (issue 27). That costs one numpy call, as ``np.dot`` did.
    """

    def __init__(self, estimator: KalmanObserver, flat: FlatnessModel, surface: SlidingSurface, law,
                 reference: np.ndarray, input_delay: int = 0):
        super().__init__(input_delay)
        self.law, self.b, self.n = law, flat.b, flat.n
        n, m = flat.n, 2 * flat.n
        width = 3 * n + 2
        P, Q, self._sigma_ref = _on_state(flat, surface.combination, reference)
        Pu, Qu, self._ueq_ref = _on_state(flat, equivalent_control_combination(surface, flat.a, flat.d, flat.b),
                                          reference)
        K, C = estimator.K, estimator.C
        correct = np.eye(m) - matmul(K, C)  # I - K C, the measurement update of a prior
        # x_hat_n = M w_n: the prediction A_d x + B_d u + G_d, corrected, plus K y_n
        predict_correct = np.zeros((m, width))
        predict_correct[:, :m] = matmul(correct, estimator.Ad)
        predict_correct[:, m:m + n] = K
        predict_correct[:, m + n] = matmul(correct, estimator.Bd)
        predict_correct[:, m + n + 1] = matmul(correct, estimator.Gd)
        correct_only = np.zeros_like(predict_correct)
        correct_only[:, :m] = correct
        correct_only[:, m:m + n] = K
        on_state = np.vstack([np.concatenate([P, Q]), np.concatenate([Pu, Qu])])  # Lambda
        self._S, self._S_first = (_strided_square(M, matmul(on_state, M)) for M in (predict_correct, correct_only))
        self._w = np.zeros(width)
        self._y_slots, self._u_slot = slice(m, m + n), m + n

    def reset(self, y0, u0: float = 0.0) -> None:
        """Prior ``[y0, 0]`` at the first sample, ``u0`` held before it."""
        n = self.n
        self.u_prev = float(u0)
        self._start_pending(u0)
        w = self._w = np.zeros(3 * n + 2)
        w[:n] = y0
        w[self._u_slot] = self.u_prev
        w[-1] = 1.0
        self._S_now = self._S_first

    @property
    def v_hat(self) -> list:
        """The velocities of the observer's estimate ``x_hat = [y_hat, v]`` at the last sample."""
        return self._w[self.n:2 * self.n].tolist()

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        w = self._w
        try:
            if len(y) != self.n:  # numpy would broadcast one position to all
                raise ValueError
            w[self._y_slots] = y
        except (TypeError, ValueError):  # a scalar, a wrong count or shape, not numbers
            positions(y, self.n)  # raises the estimators' message
            raise
        if self._pending is not None:  # the prediction's input: the one the plant held, not the last output
            w[self._u_slot] = self._held()
        # w_(n+1) = [x_hat_n, sigma_n - r_n, u_eq_n - r^u_n, ..., 1]: the u slot is set below
        w = self._w = self._S_now @ w  # not BLAS: a strided view, numpy's loop in order (_strided_square)
        self._S_now = self._S
        m = self._y_slots.start
        sigma = w.item(m) + self._sigma_ref[n]
        u_eq = w.item(m + 1) + self._ueq_ref[n]
        u = self.law(sigma, u_eq, self.b)
        w[self._u_slot] = u
        self.u_prev = u
        return u, sigma

    def applied(self, u_act: float) -> None:
        """The input held after the last step was ``u_act``: it goes into ``w_(n+1)``'s ``u_n`` slot."""
        self._w[self._u_slot] = u_act
        self.u_prev = u_act


def _strided_square(M: np.ndarray, outputs: np.ndarray) -> np.ndarray:
    """``S`` of :class:`ObserverPipeline`: ``[M; outputs; 0; ...; e_last]``, square, as an :func:`ordered_view`."""
    width = M.shape[1]
    S = np.zeros((width, width))
    S[: len(M)] = M
    S[len(M): len(M) + len(outputs)] = outputs
    S[-1, -1] = 1.0  # 1 = 0 + 0 x_0 + ... + 1 * 1: the constant's slot stays 1
    return ordered_view(S)


class AdaptivePipeline(Pipeline):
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
                 surface: SlidingSurface, law, reference: np.ndarray, input_delay: int = 0):
        super().__init__(input_delay)
        self.estimator, self.adaptation, self.maps, self.law = estimator, adaptation, maps, law
        sigma, u_eq, self._sigma_ref, self._ueq_ref = at_estimate(surface, maps.n, reference)
        self._sigma_on_F, self._ueq_on_F = sigma.on_F.tolist(), u_eq.on_F.tolist()
        self.u_prev = 0.0
        self.v_hat = [0.0] * maps.n  # the estimator's velocities at the last sample

    def reset(self, y0, u0: float = 0.0) -> None:
        """Forget the samples and the data of the estimate (back to the model's values)."""
        self.u_prev = float(u0)
        self._start_pending(u0)
        self.estimator.reset(y0)
        self.adaptation.reset(y0, self.u_prev)
        self.v_hat = [0.0] * self.maps.n

    def step(self, n: int, y) -> tuple[float, float]:
        """``(u_n, sigma_n)`` from the positions ``y`` measured at ``t_n``."""
        v = self.v_hat = self.estimator.update(y)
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
