"""Velocity estimators: exactness on polynomials, start-up, and noise rejection of the observer."""
import numpy as np
import pytest

from controller.estimators import BackwardDifference, KalmanObserver
from controller.flatness import FlatnessModel
from controller.reference import paper_schedule
from plant_fmu.cable_model import CableParams, ZohStepper

H = 1e-3


def test_backward1_startup_and_exact_on_lines():
    est = BackwardDifference(3, H, order=1)
    est.reset(np.zeros(3))
    slope = np.array([0.5, -1.0, 2.0])
    out = [est.update(slope * n * H + 1.0) for n in range(4)]
    np.testing.assert_array_equal(out[0], 0.0)  # no history: rest assumed
    for v in out[1:]:
        np.testing.assert_allclose(v, slope, rtol=1e-9)


def test_backward2_startup_and_exact_on_parabolas():
    est = BackwardDifference(2, H, order=2)
    est.reset(np.zeros(2))
    a = np.array([3.0, -2.0])
    y = lambda t: a * t ** 2 + t  # noqa: E731
    out = [est.update(y(n * H)) for n in range(5)]
    np.testing.assert_array_equal(out[0], 0.0)
    # second sample: first-order difference, v(t_1) - a h = mean slope over the step
    np.testing.assert_allclose(out[1], a * H + 1.0, rtol=1e-9)
    for n in range(2, 5):  # BDF2 is exact for quadratics
        np.testing.assert_allclose(out[n], 2 * a * n * H + 1.0, rtol=1e-8)
    est.reset(np.zeros(2))
    np.testing.assert_array_equal(est.update(y(4 * H)), 0.0)


def test_estimator_validation():
    with pytest.raises(ValueError, match="order must be 1 or 2, got 3"):
        BackwardDifference(3, H, order=3)
    with pytest.raises(ValueError, match="h must be finite and > 0"):
        BackwardDifference(3, 0.0)
    with pytest.raises(ValueError, match="observer q must be finite and > 0"):
        KalmanObserver(CableParams(), H, q=-1.0)
    with pytest.raises(ValueError, match="y: expected 3 positions, got 2"):
        BackwardDifference(3, H).update([1.0, 2.0])
    with pytest.raises(ValueError, match="observer r must be finite and > 0, got True"):
        KalmanObserver(CableParams(), H, r=True)


@pytest.mark.parametrize("order", [1, 2])
def test_stencils_are_the_textbook_backward_differences(order):
    # the one definition of the stencils, against the usual formulas on random samples
    rng = np.random.default_rng(order)
    est = BackwardDifference(4, H, order=order)
    est.reset(None)
    ys = rng.standard_normal((6, 4))
    got = [est.update(y) for y in ys]
    for n in range(2, 6):
        want = (ys[n] - ys[n - 1]) / H if order == 1 else (3 * ys[n] - 4 * ys[n - 1] + ys[n - 2]) / (2 * H)
        np.testing.assert_allclose(got[n], want, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got[1], (ys[1] - ys[0]) / H, rtol=1e-12, atol=1e-9)


def _open_loop_run(noise, seed=0, steps=3000):
    """Plant driven by the flat feedforward (10) of the paper reference, positions measured with noise."""
    p = CableParams()
    flat = FlatnessModel(p)
    ref = paper_schedule().grid(0.0, H, steps, 6)
    _, u_ff = flat.parametrisation(ref[:, 0::2])
    Ad, Bd, Gd = (lambda m: (m[0], m[1], m[-1]))(ZohStepper(p).matrices(H))
    x = np.concatenate(flat.equilibrium(6.0)[:1] + (np.zeros(3),))
    rng = np.random.default_rng(seed)
    ests = {"backward1": BackwardDifference(3, H, 1), "backward2": BackwardDifference(3, H, 2),
            "observer": KalmanObserver(p, H)}
    for e in ests.values():
        e.reset(x[:3])
    err = {k: [] for k in ests}
    u_prev = u_ff[0]
    for n in range(steps + 1):
        y = x[:3] + noise * rng.standard_normal(3)
        for k, e in ests.items():
            err[k].append(e.update(y, u_prev) - x[3:])
        u_prev = u_ff[n]
        x = Ad @ x + Bd * u_prev + Gd
    return {k: np.sqrt(np.mean(np.square(v[100:]))) for k, v in err.items()}


def test_observer_is_exact_without_noise():
    rms = _open_loop_run(noise=0.0)
    assert rms["observer"] < 1e-9
    # backward differences lag by about half a step: error ~ (h/2) |a|
    assert 1e-4 < rms["backward1"] < 1e-2
    assert rms["backward2"] < 0.05 * rms["backward1"]


def test_observer_rejects_measurement_noise():
    noise = 1e-4  # 0.1 mm position noise
    rms = _open_loop_run(noise=noise, seed=7)
    # differencing amplifies noise by sqrt(2)/h: 0.14 m/s
    assert rms["backward1"] == pytest.approx(np.sqrt(2) * noise / H, rel=0.05)
    assert rms["backward2"] > rms["backward1"]
    assert rms["observer"] < rms["backward1"] / 40  # measured: 0.0019 vs 0.139 m/s
