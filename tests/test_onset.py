"""Issue 25's sine row: the band model and the onset test of controller/onset.py (docs/robust.md, section 1).

robust.toml's ``controller.robust_force_band = 0.5``: each force a ramp plus a sine of 0.5 Hz, with the
defaults of the band's bandwidth (3.5 rad/s) and of the onset test (on); ``RAMP_ONLY`` the model without it."""
import numpy as np
import pytest

from test_robust_bounds import FINAL_E, MAX_E, PEAK_FACTOR, SINE, meets_the_table, ramp, run
from test_robust_controller import feedforward_peak

HALF_HERTZ = {**SINE, "disturbance.0.frequency": 0.5}
RAMP_ONLY = {"controller.robust_force_band": 0.0}


# the heavy, soft cable and its neighbour (where the sine's first cycle peaked at 1.4-1.9 cm), the light cable
# (where a 0.01 N force is the largest acceleration), and mass 2 at the light, stiff corner (1.02 mm at 10 s)
@pytest.mark.parametrize("m_c, k, mass", [(0.13, 0.7, 3), (0.1, 0.7, 3), (0.07, 1.0, 3), (0.07, 1.3, 2)])
def test_a_half_hertz_sine_meets_the_table_with_the_band_model(m_c, k, mass):
    """The band model learns the sine once the onset test has found it, once per run; the ramp-only model misses
    all four (mass 3: 5-9 mm off at 10 s, max |e| up to 18.6 mm; mass 2: 1.02 mm)."""
    case = {"plant.m_c": m_c, "plant.k": k, "disturbance.0.mass": mass, **HALF_HERTZ}
    m, _ = run(**case)
    ok, figures = meets_the_table(m, PEAK_FACTOR * feedforward_peak(m_c, k))
    assert ok, figures
    assert m["controller"]["sine_onsets"] == 1
    m_ramp, _ = run(**case, **RAMP_ONLY)
    assert not meets_the_table(m_ramp, PEAK_FACTOR * feedforward_peak(m_c, k))[0]
    assert m_ramp["controller"]["sine_onsets"] == 0


@pytest.mark.parametrize("force, m_c", [("none", 0.07), ("step 3", 0.07), ("step 2", 0.07), ("ramp 3", 0.07),
                                        ("ramp 3", 0.13), ("sine 0.1 Hz", 0.07)])
def test_the_onset_test_leaves_noise_steps_ramps_and_the_slowest_sines_alone(force, m_c, tmp_path):
    """No correction and no retune where the innovations are white or a step or ramp explains them; at the light,
    soft cable, whose 0.02 N step is the largest acceleration of the box, and the heavy, soft one, whose 1 s ramp
    on mass 3 leaves the innovations a bias beyond its end that a sine explains better than a ramp from one onset
    (H0 from two onsets explains it: SineFrequency.two_onsets). A sine of 0.1 Hz is as slow as a ramp is
    in the filter's eyes, and the ramp part follows it (the table is met: tests/test_robust_bounds.py)."""
    over = {"none": {"disturbance.0.amplitude": 0.0},
            "step 3": {"disturbance.0.amplitude": 0.02, "disturbance.0.start": 4.5, "disturbance.0.mass": 3},
            "step 2": {"disturbance.0.amplitude": -0.02, "disturbance.0.start": 2.0, "disturbance.0.mass": 2},
            "ramp 3": {"disturbance.0.kind": "csv", "disturbance.0.file": ramp(tmp_path, 0.02, 3.0, 1.0),
                       "disturbance.0.start": 0.0, "disturbance.0.mass": 3},
            "sine 0.1 Hz": {**SINE, "disturbance.0.frequency": 0.1, "disturbance.0.mass": 3}}[force]
    m, _ = run(**{"plant.m_c": m_c, "plant.k": 0.7, **over})
    assert m["controller"]["sine_onsets"] == 0 and m["controller"]["band_retuned"] == []


def test_without_the_onset_test_the_band_model_alone_is_slower():
    """``robust_onset_test = false``: no correction, and the first cycles of the sine miss by more."""
    over = {"plant.m_c": 0.13, "plant.k": 0.7, "disturbance.0.mass": 3, **HALF_HERTZ}
    m_off, _ = run(**over, **{"controller.robust_onset_test": False})
    m_on, _ = run(**over)
    assert m_off["controller"]["sine_onsets"] == 0
    assert m_on["max_abs_error_after_transient"] <= MAX_E < m_off["max_abs_error_after_transient"]
    assert m_on["final_abs_error"] <= FINAL_E


def test_the_correction_is_blended_in_without_a_jump_of_the_input():
    """Blended in over 50 ms, the correction moves u by under 0.05 N a sample (0.21 N added at once)."""
    m, r = run(**{"plant.m_c": 0.07, "plant.k": 0.7, "disturbance.0.mass": 3, **HALF_HERTZ})
    assert m["controller"]["sine_onsets"] == 1
    du = np.abs(np.diff(r.u[(r.t >= 2.0) & (r.t <= 4.0)]))
    assert du.max() <= 0.05, du.max()


def test_every_onsets_likelihood_is_the_direct_sum():
    """The FFT convolution of SineOnsetTest.likelihoods gives b_k = sum_j G_j^T nu_(L-k+j) of eq. (onset), and
    alpha the solution of M alpha = b with M summed directly."""
    from controller.joint import JointEstimator
    from controller.onset import SineOnsetTest
    from plant_fmu.cable_model import CableParams

    est = JointEstimator(CableParams(), 1e-3, noise_std=1e-5, bandwidth=12.0, band=(np.pi, 3.5))
    est.hold_parameters()
    Ad, _, _, K, P = est.steady_filter()
    test = SineOnsetTest(Ad, K, P, est.r, 3, np.pi, 1e-3)
    rng = np.random.default_rng(5)
    for nu in rng.normal(0.0, 1e-5, (700, 3)):
        test.buffer[test._i] = nu
        test._i += 1
        test._count += 1
    ks, b, alpha, l1, l0, window = test.likelihoods(700, 0)
    G = np.einsum("nm,kmi->kni", test._whiten @ np.eye(3, len(Ad)) @ Ad,
                  np.array([np.linalg.matrix_power(test._Fc, j) @ test._D for j in range(700)]))
    for row, k in enumerate(ks):
        direct = np.einsum("kni,kn->i", G[:k], window[len(window) - k:])
        assert np.allclose(b[row], direct, rtol=1e-9, atol=1e-9 * np.abs(direct).max())
        # alpha = M^-1 b with M = sum_(j<k) G_j^T G_j + I
        M = np.einsum("kni,knj->ij", G[:k], G[:k]) + np.eye(G.shape[2])
        assert np.allclose(alpha[row], np.linalg.solve(M, b[row]), rtol=1e-7, atol=1e-7 * np.abs(alpha[row]).max())
    assert np.all(l1 >= l0 - 1e-9 * np.abs(l1).max())  # H1 holds H0


def summary_lines(tmp_path, capsys, settings: dict, label: str) -> list:
    """The lines of ``cosim run robust``'s summary (with ``settings``) that hold ``label``."""
    from cosim.cli import main

    sets = [f"{k}={v}" for k, v in settings.items()]
    args = ["run", "robust", "--backend", "inprocess", "--no-figures", "--no-companion", "--out", str(tmp_path / "run")]
    assert main(args + [a for s in sets for a in ("--set", s)]) == 0
    return [line for line in capsys.readouterr().out.splitlines() if label in line]


def test_cosim_run_says_when_the_estimate_was_corrected_at_a_sines_onset(tmp_path, capsys):
    """One summary line with the time of the correction (the sine starts at 2 s; found about 0.5 s later)."""
    lines = summary_lines(tmp_path, capsys, {**HALF_HERTZ, "disturbance.0.mass": 3, "plant.m_c": 0.07}, "sine onset")
    assert len(lines) == 1, lines
    t = float(lines[0].split("t = ")[1].split()[0])
    assert 2.0 < t < 3.0


def test_the_test_reads_the_callers_record_as_its_own_buffer():
    """``SineOnsetTest(record=...)`` read in the rows the caller writes (as the fold does, checked every ``every``
    samples and at each one while blending) decides and corrects as :meth:`add` does on its own buffer: the
    same correction, at the same samples, on innovations that carry a 0.5 Hz sine's onset."""
    from controller.joint import JointEstimator
    from controller.onset import SineOnsetTest
    from plant_fmu.cable_model import CableParams

    est = JointEstimator(CableParams(), 1e-3, noise_std=1e-5, bandwidth=12.0, band=(np.pi, 3.5))
    est.hold_parameters()
    Ad, _, _, K, P = est.steady_filter()
    own = SineOnsetTest(Ad, K, P, est.r, 3, np.pi, 1e-3)
    fold = SineOnsetTest(Ad, K, P, est.r, 3, np.pi, 1e-3, record=(7, slice(2, 5)))
    # white innovations, and from sample 1500 those of a sine's onset on mass 3 (a jump of (r, a'''))
    rng = np.random.default_rng(3)
    nus = rng.normal(0.0, 1.0, (3000, 3)) * np.sqrt(1.0 / own._white)
    C = np.eye(3, len(Ad))
    error = own._D[:, 2 * 3 + 2] * 0.05
    for k in range(1500, 3000):
        nus[k] += C @ Ad @ error
        error = own._Fc @ error
    row, seen, parts = 0, 0, []
    for nu in nus:
        a = own.add(nu)
        fold.rows[row, 2:5] = nu
        row = row + 1 if row + 1 < len(fold.rows) else 0
        seen += 1
        b = None
        if seen == fold.every or fold.blending:
            b, seen = fold.samples(row, seen), 0
        assert (a is None) == (b is None)
        if a is not None:
            assert np.array_equal(a, b)
            parts.append(a)
    assert own.fired == fold.fired == 1
    assert len(parts) > 1  # blended over several samples


# sines between 0.25 and 0.5 Hz, which the onset test corrects as 0.5 Hz ones: on the output's mass of a soft and of
# the light, stiff cable, and on masses 1 and 2 of the heavy, soft one (where that correction cost the table); two
# slow ones whose innovations' mean square stays under twice its white value (no event at that level); and three
# whose mean square never crosses the event's level at all, found by the bias they leave (a slow event)
@pytest.mark.parametrize("f, m_c, k, mass, within", [(0.35, 0.1, 0.7, 3, 5e-3), (0.45, 0.1, 0.7, 3, 5e-3),
                                                     (0.4, 0.07, 1.3, 3, 5e-3), (0.35, 0.13, 0.7, 1, 5e-3),
                                                     (0.45, 0.13, 0.7, 2, 5e-3), (0.3, 0.13, 0.7, 3, 5e-3),
                                                     (0.25, 0.07, 1.3, 3, 5e-3), (0.25, 0.13, 0.7, 3, 1e-2),
                                                     (0.2, 0.13, 0.7, 3, 1e-2), (0.25, 0.1, 1.3, 3, 1e-2)])
def test_a_sine_of_another_frequency_is_identified_and_meets_the_table(f, m_c, k, mass, within):
    """Its frequency is identified from the positions since its onset (controller.onset.SineFrequency) and the band
    tuned to it, within 0.5 % (1 % for the slow events' sines, whose last look is a cycle after the event), the
    estimate's error blended out without a jump of ``u``; the table is met (with the band held at 0.5 Hz these
    ended 1.1-17.5 mm off at 10 s; the two slow ones were not corrected when the event level was 2, the last three,
    1.5-5.6 mm off at 10 s, not before the slow events). metrics.json keeps the configured band."""
    case = {"plant.m_c": m_c, "plant.k": k, "disturbance.0.mass": mass, **SINE, "disturbance.0.frequency": f}
    m, r = run(**case)
    ok, figures = meets_the_table(m, PEAK_FACTOR * feedforward_peak(m_c, k))
    assert ok, figures
    ctrl = m["controller"]
    assert ctrl["sine_onsets"] >= 1 and ctrl["robust_force_band"] == 0.5
    tuned = ctrl["band_retuned"]
    assert tuned and abs(tuned[-1][1] / f - 1.0) < within, tuned
    for t, _ in tuned:  # over the blend's first 50 ms (the reference's own moves, at 4 and 5 s, move u by 0.07 N)
        du = np.abs(np.diff(r.u[(r.t >= t - 0.005) & (r.t <= t + 0.05)]))
        assert du.max() <= 0.05, (t, du.max())


def _steady_filter():
    """The steady filter of the band model at 0.5 Hz (the controller's model, its parameters held)."""
    from controller.joint import JointEstimator
    from plant_fmu.cable_model import CableParams

    est = JointEstimator(CableParams(), 1e-3, noise_std=1e-5, bandwidth=12.0, band=(np.pi, 3.5))
    est.hold_parameters()
    return est, est.steady_filter()


def test_a_sine_through_a_filter_of_another_frequency_gives_its_signature():
    """SineFrequency's derivation: the onset of a 0.35 Hz sine on mass 3, a free response of the band model at
    0.35 Hz, run through the steady filter of the 0.5 Hz band (no noise), gives whitened innovations that are
    exactly its signatures times the jump's amplitudes, and identify() finds the frequency and the plant's state."""
    from controller.onset import SineFrequency, directions

    est, (Ad, Bd, Gd, K, P) = _steady_filter()
    frequency = SineFrequency(Ad, Bd, Gd, K, P, est.r, 3, np.pi, est.transition, est.h)
    omega, n, length = 2 * np.pi * 0.35, 3, 2500
    A, _, G_plant = est.transition(omega)
    alpha = np.zeros(4 * n)
    alpha[2 * n + 2], alpha[3 * n + 2] = 0.05, -0.02  # the sine's and the cosine's onsets on mass 3
    X = directions(len(Ad), n, omega) @ alpha  # the plant's state just after the onset; the filter's is 0
    ys = []
    for _ in range(length):
        X = A @ X + G_plant
        ys.append(X[:n])
    white, x = frequency.innovations(np.zeros(len(Ad)), np.array(ys), np.zeros(length))
    G, error = frequency.signatures(omega, length), frequency.error(omega, length)
    assert np.allclose(white, G @ alpha, rtol=0.0, atol=1e-9 * np.abs(white).max())
    assert np.allclose(x + error @ alpha, X, rtol=0.0, atol=1e-9 * np.abs(X).max())
    found, state, onset, gain = frequency.identify(white, x, [0])
    assert abs(found / omega - 1.0) < 1e-3 and onset == 0 and gain > 0
    assert np.allclose(state, X, rtol=0.0, atol=1e-3 * np.abs(X).max())


def test_a_retuned_band_is_the_configured_one_again_after_reset():
    """JointEstimator.retune moves the band's frequency (its transition is that of the band there); reset restores
    the configured one."""
    from controller.joint import JointEstimator
    from plant_fmu.cable_model import CableParams

    est = JointEstimator(CableParams(), 1e-3, noise_std=1e-5, bandwidth=12.0, band=(np.pi, 3.5))
    est.hold_parameters()
    configured = est.transition()[0]
    est.retune(2.0)
    assert est.band == (2.0, 3.5) and est.configured_band == (np.pi, 3.5)
    assert np.array_equal(est.transition()[0], est.transition(2.0)[0])
    assert not np.allclose(est.transition()[0], configured)
    est.reset(np.zeros(3))
    est.hold_parameters()
    assert est.band == (np.pi, 3.5) and np.array_equal(est.transition()[0], configured)


def test_cosim_run_says_when_the_band_was_tuned_to_a_sines_frequency(tmp_path, capsys):
    """One summary line with the frequencies the band was tuned to and when (a 0.4 Hz sine on mass 3)."""
    settings = {**SINE, "disturbance.0.frequency": 0.4, "disturbance.0.mass": 3}
    lines = summary_lines(tmp_path, capsys, settings, "sine frequency")
    assert len(lines) == 1, lines
    last = float(lines[0].split("tuned to ")[1].split(", ")[-1].split()[0])
    assert abs(last / 0.4 - 1.0) < 5e-3


def test_a_bias_in_the_innovations_is_a_slow_event_and_white_noise_is_none():
    """SineOnsetTest.bias: the mean of the whitened innovations over SLOW_TIME s in its standard deviations. White
    innovations give none over 20 s; a bias of 0.6 standard deviations on one mass (13.4 of the mean's) gives one
    slow event, however long it lasts, and another once it has stopped for REARM s and comes back."""
    from controller.onset import REARM, SLOW_LEVEL, SLOW_TIME, SineOnsetTest, _whitened

    est, (Ad, Bd, Gd, K, P) = _steady_filter()
    test = SineOnsetTest(Ad, K, P, est.r, 3, np.pi, est.h, length=3000)
    colour = np.linalg.inv(_whitened(Ad, K, P, est.r, 3)[2])  # white, unit innovations through this have the filter's covariance
    rng = np.random.default_rng(3)
    levels = []
    for _ in range(20_000):
        test.add(colour @ rng.standard_normal(3))
        levels.append(test.bias)
    assert test.slow_events == 0 and 2.0 < max(levels) < SLOW_LEVEL
    shift = np.array([0.0, 0.0, 0.6])
    for stretch in (3.0, REARM + 0.5, 2.0):  # on, off, on
        biased = stretch != REARM + 0.5
        for _ in range(int(stretch / est.h)):
            test.add(colour @ (rng.standard_normal(3) + (shift if biased else 0.0)))
        if biased:
            assert abs(test.bias - 0.6 * np.sqrt(SLOW_TIME / est.h)) < 3.0, test.bias
    assert test.slow_events == 2


def test_h0_from_two_onsets_is_the_direct_least_squares():
    """SineFrequency.two_onsets: the best l of eq. (onset) of H0 at the first sample and again s samples later, from
    one product of transforms, is the direct least squares at every s; a ramp that ends (H0's signatures at 0 and
    at s, no noise) is explained there, whatever a single onset explains."""
    from controller.onset import SECOND_ONSET, SineFrequency

    est, (Ad, Bd, Gd, K, P) = _steady_filter()
    frequency = SineFrequency(Ad, Bd, Gd, K, P, est.r, 3, np.pi, est.transition, est.h)
    length, q = 1800, 6
    G0 = frequency.signatures(np.pi, length)[:, :, :q]
    every = int(round(SECOND_ONSET / est.h))

    def direct(nu, shift):
        second = np.zeros_like(G0)
        second[shift:] = G0[:length - shift]
        X = np.hstack([G0.reshape(-1, q), second.reshape(-1, q)])
        b = X.T @ nu.reshape(-1)
        return float(b @ np.linalg.solve(X.T @ X + np.eye(2 * q), b))

    rng = np.random.default_rng(5)
    nu = rng.standard_normal((length, 3))
    assert np.isclose(frequency.two_onsets(nu, G0), max(direct(nu, s) for s in range(every, length - every, every)),
                      rtol=1e-9)
    ramp_ends = np.zeros(q)
    ramp_ends[5] = 0.02  # the ramp on mass 3
    shift = 20 * every
    nu = G0 @ ramp_ends
    nu[shift:] -= G0[:length - shift] @ ramp_ends
    energy = float(np.sum(nu ** 2))
    single = frequency.likelihood(np.pi, nu, G0)[0]
    assert frequency.two_onsets(nu, G0) > 0.999 * energy > 1.01 * single
