"""The robust variant of issue 25: forces that vary, an actuator bound it plans for, its cost structure."""
import csv
from pathlib import Path

import numpy as np
import pytest

from cosim.loop.master import metrics
from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario

from test_robust_controller import SCENARIO, drive_filter, feedforward_peak

# issue 25's table
MAX_E, FINAL_E, TV, PEAK_FACTOR = 1e-2, 1e-3, 1.0, 1.3


def run(**overrides):
    """``(metrics, RunResult)`` of scenarios/robust.toml with ``overrides``, in process."""
    result = run_scenario(load_scenario(SCENARIO, {"simulation.backend": "inprocess", **overrides}))
    return metrics(result), result


def ramp(folder: Path, amplitude: float, start: float, duration: float) -> str:
    """A CSV force rising from 0 at ``start`` to ``amplitude`` over ``duration`` s, then held."""
    path = folder / f"ramp_{amplitude}_{start}_{duration}.csv"
    path.write_text(f"t,force\n0,0\n{start},0\n{start + duration},{amplitude}\n20,{amplitude}\n")
    return str(path)


def meets_the_table(m: dict, peak_limit: float) -> tuple:
    figures = (m["max_abs_error_after_transient"], m["final_abs_error"], m["u_total_variation_late"], m["peak_abs_u"])
    ok = figures[0] <= MAX_E and figures[1] <= FINAL_E and figures[2] <= TV and figures[3] <= peak_limit
    return ok, figures


SINE = {"disturbance.0.kind": "sine", "disturbance.0.amplitude": 0.01, "disturbance.0.frequency": 0.2,
        "disturbance.0.start": 2.0}
# each corner of the box with a 0.02 N step on mass 2, and a 0.2 Hz sine and a ramp to -0.02 N over 1 s on
# its hard mass (that of tests/test_robust_controller.py); a 0.02 N step on mass 3, the output's, is outside
# the table (docs/robust.md, "Limits")
CORNERS = ((0.07, 0.7, 3), (0.07, 1.3, 3), (0.13, 0.7, 2), (0.13, 1.3, 3))
CASES = [(m_c, k, kind, mass if kind != "step" else 2) for m_c, k, mass in CORNERS for kind in ("step", "sine", "ramp")]


@pytest.mark.parametrize("m_c, k, kind, mass", CASES)
def test_the_corners_meet_the_table_with_a_varying_force(m_c, k, kind, mass, tmp_path):
    force = {"ramp": {"disturbance.0.kind": "csv", "disturbance.0.file": ramp(tmp_path, -0.02, 3.0, 1.0),
                      "disturbance.0.start": 0.0},
             "sine": SINE,
             "step": {"disturbance.0.amplitude": 0.02, "disturbance.0.start": 4.5}}[kind]
    m, _ = run(**{"plant.m_c": m_c, "plant.k": k, "disturbance.0.mass": mass, "noise.seed": 2, **force})
    ok, figures = meets_the_table(m, PEAK_FACTOR * feedforward_peak(m_c, k))
    assert ok, figures


def test_a_bound_the_schedule_fits_in_is_met_at_the_heavy_soft_corner():
    # 8 N: the true feedforward needs 6.86 N; the paper's schedule is kept (no stretch)
    m, r = run(**{"actuator.u_max": 8.0, "disturbance.0.amplitude": 0.02})
    ok, figures = meets_the_table(m, 8.0)
    assert ok, figures
    assert m["controller"]["stretch"] == 1.0 and m["controller"]["plan_within_bounds"] is True


def test_a_bound_below_the_schedules_need_stretches_it_and_the_loop_tracks_the_new_plan(tmp_path):
    # 6.5 N < 6.86 N: the moves are stretched until the planned input fits in 97 % of the bound
    m, r = run(**{"actuator.u_max": 6.5})
    ok, figures = meets_the_table(m, 6.5)
    assert ok, figures
    info = m["controller"]
    assert 1.0 < info["stretch"] < 1.2 and info["plan_within_bounds"] is True  # measured 1.0375
    assert info["planned_peak_u"] <= 0.97 * 6.5 + 1e-9
    # the error is against the reference planned, which is not the scenario's
    assert r.F_paper is not None and np.max(np.abs(r.F_ref - r.F_paper)) > 0.1
    assert np.allclose(r.error, r.F_ref - r.y[:, 2])
    # 6 N cannot be met by any schedule: test_cosim_run_warns_in_one_line_when_no_plan_fits_the_bound


def test_the_plan_does_not_depend_on_the_stop_time():
    """The plan covers the whole schedule: a run stopped at 0.5 s (before the 3 s transition ends, and
    before the first move) plans what a 10 s run plans, and its rows are the 10 s run's first rows.
    On a reference cut at the stop time, 0.5 s planned a 29,684 N peak (stretch 3, no fit)."""
    runs = {stop: run(**{"actuator.u_max": 6.5, "simulation.stop": stop}) for stop in (0.5, 3.0, 10.0)}
    plans = {stop: (m["controller"]["stretch"], m["controller"]["planned_peak_u"], m["controller"]["plan_within_bounds"])
             for stop, (m, _) in runs.items()}
    assert plans[0.5] == plans[3.0] == plans[10.0], plans
    assert 1.0 < plans[10.0][0] < 1.2 and plans[10.0][1] <= 0.97 * 6.5
    short = runs[0.5][1]
    k = len(short.t)
    assert k == 501
    for stop in (3.0, 10.0):
        long = runs[stop][1]
        assert np.array_equal(short.F_ref, long.F_ref[:k]) and np.array_equal(short.F_paper, long.F_paper[:k])
        assert np.array_equal(short.u_cmd, long.u_cmd[:k]) and np.array_equal(short.x, long.x[:k])


PLAN_HASH = """
import hashlib, sys
from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario
r = run_scenario(load_scenario(sys.argv[1], {"simulation.backend": "inprocess", "simulation.stop": 3.0}))
print(hashlib.sha256(r.u_cmd.tobytes() + r.F_ref.tobytes()).hexdigest())
"""


def test_the_plan_is_the_same_whatever_openblas_threads():
    """The plan's products and solves make no threaded BLAS call, which a loaded 2-core machine made
    it wait for (3.6-8.5x the paper law's step): its rows and the loop's input are the same bits with
    one OpenBLAS thread as with two (on main the plan's epsilon moved by 2e-8 between them)."""
    import os
    import subprocess
    import sys

    hashes = set()
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", PLAN_HASH, str(SCENARIO)], env=env, capture_output=True,
                             text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        hashes.add(out.stdout.strip())
    assert len(hashes) == 1, hashes


def test_the_bounds_hold_exactly_in_results_csv(tmp_path):
    import cosim

    cosim.run("robust", set={"simulation.backend": "inprocess", "actuator.u_max": 6.5, "actuator.du_max": 200.0},
              out=tmp_path / "run", figures=False, companion=False)
    with open(tmp_path / "run" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    u = np.array([float(r["u"]) for r in rows])
    assert np.max(np.abs(u)) <= 6.5
    assert np.max(np.abs(np.diff(u))) <= 200.0 * 1e-3 * (1 + 1e-12)
    e = np.array([float(r["e"]) for r in rows])
    assert np.max(np.abs(e[1999:])) <= MAX_E  # tracked, against the planned F_ref it logs
    assert "planned reference" not in rows[0]  # the columns are the usual ones


def test_a_rate_bound_is_planned_for_from_the_end_of_the_warm_up():
    """du_max = 20 N/s at the heavy, soft corner. The plan starts at the held input's rate (zero) and
    weighs its rate against du_max; the paper schedule's moves need 70 N/s where they start and end
    (u' jumps there by F*^(7) / b), so they are stretched, at least (70 / 19.4)^(1/7) = 1.2x. On main
    the plan's first samples moved 0.25 N each (250 N/s), and the loop was lost (44 m)."""
    m, r = run(**{"actuator.du_max": 20.0})
    info = m["controller"]
    assert info["plan_within_bounds"] is True and 1.19 < info["stretch"] < 1.35, info  # measured 1.206
    assert m["max_abs_error_after_transient"] <= MAX_E and m["final_abs_error"] <= FINAL_E
    assert np.max(np.abs(np.diff(r.u))) <= 20.0 * 1e-3 * (1 + 1e-12)
    # the stretched return move ends after 8.5 s, inside the TV window: after it ends, TV(u) is that of a hold
    moving = np.flatnonzero(np.abs(np.diff(r.F_ref)) > 0.0)
    end = moving[-1] + 1
    assert r.t[end] > 8.5
    assert np.sum(np.abs(np.diff(r.u[end:]))) <= TV


def lobe_peaks(error: np.ndarray) -> list:
    """The peaks of ``|e|`` between the sign changes of ``e``, in turn."""
    cuts = np.flatnonzero(np.diff(np.signbit(error))) + 1
    return [float(np.max(np.abs(lobe))) for lobe in np.split(error, cuts) if len(lobe)]


@pytest.mark.parametrize("case", ["mild", "far"])
def test_no_windup_after_a_saturated_interval(case, tmp_path):
    """From the start of a saturated interval, the error's successive peaks decrease (none above 1.1x the one
    before it) until they are within 5 % of the first, and the run ends within 1 mm.

    mild: the heavy, soft corner at 6.5 N with a rate limit of 50 N/s; the plan fits (stretched 1.06x) and a
    0.03 N step on mass 2 at 4.5 s, which it does not know, pushes the command just beyond the bound on the
    2 m hold (6.25 N); clipped, the excursion peaks (6.4 mm) just after the interval, from the cable's
    inertia, and decays (noise-free, so the peaks are the loop's).
    far: the light, soft cable with u_max = 1.15x its true feedforward peak (3.13 N; its 2 m hold takes
    2.72 N) and a 0.02 N step on mass 3, the output's, at 4.5 s, with the scenario's noise: the command goes
    far beyond the bound; re-planning the transition from the clipped state (eq. (R7) before the back-off)
    left the plan by 8.5 m.
    """
    if case == "mild":
        over, bound = {"actuator.u_max": 6.5, "actuator.du_max": 50.0, "disturbance.0.amplitude": 0.03,
                       "disturbance.0.start": 4.5, "noise.std": 0.0}, 6.5
    else:
        bound = 1.15 * feedforward_peak(0.07, 0.7)
        over = {"plant.m_c": 0.07, "plant.k": 0.7, "disturbance.0.mass": 3, "actuator.u_max": bound,
                "disturbance.0.amplitude": 0.02, "disturbance.0.start": 4.5}
    m, r = run(**over)
    limited = np.flatnonzero((np.abs(r.u) >= bound * (1 - 1e-12)) & (r.t > 0.1))
    assert len(limited) > 0 and r.t[limited[0]] > 4.0  # saturated by the force, not by the plan
    peaks = lobe_peaks(r.error[limited[0]:])
    peaks = peaks[next(i for i, p in enumerate(peaks) if p > 0.05 * max(peaks)):]  # from the excursion's first
    peaks = [p for p in peaks if p > 0.05 * peaks[0]]  # until within 5 % of it
    assert all(later <= 1.1 * before for before, later in zip(peaks, peaks[1:])), peaks
    assert m["final_abs_error"] <= FINAL_E


@pytest.mark.parametrize("kind", ["ramp", "sine"])
def test_the_estimator_recovers_a_ramp_and_a_sine(kind):
    """Open loop, the filter alone: from 1 s after a force starts on the last mass, it is known within 10 %.

    The ramp (to 0.02 N over 3 s) within 10 % of its value at each sample, the 0.2 Hz sine (0.01 N)
    within 10 % of its amplitude.
    """
    def force(t):
        s = t - 1.0
        if s < 0.0:
            return 0.0
        return 0.02 * min(s / 3.0, 1.0) if kind == "ramp" else 0.01 * np.sin(2 * np.pi * 0.2 * s)

    errors = [abs(est.forces[2] - held) / (abs(held) if kind == "ramp" else 0.01)
              for n, est, held in drive_filter(10.0, 4000, 500, force) if n >= 2000]
    assert max(errors) <= 0.1, max(errors)


def test_cosim_run_warns_in_one_line_when_no_plan_fits_the_bound(tmp_path, capsys):
    """u_max = 6 N is below what holding F* = 2 m takes at this corner (6.25 N): the summary says
    the stretch and the planned peak, and one warning line on stderr says the bound cannot be met."""
    from cosim.cli import main

    import json

    # the whole run: a run that stops before the transition ends plans on a cut reference
    args = ["run", str(SCENARIO), "--backend", "inprocess", "--no-figures", "--no-companion", "--out"]
    for u_max, warned in ((6.0, 1), (8.0, 0)):
        out = tmp_path / f"u{u_max}"
        assert main([*args, str(out), "--set", f"actuator.u_max={u_max}"]) in (0, None)
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if "no plan fits the actuator's bound" in line]
        assert len(lines) == warned, err
        assert json.loads((out / "metrics.json").read_text())["controller"]["plan_within_bounds"] is (not warned)


def test_the_plans_solver_above_lapacks_single_thread_size_is_gaussian_elimination():
    # 120 unknowns (N = 13): the element-wise elimination, which agrees with LAPACK to rounding
    from controller.transition import SINGLE_THREAD_SOLVE, _solve

    rng = np.random.default_rng(1)
    A, b = rng.standard_normal((120, 120)), rng.standard_normal(120)
    assert A.size >= SINGLE_THREAD_SOLVE
    x = _solve(A, b)
    assert np.allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        _solve(np.zeros((120, 120)), b)


def test_cosim_run_says_when_the_loop_backed_off(tmp_path, capsys):
    """A 0.02 N step on mass 3 of the light, soft cable at u_max = 1.15x its feedforward: the summary and
    metrics.json say the loop backed off (eq. (R7)), and the run still ends on the reference."""
    import json

    from cosim.cli import main

    out = tmp_path / "run"
    assert main(["run", str(SCENARIO), "--backend", "inprocess", "--no-figures", "--no-companion", "--out", str(out),
                 "--set", "plant.m_c=0.07", "--set", f"actuator.u_max={1.15 * feedforward_peak(0.07, 0.7)}",
                 "--set", "disturbance.0.mass=3", "--set", "disturbance.0.amplitude=0.02",
                 "--set", "disturbance.0.start=4.5"]) in (0, None)
    lines = [line for line in capsys.readouterr().out.splitlines() if "backed off" in line]
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"]["back_offs"] >= 1 and len(lines) == 1 and "x0.6" in lines[0]
    assert m["final_abs_error"] <= FINAL_E


@pytest.mark.parametrize("band_bandwidth, after", [(9.0, 1.0), (5.5, 3.0)])
def test_the_band_model_recovers_a_half_hertz_sine(band_bandwidth, after):
    """Open loop, the filter alone: a 0.01 N sine of 0.5 Hz on the last mass from 1 s is known within 10 % of its
    amplitude from ``after`` seconds after it starts (the ramp-only model stays 34 % off)."""
    def force(t):
        return 0.0 if t < 1.0 else 0.01 * np.sin(np.pi * (t - 1.0))

    first = int(round((1.0 + after) / 1e-3))
    errors = [abs(est.forces[2] - held) / 0.01
              for n, est, held in drive_filter(10.0, 5000, 500, force, band=(np.pi, band_bandwidth)) if n >= first]
    assert max(errors) <= 0.1, max(errors)
