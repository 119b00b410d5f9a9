"""Closed loop on the paper's scenario (plant: exact ZOH in process) and the composite's API."""
import numpy as np
import pytest

from controller import ControllerConfig, FlatnessController, Schedule, paper_schedule
from controller.estimators import BackwardDifference, KalmanObserver
from controller.flatness import FlatnessModel
from controller.smc import SlidingSurface, equivalent_control
from plant_fmu.cable_model import CableParams, ZohStepper

H = 1e-3
Y0 = np.array([2.95, 4.95, 6.05])  # section 4: y1, y2, y3 at t = 0, at rest, u(0) = 0


def simulate(config, plant=CableParams(), model=CableParams(), h=H, t_end=10.0, schedule=None, x0=None):
    """Sampled closed loop: measure y(t_n), hold u_n over [t_n, t_n+1); returns t, e = F* - F, u, sigma."""
    n = model.n
    steps = int(round(t_end / h))
    schedule = schedule or paper_schedule(order=2 * n)
    ref = schedule.grid(0.0, h, steps, 2 * n)
    ctl = FlatnessController(config, model, h, ref)
    m = ZohStepper(plant).matrices(h)
    Ad, Bd, Gd = m[0], m[1], m[-1]
    x = np.concatenate([Y0, np.zeros(3)]) if x0 is None else np.asarray(x0, dtype=float)
    ctl.reset(x[:n].copy(), 0.0)
    F = np.empty(steps + 1)
    u = np.empty(steps + 1)
    sigma = np.empty(steps + 1)
    for k in range(steps + 1):
        F[k] = x[n - 1]
        u[k], sigma[k] = ctl.step(k, x[:n].copy())
        x = Ad @ x + Bd * u[k] + Gd
    t = h * np.arange(steps + 1)
    return t, ref[:, 0] - F, u, sigma


def figures(t, e, u):
    late = t >= 2.0
    w = (t >= 8.5) & (t <= 10.0)
    return np.abs(e[late]).max(), abs(e[-1]), np.abs(np.diff(u[w])).sum()


@pytest.fixture(scope="module")
def paper_run():
    return simulate(ControllerConfig())


def test_paper_law_tracks_within_a_few_mm(paper_run):
    t, e, u, sigma = paper_run
    max_e, e_end, tv = figures(t, e, u)
    assert 2.5e-3 < max_e < 4.5e-3  # measured 3.43e-3 (independent implementation: ~3.3e-3)
    assert e_end < 1e-4  # measured 6.1e-6
    assert np.abs(u).max() <= 5.0  # (28) is bounded by (m^3/k^2) W = 5 N


def test_paper_law_chatters_as_a_full_relay(paper_run):
    t, e, u, _ = paper_run
    tv = figures(t, e, u)[2]
    w = (t >= 8.5) & (t <= 10.0)
    assert tv > 5000.0  # measured 7.3e3 over 1500 samples: ~ +/-5 N at almost every sample
    assert np.mean(np.abs(u[w]) > 4.0) > 0.8


def test_equivalent_variant_meets_the_issue_figures(paper_run):
    t, e, u, _ = simulate(ControllerConfig(law="equivalent"))
    max_e, e_end, tv = figures(t, e, u)
    tv_paper = figures(*paper_run[:3])[2]
    assert max_e <= 5e-3  # measured 3.9e-3
    assert e_end < 1e-4  # measured 1.7e-5
    assert tv * 100 <= tv_paper  # measured 1.1e-3 vs 7.3e3
    assert tv < 0.01


@pytest.mark.parametrize("estimator", ["backward2", "observer"])
def test_other_estimators_close_the_loop(estimator):
    t, e, u, _ = simulate(ControllerConfig(law="equivalent", estimator=estimator))
    max_e, e_end, tv = figures(t, e, u)
    assert max_e <= 5e-3 and e_end < 1e-6 and tv < 1e-4  # measured 3.9e-3, ~3e-8, ~6e-6


def test_sign_law_27_tracks():
    t, e, u, _ = simulate(ControllerConfig(law="sign"))
    max_e, e_end, _ = figures(t, e, u)
    assert max_e < 5e-3 and e_end < 1e-4
    assert set(np.unique(np.round(u, 12))) <= {-5.0, 0.0, 5.0}


def test_open_loop_initial_error_without_sliding_is_not_removed():
    # sanity check that the closed-loop tests can fail: a controller that ignores the
    # measurements (huge layer => u ~ 0) leaves metres of error
    t, e, u, _ = simulate(ControllerConfig(mu=1e12))
    assert np.abs(e[t >= 2.0]).max() > 1.0


@pytest.mark.parametrize("estimator", ["backward2", "observer"])
@pytest.mark.parametrize("n", [1, 2, 5])
def test_general_n_closed_loop(n, estimator):
    # order-(2N-1) surface from user roots, reference of order 2N, started at rest on F* = 6 m
    from controller.flatness import FlatnessModel

    p = CableParams(n=n)
    x0 = np.concatenate([FlatnessModel(p).equilibrium(6.0)[0], np.zeros(n)])
    cfg = ControllerConfig(law="equivalent", gains_form="roots", roots=tuple(-4.0 - np.arange(2 * n - 1)),
                           estimator=estimator)
    t, e, u, _ = simulate(cfg, plant=p, model=p, x0=x0)
    assert np.abs(e).max() < 2e-5  # measured 1e-6 .. 6e-6
    assert abs(e[-1]) < 1e-6  # measured <= 2.6e-7


def stages_in_turn(ctl, ref, y0, ys, held=None):
    """``(u, sigma)`` per step, from rest at ``y0``, of new stage objects called one after the other (no composition).

    Estimator, flatness maps (15)-(20), surface (24), equivalent control (26), law: each with
    its own step method, as the controller's stages are defined. ``held[k]``, if given, is the
    input held after step ``k`` (an actuator's output) in place of the law's ``u``.
    """
    cfg, model = ctl.config, ctl.model
    if cfg.estimator == "observer":
        est = KalmanObserver(model, ctl.h, cfg.observer_q, cfg.observer_r)
    else:
        est = BackwardDifference(model.n, ctl.h, order=int(cfg.estimator[-1]))
    flat, surface, law = FlatnessModel(model), SlidingSurface(ctl.kappa), ctl.law
    est.reset(y0)
    u_prev, out = 0.0, []
    for k, y in enumerate(ys):
        v = est.update(y, u_prev)
        F = flat.derivatives(est.y_hat, v)
        sigma = surface.sigma(F, ref[k])
        u_prev = law(sigma, equivalent_control(flat, surface, F, ref[k]), flat.b)
        out.append((u_prev, sigma))
        if held is not None:
            u_prev = float(held[k])
    return out


@pytest.mark.parametrize("law, reach_rate", [("sign", 0.0), ("boundary_layer", 0.0), ("equivalent", 0.0),
                                             ("equivalent", 10.0)])
@pytest.mark.parametrize("estimator", ["backward1", "backward2", "observer"])
def test_composed_step_equals_the_stages_in_turn(law, reach_rate, estimator):
    h, steps = H, 400
    ref = paper_schedule().grid(0.9, h, steps, 6)
    rng = np.random.default_rng(5)
    ys = Y0 + np.cumsum(1e-3 * rng.standard_normal((steps + 1, 3)), axis=0)
    cfg = ControllerConfig(law=law, estimator=estimator, mu=0.5, reach_rate=reach_rate)
    ctl = FlatnessController(cfg, CableParams(), h, ref)
    ctl.reset(Y0, 0.0)
    for k, (u_want, sigma_want) in enumerate(stages_in_turn(ctl, ref, Y0, ys)):
        u, sigma = ctl.step(k, ys[k])
        assert sigma == pytest.approx(sigma_want, rel=1e-9, abs=1e-7), k
        assert u == pytest.approx(u_want, rel=1e-9, abs=1e-6), k  # |u| <= 5 N, du/dsigma <= 10


def test_config_validation_collects_every_problem():
    ref = np.zeros((11, 7))
    cfg = ControllerConfig(law="pid", W=-5.0, mu=-1.0, estimator="magic")
    with pytest.raises(ValueError) as exc:
        FlatnessController(cfg, CableParams(), H, ref)
    msg = str(exc.value)
    for part in ("controller.law must be one of", "'pid'", "controller.W must be finite and > 0, got -5.0",
                 "controller.mu must be finite and >= 0, got -1.0", "controller.estimator"):
        assert part in msg
    with pytest.raises(ValueError, match=r"reference: expected shape \(steps \+ 1, 7\), got \(11, 5\)"):
        FlatnessController(ControllerConfig(), CableParams(), H, np.zeros((11, 5)))
    with pytest.raises(ValueError, match="is not Hurwitz"):
        FlatnessController(ControllerConfig(gains_form="coefficients", coefficients=(1, 1, 1, 1, -1)),
                           CableParams(), H, ref)
    with pytest.raises(ValueError, match="expected 5 gains for N = 3 masses, got 3"):
        FlatnessController(ControllerConfig(gains_form="roots", roots=(-1, -2, -3)), CableParams(), H, ref)


def test_info_records_the_gains_form():
    ref = paper_schedule().grid(0.0, H, 10, 6)
    info = FlatnessController(ControllerConfig(), CableParams(), H, ref).info()
    assert info["law"] == "boundary_layer" and info["gains_form"] == "printed"
    assert info["kappa"] == pytest.approx([15, 125, 625, 1875, 3125])
    assert info["W"] == 5000.0 and info["mu"] == 5e-4 and info["estimator"] == "backward1"
    info = FlatnessController(ControllerConfig(gains_form="standard", law="equivalent"), CableParams(), H, ref).info()
    assert info["kappa"] == pytest.approx([25, 250, 1250, 3125, 3125])
    assert info["mu_r"] == pytest.approx(2 * info["W_r"] * H)


def test_step_rejects_wrong_measurement_length():
    ref = paper_schedule().grid(0.0, H, 10, 6)
    ctl = FlatnessController(ControllerConfig(), CableParams(), H, ref)
    ctl.reset(Y0)
    with pytest.raises(ValueError, match="y: expected 3 positions, got 2"):
        ctl.step(0, np.array([1.0, 2.0]))


def test_starting_on_the_reference_the_variant_is_smooth_feedforward():
    # at rest on F* with an exact model, the equivalent law tracks to sub-micrometre and its
    # input is as smooth as the flat feedforward (10) of the move
    from controller.flatness import FlatnessModel

    p = CableParams()
    flat = FlatnessModel(p)
    sched = Schedule(((0.5, 2.5, 6.0, 5.0),))
    x0 = np.concatenate([flat.equilibrium(6.0)[0], np.zeros(3)])
    t, e, u, sigma = simulate(ControllerConfig(law="equivalent", estimator="observer"), schedule=sched, x0=x0,
                              t_end=3.0)
    u_ff = flat.parametrisation(sched.grid(0.0, H, len(t) - 1, 6)[:, 0::2])[1]
    assert np.abs(e).max() < 1e-6  # measured 4e-7
    tv, tv_ff = np.abs(np.diff(u)).sum(), np.abs(np.diff(u_ff)).sum()
    assert tv == pytest.approx(tv_ff, rel=0.05)
    assert np.abs(u - u_ff).max() < 0.05  # the ZOH input differs from sampled (10) by ~0.03 N


@pytest.mark.parametrize("settings", [
    {"estimator": "backward1"},
    {"estimator": "backward2"},
    {"estimator": "observer"},
    {"adaptive": True, "law": "equivalent"},
    {"robust": True, "law": "equivalent"},
])
@pytest.mark.parametrize("y", [[2.95], 2.95, [2.95, 4.95, 6.05, 7.0], np.array([[2.95], [4.95], [6.05]]),
                               ["a", "b", "c"], None])
def test_a_step_refuses_positions_that_are_not_n_numbers(settings, y):
    """Every pipeline names ``y`` and the count it expects; the observer's product would broadcast one value."""
    ref = paper_schedule(order=6).grid(0.0, H, 10, 6)
    ctl = FlatnessController(ControllerConfig(**settings), CableParams(), H, ref)
    ctl.reset(Y0, 0.0)
    with pytest.raises(ValueError, match=r"^y: expected 3 positions, got "):
        ctl.step(0, y)
    assert np.isfinite(ctl.step(0, Y0.copy())[0])  # the refusal changed nothing the next step needs
