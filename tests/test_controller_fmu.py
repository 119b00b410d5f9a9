"""The controller as an FMI 2.0 co-simulation FMU (issue 14, CONTRACTS C3).

It validates (fmpy, ``cosim validate``); stepped by fmpy against the in-process plant it
gives the u sequence of :class:`controller.FlatnessController` (with the actuator) fed the
same positions, bit for bit; bad inputs are refused with ``fmi2Error`` and one log line;
its Riccati equation is solved without scipy, and it runs with numpy inside a bare C host
on a machine where every Python installation is hidden.
"""
from __future__ import annotations

import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import Harness
from controller_fmu.build import MODEL_NAME, start_values
from controller_fmu.parameters import PARAMETERS
from fmu_hosts import BARE_ENV, extract, host, statuses, trajectory  # noqa: F401 (fixture)
from fmu_kit import launcher

FMI_ERROR = 3
ROOT = Path(__file__).resolve().parents[1]
STEPS_SHORT = 2000  # 2 s: the start, and the first move from t = 1 s


@pytest.fixture(scope="session")
def ctrl_dir(ctrl_fmu, tmp_path_factory):
    return extract(ctrl_fmu, tmp_path_factory.mktemp("controller_fmu_x"))


def _scenario(path=None, **overrides):
    from cosim.scenario.load import load_scenario

    return load_scenario(path, overrides)


def _start(variable):
    """The start value of an fmpy ScalarVariable as a Python value (a Real as float, ``inf`` too)."""
    return {"Boolean": lambda s: s == "true", "String": str, "Integer": int}.get(variable.type, float)(variable.start)


# -- the modelDescription and the standard's checks --------------------------------------------

def test_fmpy_validate_finds_no_problem(ctrl_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(ctrl_fmu)) == []


def test_cosim_validate_passes(ctrl_fmu, capsys):
    from cosim.cli import main

    assert main(["validate", str(ctrl_fmu)]) == 0, capsys.readouterr().out
    assert "is compliant" in capsys.readouterr().out


def test_variables_are_those_of_the_contract(ctrl_fmu):
    from fmpy import read_model_description

    md = read_model_description(str(ctrl_fmu))
    by = {v.name: v for v in md.modelVariables}
    assert md.coSimulation.modelIdentifier == MODEL_NAME == md.modelName
    assert [n for n, v in by.items() if v.causality == "input"] == ["y1", "y2", "y3"]
    assert [n for n, v in by.items() if v.causality == "output"] == ["u", "sigma", "F_ref", "v1_hat", "v2_hat",
                                                                      "v3_hat"]
    assert {n for n, v in by.items() if v.causality == "parameter"} == set(PARAMETERS)
    assert by["law"].type == "String" and by["adaptive"].type == "Boolean"
    assert by["u"].unit == "N" and by["y1"].unit == "m" and by["sigma"].unit == "m/s5" and by["W"].unit == "m/s6"
    # start values: the paper's scenario
    assert float(by["W"].start) == 5000.0 and float(by["h"].start) == 1e-3 and float(by["u_max"].start) == math.inf
    assert by["segments"].start == "1.0 4.0 2.0; 5.0 8.0 6.0" and by["law"].start == "boundary_layer"


def test_every_scalar_controller_setting_is_a_parameter(ctrl_fmu):
    """Each bool, str, int or float field of ControllerConfig (or ``X | None``) starts at its default (None: 0)."""
    import typing
    from dataclasses import fields

    from fmpy import read_model_description

    from controller import ControllerConfig

    by = {v.name: v for v in read_model_description(str(ctrl_fmu)).modelVariables if v.causality == "parameter"}
    scalar = [f for f in fields(ControllerConfig) if not isinstance(f.default, (tuple, list))]
    assert {"robust", "robust_noise", "robust_input_filter", "warmup"} <= {f.name for f in scalar}
    missing = [f.name for f in scalar if f.name not in by]
    assert not missing, f"ControllerConfig fields that are not parameters of the FMU: {missing}"
    hints = typing.get_type_hints(ControllerConfig)
    for f in scalar:
        (base,) = set(typing.get_args(hints[f.name])) - {type(None)} or {hints[f.name]}
        kind = {bool: "Boolean", str: "String", int: "Integer", float: "Real"}[base]
        assert by[f.name].type == kind, f.name
        assert _start(by[f.name]) == (0.0 if f.default is None else f.default), f.name
    # the list-valued ones are not parameters
    assert "roots" not in by and "coefficients" not in by


def test_default_start_values_are_the_paper_scenarios():
    from controller_fmu.parameters import defaults

    paper = {k: (float(v) if v in ("inf", "-inf") else v) for k, v in start_values(_scenario()).items()}
    assert defaults() == paper


def test_the_fmu_carries_numpy_and_not_scipy(ctrl_fmu):
    with zipfile.ZipFile(ctrl_fmu) as z:
        names = z.namelist()
    site = "binaries/linux64/python{0}.{1}/site-packages/".format(*sys.version_info[:2])
    assert f"{site}numpy/__init__.pyc" in names
    assert any(n.startswith(f"{site}numpy.libs/libgfortran") for n in names)
    assert not [n for n in names if "scipy/" in n or n.endswith(".pyi") or "/tests/" in n or "/f2py/" in n
                or "/include/" in n]
    assert not [n for n in names if n.startswith(site) and n.endswith(".py")]  # compiled, sourceless


# -- cosim build --controller, and the cache ----------------------------------------------------

def test_cosim_build_controller_takes_the_scenarios_values(tmp_path, capsys):
    from fmpy import read_model_description

    from cosim.cli import main

    assert main(["build", "--controller", str(ROOT / "scenarios/adaptive.toml"), "--out", str(tmp_path)]) == 0
    path = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert path == (tmp_path / f"{MODEL_NAME}.fmu").resolve()
    start = {v.name: v.start for v in read_model_description(str(path)).modelVariables}
    # the controller's settings and its model (not the plant's m_c = 0.13)
    assert start["law"] == "equivalent" and start["adaptive"] == "true"
    assert float(start["omega"]) == 7.0 and float(start["reach_rate"]) == 10.0
    assert float(start["m_c"]) == 0.1 and float(start["k"]) == 1.0


def test_cosim_build_controller_of_the_robust_scenario_validates(tmp_path, capsys):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from cosim.cli import main

    assert main(["build", "--controller", str(ROOT / "scenarios/robust.toml"), "--out", str(tmp_path)]) == 0
    path = Path(capsys.readouterr().out.strip().splitlines()[-1])
    by = {v.name: v for v in read_model_description(str(path)).modelVariables}
    # every parameter starts at the scenario's value; robust_noise is its noise.std
    expected = start_values(_scenario("scenarios/robust.toml"))
    assert expected["robust"] is True and expected["robust_noise"] == 1e-5 and set(expected) == set(PARAMETERS)
    for name, value in expected.items():
        assert _start(by[name]) == (float(value) if by[name].type == "Real" else value), name
    assert validate_fmu(str(path)) == []
    assert main(["validate", str(path)]) == 0, capsys.readouterr().out
    assert "is compliant" in capsys.readouterr().out


def test_every_setting_has_a_unit_and_description():
    from controller_fmu.parameters import CONFIG_PARAMETERS, SETTING_TEXT

    assert set(SETTING_TEXT) == set(CONFIG_PARAMETERS)
    assert all(par.description for par in PARAMETERS.values())


@pytest.mark.parametrize("argv, words", [
    (["--controller", "--masses", "4"], "--masses 4 disagrees with plant.n = 3"),
    (["--controller", "no-such.toml"], "no-such.toml: cannot be read"),
])
def test_cosim_build_controller_bad_usage_is_one_line_and_writes_nothing(tmp_path, capsys, argv, words):
    from cosim.cli import main

    assert main(["build", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "out").exists()


def test_ensure_controller_fmu_builds_once_per_start_values(tmp_path, monkeypatch):
    from cosim import fmu_cache

    monkeypatch.setenv("CABLE_COSIM_CACHE", str(tmp_path))
    first = fmu_cache.ensure_controller_fmu(3)
    inode = first.stat().st_ino  # a rebuild renames a new file into place
    assert fmu_cache.ensure_controller_fmu(3) == first and first.stat().st_ino == inode
    other = fmu_cache.ensure_controller_fmu(3, {"W": 3000.0})
    assert other != first and other.is_file()


# -- the same u as the library ------------------------------------------------------------------

def _set_parameters(slave, md, values):
    """Set every parameter of ``values`` through FMI (Real, Boolean or String)."""
    by = {v.name: v for v in md.modelVariables}
    for name, value in values.items():
        v = by[name]
        if v.type == "String":
            slave.setString([v.valueReference], [value])
        elif v.type == "Boolean":
            slave.setBoolean([v.valueReference], [value])
        elif v.type == "Integer":
            slave.setInteger([v.valueReference], [value])
        else:
            slave.setReal([v.valueReference], [float(value)])


def _library_and_fmu(ctrl_dir, scenario, steps, stop=None, info=None):
    """``(u, sigma)`` of the FMU (given ``stop`` as its stopTime) and of the library (the scenario's
    whole run), each ``(steps,)``, on the in-process plant with the scenario's forces; ``info``, a dict,
    receives the library controller's ``info()`` at the end.

    Every call loads the one extracted copy: the FMU's binary stays loaded until the process
    exits, so extracting it again over a loaded copy would rewrite mapped code (a crash).
    """
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    from controller import FlatnessController
    from controller.actuator import Actuator
    from cosim.loop.signals import disturbance_grid, reference_grid, reference_schedule, time_grid
    from plant_fmu.cable_model import CableModel

    h, n = scenario.simulation.step, scenario.n
    t = time_grid(scenario)
    act = Actuator(scenario.actuator.u_max, scenario.actuator.du_max, h)
    ctrl = FlatnessController(scenario.controller, scenario.model, h, reference_grid(scenario, t),
                              (act.u_max, act.du_max), scenario.simulation.start, reference_schedule(scenario))
    md = read_model_description(str(ctrl_dir))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(ctrl_dir), modelIdentifier=MODEL_NAME, instanceName="c")
    slave.instantiate()
    # a stopTime before the end of the schedule cuts the FMU's reference rows, not the robust variant's plan
    slave.setupExperiment(startTime=scenario.simulation.start, stopTime=stop)
    slave.enterInitializationMode()
    _set_parameters(slave, md, start_values(scenario))
    slave.exitInitializationMode()
    plant = CableModel(scenario.plant, scenario.initial.y, scenario.initial.v)
    forces = disturbance_grid(scenario, t)
    ys = [vr[f"y{i + 1}"] for i in range(n)]
    out = np.empty((2, 2, steps))
    assert slave.getReal([vr["u"]]) == [scenario.initial.u]  # u = u0 after initialization
    for k in range(steps):
        y = plant.x[:n].copy()
        slave.setReal(ys, list(y))
        slave.doStep(float(t[k]), h)
        out[0, :, k] = slave.getReal([vr["u"], vr["sigma"]])
        if k == 0:
            ctrl.reset(y, scenario.initial.u)
            act.reset(scenario.initial.u)
        u_cmd, out[1, 1, k] = ctrl.step(k, y)
        out[1, 0, k] = act.apply(u_cmd)
        ctrl.applied(out[1, 0, k])
        plant.step(out[1, 0, k], h, None if forces is None else forces[k])
    slave.terminate()
    slave.freeInstance()
    if info is not None:
        info.update(ctrl.info())
    return out[0], out[1]


def _quiet_robust(disturbance=False, **overrides):
    """scenarios/robust.toml's plant (m_c +30 %, k -30 %) and controller, without noise (and its disturbance
    only with ``disturbance``)."""
    import tomllib

    from cosim.scenario.load import load_scenario

    tables = tomllib.loads((ROOT / "scenarios/robust.toml").read_text())
    if not disturbance:
        del tables["disturbance"]
    tables["noise"] = {"std": 0.0}
    return load_scenario(None, overrides, tables=tables, source="robust.toml without noise and disturbance")


@pytest.mark.parametrize("overrides", [
    {},  # robust_noise = noise.std = 0
    {"controller.robust_noise": 1e-5, "controller.robust_input_filter": math.inf, "controller.warmup": 0.2},
    {"controller.input_delay": 1},  # its filter takes the input held to be the output of the sample before
])
def test_robust_variant_gives_the_libraries_u_bit_for_bit(ctrl_dir, overrides):
    scenario = _quiet_robust(**overrides)
    assert scenario.controller.robust and (scenario.plant.m_c, scenario.plant.k) == (0.13, 0.7)
    assert (scenario.model.m_c, scenario.model.k) == (0.1, 1.0)
    # 3 s: the warm-up, the planned transition, the parameters held from 1 s, the first move
    fmu, lib = _library_and_fmu(ctrl_dir, scenario, 3000)
    assert np.all(np.isfinite(fmu))
    assert np.array_equal(fmu[0], lib[0]), np.max(np.abs(fmu[0] - lib[0]))
    assert np.array_equal(fmu[1], lib[1]), np.max(np.abs(fmu[1] - lib[1]))
    # the warm-up holds one input, then the law acts
    warmup = round(scenario.controller.warmup / scenario.simulation.step)
    assert np.ptp(fmu[0][:warmup]) == 0.0 and np.ptp(fmu[0][warmup:]) > 1e-2


def test_robust_fmu_corrects_a_sines_onset_as_the_library(ctrl_dir):
    """robust.toml's band model in the FMU: a 0.01 N sine of 0.5 Hz on mass 3 from 2 s, found by the onset test
    (numpy's FFT inside the FMU) and corrected at the same sample, the same u bit for bit."""
    scenario = _quiet_robust(**{"disturbance.0.kind": "sine", "disturbance.0.amplitude": 0.01,
                                "disturbance.0.frequency": 0.5, "disturbance.0.start": 2.0, "disturbance.0.mass": 3},
                             disturbance=True)
    info = {}
    fmu, lib = _library_and_fmu(ctrl_dir, scenario, 3500, info=info)
    assert info["sine_onsets"] == 1 and 2.3 < info["sine_onset_times"][0] < 3.0, info
    assert np.array_equal(fmu[0], lib[0]), np.max(np.abs(fmu[0] - lib[0]))


@pytest.mark.parametrize("f", [0.4, 0.25])
def test_robust_fmu_tunes_the_band_to_a_sines_frequency_as_the_library(ctrl_dir, f):
    """A 0.4 Hz sine, corrected as a 0.5 Hz one, and a 0.25 Hz one, found by its bias in the innovations (a slow
    event): in the FMU its frequency is found (controller.onset.SineFrequency) and the band tuned to it at the same
    samples as in the library, the same u bit for bit."""
    scenario = _quiet_robust(**{"disturbance.0.kind": "sine", "disturbance.0.amplitude": 0.01,
                                "disturbance.0.frequency": f, "disturbance.0.start": 2.0, "disturbance.0.mass": 3},
                             disturbance=True)
    info = {}
    fmu, lib = _library_and_fmu(ctrl_dir, scenario, 4600, info=info)
    tuned = info["band_retuned"]
    assert tuned and abs(tuned[-1][1] / f - 1.0) < 0.02, info
    assert np.array_equal(fmu[0], lib[0]), np.max(np.abs(fmu[0] - lib[0]))


def test_robust_fmu_plans_as_the_library_whatever_its_stop_time(ctrl_dir):
    # a bound below the paper schedule's need at this corner (6.86 N): the plan stretches the moves;
    # stopped at 0.5 s, the FMU's rows end before the transition does, and it plans all the same
    scenario = _quiet_robust(**{"actuator.u_max": 6.5})
    fmu, lib = _library_and_fmu(ctrl_dir, scenario, 500, stop=0.5)
    assert np.array_equal(fmu[0], lib[0]), np.max(np.abs(fmu[0] - lib[0]))
    assert np.max(np.abs(fmu[0])) <= 6.5


@pytest.mark.parametrize("variant, path, overrides, steps", [
    ("paper, past the last move (F* holds from 8 s)", None, {}, 10_000),
    ("observer", None, {"controller.estimator": "observer"}, STEPS_SHORT),
    ("equivalent, backward2, reaching law", None,
     {"controller.law": "equivalent", "controller.estimator": "backward2", "controller.reach_rate": 10.0},
     STEPS_SHORT),
    ("adaptive", "scenarios/adaptive.toml", {}, STEPS_SHORT),
    ("actuator limits", None, {"actuator.u_max": 2.0, "actuator.du_max": 100.0}, STEPS_SHORT),
    ("observer, input delay 2", None, {"controller.estimator": "observer", "controller.input_delay": 2}, STEPS_SHORT),
])
def test_fmu_gives_the_libraries_u_bit_for_bit(ctrl_dir, variant, path, overrides, steps):
    fmu, lib = _library_and_fmu(ctrl_dir, _scenario(path, **overrides), steps)
    assert np.all(np.isfinite(fmu))
    assert np.array_equal(fmu[0], lib[0]), np.max(np.abs(fmu[0] - lib[0]))
    assert np.array_equal(fmu[1], lib[1]), np.max(np.abs(fmu[1] - lib[1]))
    assert np.ptp(fmu[0]) > 1e-3  # the controller acts
    if "actuator" in variant:
        assert np.max(np.abs(fmu[0])) <= 2.0 and np.max(np.abs(np.diff(fmu[0]))) <= 100.0 * 1e-3 * (1 + 1e-12)


# -- bad inputs -----------------------------------------------------------------------------------

def _one_error(h: Harness, *words):
    errors = h.errors()
    assert len(errors) == 1, errors
    assert "\n" not in errors[0] and all(w in errors[0] for w in words), errors[0]
    h.messages.clear()


def test_non_finite_position_is_refused_and_has_no_effect(ctrl_fmu, harness):
    h = harness(ctrl_fmu, "bad-y")
    h.start()
    before = h.get("y2")
    for bad in (math.nan, math.inf):
        assert h.set(y2=bad) == FMI_ERROR
        _one_error(h, "y2", "finite")
        assert h.get("y2") == before
    assert h.call("doStep", 0.0, 1e-3) == 0  # the instance goes on


def test_a_step_other_than_h_is_refused(ctrl_fmu, harness):
    h = harness(ctrl_fmu, "bad-step")
    h.start()
    assert h.call("doStep", 0.0, 2e-3) == FMI_ERROR
    _one_error(h, "communicationStepSize = 0.002", "h = 0.001")
    assert h.call("doStep", 0.5, 1e-3) == FMI_ERROR
    _one_error(h, "currentCommunicationPoint = 0.5")
    assert h.get("u") == [0.0]  # nothing was stepped
    assert h.call("doStep", 0.0, 1e-3) == 0


@pytest.mark.parametrize("kind, name, value, words", [
    ("String", "law", "foo", ("controller.law", "'foo'")),
    ("String", "estimator", "kalman", ("controller.estimator", "'kalman'")),
    ("String", "segments", "1 4", ("segments = '1 4'", "three numbers")),
    ("String", "segments", "4 1 2", ("t_end must be > t_start",)),
    ("Real", "W", -5.0, ("controller.W must be finite and > 0, got -5.0",)),
    ("Real", "m_c", 0.0, ("m_c must be finite and > 0",)),
    ("Real", "h", -1e-3, ("h must be finite and > 0",)),
    ("Real", "u_max", -1.0, ("actuator.u_max",)),
    ("Boolean", "adaptive", True, ("controller.law must be 'equivalent' with adaptive = true",)),
    ("Boolean", "robust", True, ("controller.law must be 'equivalent' with robust = true",)),
    ("Real", "robust_noise", -1e-5, ("controller.robust_noise must be finite and >= 0, got -1e-05",)),
])
def test_bad_parameter_fails_initialization_with_one_line(ctrl_fmu, harness, kind, name, value, words):
    h = harness(ctrl_fmu, f"bad-{name}")
    assert h.call("setupExperiment", None, 0.0) == 0
    assert h.call("enterInitializationMode") == 0
    setter = {"String": "setString", "Boolean": "setBoolean", "Real": "setReal"}[kind]
    assert h.call(setter, [h.vr[name]], [value]) == 0
    assert h.call("exitInitializationMode") == FMI_ERROR
    _one_error(h, "invalid parameters", *words)
    assert h.call("doStep", 0.0, 1e-3) == FMI_ERROR  # no controller: no step
    _one_error(h, "not allowed in error")


@pytest.mark.parametrize("name, inf_ok", [("u_max", True), ("robust_input_filter", True), ("W", False),
                                           ("robust_noise", False), ("mu_r", False)])
def test_only_settings_whose_rule_allows_it_may_be_inf(ctrl_fmu, harness, name, inf_ok):
    h = harness(ctrl_fmu, f"inf-{name}")
    assert h.call("setupExperiment", None, 0.0) == 0
    assert h.call("enterInitializationMode") == 0
    if inf_ok:
        assert h.set(**{name: math.inf}) == 0 and h.get(name) == [math.inf]
        assert h.call("exitInitializationMode") == 0
    else:
        assert h.set(**{name: math.inf}) == FMI_ERROR
        _one_error(h, f"{name} = inf rejected", "must be finite")
        assert h.get(name) != [math.inf]


def test_parameters_are_fixed_after_initialization_and_outputs_calculated(ctrl_fmu, harness):
    h = harness(ctrl_fmu, "fixed")
    h.start()
    assert h.set(W=3000.0) == FMI_ERROR
    _one_error(h, "W = 3000.0", "fixed parameter")
    assert h.set(u=1.0) == FMI_ERROR
    _one_error(h, "u = 1.0", "calculated output")
    assert h.set(u_max=math.nan) == FMI_ERROR


# -- the Riccati equation without scipy ------------------------------------------------------------

@pytest.mark.parametrize("n, h, q, r", [(1, 1e-3, 1e-4, 1e-6), (3, 1e-3, 1e-4, 1e-6), (3, 1e-2, 1e-4, 1e-6),
                                         (5, 1e-3, 1e-2, 1e-6), (10, 1e-3, 1e-4, 1e-6)])
def test_dare_matches_scipy(n, h, q, r):
    import scipy.linalg

    from controller.estimators import solve_discrete_are
    from plant_fmu.cable_model import CableParams, ZohStepper

    Ad = ZohStepper(CableParams(n=n)).matrices(h)[0]
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    Q = np.zeros((2 * n, 2 * n))
    Q[n:, n:] = q * np.eye(n)
    R = r * np.eye(n)
    X = solve_discrete_are(Ad.T, C.T, Q, R)
    X_scipy = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, R)
    assert np.max(np.abs(X - X_scipy)) <= 1e-10 * np.max(np.abs(X_scipy))
    # and it solves the equation, to rounding
    residual = Ad @ X @ Ad.T - Ad @ X @ C.T @ np.linalg.solve(C @ X @ C.T + R, C @ X @ Ad.T) + Q - X
    assert np.max(np.abs(residual)) <= 1e-13 * np.max(np.abs(X))


def test_dare_without_a_stabilising_solution_is_a_value_error():
    from controller.estimators import solve_discrete_are

    # an unstable mode, weighted, that the input cannot reach
    with pytest.raises(ValueError, match="no stabilising solution"):
        solve_discrete_are(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_controller_imports_no_scipy():
    code = ("import sys; sys.modules['scipy'] = None; import controller, controller_fmu.slave; "
            "from controller import KalmanObserver; from plant_fmu.cable_model import CableParams; "
            "KalmanObserver(CableParams(), 1e-3)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT))
    assert run.returncode == 0, run.stderr


# -- a C host on a machine without Python ---------------------------------------------------------

@pytest.mark.skipif(not sys.platform.startswith("linux") or launcher.find_compiler() is None,
                    reason="the self-contained FMU is built on Linux with a C compiler")
def test_runs_in_a_c_host_without_python_and_exits_cleanly(host, ctrl_fmu, ctrl_dir, harness):
    from fmpy import read_model_description
    from hidden_python import _namespace_error, python_installations

    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    md = read_model_description(str(ctrl_dir / "modelDescription.xml"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folders, files = python_installations()
    assert folders and files
    script = ["set -e"] + [f"mount --bind /dev/null '{f}'" for f in files]
    script += [f"mount -t tmpfs none '{d}'" for d in folders] + ["set +e"]
    script += ["python3 -c 'import numpy' >/dev/null 2>&1; echo \"numpy $?\""]
    # the host holds y1 = 0.5 (the others at their start values) and reads u, sigma after each step
    script += [f"exec env -i PATH='{BARE_ENV['PATH']}' '{host}' '{ctrl_dir}' {MODEL_NAME} '{md.guid}' {vr['y1']} "
               f"{vr['u']},{vr['sigma']} run 2000"]
    run = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", "\n".join(script)],
                         capture_output=True, text=True, timeout=300)
    # exit status 0: also at process exit, where numpy's libgfortran is unloaded
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "numpy 0" not in run.stdout  # no Python with numpy left in the namespace
    assert statuses(run.stdout)["terminate"] == 0
    rows = trajectory(run.stdout)
    assert rows.shape == (2000, 3) and np.all(np.isfinite(rows))
    # the same as fmpy gives for the same inputs
    h = harness(ctrl_fmu, "same")
    h.start()
    assert h.set(y1=0.5) == 0
    expected = []
    for k in range(2000):
        assert h.call("doStep", k * 1e-3, 1e-3) == 0
        expected.append(h.get("u", "sigma"))
    assert np.array_equal(rows[:, 1:], np.array(expected))


def test_a_python_host_keeps_its_own_packages_first_on_sys_path(ctrl_fmu, tmp_path):
    """The FMU's copies of controller/, plant_fmu/ and fmu_kit/ (subsets) do not shadow the host's packages.

    pythonfmu puts the FMU's resources first on the host's ``sys.path``; a process the host
    spawns inherits that path (a dask worker then failed on ``import plant_fmu.build``). After
    two instances the path's resources entry is last, once, and a child started with the
    host's path imports the full ``plant_fmu``.
    """
    from fmpy import extract as fmpy_extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(ctrl_fmu))
    folder = fmpy_extract(str(ctrl_fmu), unzipdir=str(tmp_path / "fmu"))
    resources = str(Path(folder) / "resources")
    saved = list(sys.path)
    slaves = []
    try:
        for name in ("a", "b"):
            s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=MODEL_NAME, instanceName=name)
            s.instantiate()
            slaves.append(s)
        assert [p for p in sys.path if p == resources] == [resources] and sys.path[-1] == resources
        child = subprocess.run([sys.executable, "-c", "import plant_fmu.build, fmu_kit.build, controller_fmu.build"],
                               cwd=tmp_path, capture_output=True, text=True,
                               env={"PATH": "/usr/bin:/bin", "PYTHONPATH": ":".join(sys.path)})
        assert child.returncode == 0, child.stderr
    finally:
        for s in slaves:
            s.freeInstance()
        sys.path[:] = saved
