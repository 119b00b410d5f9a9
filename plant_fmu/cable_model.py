"""The numpy front of the plant: the same model as :mod:`plant_fmu.cable_core`, as arrays.

The model is defined once, in :mod:`plant_fmu.cable_core` (plain Python, shipped in the
FMU). Here its matrices and propagator are turned into numpy arrays for the
controller, the in-process backend and the tests; nothing is computed twice. The one
derived form is the numpy step of :class:`CableModel` and :meth:`ZohStepper.step`,

.. math::

    x^+ = \\phi z, \\quad z = [x, u, d_1..d_n, 1], \\quad
    \\phi = [A_d \\; B_d \\; D_d \\; G_d] = \\left(e^{M h}\\right)_{1..2n},

one ``np.matmul`` on the strided view of :func:`ordered_view`, which numpy sums with its own
loop in :func:`cable_core.step_into`'s order: bit-identical to it
(``tests/test_plant_forms.py``), and as fast as ``np.dot``'s BLAS call it replaced.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

try:
    from . import cable_core as core
except ImportError:  # imported flat, from an FMU's resources folder
    import cable_core as core

CableParams = core.CableParams  # re-exported: the one definition
equilibrium_input = core.equilibrium_input  # u = k F - n(n+1)/2 m_c g, floats or arrays

__all__ = [
    "CableParams",
    "state_space",
    "augmented_matrix",
    "expm",
    "ZohStepper",
    "Propagator",
    "ordered_view",
    "equilibrium",
    "equilibrium_input",
    "CableModel",
]


def state_space(p: CableParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time ``x' = A x + B u + G``: :func:`cable_core.state_space` as arrays.

    Returns ``(A, B, G)`` with shapes ``(2n, 2n)``, ``(2n,)`` and ``(2n,)``; ``G`` is
    gravity, ``g`` on every acceleration.
    """
    return tuple(np.array(a, dtype=float) for a in core.state_space(p))


def augmented_matrix(p: CableParams) -> np.ndarray:
    """``M`` with ``z' = M z`` for ``z = [x, u, d_1..d_n, 1]``: :func:`cable_core.augmented_matrix`."""
    return np.array(core.augmented_matrix(p), dtype=float)


def expm(M) -> np.ndarray:
    """Matrix exponential of a square array: :func:`cable_core.expm` (Pade 13, scaling and squaring)."""
    return np.array(core.expm(np.asarray(M, dtype=float).tolist()), dtype=float)


def equilibrium(p: CableParams, F: float) -> tuple[np.ndarray, float]:
    """Rest positions ``y_1..y_n`` (an array) and input ``u``: :func:`cable_core.equilibrium`."""
    y, u = core.equilibrium(p, F)
    return np.array(y), u


def ordered_view(phi: np.ndarray) -> np.ndarray:
    """``phi`` as a read-only strided view, which ``np.matmul`` multiplies in order, never with BLAS.

    The view is every other column of a buffer twice as wide. numpy hands a matrix whose
    columns are not adjacent to its own loop, ``out_i = 0 + phi_i0 z_0 + phi_i1 z_1 + ...``:
    each product rounded, summed in ``j``, no fused multiply-add, the order of
    :func:`cable_core.step_into` (whose first sum is ``phi_i0 z_0`` itself: the two differ
    only in the sign of an exact zero, ``0.0`` where the definition may give ``-0.0``). BLAS,
    whose kernel the CPU picks, is never called (issue 27); one numpy call a step.
    """
    phi = np.asarray(phi, dtype=float)
    rows, cols = phi.shape
    buffer = np.zeros((rows, 2 * cols))
    buffer[:, ::2] = phi
    view = buffer[:, ::2]
    view.flags.writeable = False
    return view


class Propagator(NamedTuple):
    """One step size's ``phi = [Ad Bd Dd Gd]``, as an array and as the step's view."""

    phi: np.ndarray
    """``(2n, 3n + 2)``, C-contiguous."""
    ordered: np.ndarray
    """``phi`` as :func:`ordered_view`: ``np.matmul(ordered, z, out=x)`` is the step."""
    finite: bool
    """False for an absurd ``h`` whose exponential overflowed."""

    def product(self, z: np.ndarray, out: np.ndarray) -> None:
        """``out = phi z`` in :func:`cable_core.step_into`'s order (:func:`ordered_view`)."""
        if self.finite:
            _matmul(self.ordered, z, out=out)
            return
        # inf * 0 is nan: the caller refuses the non-finite state, numpy need not warn
        with np.errstate(over="ignore", invalid="ignore"):
            _matmul(self.ordered, z, out=out)


_matmul = np.matmul  # on an ordered_view: numpy's own loop, in order (not BLAS)


class ZohStepper:
    """Exact zero-order-hold propagator ``x+ = Ad x + Bd u + Dd d + Gd``, cached per step size.

    ``phi(h)`` is the fused ``[Ad Bd Dd Gd]`` of :func:`cable_core.propagator` (the first
    ``2n`` rows of ``expm(M h)``), so one step is one matrix-vector product with
    ``z = [x, u, d, 1]``.

    The cache is bounded, so that a master with changing steps cannot grow it without
    limit. It is keyed by :func:`cable_core.step_key` (the shortest decimal within 5e-12 of ``h``,
    see there why) and by ``h`` itself, so a repeated ``h`` costs one lookup.
    """

    max_cached = 64

    def __init__(self, p: CableParams):
        self.p = p
        self._cache: dict[float, Propagator] = {}

    def propagator(self, h: float) -> Propagator:
        """``phi`` for step ``h`` (:func:`cable_core.propagator`), from the cache when it can."""
        hit = self._cache.get(h)
        if hit is None:
            key = core.step_key(h)
            hit = self._cache.get(key)
            if hit is None:
                n = self.p.n
                phi = np.array(core.propagator(self.p, key), dtype=float).reshape(core.ROWS(n), core.WIDTH(n))
                hit = Propagator(phi, ordered_view(phi), bool(np.isfinite(phi).all()))
            while len(self._cache) >= self.max_cached:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = hit
            self._cache[h] = hit
        return hit

    def phi(self, h: float) -> np.ndarray:
        """``[Ad Bd Dd Gd]`` for step ``h``, shape ``(2n, 3n + 2)``, C-contiguous."""
        return self.propagator(h).phi

    def matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, Dd, Gd)`` for step ``h``: the blocks of ``expm(M h)``."""
        P = self.phi(h)
        m, n = 2 * self.p.n, self.p.n
        return P[:, :m], P[:, m], P[:, m + 1:m + 1 + n], P[:, m + n + 1]

    def step(self, x: np.ndarray, u: float, h: float, d: np.ndarray | None = None) -> np.ndarray:
        """State after holding ``u`` (and forces ``d`` on the masses) for ``h`` seconds from ``x``.

        Bit-identical to :func:`cable_core.step_into` on ``z = [x, u, d, 1]``.
        """
        n = self.p.n
        z = np.concatenate([x, [u], np.zeros(n) if d is None else d, [1.0]])
        P = self.propagator(h)
        out = np.empty(P.phi.shape[0])
        P.product(z, out)
        return out


class CableModel:
    """State of one cable plus its exact step: the in-process backend's plant.

    The state lives in two preallocated buffers ``z = [x, u, d, 1]`` used in turn, so a
    step allocates nothing: it is one product into the other buffer, bit-identical to
    :func:`cable_core.step_into`. ``current`` is the index of the buffer that holds the
    state. A caller may pass ``buffers`` (shape ``(2, 3n + 2)``) of its own, e.g. memory
    it shares.
    """

    def __init__(self, p: CableParams, y0=None, v0=None, buffers: np.ndarray | None = None):
        self.p = p
        self.stepper = ZohStepper(p)
        n = p.n
        m, w = core.ROWS(n), core.WIDTH(n)
        if buffers is None:
            buffers = np.zeros((2, w))
        if buffers.shape != (2, w) or buffers.dtype != np.float64 or not buffers.flags.c_contiguous:
            raise ValueError(f"buffers must be a C-contiguous float64 array of shape (2, {w})")
        self._z = (buffers[0], buffers[1])
        self._xv = (self._z[0][:m], self._z[1][:m])
        self._dv = (self._z[0][m + 1:m + 1 + n], self._z[1][m + 1:m + 1 + n])
        self._d_on = [False, False]
        self._h = self._ordered = None  # the last (finite) step size and its propagator's ordered_view
        for z in self._z:
            z[m + 1:] = 0.0
            z[-1] = 1.0
        self.current = 0
        self._m = m
        if y0 is None:
            y0 = core.equilibrium(p, 6.0)[0]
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
        x = self._xv[nxt]
        if h != self._h:  # another step size than the last
            P = self.stepper.propagator(h)
            if not P.finite:  # an absurd h: a non-finite state, quietly, and nothing kept
                P.product(z, x)
                self.current = nxt
                return x
            self._h, self._ordered = h, P.ordered
        _matmul(self._ordered, z, out=x)  # ordered_view: numpy's loop, in order
        self.current = nxt
        return x

    def undo(self) -> None:
        """Go back to the state before the last :meth:`step` (its buffer is still there)."""
        self.current = 1 - self.current
