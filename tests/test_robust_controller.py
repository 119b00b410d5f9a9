"""The robust variant (issue 15): one setting meets the table over the +/-30 % box with noise and a force."""
from pathlib import Path

import numpy as np
import pytest

from controller import ControllerConfig, paper_schedule
from controller.adaptive import AdaptiveFlatness
from controller.flatness import FlatnessModel
from controller.joint import JointEstimator
from cosim.errors import ScenarioError
from cosim.loop.master import metrics
from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario
from plant_fmu.cable_model import CableParams

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "robust.toml"
# issue 15's table
MAX_E, FINAL_E, TV, PEAK_FACTOR, NOMINAL_MAX_E = 1e-2, 1e-3, 1.0, 2.0, 4e-3


def run(**overrides):
    """Metrics of scenarios/robust.toml with ``overrides``, in process."""
    scenario = load_scenario(SCENARIO, {"simulation.backend": "inprocess", **overrides})
    return metrics(run_scenario(scenario)), scenario


def feedforward_peak(m_c: float, k: float) -> float:
    """Peak of the true plant's flat feedforward u*(t) = k y0*(t) on the paper's reference, eq. (10)."""
    ref = paper_schedule().grid(0.0, 1e-3, 10000, 6)
    return float(np.max(np.abs(FlatnessModel(CableParams(m_c=m_c, k=k)).parametrisation(ref[:, 0::2])[1])))


# each corner with noise and a 0.01 N step where it hurts most (sweep-robust.toml: a force on the
# last mass of a light cable; on the heavy, soft corner the transition sets the peak input)
CORNERS = [(0.07, 0.7, 3, 4.5), (0.07, 1.3, 3, 4.5), (0.13, 0.7, 2, 7.0), (0.13, 1.3, 3, 4.5)]


@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("m_c, k, mass, start", CORNERS)
def test_the_corners_of_the_box_meet_the_table_with_noise_and_a_force(m_c, k, mass, start, delay):
    # delay 1: the loop of a fixed-step co-simulation master; the filter accounts for it
    m, s = run(**{"plant.m_c": m_c, "plant.k": k, "disturbance.0.mass": mass, "disturbance.0.start": start,
                  "noise.seed": 2, "simulation.input_delay": delay})
    assert s.controller.input_delay == delay
    figures = (m["max_abs_error_after_transient"], m["final_abs_error"], m["u_total_variation_late"],
               m["peak_abs_u"])
    assert figures[0] <= MAX_E and figures[1] <= FINAL_E and figures[2] <= TV, figures
    assert figures[3] <= PEAK_FACTOR * feedforward_peak(m_c, k), figures


@pytest.mark.parametrize("m_c, k", [(0.13, 0.7), (0.07, 1.3)])
def test_the_joint_estimator_identifies_a_mismatched_plant_without_noise(m_c, k):
    m, _ = run(**{"plant.m_c": m_c, "plant.k": k, "noise.std": 0.0, "disturbance.0.amplitude": 0.0})
    info = m["controller"]
    assert info["k_over_m_c_estimate"] == pytest.approx(k / m_c, rel=1e-2)
    assert 1.0 / info["m_c_estimate"] == pytest.approx(1.0 / m_c, rel=1e-2)
    # the model's values are 30 % off: the estimate moved
    assert abs(info["m_c_estimate"] - 0.1) > 0.01


def test_a_known_force_is_recovered_on_its_mass():
    m, scenario = run()  # 0.01 N on mass 2 from t = 4 s, noise 1e-5 m, m_c + 30 %, k - 30 %
    forces = m["controller"]["force_estimate"]
    assert forces[1] == pytest.approx(0.01, rel=0.1)
    assert abs(forces[0]) < 1e-3 and abs(forces[2]) < 1e-3
    # and the filter was built for the scenario's noise
    assert scenario.controller.robust_noise == 1e-5


def test_the_nominal_noiseless_plant_tracks_as_well_as_the_paper_law():
    m, _ = run(**{"plant.m_c": 0.1, "plant.k": 1.0, "noise.std": 0.0, "disturbance.0.amplitude": 0.0})
    assert m["max_abs_error_after_transient"] <= NOMINAL_MAX_E


def drive_filter(bandwidth: float, steps: int, hold: int, force, band=None):
    """The joint filter alone on the light, stiff plant's open loop (noise 1e-5 m), ``force(t)`` on the last mass.

    Yields ``(n, estimator, the force held over the period before sample n)`` after each update;
    ``w`` and ``theta`` are held from sample ``hold``. ``band``: the estimator's band model.
    """
    from plant_fmu.cable_model import ZohStepper

    plant, h = CableParams(m_c=0.07, k=1.3), 1e-3
    stepper = ZohStepper(plant)
    est = JointEstimator(CableParams(), h, noise_std=1e-5, bandwidth=bandwidth, band=band)
    rng = np.random.default_rng(3)
    x = np.array([2.95, 4.95, 6.05, 0.0, 0.0, 0.0])
    est.reset(x[:3])
    u_prev = f_prev = 0.0
    for n in range(steps):
        if n == hold:
            est.hold_parameters()
        est.update(x[:3] + rng.normal(0.0, 1e-5, 3), u_prev)
        yield n, est, f_prev
        u, f = 0.114 + 0.5 * np.sin(3e-3 * n), force(n * h)
        x = stepper.step(x, u, h, np.array([0.0, 0.0, f]))
        u_prev, f_prev = u, f


def test_the_estimator_recovers_a_force_without_the_loop():
    """Open loop, the EKF alone: parameters first, then a step force on the last mass."""
    for _, est, _ in drive_filter(15.0, 3000, 1000, lambda t: 0.01 if t >= 1.5 - 1e-9 else 0.0):
        pass
    assert est.w == pytest.approx(1.3 / 0.07, rel=1e-3)
    assert est.theta == pytest.approx(1.0 / 0.07, rel=1e-3)
    assert est.forces[2] == pytest.approx(0.01, rel=0.1)


def test_maps_with_a_force_on_each_mass_match_the_chain():
    """F'', F^(4) and F^(6) = b u + delta of AdaptiveFlatness with ``accel``, against the chain's own flow."""
    p = CableParams(m_c=0.08, k=1.2)
    w, theta = p.k / p.m_c, 1.0 / p.m_c
    maps = AdaptiveFlatness(3, p.g)
    L = FlatnessModel(CableParams(m_c=1.0, k=1.0, g=1.0)).stiffness
    y, v, u = np.array([3.0, 5.1, 6.2]), np.array([0.1, -0.2, 0.3]), 0.4
    accel = p.g + np.array([0.05, -0.02, 0.1])
    F = maps.derivatives(w, y.tolist(), v.tolist(), accel.tolist())
    # the chain: y'' = w L y + accel + theta u e_1; F = y_3
    acc = w * L @ y + accel + theta * u * np.eye(3)[0]
    assert F[2] == pytest.approx(acc[2])
    assert F[4] == pytest.approx((w * L @ acc)[2])
    top = (w * L @ (w * L @ acc))[2]
    assert maps.input_gain(w, theta) * u + maps.delta(w, F[0::2], accel.tolist()) == pytest.approx(top)


@pytest.mark.parametrize("settings, message", [
    ({"robust": True}, "controller.law must be 'equivalent' with robust = true, got 'boundary_layer'"),
    ({"robust": True, "law": "equivalent", "adaptive": True}, "controller.adaptive must be false with robust = true"),
    ({"robust": True, "law": "equivalent", "warmup": 0.5, "learn": 0.2}, "controller.learn must be >= controller.warmup"),
    ({"robust_noise": -1e-5}, "controller.robust_noise must be finite and >= 0, got -1e-05"),
    ({"robust_input_filter": 0.0}, "controller.robust_input_filter must be > 0 or inf, got 0.0"),
])
def test_bad_robust_settings_are_named(settings, message):
    assert any(p.startswith(message) for p in ControllerConfig(**settings).problems())


def test_a_disturbance_is_changed_by_index_and_a_missing_one_is_named():
    scenario = load_scenario(SCENARIO, {"disturbance.0.mass": 3, "disturbance.0.start": 6.5})
    assert (scenario.disturbance[0].mass, scenario.disturbance[0].start) == (3, 6.5)
    with pytest.raises(ScenarioError, match=r"--set disturbance\.1\.mass: expected disturbance\.<i>\.<key>"):
        load_scenario(SCENARIO, {"disturbance.1.mass": 3})
    with pytest.raises(ScenarioError, match=r"disturbance\[0\]\.mass must be"):
        load_scenario(SCENARIO, {"disturbance.0.mass": 0})
