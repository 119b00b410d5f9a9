"""Linear algebra in one fixed order of operations: the same bits on every CPU (issue 27).

numpy hands ``@``, ``np.dot``, ``np.linalg.solve`` and ``inv`` to OpenBLAS, which picks its
kernels by processor (``DYNAMIC_ARCH``): with or without fused multiply-add, with other
blockings and summation orders. A product can then round differently on an AMD EPYC than on a
Xeon, and the chattering laws turn one ulp into millimetres. The controller therefore computes
whatever enters its trajectory with the functions here, which use only element-wise numpy
operations (one correctly rounded IEEE operation per element, whatever the SIMD width) and
plain Python floats, in an order written out below:

- :func:`matmul`: ``(A B)_ij = (...((A_i0 B_0j + A_i1 B_1j) + A_i2 B_2j) + ...)``, each product
  rounded, then summed in ``k``; a vector on either side is a one-row or one-column matrix;
- :func:`solve` and :func:`inv`: Gaussian elimination with partial pivoting,
  :func:`plant_fmu.cable_core.solve`, the plant's own (row operations in plain floats);
- :func:`ordered_view`: a matrix as the strided view that ``np.matmul`` multiplies with numpy's
  own loop, in that same order (:func:`plant_fmu.cable_model.ordered_view`, the plant's step):
  the per-step ``M w`` in one numpy call. A matrix times a *vector* only: numpy 2.4 hands the
  view times a matrix to OpenBLAS's (threaded) ``gemm`` all the same (bit for bit the product of
  the contiguous matrix; found in commit dfbe276), so matrix products go through :func:`matmul`.

The results agree with numpy's to rounding (``tests/test_ordered.py``); what they add is that
they are the same on every processor. ``benchmarks/cpu_independence.md`` says how to check a
run against OpenBLAS's kernels one by one.
"""
from __future__ import annotations

import math

import numpy as np

from plant_fmu.cable_core import solve as _solve_rows
from plant_fmu.cable_model import ordered_view

__all__ = ["matmul", "lane_dot", "solve", "inv", "norm", "ordered_view"]


def matmul(A, B) -> np.ndarray:
    """``A @ B`` summed in ``k`` in order, with no fused multiply-add: CPU-independent.

    ``A`` is ``(m, k)`` or ``(k,)``, ``B`` is ``(k, n)`` or ``(k,)``; the result has the shape
    ``A @ B`` has (a float for two vectors).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    a = A[None, :] if A.ndim == 1 else A
    b = B[:, None] if B.ndim == 1 else B
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[0]:
        raise ValueError(f"matmul: shapes {A.shape} and {B.shape} do not match")
    if a.shape[1] == 0:
        out = np.zeros((a.shape[0], b.shape[1]))
    else:
        out = a[:, :1] * b[:1, :]
        for k in range(1, a.shape[1]):
            out += a[:, k:k + 1] * b[k:k + 1, :]
    if A.ndim == 1 and B.ndim == 1:
        return float(out[0, 0])
    if A.ndim == 1:
        return out[0]
    if B.ndim == 1:
        return out[:, 0]
    return out


def lane_dot(rows: np.ndarray, x: np.ndarray) -> np.ndarray:
    r"""``rows @ x`` for many rows, in the order of a 4-wide SIMD dot product, without fused multiply-add.

    With ``p_j = rows[:, j] x_j`` (each rounded), four lanes ``L_i = p_i + p_(i+4) + ...`` over
    the whole blocks of four, combined as ``(L_0 + L_2) + (L_1 + L_3)``, then the remaining
    ``len(x) mod 4`` products added in order (summed among themselves first):

    .. math::

        \Big((L_0 + L_2) + (L_1 + L_3)\Big) + \big(p_{4b} + p_{4b+1} + \dots\big).

    That is the summation order of the BLAS kernel the golden trajectories were recorded with
    (it keeps them bit for bit, ``tests/test_golden.py``), written out so that no CPU chooses it.
    """
    rows = np.asarray(rows, dtype=float)
    x = np.asarray(x, dtype=float).tolist()
    n = len(x)
    full = n - n % 4
    total = None
    if full:
        lanes = [rows[:, i] * x[i] for i in range(4)]
        for b in range(4, full, 4):
            for i in range(4):
                lanes[i] += rows[:, b + i] * x[b + i]
        total = (lanes[0] + lanes[2]) + (lanes[1] + lanes[3])
    tail = None
    for j in range(full, n):
        tail = rows[:, j] * x[j] if tail is None else tail + rows[:, j] * x[j]
    if total is None:
        return tail if tail is not None else np.zeros(len(rows))
    return total if tail is None else total + tail


def solve(A, B) -> np.ndarray:
    """``A^-1 B`` by LU with partial pivoting in plain floats; ``LinAlgError`` if ``A`` is singular.

    :func:`plant_fmu.cable_core.solve`, the plant's own: row operations ``a - f b``, one rounding
    per operation, whatever the CPU.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    vec = B.ndim == 1
    if A.ndim != 2 or A.shape[0] != A.shape[1] or len(B) != len(A):
        raise ValueError(f"solve: shapes {A.shape} and {B.shape} do not match")
    rows = _solve_rows(A.tolist(), (B[:, None] if vec else B).tolist())
    if rows is None or not all(math.isfinite(x) for row in rows for x in row):
        raise np.linalg.LinAlgError("solve: the matrix is singular")
    out = np.array(rows, dtype=float).reshape(len(rows), -1)
    return out[:, 0] if vec else out


def inv(A) -> np.ndarray:
    """``A^-1`` by :func:`solve`."""
    A = np.asarray(A, dtype=float)
    return solve(A, np.eye(A.shape[0]))


def norm(A) -> float:
    """The Frobenius norm, summed exactly (``math.fsum``): ``np.linalg.norm`` goes through BLAS's dot."""
    return math.sqrt(math.fsum(x * x for x in np.asarray(A, dtype=float).ravel().tolist()))
