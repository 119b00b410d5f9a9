"""Differential flatness of the N-mass cable: flat-output derivatives, parametrisation, equilibria.

For the undamped chain of the paper, eqs. (4)-(6) generalised to ``N`` masses,

.. math::

    \\ddot y = \\frac{k}{m_c} L y + g \\mathbf 1 + \\frac{1}{m_c} u \\, e_1 ,

with ``L`` the chain's stiffness pattern (``-2`` on the diagonal, ``-1`` for the last mass,
``1`` off the diagonal), the flat output is the last position, ``F = y_N``. Because the
input reaches ``y_N`` only through ``2N`` integrations, for ``j = 0 .. N-1``

.. math::

    F^{(2j)} = T_j \\cdot y + \\gamma_j, \\qquad F^{(2j+1)} = T_j \\cdot v,
    \\qquad T_j = e_N^\\top \\left(\\tfrac{k}{m_c} L\\right)^j,
    \\quad \\gamma_j = g\\, e_N^\\top \\left(\\tfrac{k}{m_c} L\\right)^{j-1} \\mathbf 1
    \\ (\\gamma_0 = 0),

which are eqs. (15)-(20) for ``N = 3``: even derivatives from positions, odd ones from
velocities, through the same matrix ``T``. One more pair of derivatives brings in the input,

.. math::

    F^{(2N)} = b\\, u + \\sum_{j=0}^{N-1} a_j F^{(2j)} + d, \\qquad b = \\frac{k^{N-1}}{m_c^N},

eq. (21); for ``N = 3``, ``a = (-(k/m_c)^3, -6 (k/m_c)^2, -5 k/m_c)``, ``d = 6 (k/m_c)^2 g``.

Nothing here restates the plant: :class:`FlatnessModel` derives ``T``, ``gamma``, ``a``
and ``d`` from the matrices of :func:`plant_fmu.cable_model.state_space`, the one
definition of the cable.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from plant_fmu.cable_model import CableParams, equilibrium, state_space

from .ordered import inv, matmul

__all__ = ["FlatnessModel"]


def _check_params(p: CableParams) -> None:
    problems = p.problems()
    if p.c != 0:
        problems.append(
            f"c must be 0 for the flatness maps (15)-(21) (undamped cable), got {p.c!r}"
        )
    if problems:
        raise ValueError("model: " + "; ".join(problems))


@dataclass(frozen=True)
class FlatnessModel:
    """Flatness maps of the undamped N-mass cable, derived once from ``state_space(params)``.

    As python-control's ``LinearFlatSystem`` does, the maps come from the system's
    matrices: with ``x' = A x + B u + G`` and ``H_0 = C`` (the row picking ``y_N``), the
    flat output's derivatives below the relative degree are ``F^(i) = H_i x + H_(i-1) G + ...``
    with ``H_(i+1) = H_i A``. The even rows ``H_(2j) = [T_j, 0]`` read positions, the odd
    rows ``H_(2j+1) = [0, T_j]`` velocities.

    Attributes
    ----------
    params : CableParams
        The model the maps are built from (``c`` must be 0).
    T : ndarray, shape (N, N)
        Row ``j`` maps positions to ``F^(2j)`` and velocities to ``F^(2j+1)``.
    gamma : ndarray, shape (N,)
        Gravity constants of the even derivatives, ``F^(2j) = T[j] . y + gamma[j]``.
    b : float
        Input gain of eq. (21), ``k^(N-1) / m_c^N``.
    a : ndarray, shape (N,)
        Coefficients of ``F^(2j)`` in eq. (21).
    d : float
        Gravity constant of eq. (21).
    stiffness : ndarray, shape (N, N)
        The position block of ``A``, ``(k/m_c) L`` (``L`` the chain pattern of eqs. (4)-(6)).
    """

    params: CableParams
    T: np.ndarray = field(init=False, repr=False, compare=False)
    gamma: np.ndarray = field(init=False, repr=False, compare=False)
    b: float = field(init=False)
    a: np.ndarray = field(init=False, repr=False, compare=False)
    d: float = field(init=False)
    stiffness: np.ndarray = field(init=False, repr=False, compare=False)
    _r: np.ndarray = field(init=False, repr=False, compare=False)  # e_N^T (kL/m)^N
    _gN: float = field(init=False, repr=False, compare=False)  # gravity constant of F^(2N)
    _Tinv: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        p = self.params
        _check_params(p)
        n = p.n
        A, _, G = state_space(p)
        # H_i for i = 0..2N: F^(i) = H_i x + gravity terms (+ b u from i = 2N on)
        H = [np.eye(2 * n)[n - 1]]
        for _ in range(2 * n):
            H.append(matmul(H[-1], A))
        T = np.array([H[2 * j][:n] for j in range(n)])
        r = H[2 * n][:n]
        # gravity reaches F^(2j) through H_(2j-1) G = g T_(j-1) . 1: the same g on every mass,
        # factored out so that a row of T summing to zero gives exactly zero
        g = float(G[-1])
        ones = np.ones(n)
        gamma = np.array([0.0] + [g * matmul(T[j - 1], ones) for j in range(1, n + 1)])
        # eq. (21): F^(2N) = r . y + gamma_N + b u with y from the even derivatives
        Tinv = inv(T)
        a = matmul(r, Tinv)
        d = gamma[n] - matmul(a, gamma[:n])
        stiffness = np.array(A[n:, :n])
        set_ = object.__setattr__
        set_(self, "T", T)
        set_(self, "gamma", gamma[:n])
        # b = H_(2N-1) B in the closed form of eq. (21), k^(N-1)/m_c^N, as the paper prints it
        set_(self, "b", float(p.k ** (n - 1) / p.m_c ** n))
        set_(self, "a", a)
        set_(self, "d", float(d))
        set_(self, "stiffness", stiffness)
        set_(self, "_r", r)
        set_(self, "_gN", float(gamma[n]))
        set_(self, "_Tinv", Tinv)
        for arr in (T, gamma, a, r, Tinv, stiffness):
            arr.setflags(write=False)

    @property
    def n(self) -> int:
        """Number of masses ``N``."""
        return self.params.n

    def _vec(self, name: str, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"{name}: expected shape ({self.n},), got {x.shape}")
        return x

    def derivatives(self, y, v) -> np.ndarray:
        """Flat-output derivatives ``F, F', ..., F^(2N-1)`` from positions and velocities.

        .. math::

            F^{(2j)} = T_j \\cdot y + \\gamma_j, \\qquad F^{(2j+1)} = T_j \\cdot v,

        eqs. (15)-(20) for ``N = 3``.

        Parameters
        ----------
        y, v : array_like, shape (N,)
            Positions ``y_1..y_N`` and velocities ``v_1..v_N``.

        Returns
        -------
        ndarray, shape (2N,)
        """
        y = self._vec("y", y)
        v = self._vec("v", v)
        out = np.empty(2 * self.n)
        out[0::2] = matmul(self.T, y) + self.gamma
        out[1::2] = matmul(self.T, v)
        return out

    def state(self, F) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities from ``F, F', ..., F^(2N-1)``: the inverse of :meth:`derivatives`.

        .. math::

            y = T^{-1} (F^{\\text{even}} - \\gamma), \\qquad v = T^{-1} F^{\\text{odd}}.
        """
        F = np.asarray(F, dtype=float)
        if F.shape != (2 * self.n,):
            raise ValueError(f"F: expected shape ({2 * self.n},), got {F.shape}")
        return matmul(self._Tinv, F[0::2] - self.gamma), matmul(self._Tinv, F[1::2])

    def parametrisation(self, F_even) -> tuple[np.ndarray, float]:
        """Positions and input from ``F, F'', ..., F^(2N)``, eqs. (7)-(10).

        .. math::

            y = T^{-1} (F^{\\text{even}}_{0..N-1} - \\gamma), \\qquad
            u = \\frac{1}{b}\\Big(F^{(2N)} - \\sum_j a_j F^{(2j)} - d\\Big).

        For ``N = 3`` this is ``y_2 = (m_c/k) F'' - (m_c/k) g + F``,
        ``y_1 = (m_c/k)^2 F^(4) + 3 (m_c/k) F'' + F - 3 (m_c/k) g`` and
        ``u = (m_c^3/k^2) F^(6) + 5 (m_c^2/k) F^(4) + 6 m_c F'' + k F - 6 m_c g``.

        Parameters
        ----------
        F_even : array_like, shape (N+1,) or (M, N+1)
            ``F, F'', ..., F^(2N)``, one row per sample.

        Returns
        -------
        y : ndarray, shape (N,) or (M, N)
        u : float or ndarray, shape (M,)
        """
        n = self.n
        F_even = np.asarray(F_even, dtype=float)
        if F_even.shape[-1:] != (n + 1,) or F_even.ndim > 2:
            raise ValueError(f"F_even: expected shape ({n + 1},) or (M, {n + 1}), got {F_even.shape}")
        y = matmul(F_even[..., :n] - self.gamma, self._Tinv.T)
        u = (F_even[..., n] - matmul(F_even[..., :n], self.a) - self.d) / self.b
        return y, (float(u) if np.ndim(u) == 0 else u)

    def equilibrium(self, F_bar: float) -> tuple[np.ndarray, float]:
        """Rest positions and input holding ``F = F_bar``, eqs. (11)-(14): the model's own.

        :func:`plant_fmu.cable_model.equilibrium` at :attr:`params` (the one formula), the
        rest point of the maps too: ``y = T^{-1}(F_bar e_1 - gamma)``, ``u = (-a_0 F_bar - d)/b``,
        i.e. ``y_2 = F - (m_c/k) g``, ``y_1 = F - 3 (m_c/k) g``, ``u = k F - 6 m_c g`` for ``N = 3``.
        """
        return equilibrium(self.params, F_bar)

    def delta(self, F_even) -> float | np.ndarray:
        """The lumped term ``delta`` of eqs. (22)-(23) without ``eta``, ``F^(2N) = b u + delta``.

        .. math::

            \\delta = \\sum_{j=0}^{N-1} a_j F^{(2j)} + d
            = -5 \\frac{k}{m_c} F^{(4)} - 6 \\frac{k^2}{m_c^2} \\ddot F
              - \\frac{k^3}{m_c^3} F + 6 \\frac{k^2}{m_c^2} g \\quad (N = 3),

        in the corrected form: ``6 k^2/m_c^2`` multiplies ``F''``, not ``F'`` as printed.

        Parameters
        ----------
        F_even : array_like, shape (N,) or (M, N)
            ``F, F'', ..., F^(2N-2)``.
        """
        F_even = np.asarray(F_even, dtype=float)
        if F_even.shape[-1:] != (self.n,) or F_even.ndim > 2:
            raise ValueError(f"F_even: expected shape ({self.n},) or (M, {self.n}), got {F_even.shape}")
        out = matmul(F_even, self.a) + self.d
        return float(out) if np.ndim(out) == 0 else out

    def state_weights(self, on_F) -> tuple[np.ndarray, np.ndarray, float]:
        """A combination of ``F, ..., F^(2N-1)`` written on positions and velocities.

        .. math::

            \\sum_i w_i F^{(i)} = w^{\\text{even}} T \\cdot y + w^{\\text{odd}} T \\cdot v
                + w^{\\text{even}} \\cdot \\gamma ,

        eqs. (15)-(20) substituted into the combination ``w = on_F``.

        Returns
        -------
        on_y, on_v : ndarray, shape (N,)
        constant : float
        """
        on_F = np.asarray(on_F, dtype=float)
        if on_F.shape != (2 * self.n,):
            raise ValueError(f"on_F: expected shape ({2 * self.n},), got {on_F.shape}")
        return matmul(on_F[0::2], self.T), matmul(on_F[1::2], self.T), matmul(on_F[0::2], self.gamma)

    def highest_derivative(self, y, u: float) -> float:
        """``F^(2N)`` from positions and input, eq. (21) in state form."""
        y = self._vec("y", y)
        return float(matmul(self._r, y) + self._gN + self.b * u)

