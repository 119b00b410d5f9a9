"""Sliding surface (24)-(25), its gains (31), and the sliding-mode laws (27), (28) and a
chattering-reduced equivalent-control variant.

With the tracking error ``e = F - F*`` (the sign that makes (28) stabilising; the paper
plots ``e_F = F* - F``), the surface of order ``2N - 1`` is

.. math::

    \\sigma = e^{(2N-1)} + \\kappa_1 e^{(2N-2)} + \\dots + \\kappa_{2N-1} e ,

eq. (24) for ``N = 3``, and on ``sigma = 0`` the error obeys
``p(s) = s^{2N-1} + \\kappa_1 s^{2N-2} + \\dots + \\kappa_{2N-1}``, eq. (25), which must be Hurwitz.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import NamedTuple

import numpy as np

from .ordered import matmul
from .checks import NON_NEGATIVE, POSITIVE, require

__all__ = [
    "kappa_printed",
    "kappa_standard",
    "kappa_from_roots",
    "kappa_from_coefficients",
    "FlatCombination",
    "SlidingSurface",
    "equivalent_control_combination",
    "SignLaw",
    "BoundaryLayerLaw",
    "EquivalentControlLaw",
    "equivalent_control",
]


def _poly_text(coef) -> str:
    deg = len(coef) - 1
    terms = [f"s^{deg}"] + [f"{c:g} s^{deg - i}" if deg - i > 1 else (f"{c:g} s" if deg - i == 1 else f"{c:g}")
                            for i, c in enumerate(coef[1:], start=1)]
    return " + ".join(terms)


def kappa_from_coefficients(coefficients) -> tuple[float, ...]:
    """Check and return ``kappa_1 .. kappa_m`` of ``s^m + kappa_1 s^(m-1) + ... + kappa_m``, eq. (25).

    Raises
    ------
    ValueError
        If a coefficient is not finite or the polynomial is not Hurwitz.
    """
    kappa = tuple(float(c) for c in coefficients)
    if not kappa:
        raise ValueError("kappa: expected at least one coefficient, got none")
    if not all(math.isfinite(c) for c in kappa):
        raise ValueError(f"kappa: coefficients must be finite, got {kappa}")
    roots = np.roots((1.0,) + kappa)
    if not np.all(roots.real < 0):
        raise ValueError(
            f"kappa: polynomial {_poly_text((1.0,) + kappa)} is not Hurwitz "
            f"(roots {np.array2string(roots, precision=4)})"
        )
    return kappa


def kappa_from_roots(roots) -> tuple[float, ...]:
    """``kappa`` of the monic polynomial with the given roots (complex ones in conjugate pairs).

    Raises
    ------
    ValueError
        If a root has a non-negative real part or the roots do not give real coefficients.
    """
    roots = np.asarray(tuple(roots), dtype=complex)
    if roots.size == 0:
        raise ValueError("roots: expected at least one root, got none")
    bad = roots[~(roots.real < 0)]
    if bad.size:
        raise ValueError(f"roots: every root must have a negative real part, got {np.array2string(bad, precision=4)}")
    coef = np.array([1.0 + 0j])
    for r in roots.tolist():
        coef = _polymul(coef, (1.0, -r))
    scale = max(1.0, float(np.max(np.abs(coef))))
    if np.max(np.abs(coef.imag)) > 1e-9 * scale:
        raise ValueError(
            f"roots: complex roots must come in conjugate pairs, got {np.array2string(roots, precision=4)}"
        )
    return kappa_from_coefficients(coef.real[1:])


def _polymul(a, b) -> np.ndarray:
    """The product of two polynomials (highest power first), summed in order in plain Python.

    ``np.convolve`` and ``np.poly`` go through BLAS's dot, whose rounding depends on the CPU
    (issue 27).
    """
    a, b = list(a), list(b)
    out = [0.0 * a[0]] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return np.array(out)


def _second_order_product(omega: float, p: float, zeta: float, n_pairs: int, c1: float) -> tuple[float, ...]:
    require([("omega", omega, POSITIVE), ("p", p, POSITIVE), ("zeta", zeta, POSITIVE)])
    coef = np.array([1.0, p])
    for _ in range(n_pairs):
        coef = _polymul(coef, (1.0, c1 * zeta * omega, omega ** 2))
    return kappa_from_coefficients(coef[1:])


def kappa_printed(omega: float = 5.0, p: float = 5.0, zeta: float = 1.0, n: int = 3) -> tuple[float, ...]:
    """Gains from eq. (31) as printed, generalised to ``N`` masses.

    .. math::

        q(s) = (s + p)(s^2 + \\zeta\\omega s + \\omega^2)^{N-1}

    ``omega = p = 5``, ``zeta = 1``, ``N = 3`` give ``kappa = (15, 125, 625, 1875, 3125)``
    (effective damping ``zeta / 2``).
    """
    return _second_order_product(omega, p, zeta, n - 1, 1.0)


def kappa_standard(omega: float = 5.0, p: float = 5.0, zeta: float = 1.0, n: int = 3) -> tuple[float, ...]:
    """Gains from the usual form of eq. (31), ``(s + p)(s^2 + 2 zeta omega s + omega^2)^(N-1)``.

    ``omega = p = 5``, ``zeta = 1``, ``N = 3`` give ``(s + 5)^5``: ``(25, 250, 1250, 3125, 3125)``.
    """
    return _second_order_product(omega, p, zeta, n - 1, 2.0)


class FlatCombination(NamedTuple):
    """A quantity affine in the flat output's derivatives and the reference's.

    .. math::

        z = \\frac{1}{s}\\Big(\\sum_i w_i F^{(i)} + \\sum_i w^*_i F^{*(i)} + z_0\\Big)

    with ``w = on_F`` (``F .. F^(2N-1)``), ``w* = on_ref`` (``F* ..``, as many as it has
    entries), ``z_0 = constant`` and ``s = scale``. The surface (24) and the equivalent
    control of eq. (26) are two of them; the controller composes them with the flatness
    maps once (:meth:`controller.flatness.FlatnessModel.state_weights`).
    """

    on_F: np.ndarray
    on_ref: np.ndarray
    constant: float = 0.0
    scale: float = 1.0

    def __call__(self, F, F_ref) -> float:
        """``z`` from ``F, F', ...`` and ``F*, F*', ...`` (at least as many as the weights)."""
        F = np.asarray(F, dtype=float)[: len(self.on_F)]
        F_ref = np.asarray(F_ref, dtype=float)[: len(self.on_ref)]
        if F.shape != self.on_F.shape or F_ref.shape != self.on_ref.shape:
            raise ValueError(f"F, F_ref: expected at least {len(self.on_F)} and {len(self.on_ref)} derivatives, "
                             f"got {F.shape[0]} and {F_ref.shape[0]}")
        return float(matmul(self.on_F, F) + matmul(self.on_ref, F_ref) + self.constant) / self.scale


def _frozen(x) -> np.ndarray:
    x = np.array(x, dtype=float)
    x.setflags(write=False)
    return x


@dataclass(frozen=True)
class SlidingSurface:
    """The sliding surface, eq. (24), of order ``m = len(kappa) = 2N - 1``.

    .. math::

        \\sigma = e^{(m)} + \\sum_{i=1}^{m} \\kappa_i e^{(m-i)} = c \\cdot e, \\qquad e = F - F^*,
        \\qquad \\dot\\sigma = e^{(m+1)} + \\dot c \\cdot e,

    with ``c = weights`` (``c_i`` multiplies ``e^(i)``) and ``dot c = rate_weights``, the
    weights shifted by one derivative (``dot c_0 = 0``, ``dot c_i = c_(i-1)``).
    """

    kappa: tuple
    weights: np.ndarray = field(init=False, repr=False, compare=False)
    rate_weights: np.ndarray = field(init=False, repr=False, compare=False)
    combination: FlatCombination = field(init=False, repr=False, compare=False)
    """``sigma = c . F - c . F*`` as a :class:`FlatCombination`."""

    def __post_init__(self):
        kappa = kappa_from_coefficients(self.kappa)
        object.__setattr__(self, "kappa", kappa)
        weights = kappa[::-1] + (1.0,)
        object.__setattr__(self, "weights", _frozen(weights))
        object.__setattr__(self, "rate_weights", _frozen((0.0,) + weights[:-1]))
        object.__setattr__(self, "combination", FlatCombination(self.weights, _frozen(-self.weights)))

    @property
    def order(self) -> int:
        """``m = 2N - 1``."""
        return len(self.kappa)

    def sigma(self, F, F_ref) -> float:
        """``sigma`` from ``F, ..., F^(m)`` and ``F*, ..., F*^(m)`` (arrays of length ``m + 1``)."""
        return self.combination(F, F_ref)

    def sigma_dot_known(self, F, F_ref) -> float:
        """The part of ``d sigma/dt`` without ``e^(m+1)``: ``dot c . e``, cf. eq. (26)."""
        return FlatCombination(self.rate_weights, -self.rate_weights)(F, F_ref)


def equivalent_control_combination(surface: SlidingSurface, a, d: float, b: float) -> FlatCombination:
    """``u_eq`` of :class:`EquivalentControlLaw` as a :class:`FlatCombination`.

    Setting ``d sigma/dt = 0`` in eq. (26), with ``F^(2N) = b u + a . F^even + d`` (eq. (21)),

    .. math::

        u_{eq} = \\frac{1}{b}\\Big(F^{*(2N)} + \\dot c \\cdot F^* - \\dot c \\cdot F
            - \\sum_j a_j F^{(2j)} - d\\Big).

    On the reference (``e = 0``) it is the flat feedforward, eq. (10).

    Parameters
    ----------
    surface : SlidingSurface
    a, d, b : eq. (21)'s coefficients, e.g. of :class:`controller.flatness.FlatnessModel`.
    """
    on_F = -surface.rate_weights
    on_F[0::2] -= a
    return FlatCombination(_frozen(on_F), _frozen(np.append(surface.rate_weights, 1.0)), -float(d), float(b))


def equivalent_control(flat, surface: SlidingSurface, F, F_ref) -> float:
    """``u_eq`` of :class:`EquivalentControlLaw` from estimated ``F..F^(2N-1)`` and ``F*..F*^(2N)``.

    Parameters
    ----------
    flat : FlatnessModel
    surface : SlidingSurface
    F : array_like, shape (2N,)
    F_ref : array_like, shape (2N+1,)
    """
    return equivalent_control_combination(surface, flat.a, flat.d, flat.b)(F, F_ref)


# -- the laws: u from sigma, the equivalent control u_eq and the input gain b of eq. (21) ----------
# Each is called as law(sigma, u_eq, b); the laws (27) and (28) ignore u_eq.

@dataclass(frozen=True)
class SignLaw:
    """The ideal sliding-mode law, eq. (27): ``u = -(W/b) sign(sigma)``, ``1/b = m_c^3/k^2`` for ``N = 3``."""

    W: float
    uses_equivalent_control = False

    def __post_init__(self):
        require([("W", self.W, POSITIVE)])

    def __call__(self, sigma: float, u_eq: float, b: float) -> float:
        return -self.W / b * ((sigma > 0.0) - (sigma < 0.0))


@dataclass(frozen=True)
class BoundaryLayerLaw:
    """The boundary-layer law, eq. (28).

    .. math::

        u = -\\frac{1}{b} W \\frac{\\sigma}{|\\sigma| + \\mu}, \\qquad \\frac{1}{b} = \\frac{m_c^3}{k^2} \\ (N = 3).
    """

    W: float = 5000.0
    mu: float = 5e-4
    uses_equivalent_control = False

    def __post_init__(self):
        require([("W", self.W, POSITIVE), ("mu", self.mu, NON_NEGATIVE)])

    def __call__(self, sigma: float, u_eq: float, b: float) -> float:
        den = abs(sigma) + self.mu
        return -self.W / b * sigma / den if den else 0.0


@dataclass(frozen=True)
class EquivalentControlLaw:
    """Chattering-reduced law: the equivalent control plus a small saturated switching term.

    Setting ``d sigma / dt = -W_r sat(sigma / mu_r) - lambda_r sigma`` in eq. (26) with (21) gives

    .. math::

        u = u_{eq} - \\frac{W_r}{b} \\operatorname{sat}(\\sigma / \\mu_r) - \\frac{\\lambda_r}{b} \\sigma,

    with ``u_eq`` of :func:`equivalent_control_combination`. ``mu_r`` should be at least
    ``W_r h`` so that ``sigma`` does not cross the layer in one sampling step.
    ``lambda_r = 0`` (the default) is the plain constant-rate reaching law; ``lambda_r > 0``
    adds the proportional (exponential) term.

    Parameters
    ----------
    W_r, mu_r : float
        Switching gain (> 0) and layer width (> 0).
    reach_rate : float
        ``lambda_r`` (>= 0), 1/s.
    """

    W_r: float
    mu_r: float
    reach_rate: float = 0.0
    uses_equivalent_control = True

    def __post_init__(self):
        require([("W_r", self.W_r, POSITIVE), ("mu_r", self.mu_r, POSITIVE),
                 ("reach_rate", self.reach_rate, NON_NEGATIVE)])

    def __call__(self, sigma: float, u_eq: float, b: float) -> float:
        s = sigma / self.mu_r
        sat = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
        return u_eq - self.W_r / b * sat - self.reach_rate / b * sigma
