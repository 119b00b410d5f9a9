"""Every controller pipeline declares one interface: reset, step, applied, u_prev, v_hat (issue 22).

``v_hat`` is the velocity estimate the pipeline's law used at the last sample; the controller FMU
reports it (``v1_hat..vN_hat``) instead of reading a pipeline's insides.
"""
import numpy as np
import pytest

from controller import ControllerConfig, FlatnessController, paper_schedule
from controller.estimators import BackwardDifference, KalmanObserver
from controller.interface import Pipeline
from plant_fmu.cable_model import CableModel, CableParams

H = 1e-3
STEPS = 400

VARIANTS = {
    "backward1": {},
    "backward2": {"estimator": "backward2"},
    "observer": {"estimator": "observer"},
    "adaptive": {"adaptive": True, "law": "equivalent"},
    "adaptive-backward2": {"adaptive": True, "law": "equivalent", "estimator": "backward2"},
    "robust": {"robust": True, "law": "equivalent", "warmup": 0.1, "learn": 0.2, "transition": 0.2,
               "settle": 0.3},
}


def closed_loop(settings: dict, steps: int = STEPS, delay: int = 0):
    """``(controller, positions, inputs, v_hat)`` of a short closed loop on the in-process plant."""
    p = CableParams()
    ref = paper_schedule(order=6).grid(0.0, H, steps, 6)
    ctl = FlatnessController(ControllerConfig(**settings, input_delay=delay), p, H, ref)
    plant = CableModel(p, [2.95, 4.95, 6.05])
    ctl.reset(plant.positions.copy(), 0.0)
    ys, us, vs = [], [], []
    assert ctl.v_hat == [0.0] * 3  # rest before the first sample
    for k in range(steps):
        y = plant.positions.copy()
        u, _ = ctl.step(k, y)
        ys.append(y)
        us.append(u)
        vs.append(ctl.v_hat)
        plant.step(u, H)
    return ctl, ys, us, vs


@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_pipeline_declares_the_interface(name):
    ctl, _, us, vs = closed_loop(VARIANTS[name], steps=3)
    pipe = ctl._pipeline
    assert isinstance(pipe, Pipeline)
    assert all(isinstance(v, float) for v in vs[-1]) and len(vs[-1]) == 3
    assert ctl.u_prev == us[-1]
    ctl.applied(0.25)
    assert ctl.u_prev == 0.25
    ctl.reset(np.array([2.95, 4.95, 6.05]), 0.5)
    assert ctl.v_hat == [0.0] * 3 and ctl.u_prev == 0.5


@pytest.mark.parametrize("name", ["backward1", "backward2", "adaptive", "adaptive-backward2"])
def test_v_hat_of_backward_differences_is_the_estimators_bit_for_bit(name):
    settings = VARIANTS[name]
    _, ys, _, vs = closed_loop(settings)
    est = BackwardDifference(3, H, order=2 if settings.get("estimator") == "backward2" else 1)
    est.reset(ys[0])
    for y, v in zip(ys, vs):
        assert v == est.update(y)


def test_v_hat_of_the_observer_is_its_estimate():
    _, ys, us, vs = closed_loop(VARIANTS["observer"])
    obs = KalmanObserver(CableParams(), H)
    obs.reset(ys[0])
    u_prev = 0.0
    for y, u, v in zip(ys, us, vs):
        want = obs.update(y, u_prev)
        # the pipeline composes prediction and correction into one product: the same to rounding
        assert np.max(np.abs(np.array(v) - want)) <= 1e-9 * max(1.0, np.max(np.abs(want)))
        u_prev = u
    assert max(abs(x) for v in vs for x in v) > 0.1  # the cable moved: a real comparison


def test_v_hat_of_the_robust_variant_is_the_joint_estimate():
    ctl, _, _, vs = closed_loop(VARIANTS["robust"])
    assert vs[-1] == ctl.estimator.z[3:6].tolist()
    assert max(abs(x) for x in vs[-1]) > 0.0


@pytest.mark.parametrize("name", ["observer", "adaptive", "robust"])
def test_input_delay_is_given_at_construction(name):
    ctl, _, us, _ = closed_loop(VARIANTS[name], steps=5, delay=2)
    assert ctl._pipeline.input_delay == 2
    # after sample 4 the plant has held u_2 over the last period; u_2, u_3 wait (u_4 is u_prev)
    assert list(ctl._pipeline._pending) == [float(u) for u in us[-3:-1]] and ctl.u_prev == us[-1]
    if name != "robust":  # (the robust variant holds u_hold over its warm-up)
        assert closed_loop(VARIANTS[name], steps=5)[2][2:] != us[2:]  # the estimators used other inputs
