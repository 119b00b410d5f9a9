"""The adaptive variant (online k/m_c and 1/m_c, exponential reaching) over the mismatch box."""
import numpy as np
import pytest

from controller import ControllerConfig, FlatnessController, paper_schedule
from controller.adaptive import AdaptiveFlatness, ChainParameterEstimator
from controller.flatness import FlatnessModel
from controller.smc import EquivalentControlLaw
from plant_fmu.cable_model import CableParams, ZohStepper

H = 1e-3
Y0 = np.array([2.95, 4.95, 6.05])  # section 4, at rest, u(0) = 0
NOMINAL = CableParams()
VARIANT = ControllerConfig(law="equivalent", adaptive=True, omega=7.0, p=7.0, reach_rate=10.0)
PAPER = ControllerConfig()

# bounds the variant meets on every corner below (measured worst: 4.1e-3 m, 8e-5 m, 0.012 N)
MAX_E, FINAL_E, TV = 5e-3, 2e-4, 0.02


def simulate(config, plant, model=NOMINAL, h=H, t_end=10.0):
    """Sampled closed loop on the exact ZOH plant; returns t, e = F* - F, u and the controller."""
    steps = int(round(t_end / h))
    ref = paper_schedule().grid(0.0, h, steps, 6)
    ctl = FlatnessController(config, model, h, ref)
    m = ZohStepper(plant).matrices(h)
    Ad, Bd, Gd = m[0], m[1], m[-1]
    x = np.concatenate([Y0, np.zeros(3)])
    ctl.reset(x[:3].copy(), 0.0)
    F, u = np.empty(steps + 1), np.empty(steps + 1)
    for k in range(steps + 1):
        F[k] = x[2]
        u[k], _ = ctl.step(k, x[:3].copy())
        x = Ad @ x + Bd * u[k] + Gd
    return h * np.arange(steps + 1), ref[:, 0] - F, u, ctl


def figures(t, e, u):
    w = (t >= 8.5) & (t <= 10.0)
    return np.abs(e[t >= 2.0]).max(), abs(e[-1]), np.abs(np.diff(u[w])).sum()


CORNERS = [(1.0, 1.0), (0.7, 1.0), (1.3, 1.0), (1.0, 0.7), (1.0, 1.3), (1.3, 0.7), (0.7, 1.3)]


@pytest.mark.parametrize("r_m, r_k", CORNERS)
def test_variant_tracks_across_the_mismatch_box_where_the_paper_law_fails(r_m, r_k):
    plant = CableParams(m_c=0.1 * r_m, k=1.0 * r_k)
    t, e, u, ctl = simulate(VARIANT, plant)
    max_e, e_end, tv = figures(t, e, u)
    assert max_e <= MAX_E and e_end <= FINAL_E and tv <= TV, (max_e, e_end, tv)
    # the parameters are identified exactly (noise-free): w = k/m_c and m_c
    info = ctl.info()
    assert info["k_over_m_c_estimate"] == pytest.approx(plant.k / plant.m_c, rel=1e-4)
    assert info["m_c_estimate"] == pytest.approx(plant.m_c, rel=1e-3)
    # the paper's law (28) with the same model: tenths of a metre off, or a relay
    p_max_e, p_e_end, p_tv = figures(*simulate(PAPER, plant)[:3])
    assert p_tv > 1000.0  # measured 5.4e3 .. 7.4e3
    if (r_m, r_k) != (1.0, 1.0):
        assert p_max_e > 100 * MAX_E and p_e_end > 1000 * FINAL_E  # measured >= 0.68 m and >= 0.45 m


def test_variant_is_still_good_nominally_and_paper_defaults_are_unchanged():
    t, e, u, ctl = simulate(VARIANT, NOMINAL)
    max_e, e_end, tv = figures(t, e, u)
    assert max_e < 1.5e-3 and e_end < 1e-6 and tv < 5e-3  # measured 9.4e-4, 7e-8, 1.7e-3
    # law (28) with the paper's settings: the figures of tests/test_controller.py
    p = figures(*simulate(PAPER, NOMINAL)[:3])
    assert 2.5e-3 < p[0] < 4.5e-3 and p[2] > 5000.0


def test_estimation_alone_removes_the_steady_error_with_the_paper_gains():
    # adaptive maps with omega = p = 5 and no reaching term: the steady error goes, a slow
    # transient from the reaching phase stays (docs/robustness.md)
    cfg = ControllerConfig(law="equivalent", adaptive=True)
    t, e, u, _ = simulate(cfg, CableParams(m_c=0.13, k=0.7))
    max_e, e_end, tv = figures(t, e, u)
    assert e_end < 1e-4 and tv < 0.01  # measured 9.6e-6, 7.5e-3
    assert 0.02 < max_e < 0.2  # measured 0.079
    t, e, u, _ = simulate(ControllerConfig(law="equivalent"), CableParams(m_c=0.13, k=0.7))
    assert figures(t, e, u)[1] > 1.0  # the plain variant on the nominal maps: 39 m


# -- the parameter estimator ------------------------------------------------------------

def _drive(plant, inputs, model=NOMINAL, h=H, noise=0.0, seed=0, **kw):
    """Feed the estimator the exact sampled response of ``plant`` to ``inputs`` from rest."""
    y0, u0 = FlatnessModel(plant).equilibrium(6.0)
    m = ZohStepper(plant).matrices(h)
    Ad, Bd, Gd = m[0], m[1], m[-1]
    x = np.concatenate([y0, np.zeros(plant.n)])
    est = ChainParameterEstimator(model, h, **kw)
    est.reset(x[: plant.n], u0)
    rng = np.random.default_rng(seed)
    u_prev = u0
    for u in inputs:
        y = x[: plant.n] + noise * rng.standard_normal(plant.n)
        est.update(y.tolist(), u_prev)
        x = Ad @ x + Bd * (u0 + u) + Gd
        u_prev = u0 + u
    return est


@pytest.mark.parametrize("m_c, k", [(0.07, 1.0), (0.13, 0.7), (0.1, 1.3)])
def test_estimator_identifies_k_over_m_and_m_exactly(m_c, k):
    plant = CableParams(m_c=m_c, k=k)
    n = np.arange(3000)
    est = _drive(plant, 0.3 * np.sin(3.0 * n * H) * (n > 500), tau=0.5)  # prior forgotten to e^-6
    assert est.w == pytest.approx(k / m_c, rel=3e-4)  # measured <= 9e-5
    assert 1.0 / est.theta == pytest.approx(m_c, rel=1e-3)  # measured <= 1.3e-4


def test_estimator_needs_no_excitation_for_k_over_m():
    # at rest gravity stretches every spring: y_(N-1) - y_N = -g m_c / k, so w is known at once
    plant = CableParams(m_c=0.13, k=0.7)
    est = _drive(plant, np.zeros(400), prior=1.0)
    assert est.w == pytest.approx(0.7 / 0.13, rel=2e-3)  # measured 9.7e-4: the prior's share


def test_estimator_starts_at_the_model_and_stays_in_the_clip_box():
    est = ChainParameterEstimator(NOMINAL, H, clip=2.0)
    assert (est.w, est.theta) == (10.0, 10.0)
    est.reset(Y0)
    assert est.update(Y0.tolist(), 0.0) == (10.0, 10.0)  # no second difference yet
    # a wildly wrong measurement: clipped to [model / 2, model * 2]
    est.update((Y0 + 1.0).tolist(), 0.0)
    w, th = est.update((Y0 - 5.0).tolist(), 0.0)
    assert 5.0 <= w <= 20.0 and 5.0 <= th <= 20.0


def test_estimator_averages_measurement_noise():
    plant = CableParams(m_c=0.13, k=0.7)
    n = np.arange(4000)
    est = _drive(plant, 0.3 * np.sin(3.0 * n * H), noise=1e-5)
    assert est.w == pytest.approx(0.7 / 0.13, rel=2e-3)  # measured 1.5e-4
    assert 1.0 / est.theta == pytest.approx(0.13, rel=5e-3)  # measured 3.7e-4


def test_estimator_rejects_bad_settings():
    for kw, part in (({"tau": 0.0}, "tau"), ({"prior": -1.0}, "prior"), ({"clip": 1.0}, "clip")):
        with pytest.raises(ValueError, match=part):
            ChainParameterEstimator(NOMINAL, H, **kw)


# -- the maps as polynomials in w ----------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_adaptive_maps_equal_the_flatness_model(n):
    rng = np.random.default_rng(n)
    af = AdaptiveFlatness(n, 9.81)
    for m_c, k in ((0.1, 1.0), (0.07, 1.3), (0.13, 0.7)):
        p = CableParams(n=n, m_c=m_c, k=k)
        flat = FlatnessModel(p)
        y, v = rng.standard_normal(n), rng.standard_normal(n)
        w = k / m_c
        F = af.derivatives(w, y.tolist(), v.tolist())
        np.testing.assert_allclose(F, flat.derivatives(y, v), rtol=1e-12, atol=1e-9)
        assert af.delta(w, F[0::2]) == pytest.approx(flat.delta(np.array(F[0::2])), rel=1e-12, abs=1e-8)
        assert af.input_gain(w, 1.0 / m_c) == pytest.approx(flat.b, rel=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_the_maps_with_a_varying_force_are_the_derivatives_of_the_output(n):
    """eq. (maps-forced) and (delta-forced): F^(k) and F^(2N) = b u + delta from y'' = w L y + A(t) + theta u e_1,
    differentiated term by term (y^(k+2) = w L y^(k) + A^(k)), with A'' .. A^(2N-2) given."""
    rng = np.random.default_rng(n)
    af = AdaptiveFlatness(n, 9.81)
    L = np.array(FlatnessModel(CableParams(n=n, m_c=1.0, k=1.0, g=1.0, c=0.0)).stiffness)
    w, theta, u = 7.3, 11.0, 0.4
    y, v = rng.standard_normal(n), rng.standard_normal(n)
    A = [9.81 + rng.standard_normal(n)] + [rng.standard_normal(n) for _ in range(2 * n - 2)]
    Y = [y, v]
    for k in range(2 * n - 1):
        Y.append(w * L @ Y[k] + A[k] + (theta * u * np.eye(n)[0] if k == 0 else 0.0))
    higher = [a.tolist() for a in A[2:]]
    F = af.derivatives(w, y.tolist(), v.tolist(), A[0].tolist(), A[1].tolist(), higher)
    np.testing.assert_allclose(F, [Yk[-1] for Yk in Y[:2 * n]], rtol=1e-12, atol=1e-9)
    top = af.input_gain(w, theta) * u + af.delta(w, F[0::2], A[0].tolist(), higher)
    assert top == pytest.approx(Y[2 * n][-1], rel=1e-11)
    # without the higher derivatives: the ramp-only maps, which take them as zero
    assert af.derivatives(w, y.tolist(), v.tolist(), A[0].tolist(), A[1].tolist())[:4] == pytest.approx(F[:4])


# -- configuration and the reaching term ------------------------------------------------------

def test_adaptive_config_is_checked():
    ref = np.zeros((11, 7))
    for cfg, part in (
        (ControllerConfig(adaptive=True), "controller.law must be 'equivalent' with adaptive = true"),
        (ControllerConfig(law="equivalent", adaptive=True, estimator="observer"), "controller.estimator must be"),
        (ControllerConfig(law="equivalent", reach_rate=-1.0), "controller.reach_rate must be finite and >= 0"),
        (ControllerConfig(law="equivalent", adaptive=True, adapt_clip=0.5), "controller.adapt_clip must be"),
    ):
        with pytest.raises(ValueError, match=part):
            FlatnessController(cfg, NOMINAL, H, ref)


def test_adaptive_pipeline_at_the_models_values_is_the_nominal_law():
    # with the estimate held at the model's (w, theta), the maps at the estimate are the
    # nominal ones: the stages in turn give the folded equivalent-control step
    ref = paper_schedule().grid(0.9, H, 300, 6)
    rng = np.random.default_rng(5)
    ys = Y0 + np.cumsum(1e-3 * rng.standard_normal((301, 3)), axis=0)
    a = FlatnessController(VARIANT, NOMINAL, H, ref)
    b = FlatnessController(ControllerConfig(**{**VARIANT.__dict__, "adaptive": False}), NOMINAL, H, ref)
    held = (a.adaptation.w0, a.adaptation.theta0)
    a.adaptation.update = lambda y, u_prev: held
    for c in (a, b):
        c.reset(Y0, 0.0)
    for k in range(301):
        (ua, sa), (ub, sb) = a.step(k, ys[k]), b.step(k, ys[k])
        assert sa == pytest.approx(sb, rel=1e-9, abs=1e-7), k
        assert ua == pytest.approx(ub, rel=1e-9, abs=1e-6), k


def test_reaching_term_of_the_law():
    law = EquivalentControlLaw(W_r=100.0, mu_r=1.0, reach_rate=4.0)
    # u = u_eq - (W_r/b) sat(sigma/mu_r) - (lambda_r/b) sigma, b = 10
    assert law(0.5, 2.0, 10.0) == pytest.approx(2.0 - 10.0 * 0.5 - 0.4 * 0.5)
    assert law(-3.0, 0.0, 10.0) == pytest.approx(10.0 + 1.2)
    assert EquivalentControlLaw(100.0, 1.0)(0.5, 2.0, 10.0) == 2.0 - 5.0
    with pytest.raises(ValueError, match="reach_rate"):
        EquivalentControlLaw(100.0, 1.0, reach_rate=-1.0)
