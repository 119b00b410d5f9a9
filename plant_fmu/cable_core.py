"""The plant, defined once: parameters, matrices, ZOH propagator and the step, in plain Python.

This module is the single definition of the lumped-mass cable. It imports only the
standard library, because it is shipped inside the self-contained FMU, whose Python
carries no numpy. Every other form of the step (the numpy front
:mod:`plant_fmu.cable_model`, the launcher's C step) is derived from it and tested
against :func:`step_into`.

The model is the paper's eqs. (1)-(3) generalised to ``n`` masses,

.. math::

    m_c \\ddot y_i = m_c g - k (y_i - y_{i-1}) + k (y_{i+1} - y_i)
                    - c (\\dot y_i - \\dot y_{i+1}) - c (\\dot y_i - \\dot y_{i-1}) + d_i,

with ``k y_0 = u`` the force through the first spring, no spring below the last
mass, viscous damping ``c`` acting between neighbouring masses only (the actuator
end ``y_0`` carries no damper, so a held force stays a held force), and ``d_i`` an
external force on mass ``i`` (the disturbance eta of eq. (23)).

Matrices are lists of rows of floats; the propagator is one flat row-major list, the
layout the launcher's C step reads.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

__all__ = [
    "CableParams",
    "equilibrium",
    "equilibrium_input",
    "state_space",
    "augmented_matrix",
    "expm",
    "solve",
    "step_key",
    "propagator",
    "WIDTH",
    "ROWS",
    "step_into",
]


@dataclass(frozen=True)
class CableParams:
    """Physical parameters of the lumped cable (paper, section 4)."""

    n: int = 3
    m_c: float = 0.1
    k: float = 1.0
    g: float = 9.81
    c: float = 0.0

    def problems(self) -> list[str]:
        """Every physically invalid value, one message each (empty if valid).

        Any real number is accepted (numpy scalars too), but not ``bool``.
        """
        out = []
        n = self.n
        if not (isinstance(n, numbers.Integral) and not isinstance(n, bool) and n >= 1):
            out.append(f"n must be an integer >= 1, got {n!r}")
        for name, value, ok, want in (
            ("m_c", self.m_c, lambda v: v > 0, "> 0"),
            ("k", self.k, lambda v: v > 0, "> 0"),
            ("g", self.g, lambda v: True, "finite"),
            ("c", self.c, lambda v: v >= 0, ">= 0"),
        ):
            if not (isinstance(value, numbers.Real) and not isinstance(value, bool)
                    and math.isfinite(value) and ok(value)):
                out.append(f"{name} must be finite and {want}, got {value!r}")
        return out


def WIDTH(n: int) -> int:
    """Length ``3n + 2`` of ``z = [x, u, d_1..d_n, 1]``: the propagator's columns."""
    return 3 * n + 2


def ROWS(n: int) -> int:
    """Length ``2n`` of the state ``x = [y_1..y_n, v_1..v_n]``: the propagator's rows."""
    return 2 * n


def equilibrium_input(p: CableParams, F):
    """The one formula of the input holding the last mass at rest at ``F`` (eq. (14)); ``F`` a float or an array."""
    return p.k * F - p.n * (p.n + 1) / 2 * p.m_c * p.g


def equilibrium(p: CableParams, F: float) -> tuple[list[float], float]:
    """Rest positions ``y_1..y_n`` and input ``u`` holding the last mass at ``F``.

    At rest each spring carries the weight below it: ``y_{i+1} - y_i = (n - i) m_c g / k``
    (eqs. (11)-(14) for ``n = 3``), and ``u = k F - n(n+1)/2 m_c g`` (:func:`equilibrium_input`).
    """
    n = p.n
    w = p.m_c * p.g / p.k
    y = [0.0] * n
    y[-1] = float(F)
    # y[i] is y_{i+1}: walk up the chain from the last mass
    for i in range(n - 2, -1, -1):
        y[i] = y[i + 1] - (n - 1 - i) * w
    return y, float(equilibrium_input(p, float(F)))


def _links(n: int, to_actuator: bool) -> list[list[float]]:
    """``L`` with ``(L q)_i = sum over neighbours j of (q_j - q_i)``: the chain's couplings.

    Mass ``i`` is linked to ``i - 1`` and ``i + 1`` where they exist; ``to_actuator`` adds
    mass 1's link to ``y_0``, whose ``+ y_0`` term is the input column ``B``.
    """
    L = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                L[i][j] = 1.0
                L[i][i] -= 1.0
    if to_actuator:
        L[0][0] -= 1.0
    return L


def state_space(p: CableParams) -> tuple[list[list[float]], list[float], list[float]]:
    """Continuous-time model ``x' = A x + B u + G`` with ``x = [y_1..y_n, v_1..v_n]``.

    .. math::

        A = \\begin{pmatrix} 0 & I \\\\ (k / m_c) L_k & (c / m_c) L_c \\end{pmatrix},
        \\quad B = e_{n+1} / m_c, \\quad G = (0, g \\mathbf{1}),

    with ``L_k`` the springs (mass 1's ends on ``y_0``) and ``L_c`` the dampers (none on
    the actuator link). Returns ``(A, B, G)`` as lists: ``2n x 2n``, ``2n`` and ``2n``.
    """
    n = p.n
    m = ROWS(n)
    spring, damper = _links(n, True), _links(n, False)
    k_m, c_m = p.k / p.m_c, p.c / p.m_c
    A = [[0.0] * m for _ in range(m)]
    for i in range(n):
        # y_i' = v_i
        A[i][n + i] = 1.0
        # m_c v_i' = k (springs) + c (dampers), eqs. (1)-(3)
        for j in range(n):
            A[n + i][j] = k_m * spring[i][j]
            A[n + i][n + j] = c_m * damper[i][j]
    B = [0.0] * m
    B[n] = 1.0 / p.m_c
    G = [0.0] * n + [float(p.g)] * n
    return A, B, G


def augmented_matrix(p: CableParams) -> list[list[float]]:
    """``M`` with ``z' = M z`` for ``z = [x, u, d_1..d_n, 1]``, inputs held constant.

    .. math::

        M = \\begin{pmatrix} A & B & D & G \\\\ 0 & 0 & 0 & 0 \\end{pmatrix},
        \\quad D = \\begin{pmatrix} 0 \\\\ I / m_c \\end{pmatrix},

    a ``(3n + 2) x (3n + 2)`` list of rows; ``d_i`` is an external force on mass ``i``.
    """
    A, B, G = state_space(p)
    n, m, w = p.n, ROWS(p.n), WIDTH(p.n)
    M = [[0.0] * w for _ in range(w)]
    for i in range(m):
        M[i][:m] = A[i]
        M[i][m] = B[i]
        M[i][w - 1] = G[i]
    for i in range(n):
        M[n + i][m + 1 + i] = 1.0 / p.m_c
    return M


# Pade(13) coefficients, Higham (2005), "The scaling and squaring method revisited".
_PADE13 = (
    64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
    1187353796428800.0, 129060195264000.0, 10559470521600.0,
    670442572800.0, 33522128640.0, 1323241920.0, 40840800.0,
    960960.0, 16380.0, 182.0, 1.0,
)
_THETA13 = 5.371920351148152


def _matmul(P: list[list[float]], Q: list[list[float]]) -> list[list[float]]:
    """``P Q``, row by row: row ``i`` is the sum of ``P[i][k] Q[k]``, zero ``P[i][k]`` skipped.

    The skipped zeros are what makes the augmented matrix cheap: its last ``n + 2`` rows
    are zero, and so are those of its powers.
    """
    cols = len(Q[0])
    out = []
    for Pi in P:
        row = [0.0] * cols
        for a, Qk in zip(Pi, Q):
            if a != 0.0:
                row = [r + a * q for r, q in zip(row, Qk)]
        out.append(row)
    return out


def _lincomb(terms, diag: float, d: int) -> list[list[float]]:
    """``sum c X + diag I`` over ``terms = ((c, X), ...)``, all ``d x d``."""
    out = [[0.0] * d for _ in range(d)]
    for c, X in terms:
        out = [[o + c * x for o, x in zip(Oi, Xi)] for Oi, Xi in zip(out, X)]
    for i in range(d):
        out[i][i] += diag
    return out


def solve(P: list[list[float]], Q: list[list[float]]) -> list[list[float]] | None:
    """``P^-1 Q`` by LU with partial pivoting (row operations, zeros skipped); None if singular."""
    d = len(P)
    P = [row[:] for row in P]
    Q = [row[:] for row in Q]
    # forward elimination: P becomes upper triangular, Q follows the same row operations
    for k in range(d):
        piv = max(range(k, d), key=lambda i: abs(P[i][k]))
        if P[piv][k] == 0.0:
            return None
        if piv != k:
            P[k], P[piv] = P[piv], P[k]
            Q[k], Q[piv] = Q[piv], Q[k]
        Pk, Qk, pkk = P[k], Q[k], P[k][k]
        for i in range(k + 1, d):
            f = P[i][k] / pkk
            if f != 0.0:
                P[i] = P[i][:k + 1] + [a - f * b for a, b in zip(P[i][k + 1:], Pk[k + 1:])]
                Q[i] = [a - f * b for a, b in zip(Q[i], Qk)]
    # back substitution, last row first
    for i in range(d - 1, -1, -1):
        Pi, row = P[i], Q[i]
        for j in range(i + 1, d):
            f = Pi[j]
            if f != 0.0:
                row = [a - f * b for a, b in zip(row, Q[j])]
        Q[i] = [a / Pi[i] for a in row]
    return Q


def expm(M: list[list[float]]) -> list[list[float]]:
    """Matrix exponential by scaling and squaring with a degree-13 Pade approximant.

    Higham (2005), algorithm 2.3 without the lower-degree shortcuts: with
    ``X = M / 2^s`` and ``||X||_1 <= theta_13``,

    .. math::

        e^M \\approx \\left((V - U)^{-1} (V + U)\\right)^{2^s},

    ``U`` the odd and ``V`` the even part of the Pade numerator, ``(V - U)`` solved by LU
    with partial pivoting. Accurate to a few ulps relative for well-scaled matrices.
    A non-finite ``M``, or one whose exponential overflows, gives non-finite entries;
    it never raises.
    """
    d = len(M)
    M = [[float(v) for v in row] for row in M]
    nan = [[math.nan] * d for _ in range(d)]
    # ||M||_1, the largest column sum (fsum: the same in every Python); a nan makes M unusable
    sums = [math.fsum(abs(M[i][j]) for i in range(d)) for j in range(d)]
    if not all(math.isfinite(v) for v in sums):
        return nan
    norm = max(sums)
    s = max(0, math.ceil(math.log2(norm / _THETA13))) if norm > 0 else 0
    # X = M / 2^s, exact (ldexp scales by a power of two)
    X = [[math.ldexp(v, -s) for v in row] for row in M]
    b = _PADE13
    X2 = _matmul(X, X)
    X4 = _matmul(X2, X2)
    X6 = _matmul(X4, X2)
    U = _matmul(X, _lincomb(((1.0, _matmul(X6, _lincomb(((b[13], X6), (b[11], X4), (b[9], X2)), 0.0, d))),
                             (b[7], X6), (b[5], X4), (b[3], X2)), b[1], d))
    V = _lincomb(((1.0, _matmul(X6, _lincomb(((b[12], X6), (b[10], X4), (b[8], X2)), 0.0, d))),
                  (b[6], X6), (b[4], X4), (b[2], X2)), b[0], d)
    E = solve(_lincomb(((1.0, V), (-1.0, U)), 0.0, d), _lincomb(((1.0, V), (1.0, U)), 0.0, d))
    if E is None:
        return nan
    # undo the scaling; once a square overflows, the rest would only spread inf and nan
    for _ in range(s):
        E = _matmul(E, E)
        if not all(math.isfinite(v) for row in E for v in row):
            break
    return E


def step_key(h: float) -> float:
    """The step size a propagator is computed for: the shortest decimal within ``5e-12`` of ``h``.

    Masters that compute ``h`` as a difference of times in seconds (libcosim counts
    nanoseconds) pass values that differ from ``1e-3`` by an ulp or two, either side, and
    each such value would otherwise get its own, bitwise different, propagator. ``h``
    rounded to 12 significant digits is always within ``5e-12`` of it (relative), so the
    key is the first of the roundings to 1, 2, ..., 12 digits that is: ``1e-3 - 8.9e-16``
    gives ``1e-3``, as ``1e-3 + 8.9e-16`` does (a plain 12-digit rounding gives
    ``9.99999999999e-4`` for the first). The key moves the state by less than ``5e-12`` of
    one step's change. It is computed once per new ``h`` (the callers cache per ``h``).
    """
    for digits in range(1, 13):
        key = float(f"{h:.{digits}g}")
        if abs(key - h) <= 5e-12 * abs(h):
            return key
    return key  # not finite (nan, inf): as it is


def propagator(p: CableParams, h: float) -> list[float]:
    """``phi = [Ad Bd Dd Gd]``, the first ``2n`` rows of ``expm(M step_key(h))``, flat row-major.

    One exact zero-order-hold step is then ``x+ = phi z`` with ``z = [x, u, d, 1]``
    (see :func:`step_into`); ``phi`` has ``ROWS(n) = 2n`` rows of ``WIDTH(n) = 3n + 2``.
    An absurd ``h`` overflows to inf/nan entries, never raises: the step then sees a
    non-finite state and refuses it.
    """
    key = step_key(h)
    E = expm([[v * key for v in row] for row in augmented_matrix(p)])
    return [v for row in E[:ROWS(p.n)] for v in row]


def step_into(phi, z, out, rows: int, width: int) -> bool:
    """``out = phi z``, the exact step, in the summation order that defines it.

    .. math::

        \\mathrm{out}_i = (\\dots((\\phi_{i,0} z_0 + \\phi_{i,1} z_1) + \\phi_{i,2} z_2) \\dots)
                          + \\phi_{i,w-1} z_{w-1},

    each product and sum rounded to float64 (no fused multiply-add), ``i < rows``,
    ``w = width``. Every other form of the step (the launcher's C loop, the numpy
    front) reproduces this order bit for bit. ``phi`` is flat row-major; ``z`` and
    ``out`` may be lists, ``array('d')`` or ``memoryview.cast('d')`` and must not overlap.

    Returns
    -------
    bool
        True iff every ``out[i]`` is finite.
    """
    finite = True
    z0, cols = z[0], range(1, width)
    for i in range(rows):
        base = i * width
        acc = phi[base] * z0
        # acc += phi[i, j] z[j] for j = 1..width-1, in order
        for j in cols:
            acc += phi[base + j] * z[j]
        out[i] = acc
        if not math.isfinite(acc):
            finite = False
    return finite
