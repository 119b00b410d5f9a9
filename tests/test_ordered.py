"""The controller's arithmetic is the same on every CPU: fixed-order products, no BLAS (issue 27).

OpenBLAS picks its kernels by processor, so ``@``, ``np.dot`` and ``np.linalg`` can round
differently on an AMD EPYC than on a Xeon, and the chattering laws turn one ulp into
millimetres (``tests/test_golden.py``). The controller computes whatever enters its trajectory
with :mod:`controller.ordered` instead. These tests pin down that module's order of operations
and check that no BLAS-backed call is left on the path of the golden variants.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from controller.ordered import inv, lane_dot, matmul, norm, solve

CONTROLLER = Path(__file__).resolve().parents[1] / "controller"
# the robust variant (robust = true) is not CPU-independent: its joint EKF multiplies its
# covariance with `@` at every step (README, "Bit for bit on every CPU"), and the band model's
# onset test (onset.py) uses numpy's FFT, BLAS and LAPACK likewise
ROBUST_ONLY = {"robust.py", "joint.py", "transition.py", "onset.py"}
# numpy calls that go through BLAS or LAPACK, whose rounding depends on the CPU's kernel
BLAS_CALLS = {"dot", "vdot", "inner", "outer", "matmul", "tensordot", "einsum", "convolve", "correlate", "poly",
              "solve", "inv", "lstsq", "pinv", "det", "eig", "eigh", "eigvals", "cholesky", "qr", "svd", "norm",
              "multi_dot", "matrix_power", "kron"}
# numpy names that BLAS_CALLS share with controller.ordered's own functions
ORDERED = {"matmul", "solve", "inv", "norm"}
# the one LAPACK call left: its roots only decide whether the gains are Hurwitz, no value flows on
ALLOWED = {("smc.py", "roots")}
# a product numpy does with its own loop, in order, not with BLAS (a strided view): said on its line
NOT_BLAS = "# not BLAS:"


def _blas_uses(path: Path) -> list[str]:
    """``file:line what`` for every ``@`` and every BLAS-backed numpy call in ``path``."""
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text, str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
            if NOT_BLAS not in lines[node.lineno - 1]:
                found.append(f"{path.name}:{node.lineno} @")
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            attribute = isinstance(f, ast.Attribute)
            if name in BLAS_CALLS and (attribute or name not in ORDERED) and (path.name, name) not in ALLOWED:
                found.append(f"{path.name}:{node.lineno} {name}()")
            if name == "roots" and (path.name, name) not in ALLOWED:
                found.append(f"{path.name}:{node.lineno} roots()")
    return found


def test_no_blas_on_the_path_of_the_cpu_independent_runs():
    modules = sorted(p for p in CONTROLLER.glob("*.py") if p.name not in ROBUST_ONLY | {"ordered.py"})
    assert len(modules) >= 10
    uses = [u for p in modules for u in _blas_uses(p)]
    assert not uses, "BLAS-backed products round by the CPU's kernel; use controller.ordered: " + ", ".join(uses)


def test_the_check_finds_what_it_looks_for(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy as np\nx = a @ b\ny = np.dot(a, b)\nz = np.linalg.solve(a, b)\nw = matmul(a, b)\n"
                   "v = S @ w  # not BLAS: a strided view\n")
    assert _blas_uses(bad) == ["bad.py:2 @", "bad.py:3 dot()", "bad.py:4 solve()"]


def test_matmul_sums_in_k_in_order_with_one_rounding_per_product():
    rng = np.random.default_rng(1)
    A, B, x = rng.standard_normal((5, 7)) * 1e3, rng.standard_normal((7, 4)), rng.standard_normal(7)
    C = matmul(A, B)
    for i in range(5):
        for j in range(4):
            acc = A[i, 0] * B[0, j]
            for k in range(1, 7):
                acc += A[i, k] * B[k, j]
            assert C[i, j] == acc
    np.testing.assert_allclose(C, A @ B, rtol=1e-13, atol=1e-10)
    assert matmul(A, x).shape == (5,) and matmul(x, B).shape == (4,)
    assert matmul(x, x) == sum((x[k] * x[k] for k in range(1, 7)), x[0] * x[0])
    with pytest.raises(ValueError, match="shapes"):
        matmul(A, A)


def test_lane_dot_is_the_written_order():
    rng = np.random.default_rng(2)
    for n in (1, 3, 4, 6, 7, 9, 12):
        rows, x = rng.standard_normal((50, n)) * 1e4, rng.standard_normal(n) * 1e3
        got = lane_dot(rows, x)
        for r, g in zip(rows, got):
            p = [r[j] * x[j] for j in range(n)]
            full = n - n % 4
            want = None
            if full:
                lanes = p[:4]
                for b in range(4, full, 4):
                    lanes = [lanes[i] + p[b + i] for i in range(4)]
                want = (lanes[0] + lanes[2]) + (lanes[1] + lanes[3])
            tail = None
            for j in range(full, n):
                tail = p[j] if tail is None else tail + p[j]
            want = tail if want is None else want if tail is None else want + tail
            assert g == want
        np.testing.assert_allclose(got, rows @ x, rtol=1e-12, atol=1e-6)


def test_the_observer_product_is_numpy_own_loop_in_order():
    """The observer's per-step product (a strided view) sums ``0 + S_i0 w_0 + S_i1 w_1 + ...``, BLAS or not."""
    from controller import ControllerConfig, FlatnessController, paper_schedule
    from plant_fmu.cable_model import CableParams

    h, p = 1e-3, CableParams()
    ctl = FlatnessController(ControllerConfig(estimator="observer"), p, h, paper_schedule().grid(0.0, h, 10, 6))
    pipe = ctl._pipeline
    for S in (pipe._S, pipe._S_first):
        assert not S.flags.c_contiguous and not S.flags.f_contiguous
        w = np.random.default_rng(4).standard_normal(S.shape[1]) * 10.0
        want = [sum((S[i, k] * w[k] for k in range(S.shape[1])), 0.0) for i in range(S.shape[0])]
        assert (S @ w).tolist() == want
        np.testing.assert_allclose(S @ w, np.ascontiguousarray(S) @ w, rtol=1e-12, atol=1e-9)


def test_solve_and_inv_agree_with_lapack_and_refuse_a_singular_matrix():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 6)) + 6 * np.eye(6)
    B = rng.standard_normal((6, 2))
    np.testing.assert_allclose(solve(A, B), np.linalg.solve(A, B), rtol=1e-12)
    np.testing.assert_allclose(solve(A, B[:, 0]), np.linalg.solve(A, B[:, 0]), rtol=1e-12)
    np.testing.assert_allclose(matmul(inv(A), A), np.eye(6), atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        solve(np.ones((3, 3)), np.eye(3))
    assert norm([[3.0, 4.0]]) == 5.0 == math.hypot(3.0, 4.0)
