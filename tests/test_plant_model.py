"""The pure plant numerics against independent closed forms (no FMI)."""
import numpy as np
import pytest
import scipy.linalg

from plant_fmu.cable_model import CableModel, CableParams, ZohStepper, augmented_matrix, equilibrium, expm, \
    state_space
from closed_form import modal_solution


def test_expm_matches_scipy_on_random_and_model_matrices():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 5.0, 60.0):
        M = rng.normal(size=(8, 8)) * scale
        ref = scipy.linalg.expm(M)
        assert np.max(np.abs(expm(M) - ref)) <= 1e-13 * max(1.0, np.max(np.abs(ref)))
    for h in (1e-4, 1e-3, 1e-2, 0.37):
        M = augmented_matrix(CableParams(c=0.3)) * h
        assert np.max(np.abs(expm(M) - scipy.linalg.expm(M))) < 1e-14
    for h in (1e-3, 0.37):
        M = augmented_matrix(CableParams(n=10, c=0.1)) * h
        ref = scipy.linalg.expm(M)
        assert np.max(np.abs(expm(M) - ref)) <= 1e-13 * np.max(np.abs(ref))


@pytest.mark.parametrize("n", [1, 3, 5])
def test_zoh_step_matches_modal_closed_form_for_changing_inputs_and_steps(n):
    p = CableParams(n=n)
    rng = np.random.default_rng(n)
    steps = rng.choice([1e-4, 1e-3, 2.5e-3, 1e-2, 0.05], size=2000)
    inputs = rng.uniform(-2.0, 2.0, size=2000)
    y0 = equilibrium(p, 6.0)[0] + rng.normal(scale=0.05, size=n)
    model = CableModel(p, y0, np.zeros(n))
    got = [model.positions.copy()]
    for u, h in zip(inputs, steps):
        model.step(float(u), float(h))
        got.append(model.positions.copy())
    ref = modal_solution(p, y0, np.zeros(n), zip(inputs, steps))
    rel = np.max(np.abs(np.array(got) - ref)) / np.max(np.abs(ref))
    assert rel < 1e-12, rel


def test_damped_step_matches_scipy_expm_of_the_written_out_ode():
    # the damped chain written out element by element, integrated by scipy's expm
    p = CableParams(n=3, c=0.2)
    m, k, c, g = p.m_c, p.k, p.c, p.g
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    A[3] = [-2 * k / m, k / m, 0, -c / m, c / m, 0]
    A[4] = [k / m, -2 * k / m, k / m, c / m, -2 * c / m, c / m]
    A[5] = [0, k / m, -k / m, 0, c / m, -c / m]
    M = np.zeros((8, 8))
    M[:6, :6] = A
    M[3, 6] = 1 / m
    M[3:6, 7] = g
    x = np.array([3.0, 5.0, 6.1, 0.1, 0.0, -0.2])
    stepper = ZohStepper(p)
    ref = x.copy()
    for u, h in [(0.5, 1e-3), (-1.0, 3e-2), (0.2, 0.5)] * 50:
        x = stepper.step(x, u, h)
        ref = (scipy.linalg.expm(M * h) @ np.r_[ref, u, 1.0])[:6]
    assert np.max(np.abs(x - ref)) < 1e-11 * np.max(np.abs(ref))


def test_disturbance_force_acts_like_input_on_the_first_mass():
    p = CableParams()
    s = ZohStepper(p)
    x = np.r_[equilibrium(p, 6.0)[0], 0, 0, 0]
    a = s.step(x, 0.3, 1e-2)
    b = s.step(x, 0.0, 1e-2, np.array([0.3, 0.0, 0.0]))
    assert np.allclose(a, b, rtol=0, atol=1e-15)
    # and a force on the last mass moves it first
    c = s.step(x, 0.0, 1e-2, np.array([0.0, 0.0, 0.3]))
    base = s.step(x, 0.0, 1e-2)
    assert abs(c[2] - base[2]) > abs(c[0] - base[0])


@pytest.mark.parametrize("n", [3, 5])
def test_static_equilibrium_is_conserved(n):
    p = CableParams(n=n)
    y, u = equilibrium(p, 6.0)
    gaps = np.diff(y)
    assert np.allclose(gaps, [(n - i) * p.m_c * p.g / p.k for i in range(1, n)], rtol=0, atol=1e-15)
    model = CableModel(p, y)
    for _ in range(1000):
        model.step(u, 1e-3)
    assert np.max(np.abs(model.positions - y)) < 1e-12
    assert np.max(np.abs(model.velocities)) < 1e-11  # rounding of O(6 m) terms per step


def test_paper_equilibrium_values():
    y, u = equilibrium(CableParams(), 6.0)
    assert np.allclose(y, [3.057, 5.019, 6.0], atol=5e-13)
    assert u == pytest.approx(0.114, abs=1e-12)


def test_state_space_has_relative_degree_2n():
    p = CableParams(n=4)
    A, B, _ = state_space(p)
    C = np.zeros(8)
    C[3] = 1
    markov = [C @ np.linalg.matrix_power(A, j) @ B for j in range(8)]
    assert np.allclose(markov[:7], 0, atol=1e-12)
    assert markov[7] == pytest.approx(p.k ** 3 / p.m_c ** 4)


def test_step_cache_is_bounded():
    s = ZohStepper(CableParams())
    for i in range(200):
        s.matrices(1e-3 * (1 + i))
    assert len(s._cache) <= ZohStepper.max_cached


@pytest.mark.parametrize("kw, word", [({"m_c": 0.0}, "m_c"), ({"k": -1.0}, "k"), ({"c": -0.1}, "c"),
                                      ({"g": float("nan")}, "g"), ({"n": 0}, "n")])
def test_invalid_parameters_are_named(kw, word):
    problems = CableParams(**kw).problems()
    assert len(problems) == 1 and problems[0].startswith(word)
