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

import numpy as np

__all__ = [
    "kappa_printed",
    "kappa_standard",
    "kappa_from_roots",
    "kappa_from_coefficients",
    "SlidingSurface",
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
    coef = np.poly(roots)
    scale = max(1.0, float(np.max(np.abs(coef))))
    if np.max(np.abs(coef.imag)) > 1e-9 * scale:
        raise ValueError(
            f"roots: complex roots must come in conjugate pairs, got {np.array2string(roots, precision=4)}"
        )
    return kappa_from_coefficients(coef.real[1:])


def _second_order_product(omega: float, p: float, zeta: float, n_pairs: int, c1: float) -> tuple[float, ...]:
    for name, val in (("omega", omega), ("p", p), ("zeta", zeta)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be finite and > 0, got {val!r}")
    coef = np.array([1.0, p])
    for _ in range(n_pairs):
        coef = np.convolve(coef, [1.0, c1 * zeta * omega, omega ** 2])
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


@dataclass(frozen=True)
class SlidingSurface:
    """The sliding surface, eq. (24), of order ``m = len(kappa) = 2N - 1``.

    .. math::

        \\sigma = e^{(m)} + \\sum_{i=1}^{m} \\kappa_i e^{(m-i)}, \\qquad e = F - F^*.
    """

    kappa: tuple
    weights: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        kappa = kappa_from_coefficients(self.kappa)
        object.__setattr__(self, "kappa", kappa)
        # weights[i] multiplies e^(i), i = 0..m
        w = np.array(kappa[::-1] + (1.0,))
        w.setflags(write=False)
        object.__setattr__(self, "weights", w)

    @property
    def order(self) -> int:
        """``m = 2N - 1``."""
        return len(self.kappa)

    def sigma(self, F, F_ref) -> float:
        """``sigma`` from ``F, ..., F^(m)`` and ``F*, ..., F*^(m)`` (arrays of length ``m + 1``)."""
        e = np.asarray(F, dtype=float)[: self.order + 1] - np.asarray(F_ref, dtype=float)[: self.order + 1]
        if e.shape != (self.order + 1,):
            raise ValueError(f"F, F_ref: expected at least {self.order + 1} derivatives, got {e.shape[0]}")
        return float(self.weights @ e)

    def sigma_dot_known(self, F, F_ref) -> float:
        """The part of ``d sigma/dt`` without ``e^(m+1)``: ``sum_{i=1}^{m} kappa_i e^(m+1-i)``, cf. eq. (26)."""
        e = np.asarray(F, dtype=float)[: self.order + 1] - np.asarray(F_ref, dtype=float)[: self.order + 1]
        return float(self.weights[:-1] @ e[1:])


def _check_positive(name: str, val: float, allow_zero: bool = False) -> float:
    ok = math.isfinite(val) and (val >= 0 if allow_zero else val > 0)
    if not ok:
        raise ValueError(f"{name} must be finite and {'>= 0' if allow_zero else '> 0'}, got {val!r}")
    return float(val)


@dataclass(frozen=True)
class SignLaw:
    """The ideal sliding-mode law, eq. (27): ``u = -(1/b) W sign(sigma)``, ``1/b = m_c^3/k^2`` for ``N = 3``."""

    W: float
    b: float

    def __post_init__(self):
        _check_positive("W", self.W)
        _check_positive("b", self.b)

    def __call__(self, sigma: float) -> float:
        return -self.W / self.b * ((sigma > 0) - (sigma < 0))


@dataclass(frozen=True)
class BoundaryLayerLaw:
    """The boundary-layer law, eq. (28).

    .. math::

        u = -\\frac{1}{b} W \\frac{\\sigma}{|\\sigma| + \\mu}, \\qquad \\frac{1}{b} = \\frac{m_c^3}{k^2} \\ (N = 3).
    """

    W: float = 5000.0
    mu: float = 5e-4
    b: float = 1000.0

    def __post_init__(self):
        _check_positive("W", self.W)
        _check_positive("mu", self.mu, allow_zero=True)
        _check_positive("b", self.b)

    def __call__(self, sigma: float) -> float:
        den = abs(sigma) + self.mu
        return 0.0 if den == 0.0 else -self.W / self.b * sigma / den


@dataclass(frozen=True)
class EquivalentControlLaw:
    """Chattering-reduced law: model-based equivalent control plus a small saturated switching term.

    Setting ``d sigma / dt = -W_r sat(sigma / mu_r) - lambda_r sigma`` in eq. (26) with (21) gives

    .. math::

        u = \\frac{1}{b}\\Big(F^{*(2N)} - \\sum_{j} a_j F^{(2j)} - d
            - \\sum_{i=1}^{2N-1} \\kappa_i e^{(2N-i)}\\Big)
            - \\frac{1}{b} W_r \\operatorname{sat}(\\sigma / \\mu_r) - \\frac{\\lambda_r}{b} \\sigma,

    where the first bracket is ``u_eq``; on the reference (``e = 0``) it is the flat
    feedforward, eq. (10). ``mu_r`` should be at least ``W_r h`` so that ``sigma`` does not
    cross the layer in one sampling step. ``lambda_r = 0`` (the default) is the plain
    constant-rate reaching law; ``lambda_r > 0`` adds the proportional (exponential) term.

    Parameters
    ----------
    W_r, mu_r : float
        Switching gain (> 0) and layer width (> 0).
    b : float
        Input gain of eq. (21).
    reach_rate : float
        ``lambda_r`` (>= 0), 1/s.
    """

    W_r: float
    mu_r: float
    b: float
    reach_rate: float = 0.0

    def __post_init__(self):
        _check_positive("W_r", self.W_r)
        _check_positive("mu_r", self.mu_r)
        _check_positive("b", self.b)
        _check_positive("reach_rate", self.reach_rate, allow_zero=True)

    def switching(self, sigma: float) -> float:
        """``-(1/b) W_r sat(sigma / mu_r)``."""
        s = sigma / self.mu_r
        return -self.W_r / self.b * (1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))

    def __call__(self, sigma: float, u_eq: float) -> float:
        u = u_eq + self.switching(sigma)
        if self.reach_rate:
            u -= self.reach_rate / self.b * sigma
        return u


def equivalent_control(flat, surface: SlidingSurface, F, F_ref) -> float:
    """``u_eq`` of :class:`EquivalentControlLaw` from estimated ``F..F^(2N-1)`` and ``F*..F*^(2N)``.

    Parameters
    ----------
    flat : FlatnessModel
    surface : SlidingSurface
    F : array_like, shape (2N,)
    F_ref : array_like, shape (2N+1,)
    """
    F = np.asarray(F, dtype=float)
    F_ref = np.asarray(F_ref, dtype=float)
    m = surface.order
    return (F_ref[m + 1] - flat.delta(F[0::2]) - surface.sigma_dot_known(F, F_ref)) / flat.b

