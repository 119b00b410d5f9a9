"""What the master holds over each step: ``simulation.input_delay`` and the ``[actuator]`` (CONTRACTS C1, C2).

Every run goes through the CLI in-process (``cosim run --backend inprocess``) and is checked
on its ``results.csv``: ``u`` (the input the plant held) against ``u_cmd`` (the controller's
command) shifted and limited by hand, the positions against the plant stepped by hand with
those inputs, and the commands against the controller's stages called one after the other.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_controller import stages_in_turn
from test_limits import refused

from cosim.cli import main

H = 1e-3
ROOT = Path(__file__).resolve().parents[1]


def run(tmp_path, *sets, scenario=None, name="run"):
    """``cosim run [SCENARIO] --backend inprocess --set ...``: the columns of ``results.csv`` by name,
    the resolved scenario and the metrics."""
    from cosim.scenario.load import load_scenario

    out = tmp_path / name
    argv = ["run", *([str(ROOT / scenario)] if scenario else []), "--backend", "inprocess", "--no-figures",
            "--no-companion", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    with open(out / "results.csv") as f:
        header = [h.strip('"') for h in f.readline().strip().split(",")]
        data = np.loadtxt(f, delimiter=",", ndmin=2)
    cols = {h: data[:, i] for i, h in enumerate(header)}
    return cols, load_scenario(out / "scenario.toml"), json.loads((out / "metrics.json").read_text())


def positions(cols, n=3):
    return np.column_stack([cols[f"y{i + 1}"] for i in range(n)])


def actuator_by_hand(u_cmd, u0, u_max, du_max):
    """``u_act[n] = clip(clip(u_cmd[n], u_act[n-1] -+ du_max h), -+u_max)``, ``u_act[-1] = u0``, in plain floats."""
    out, prev = [], u0
    for c in u_cmd:
        prev = min(max(min(max(float(c), prev - du_max * H), prev + du_max * H), -u_max), u_max)
        out.append(prev)
    return np.array(out)


def delayed_by_hand(u_act, u0, d):
    """``u[n] = u_act[n - d]``, ``u0`` for ``n < d``."""
    return np.concatenate([np.full(d, u0), u_act[: len(u_act) - d]])


# -- input_delay --------------------------------------------------------------------------------------
@pytest.mark.parametrize("d", [1, 3])
def test_input_delay_holds_the_command_of_d_steps_before_and_initial_u_until_then(tmp_path, d):
    from plant_fmu.cable_model import CableModel

    u0 = 0.3
    cols, s, _ = run(tmp_path, f"simulation.input_delay={d}", "simulation.stop=0.02", f"initial.u={u0}",
                     "controller.law=\"equivalent\"", "controller.estimator=\"observer\"")
    u, u_cmd = cols["u"], cols["u_cmd"]
    assert len(u) == 21 and s.simulation.input_delay == d
    # u[n] = u_cmd[n - d] (no actuator: u_act = u_cmd), initial.u before
    np.testing.assert_array_equal(u[:d], u0)
    np.testing.assert_array_equal(u, delayed_by_hand(u_cmd, u0, d))
    assert np.abs(np.diff(u_cmd)).max() > 1e-3  # the commands differ: a shift by d is visible
    # the plant stepped by hand with the shifted commands gives the logged states
    plant = CableModel(s.plant, s.initial.y, s.initial.v)
    x = [plant.x.copy()]
    for u_n in delayed_by_hand(u_cmd, u0, d)[:-1]:
        x.append(plant.step(float(u_n), H, None).copy())
    logged = np.column_stack([positions(cols), *[cols[f"v{i + 1}"] for i in range(3)]])
    np.testing.assert_allclose(logged, np.array(x), rtol=1e-15, atol=1e-15)
    # the controller accounts for the loop's delay (controller.input_delay follows it): the
    # observer's stages fed with the input the plant held, u_cmd[n - d - 1], give the logged commands
    from controller import FlatnessController
    from cosim.loop.signals import reference_grid, time_grid

    assert s.controller.input_delay == d
    ref = reference_grid(s, time_grid(s))
    ctl = FlatnessController(s.controller, s.model, H, ref)
    want = stages_in_turn(ctl, ref, positions(cols)[0], positions(cols), held=delayed_by_hand(u_cmd, u0, d))
    np.testing.assert_allclose(u_cmd, [u_n for u_n, _ in want], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("d", [1, 3])
def test_a_controller_told_of_no_delay_predicts_with_its_own_last_output(tmp_path, d):
    """``controller.input_delay = 0`` in a delayed loop: the observer's prediction holds ``u_cmd[n - 1]``."""
    cols, s, _ = run(tmp_path, f"simulation.input_delay={d}", "controller.input_delay=0", "simulation.stop=0.02",
                     "initial.u=0.3", "controller.law=\"equivalent\"", "controller.estimator=\"observer\"")
    from controller import FlatnessController
    from cosim.loop.signals import reference_grid, time_grid

    assert (s.simulation.input_delay, s.controller.input_delay) == (d, 0)
    np.testing.assert_array_equal(cols["u"], delayed_by_hand(cols["u_cmd"], 0.3, d))
    ref = reference_grid(s, time_grid(s))
    ctl = FlatnessController(s.controller, s.model, H, ref)
    want = stages_in_turn(ctl, ref, positions(cols)[0], positions(cols))
    np.testing.assert_allclose(cols["u_cmd"], [u_n for u_n, _ in want], rtol=1e-9, atol=1e-9)


def test_without_delay_and_actuator_u_is_the_command_and_open_loop_has_no_command(tmp_path):
    cols, s, _ = run(tmp_path, "simulation.stop=0.05")
    assert s.simulation.input_delay == 0
    np.testing.assert_array_equal(cols["u"], cols["u_cmd"])
    out = tmp_path / "open"
    assert main(["run", "--backend", "inprocess", "--open-loop", "--stop", "0.01", "--no-figures", "--out",
                 str(out)]) == 0
    assert '"u_cmd"' not in (out / "results.csv").read_text().splitlines()[0]


@pytest.mark.parametrize("value, words", [
    ("-1", ["simulation.input_delay must be an integer >= 0", "got -1"]),
    ("1.5", ["simulation.input_delay must be an integer", "got 1.5"]),
    ('"one"', ["simulation.input_delay must be an integer", "got 'one'"]),
    ("true", ["simulation.input_delay must be an integer", "got True"]),
    ("11", ["simulation.input_delay must be <= the step count 10", "got 11"]),
])
def test_a_bad_input_delay_is_one_line_and_exit_2(capsys, tmp_path, value, words):
    refused(capsys, tmp_path, ["run", "--backend", "inprocess", "--stop", "0.01", "--set",
                               f"simulation.input_delay={value}"], *words)


def test_a_backend_with_a_fixed_delay_takes_it_as_default_and_refuses_any_other(monkeypatch):
    from cosim.loop.backends import REGISTRY, BackendInfo, resolve_input_delay
    from cosim.scenario.sections import Simulation

    monkeypatch.setitem(REGISTRY, "closed", BackendInfo("closed", False, None, "a closed system", closes_loop=True,
                                                        input_delay=1))
    sim, found = resolve_input_delay(Simulation(backend="closed"))
    assert (sim.input_delay, found) == (1, [])
    assert resolve_input_delay(Simulation(backend="closed", input_delay=1))[1] == []
    found = resolve_input_delay(Simulation(backend="closed", input_delay=0))[1]
    assert len(found) == 1 and found[0].startswith("simulation.input_delay must be 1 with backend closed (")
    assert found[0].endswith("), got 0")
    # an open backend takes any delay
    assert resolve_input_delay(Simulation(backend="inprocess", input_delay=7))[1] == []


# -- [actuator] ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("d, u0", [(0, 0.5), (2, 0.5), (0, 4.0)])
def test_saturation_and_rate_limit_are_honoured_exactly_in_results_csv(tmp_path, d, u0):
    """``initial.u = 4 > u_max``: the saturation, applied last, holds from the first step on."""
    u_max, du_max = 3.0, 400.0
    cols, s, _ = run(tmp_path, f"actuator.u_max={u_max}", f"actuator.du_max={du_max}", f"initial.u={u0}",
                     f"simulation.input_delay={d}", "simulation.stop=3.0")
    u, u_cmd = cols["u"], cols["u_cmd"]
    assert (s.actuator.u_max, s.actuator.du_max) == (u_max, du_max)
    # the formula of C2, row by row, then the delay
    np.testing.assert_array_equal(u, delayed_by_hand(actuator_by_hand(u_cmd, u0, u_max, du_max), u0, d))
    assert np.abs(u).max() <= u_max
    steps = np.abs(np.diff(np.concatenate([[u0], u])))
    # the rate limit holds from an input within the saturation
    assert steps[int(abs(u0) > u_max) + d:].max() <= du_max * H + 1e-12
    # both limits are active: the relay commands +/-5 N
    assert np.abs(u_cmd).max() > u_max + 1
    assert np.sum(np.abs(u) == u_max) > 100
    assert np.sum(np.abs(steps - du_max * H) <= 1e-12) > 10


def test_every_pipeline_takes_the_applied_value_as_held():
    from controller import ControllerConfig, FlatnessController, paper_schedule
    from plant_fmu.cable_model import CableParams

    y0 = np.array([2.95, 4.95, 6.05])
    ref = paper_schedule().grid(0.0, H, 10, 6)
    for cfg in (ControllerConfig(), ControllerConfig(estimator="observer"),
                ControllerConfig(law="equivalent", adaptive=True)):
        ctl = FlatnessController(cfg, CableParams(), H, ref)
        ctl.reset(y0, 0.0)
        u, _ = ctl.step(0, y0)
        ctl.applied(u / 2)
        assert ctl.u_prev == u / 2, cfg


def test_the_observer_is_told_the_applied_input(tmp_path):
    """With the saturation active, the observer's stages fed with the applied u give the logged
    commands, and fed with the commands (what a wound-up observer believes) they do not."""
    from controller import FlatnessController
    from cosim.loop.signals import reference_grid, time_grid

    cols, s, _ = run(tmp_path, "actuator.u_max=1.0", "controller.law=\"equivalent\"",
                     "controller.estimator=\"observer\"", "simulation.stop=1.5")
    u, u_cmd = cols["u"], cols["u_cmd"]
    assert np.abs(u_cmd).max() > 1.5 and np.abs(u).max() == 1.0
    ref = reference_grid(s, time_grid(s))
    ctl = FlatnessController(s.controller, s.model, H, ref)
    ys = positions(cols)
    told = np.array([c for c, _ in stages_in_turn(ctl, ref, ys[0], ys, held=u)])
    np.testing.assert_allclose(u_cmd, told, rtol=1e-9, atol=1e-7)
    not_told = np.array([c for c, _ in stages_in_turn(ctl, ref, ys[0], ys)])
    assert np.abs(not_told - u_cmd).max() > 1e-3


def test_an_adaptive_run_at_a_saturation_does_not_wind_up(tmp_path):
    """The adaptive variant needs 16.9 N on the nominal plant; limited to 8 N, and told so, its
    estimates of k/m_c and m_c stay exact and it tracks as well as unlimited. (Told the command
    instead, its m_c estimate runs to the clip, 0.4 kg, and the cable leaves the reference by 30 m.)"""
    cols, s, m = run(tmp_path, "actuator.u_max=8.0", "plant.m_c=0.1", "plant.k=1.0", scenario="scenarios/adaptive.toml")
    assert s.controller.adaptive
    assert np.abs(cols["u_cmd"]).max() > 10 and np.abs(cols["u"]).max() == 8.0
    assert m["controller"]["k_over_m_c_estimate"] == pytest.approx(10.0, rel=1e-6)
    assert m["controller"]["m_c_estimate"] == pytest.approx(0.1, rel=1e-6)
    assert m["max_abs_error_after_transient"] <= 4e-3  # measured 9.4e-4 m, as without the limit
