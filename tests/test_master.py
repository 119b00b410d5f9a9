"""The fixed-step master end to end: the paper's numbers, exactness of the logged run, backends."""
import numpy as np
import pytest

from cosim.errors import CosimError
import scipy.linalg

from cosim.loop.backends import make_backend
from cosim.loop.master import metrics, run_loop
from cosim.scenario.load import load_scenario


@pytest.fixture(scope="module")
def paper_fmpy(fmu3):
    return run_loop(load_scenario(), make_backend("fmpy", fmu3))


def independent_plant(m_c, k, g, x0, u, h):
    """Positions after holding each u[n] for h, by scipy's expm of the written-out 3-mass ODE."""
    A = np.zeros((8, 8))
    A[0:3, 3:6] = np.eye(3)
    A[3, :3] = [-2 * k / m_c, k / m_c, 0]
    A[4, :3] = [k / m_c, -2 * k / m_c, k / m_c]
    A[5, :3] = [0, k / m_c, -k / m_c]
    A[3, 6] = 1 / m_c
    A[3:6, 7] = g
    E = scipy.linalg.expm(A * h)
    x = np.array(x0, float)
    out = [x[:3].copy()]
    for un in u:
        x = (E @ np.r_[x, un, 1.0])[:6]
        out.append(x[:3].copy())
    return np.array(out)


def test_paper_run_tracks_to_millimetres(paper_fmpy):
    m = metrics(paper_fmpy)
    assert m["steps"] == 10000 and m["backend"] == "fmpy"
    assert m["max_abs_error_after_transient"] < 5e-3
    assert m["final_abs_error"] < 1e-4
    assert m["controller"]["kappa"] == [15.0, 125.0, 625.0, 1875.0, 3125.0]
    assert m["controller"]["gains_form"] == "printed"
    # the printed law chatters: a near-full relay late in the run
    assert m["peak_abs_u"] == pytest.approx(5.0, abs=1e-3)
    assert m["u_total_variation_late"] > 1000


def test_time_grid_has_no_drift(paper_fmpy):
    t = paper_fmpy.t
    assert t[0] == 0.0 and t[-1] == 10.0
    assert np.array_equal(t, 1e-3 * np.arange(10001))


def test_logged_input_reproduces_logged_positions(paper_fmpy):
    r = paper_fmpy
    y = independent_plant(0.1, 1.0, 9.81, [2.95, 4.95, 6.05, 0, 0, 0], r.u[:-1], 1e-3)
    assert np.max(np.abs(y - r.y)) < 1e-8


def test_open_loop_keeps_oscillating(fmu3):
    r = run_loop(load_scenario(open_loop=True), make_backend("fmpy", fmu3))
    m = metrics(r)
    # u = k (F* - 5.886): y0 follows F* - 5.886
    assert np.allclose(r.u / 1.0, r.F_ref - 5.886, atol=1e-12)
    assert np.allclose(r.y[0], [3.057, 5.019, 6.0])
    assert min(m["residual_oscillation_after_8s"]) > 1.0


@pytest.mark.parametrize("backend", ["inprocess", "libcosim"])
def test_every_backend_gives_the_same_trajectory(fmu3, paper_fmpy, backend):
    pytest.importorskip("libcosimpy") if backend == "libcosim" else None
    stop = 3.0 if backend == "libcosim" else 10.0  # libcosim costs ~0.2 ms per step
    r = run_loop(load_scenario(stop=stop), make_backend(backend, fmu3))
    rows = len(r.t)
    assert np.max(np.abs(r.x - paper_fmpy.x[:rows])) < 1e-9
    assert np.max(np.abs(r.u - paper_fmpy.u[:rows])) < 1e-9


def test_disturbance_noise_and_mismatch_change_the_run(fmu3, tmp_path):
    base = run_loop(load_scenario(stop=3.0, backend="inprocess"), make_backend("inprocess"))
    noisy = run_loop(load_scenario(None, {"noise.std": 1e-6, "noise.seed": 1}, stop=3.0), make_backend("inprocess"))
    again = run_loop(load_scenario(None, {"noise.std": 1e-6, "noise.seed": 1}, stop=3.0), make_backend("inprocess"))
    assert np.array_equal(noisy.x, again.x)  # seeded
    assert np.max(np.abs(noisy.x - base.x)) > 1e-9
    # a 10 % heavier plant than the model: the steady error of issue 7 (about 0.2 m)
    nominal = run_loop(load_scenario(backend="inprocess"), make_backend("inprocess"))
    mismatch = run_loop(load_scenario(None, {"plant.m_c": 0.11, "controller.model.m_c": 0.1}),
                        make_backend("inprocess"))
    assert metrics(mismatch)["final_abs_error"] > 0.05 > 1e-4 > metrics(nominal)["final_abs_error"]
    spec = tmp_path / "d.toml"
    spec.write_text('[[disturbance]]\nkind = "step"\nmass = 3\namplitude = 0.5\nstart = 0.0\n'
                    '[simulation]\nopen_loop = true\nstop = 1.0\n')
    pushed = run_loop(load_scenario(spec), make_backend("fmpy", fmu3))
    free = run_loop(load_scenario(open_loop=True, stop=1.0), make_backend("fmpy", fmu3))
    # a constant force on the last mass: m_c y3'' gains 0.5 N at first
    dy = pushed.y[:, 2] - free.y[:, 2]
    t = pushed.t
    assert dy[10] == pytest.approx(0.5 / 0.1 * t[10] ** 2 / 2, rel=1e-3)


@pytest.mark.parametrize("failure", ["diverge", "interrupt"])
def test_fmu_is_always_freed_after_an_error(fmu3, monkeypatch, failure):
    from cosim.loop.backends import FmpyBackend
    from cosim.errors import CosimError
    import controller

    closed = []
    original = FmpyBackend.close

    def spy(self):
        closed.append(self.fmu is not None)
        original(self)

    monkeypatch.setattr(FmpyBackend, "close", spy)

    class Exploding(controller.FlatnessController):
        def step(self, n, y):
            if n == 50:
                if failure == "interrupt":
                    raise KeyboardInterrupt  # Ctrl-C in the middle of the loop
                return float("nan"), 0.0
            return super().step(n, y)

    monkeypatch.setattr(controller, "FlatnessController", Exploding)
    expected = KeyboardInterrupt if failure == "interrupt" else CosimError
    with pytest.raises(expected):
        run_loop(load_scenario(stop=1.0), make_backend("fmpy", fmu3))
    assert closed == [True]


def test_long_runs_show_a_progress_bar_short_ones_do_not(capsys):
    # 2 x 10^6 in-process steps take about 5 s: the bar appears after 2 s, on stderr
    run_loop(load_scenario(step=5e-6, backend="inprocess"), make_backend("inprocess"), progress=True)
    assert "step/s" in capsys.readouterr().err
    run_loop(load_scenario(stop=1.0, backend="inprocess"), make_backend("inprocess"), progress=True)
    assert "step" not in capsys.readouterr().err


def test_every_metric_a_sweep_can_collect_is_a_scalar_of_metrics():
    """cosim.loop.master.SCALAR_METRICS is the one list: sweep specs check their names against it."""
    from cosim.loop.master import SCALAR_METRICS
    from cosim.study import METRICS

    m = metrics(run_loop(load_scenario(backend="inprocess"), make_backend("inprocess")))
    assert METRICS == SCALAR_METRICS
    assert all(isinstance(m[k], (int, float)) for k in SCALAR_METRICS)


def test_an_fmu_backend_without_an_fmu_is_refused_not_built():
    """run_scenario builds nothing: the caller asks for the FMU."""
    from cosim.loop.runner import run_scenario

    with pytest.raises(CosimError, match="steps the plant FMU"):
        run_scenario(load_scenario(stop=0.01))


def test_a_diverged_loop_says_where_in_plain_numbers():
    # reach_rate 1e5 makes the sampled loop unstable (lambda h = 100): it diverges at t ~ 0.18 s
    s = load_scenario(None, {"controller.law": "equivalent", "controller.reach_rate": 1e5},
                      stop=1.0, backend="inprocess")
    with pytest.raises(CosimError, match="the loop diverged") as e:
        run_loop(s, make_backend("inprocess", None))
    assert "np." not in str(e.value) and " at t = 0." in str(e.value)


# -- the polled loop: the frame of run_loop and of the system run (cosim.loop.system_run.record) ----------

class _SignalledEngine:
    """An engine for ``record`` in whose third step a signal is recorded (as the handler does inside), or fails."""

    inputs_ahead = False

    def __init__(self, signalled, fails):
        self.signalled, self.fails, self.steps, self.closed = signalled, fails, 0, 0

    def step(self):
        from cosim.interrupt import INTERRUPT

        self.steps += 1
        if self.steps == 3:
            if self.signalled:
                INTERRUPT.signum = 15  # SIGTERM, recorded and swallowed
            if self.fails:
                raise CosimError("libcosim: the step from t = 0.002 s failed")

    def reader(self, instance, names):
        return lambda: [0.0] * len(names)

    def close(self):
        self.closed += 1


@pytest.mark.parametrize("signalled, fails, expected", [(True, False, KeyboardInterrupt),
                                                       (True, True, KeyboardInterrupt), (False, True, CosimError)])
def test_a_signal_in_the_system_run_stops_it_after_the_step_and_closes_the_engine(signalled, fails, expected):
    """An error a recorded signal caused is the interrupt; any other error stays itself; the engine is closed once."""
    from cosim.interrupt import INTERRUPT
    from cosim.loop.system_run import record

    engine = _SignalledEngine(signalled, fails)
    try:
        with pytest.raises(expected):
            record(engine, load_scenario(stop=1.0))
    finally:
        INTERRUPT.signum = None
    assert engine.steps == 3 and engine.closed == 1
