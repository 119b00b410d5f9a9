"""Lumped-mass cable: parameters, state-space matrices and the exact ZOH step.

This module is the pure numerics of the plant. It imports numpy only, because it
is shipped inside the FMU and runs in whatever interpreter the FMI host gives it
(see ``plant_fmu/README.md``: scipy must not be imported inside the FMU).

The model is the paper's eqs. (1)-(3) generalised to ``n`` masses,

.. math::

    m_c \\ddot y_i = m_c g - k (y_i - y_{i-1}) + k (y_{i+1} - y_i)
                    - c (\\dot y_i - \\dot y_{i+1}) - c (\\dot y_i - \\dot y_{i-1}),

with ``k y_0 = u`` the force through the first spring, no spring below the last
mass, and viscous damping ``c`` acting between neighbouring masses only (the
actuator end ``y_0`` carries no damper, so a held force stays a held force).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

__all__ = [
    "CableParams",
    "state_space",
    "augmented_matrix",
    "expm",
    "ZohStepper",
    "equilibrium",
    "CableModel",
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
        """Every physically invalid value, one message each (empty if valid)."""
        out = []
        if not (isinstance(self.n, (int, np.integer)) and self.n >= 1):
            out.append(f"n must be an integer >= 1, got {self.n!r}")
        for name, value, ok, want in (
            ("m_c", self.m_c, lambda v: v > 0, "> 0"),
            ("k", self.k, lambda v: v > 0, "> 0"),
            ("g", self.g, lambda v: True, "finite"),
            ("c", self.c, lambda v: v >= 0, ">= 0"),
        ):
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and ok(value)):
                out.append(f"{name} must be finite and {want}, got {value!r}")
        return out


def state_space(p: CableParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time model ``x' = A x + B u + G`` with ``x = [y_1..y_n, v_1..v_n]``.

    Returns ``(A, B, G)`` with shapes ``(2n, 2n)``, ``(2n,)`` and ``(2n,)``; ``G`` is
    gravity, ``g`` on every acceleration.
    """
    n = p.n
    # stiffness and damping between neighbours; the first spring ends on y_0
    lap = np.zeros((n, n))
    for i in range(n):
        lap[i, i] = -2.0 if i < n - 1 else -1.0
        if i > 0:
            lap[i, i - 1] = 1.0
        if i < n - 1:
            lap[i, i + 1] = 1.0
    damp = lap.copy()
    damp[0, 0] = -1.0 if n > 1 else 0.0  # no damper on the actuator link
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = (p.k / p.m_c) * lap
    A[n:, n:] = (p.c / p.m_c) * damp
    B = np.zeros(2 * n)
    B[n] = 1.0 / p.m_c
    G = np.zeros(2 * n)
    G[n:] = p.g
    return A, B, G


def augmented_matrix(p: CableParams) -> np.ndarray:
    """``M`` with ``z' = M z`` for ``z = [x, u, d_1..d_n, 1]``, inputs held constant.

    ``d_i`` is an external force on mass ``i`` (the disturbance eta of eq. (23)).
    """
    A, B, G = state_space(p)
    m, n = A.shape[0], p.n
    M = np.zeros((m + n + 2, m + n + 2))
    M[:m, :m] = A
    M[:m, m] = B
    M[n:m, m + 1:m + 1 + n] = np.eye(n) / p.m_c
    M[:m, m + n + 1] = G
    return M


# Pade(13) coefficients, Higham (2005), "The scaling and squaring method revisited".
_PADE13 = (
    64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
    1187353796428800.0, 129060195264000.0, 10559470521600.0,
    670442572800.0, 33522128640.0, 1323241920.0, 40840800.0,
    960960.0, 16380.0, 182.0, 1.0,
)
_THETA13 = 5.371920351148152


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-13 Pade approximant.

    numpy-only, accurate to a few ulps relative for the well-scaled matrices used
    here (Higham 2005, algorithm 2.3 without the lower-degree shortcuts).
    """
    M = np.asarray(M, dtype=float)
    norm = np.linalg.norm(M, 1)
    s = max(0, int(math.ceil(math.log2(norm / _THETA13)))) if norm > 0 else 0
    X = M / (2.0 ** s)
    b = _PADE13
    I = np.eye(M.shape[0])
    X2 = X @ X
    X4 = X2 @ X2
    X6 = X4 @ X2
    U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2)
             + b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * I)
    V = (X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2)
         + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * I)
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


class ZohStepper:
    """Exact zero-order-hold propagator ``x+ = Ad x + Bd u + Dd d + Gd``, cached per step size.

    ``phi(h)`` is the fused ``[Ad Bd Dd Gd]`` (the first ``2n`` rows of ``expm(M h)``),
    so one step is one matrix-vector product with ``z = [x, u, d, 1]``.

    The cache is bounded, so that a master with changing steps cannot grow it
    without limit. It is keyed by the step size rounded to 12 significant digits:
    masters that compute ``h`` as a difference of times in seconds (libcosim counts
    nanoseconds) pass values that differ from ``1e-3`` by an ulp or two, and each such
    value would otherwise get its own, bitwise different, propagator. The rounding
    moves the state by less than ``1e-12`` of one step's change.
    """

    max_cached = 64

    def __init__(self, p: CableParams):
        self.p = p
        self._M = augmented_matrix(p)
        self._cache: dict[float, np.ndarray] = {}

    def phi(self, h: float) -> np.ndarray:
        """``[Ad Bd Dd Gd]`` for step ``h``, shape ``(2n, 3n + 2)``, C-contiguous."""
        hit = self._cache.get(h)
        if hit is None:
            key = float(f"{h:.12g}")
            hit = self._cache.get(key)
            if hit is None:
                # an absurd h overflows: the step then sees a non-finite state and refuses it
                with np.errstate(over="ignore", invalid="ignore"):
                    hit = np.ascontiguousarray(expm(self._M * key)[: 2 * self.p.n])
            while len(self._cache) >= self.max_cached:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = hit
            self._cache[h] = hit
        return hit

    def matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, Dd, Gd)`` for step ``h``: the blocks of ``expm(M h)``."""
        P = self.phi(h)
        m, n = 2 * self.p.n, self.p.n
        return P[:, :m], P[:, m], P[:, m + 1:m + 1 + n], P[:, m + n + 1]

    def step(self, x: np.ndarray, u: float, h: float, d: np.ndarray | None = None) -> np.ndarray:
        """State after holding ``u`` (and forces ``d`` on the masses) for ``h`` seconds from ``x``."""
        n = self.p.n
        return self.phi(h) @ np.concatenate([x, [u], np.zeros(n) if d is None else d, [1.0]])


def equilibrium(p: CableParams, F: float) -> tuple[np.ndarray, float]:
    """Rest positions ``y_1..y_n`` and input ``u`` holding the last mass at ``F``.

    At rest each spring carries the weight below it: ``y_{i+1} - y_i = (n - i) m_c g / k``
    (eqs. (11)-(14) for ``n = 3``), and ``u = k F - n(n+1)/2 m_c g``.
    """
    n = p.n
    w = p.m_c * p.g / p.k
    y = np.empty(n)
    y[-1] = F
    for i in range(n - 2, -1, -1):  # y[i] is y_{i+1}
        y[i] = y[i + 1] - (n - 1 - i) * w
    u = p.k * y[0] - n * p.m_c * p.g
    return y, float(u)


class CableModel:
    """State of one cable plus its exact step; what the FMU wraps and the in-process backend uses.

    The state lives in two preallocated buffers ``z = [x, u, d, 1]`` used in turn, so a
    step allocates nothing: it is one ``np.dot`` into the other buffer. ``current`` is
    the index of the buffer that holds the state. The FMU passes ``buffers`` (shape
    ``(2, 3n + 2)``) of its own, which its launcher reads.
    """

    def __init__(self, p: CableParams, y0=None, v0=None, buffers: np.ndarray | None = None):
        self.p = p
        self.stepper = ZohStepper(p)
        n = p.n
        m = 2 * n
        if buffers is None:
            buffers = np.zeros((2, m + n + 2))
        if buffers.shape != (2, m + n + 2) or buffers.dtype != np.float64 or not buffers.flags.c_contiguous:
            raise ValueError(f"buffers must be a C-contiguous float64 array of shape (2, {m + n + 2})")
        self._z = (buffers[0], buffers[1])
        self._xv = (self._z[0][:m], self._z[1][:m])
        self._dv = (self._z[0][m + 1:m + 1 + n], self._z[1][m + 1:m + 1 + n])
        self._d_on = [False, False]
        for z in self._z:
            z[m + 1:] = 0.0
            z[-1] = 1.0
        self.current = 0
        self._m = m
        if y0 is None:
            y0 = equilibrium(p, 6.0)[0]
        x = self._xv[0]
        x[:n] = y0
        x[n:] = 0.0 if v0 is None else v0

    @property
    def x(self) -> np.ndarray:
        """The state ``[y_1..y_n, v_1..v_n]`` (a view: copy what you keep)."""
        return self._xv[self.current]

    @property
    def positions(self) -> np.ndarray:
        return self.x[: self.p.n]

    @property
    def velocities(self) -> np.ndarray:
        return self.x[self.p.n:]

    def step(self, u: float | None, h: float, d=None) -> np.ndarray:
        """Advance by ``h`` with ``u`` (and disturbance forces ``d``) held; returns the new state.

        ``u = None`` holds the input already in the current buffer (the FMU writes it there).
        """
        cur = self.current
        z = self._z[cur]
        if u is not None:
            z[self._m] = u
        if d is not None:
            self._dv[cur][:] = d
            self._d_on[cur] = True
        elif self._d_on[cur]:
            self._dv[cur][:] = 0.0
            self._d_on[cur] = False
        nxt = 1 - cur
        np.dot(self.stepper.phi(h), z, out=self._xv[nxt])
        self.current = nxt
        return self._xv[nxt]

    def undo(self) -> None:
        """Go back to the state before the last :meth:`step` (its buffer is still there)."""
        self.current = 1 - self.current
