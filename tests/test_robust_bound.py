"""benchmarks/robust_bound.py: the lower bound no controller beats, checked against the plant and a real run."""
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import paper_schedule
from plant_fmu.cable_model import CableModel, CableParams, equilibrium

from test_robust_bounds import run

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from robust_bound import feedforward, lower_bound, peak_limit as limit_of  # noqa: E402

# the light, soft corner; a +0.02 N step on mass 3, the output's, from 4.5 s; the program's step
LIGHT_SOFT, MASS, START, H = CableParams(m_c=0.07, k=0.7), 3, 4.5, 0.01


@pytest.fixture(scope="module")
def bound():
    return lower_bound(LIGHT_SOFT, lambda t: 0.02, MASS, START, limit_of(LIGHT_SOFT), H, window=2.0)


def test_the_programs_input_gives_its_error_on_the_plant(bound):
    # the program's model is the plant: its input, held on the exact ZOH plant, moves the output from where
    # u* alone takes it (started at rest on the reference) by at most the bound, and touches it
    best, u = bound
    plant, h = LIGHT_SOFT, H
    u_star = feedforward(plant, h)
    y0 = equilibrium(plant, float(paper_schedule().grid(0.0, h, 1, 6)[0, 0]))[0]
    forced, alone = CableModel(plant, y0=y0), CableModel(plant, y0=y0)
    first, errors = int(round(START / h)), []
    for j in range(first + len(u)):
        y = alone.step(float(u_star[j]), h)[MASS - 1]
        if j < first:
            forced.step(float(u_star[j]), h)
        else:
            errors.append(forced.step(float(u[j - first]), h, np.array([0.0, 0.0, 0.02]))[MASS - 1] - y)
    assert max(abs(e) for e in errors) == pytest.approx(best, rel=1e-6)
    assert np.max(np.abs(u)) <= limit_of(plant) * (1 + 1e-9)


def test_no_input_within_1_3x_the_feedforward_keeps_a_0_02_N_step_on_mass_3_within_1_cm(bound):
    # issue 25's step row asks <= 1 cm with |u| <= 1.3x: at this corner no controller can (docs/robust.md, section 7)
    assert bound[0] > 0.01
    # the bound on |u| is what makes it so: unbounded, an input that knows the force keeps it within 3 mm
    assert lower_bound(LIGHT_SOFT, lambda t: 0.02, MASS, START, 1e3, H, window=2.0)[0] < 3e-3


def test_the_robust_controller_within_the_same_bound_does_not_beat_it(bound):
    # a real run with the actuator held to the same |u| (it must see the force in noisy positions first)
    m, r = run(**{"plant.m_c": LIGHT_SOFT.m_c, "plant.k": LIGHT_SOFT.k, "disturbance.0.mass": MASS,
                  "disturbance.0.amplitude": 0.02, "disturbance.0.start": START,
                  "actuator.u_max": limit_of(LIGHT_SOFT)})
    window = (r.t >= START) & (r.t <= START + 2.0)
    reference = r.F_paper if r.F_paper is not None else r.F_ref
    error = np.max(np.abs(r.x[window, MASS - 1] - reference[window]))
    assert np.max(np.abs(r.u)) <= limit_of(LIGHT_SOFT)
    assert error >= bound[0]


def test_issue25s_sweep_and_bound_cover_the_sine_band(tmp_path):
    """Issue 25's sine row asks for 0.05 to 0.5 Hz: the sweep's sines (benchmarks/robust_cases.py) span that band
    at most 0.05 Hz apart, one case each, and the bound (``--sines``) is taken at the same frequencies."""
    import robust_bound
    import robust_cases

    freqs = sorted(robust_cases.SINES)
    assert freqs[0] <= 0.05 and freqs[-1] >= 0.5
    assert max(np.diff(freqs)) <= 0.05 + 1e-9
    sines = [over for label, over in robust_cases.forces(tmp_path) if label.startswith("sine")]
    assert sorted(over["disturbance.0.frequency"] for over in sines) == freqs
    assert robust_bound.SINES == robust_cases.SINES
