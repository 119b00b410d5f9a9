"""Flatness maps against the state-space model (independent form) and the paper's numbers."""
import numpy as np
import pytest

from controller.flatness import FlatnessModel
from plant_fmu.cable_model import CableParams, state_space

CASES = [CableParams(n=n) for n in (1, 2, 3, 5)] + [CableParams(n=4, m_c=0.3, k=2.5, g=9.0)]


def _CA(p, j):
    A, B, G = state_space(p)
    C = np.zeros(2 * p.n)
    C[p.n - 1] = 1.0
    return C @ np.linalg.matrix_power(A, j), A, B, G, C


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_relative_degree_and_input_gain(p):
    A, B, _ = state_space(p)[:3]
    C = np.zeros(2 * p.n)
    C[p.n - 1] = 1.0
    for j in range(2 * p.n - 1):
        assert C @ np.linalg.matrix_power(A, j) @ B == 0.0
    b = C @ np.linalg.matrix_power(A, 2 * p.n - 1) @ B
    flat = FlatnessModel(p)
    assert b == pytest.approx(p.k ** (p.n - 1) / p.m_c ** p.n, rel=1e-12)
    assert flat.b == pytest.approx(b, rel=1e-12)


def test_paper_input_gain_is_1000():
    assert FlatnessModel(CableParams()).b == pytest.approx(1000.0, rel=1e-12)


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_T_rows_equal_C_A_powers_with_gravity(p):
    flat = FlatnessModel(p)
    n = p.n
    rng = np.random.default_rng(1)
    x = rng.normal(size=2 * n)
    for j in range(2 * n):
        CAj, A, B, G, C = _CA(p, j)
        # F^(j) = C A^j x + C A^(j-1) G for j < 2N (no input term below the relative degree)
        grav = C @ np.linalg.matrix_power(A, j - 1) @ G if j > 0 else 0.0
        want = CAj @ x + grav
        got = flat.derivatives(x[:n], x[n:])[j]
        assert got == pytest.approx(want, rel=1e-12, abs=1e-9 * max(1.0, abs(want)))
        if j % 2 == 0:  # even: positions only, through T[j/2]
            np.testing.assert_allclose(CAj[:n], flat.T[j // 2], rtol=1e-12, atol=1e-9)
            np.testing.assert_array_equal(CAj[n:], 0.0)


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_input_output_model_21_against_state_space(p):
    flat = FlatnessModel(p)
    n = p.n
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=2 * n), rng.normal()
    CA2n, A, B, G, C = _CA(p, 2 * n)
    F2n = CA2n @ x + C @ np.linalg.matrix_power(A, 2 * n - 1) @ (G + B * u)
    F = flat.derivatives(x[:n], x[n:])
    assert flat.b * u + flat.delta(F[0::2]) == pytest.approx(F2n, rel=1e-10)
    assert flat.highest_derivative(x[:n], u) == pytest.approx(F2n, rel=1e-10)


def test_paper_coefficients_of_21_and_corrected_23():
    flat = FlatnessModel(CableParams())
    w = 10.0  # k / m_c
    np.testing.assert_allclose(flat.a, [-w ** 3, -6 * w ** 2, -5 * w], rtol=1e-12)
    assert flat.d == pytest.approx(6 * w ** 2 * 9.81, rel=1e-12)
    # (23) corrected: 6 k^2/m^2 multiplies F'' (index 1 of the even derivatives), not F'
    F, F2, F4 = 0.3, -0.7, 2.0
    want = -5 * w * F4 - 6 * w ** 2 * F2 - w ** 3 * F + 6 * w ** 2 * 9.81
    assert flat.delta([F, F2, F4]) == pytest.approx(want, rel=1e-12)


def test_paper_relations_15_to_20():
    flat = FlatnessModel(CableParams())
    np.testing.assert_allclose(flat.T, [[0, 0, 1], [0, 10, -10], [100, -300, 200]], rtol=1e-12)
    np.testing.assert_allclose(flat.gamma, [0.0, 9.81, 0.0], atol=1e-12)


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_roundtrip_state_and_parametrisation(p):
    flat = FlatnessModel(p)
    n = p.n
    rng = np.random.default_rng(3)
    y, v, u = rng.normal(size=n), rng.normal(size=n), rng.normal()
    F = flat.derivatives(y, v)
    y_back, v_back = flat.state(F)
    np.testing.assert_allclose(y_back, y, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(v_back, v, rtol=1e-10, atol=1e-10)
    F_even = np.append(F[0::2], flat.highest_derivative(y, u))
    y_p, u_p = flat.parametrisation(F_even)
    np.testing.assert_allclose(y_p, y, rtol=1e-10, atol=1e-10)
    assert u_p == pytest.approx(u, rel=1e-9, abs=1e-9)


def test_paper_parametrisation_7_to_10():
    flat = FlatnessModel(CableParams())
    m, k, g = 0.1, 1.0, 9.81
    F, F2, F4, F6 = 5.5, 0.3, -2.0, 40.0
    y, u = flat.parametrisation([F, F2, F4, F6])
    np.testing.assert_allclose(y, [
        (m / k) ** 2 * F4 + 3 * m / k * F2 + F - 3 * m / k * g,
        m / k * F2 - m / k * g + F,
        F,
    ], rtol=1e-12)
    assert u == pytest.approx(m ** 3 / k ** 2 * F6 + 5 * m ** 2 / k * F4 + 6 * m * F2 + k * F - 6 * m * g, rel=1e-12)


def test_paper_printed_equilibria_11_to_14():
    y, u = FlatnessModel(CableParams()).equilibrium(6.0)
    np.testing.assert_allclose(y, [3.0570, 5.0190, 6.0], atol=5e-13)
    assert u == pytest.approx(0.1140, abs=5e-13)


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_equilibrium_is_a_rest_point_of_the_plant(p):
    A, B, G = state_space(p)
    y, u = FlatnessModel(p).equilibrium(4.2)
    x = np.concatenate([y, np.zeros(p.n)])
    np.testing.assert_allclose(A @ x + B * u + G, 0.0, atol=1e-9)


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_maps_are_derived_from_the_plants_matrices(p):
    # the chain enters only through state_space: its position block is the model's stiffness
    A = state_space(p)[0]
    flat = FlatnessModel(p)
    np.testing.assert_array_equal(flat.stiffness, A[p.n:, :p.n])
    other = FlatnessModel(CableParams(n=p.n, m_c=2 * p.m_c, k=p.k, g=p.g))
    np.testing.assert_allclose(other.stiffness, flat.stiffness / 2, rtol=1e-15)  # k/m_c halved


@pytest.mark.parametrize("p", CASES, ids=lambda p: f"N{p.n}")
def test_state_weights_compose_a_combination_with_the_maps(p):
    flat = FlatnessModel(p)
    rng = np.random.default_rng(4)
    on_F, y, v = rng.normal(size=2 * p.n), rng.normal(size=p.n), rng.normal(size=p.n)
    on_y, on_v, const = flat.state_weights(on_F)
    want = on_F @ flat.derivatives(y, v)
    assert on_y @ y + on_v @ v + const == pytest.approx(want, rel=1e-12, abs=1e-9 * np.abs(on_F).sum())
    with pytest.raises(ValueError, match=rf"on_F: expected shape \({2 * p.n},\)"):
        flat.state_weights(on_F[:-1])


def test_rejects_damped_model_and_bad_shapes():
    with pytest.raises(ValueError, match="c must be 0"):
        FlatnessModel(CableParams(c=0.1))
    with pytest.raises(ValueError, match="m_c"):
        FlatnessModel(CableParams(m_c=-1.0))
    flat = FlatnessModel(CableParams())
    with pytest.raises(ValueError, match=r"y: expected shape \(3,\)"):
        flat.derivatives([1.0, 2.0], [0.0, 0.0, 0.0])
