"""The plant FMU: modelDescription, exactness, state, instances and bad input."""
import math
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from plant_fmu.cable_model import CableModel, CableParams, equilibrium

FMI_ERROR = 3


def _md(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_fmpy_validate_finds_no_problem(fmu3, fmu5):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu3)) == []
    assert validate_fmu(str(fmu5)) == []


def test_model_description_is_complete(fmu3):
    root = _md(fmu3)
    assert root.get("description") and root.get("author")
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    de = root.find("DefaultExperiment")
    assert (float(de.get("startTime")), float(de.get("stopTime")), float(de.get("stepSize"))) == (0.0, 10.0, 1e-3)
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    variables = list(root.find("ModelVariables"))
    names = [v.get("name") for v in variables]
    for v in variables:
        assert v.get("variability") and (v.get("causality") == "input" or v.get("initial")), v.get("name")
        assert v.find("Real").get("unit") in units, v.get("name")
    expected = {"u": "N", "y1": "m", "y3": "m", "v2": "m/s", "m_c": "kg", "k": "N/m", "g": "m/s2",
                "c": "N.s/m", "y1_start": "m", "v3_start": "m/s", "d2": "N"}
    for name, unit in expected.items():
        assert variables[names.index(name)].find("Real").get("unit") == unit
    starts = {v.get("name"): float(v.find("Real").get("start")) for v in variables
              if v.find("Real").get("start") is not None}
    assert starts["m_c"] == 0.1 and starts["k"] == 1.0 and starts["g"] == 9.81 and starts["c"] == 0.0
    assert (starts["y1_start"], starts["y2_start"], starts["y3_start"]) == pytest.approx((3.057, 5.019, 6.0))
    ms = root.find("ModelStructure")
    outs = [names[int(u.get("index")) - 1] for u in ms.find("Outputs")]
    inits = {names[int(u.get("index")) - 1]: names[int(u.get("dependencies")) - 1]
             for u in ms.find("InitialUnknowns")}
    assert outs == ["y1", "y2", "y3"]
    assert inits == {"y1": "y1_start", "y2": "y2_start", "y3": "y3_start"}


def _run(h, inputs, steps_h=None, t0=0.0, **params):
    """(t, y1..y3, v1..v3) rows of a run through the FMU with held inputs."""
    h.start(t0, **params)
    names = ["y1", "y2", "y3", "v1", "v2", "v3"]
    rows = [h.get(*names)]
    t = t0
    for i, u in enumerate(inputs):
        dt = steps_h[i] if steps_h is not None else 1e-3
        assert h.set(u=u) == 0
        assert h.call("doStep", t, dt) == 0
        t += dt
        rows.append(h.get(*names))
    return np.array(rows)


def test_fmu_is_bit_identical_to_the_pure_model_for_changing_steps(harness):
    rng = np.random.default_rng(7)
    inputs = rng.uniform(-1, 1, 500)
    steps = rng.choice([1e-4, 1e-3, 7e-3], 500)
    got = _run(harness(), inputs, steps)
    p = CableParams()
    model = CableModel(p, equilibrium(p, 6.0)[0])
    ref = [model.x.copy()]
    for u, dt in zip(inputs, steps):
        ref.append(model.step(float(u), float(dt)).copy())
    assert np.array_equal(got, np.array(ref))


def test_parameters_and_start_values_are_applied(harness):
    h = harness()
    got = _run(h, [0.0] * 10, m_c=0.2, k=2.0, g=9.0, c=0.1, y1_start=1.0, y2_start=2.0, y3_start=3.5,
               v2_start=0.3)
    p = CableParams(m_c=0.2, k=2.0, g=9.0, c=0.1)
    model = CableModel(p, [1.0, 2.0, 3.5], [0.0, 0.3, 0.0])
    assert np.array_equal(got[0], model.x)
    for _ in range(10):
        model.step(0.0, 1e-3)
    assert np.array_equal(got[-1], model.x)


def test_state_round_trip_and_serialization_are_bit_exact(harness):
    h = harness()
    h.start()
    rng = np.random.default_rng(3)
    inputs = rng.uniform(-1, 1, 400)
    t = 0.0
    for u in inputs[:200]:
        h.set(u=u)
        h.call("doStep", t, 1e-3)
        t += 1e-3
    state = h.s.getFMUstate()
    blob = h.s.serializeFMUstate(state)
    t_saved = t

    def continue_run(h, t):
        rows = []
        for u in inputs[200:]:
            h.set(u=u)
            assert h.call("doStep", t, 1e-3) == 0
            t += 1e-3
            rows.append(h.get("y1", "y2", "y3", "v1", "v2", "v3", "u"))
        return np.array(rows)

    first = continue_run(h, t_saved)
    h.s.setFMUstate(state)
    again = continue_run(h, t_saved)
    assert np.array_equal(first, again)
    # into a fresh instance, through the serialized bytes
    other = harness(name="other")
    other.start()
    other.s.setFMUstate(other.s.deSerializeFMUstate(blob))
    assert np.array_equal(continue_run(other, t_saved), first)
    h.s.freeFMUstate(state)


def test_corrupt_serialized_state_is_refused_at_deserialization(harness):
    h = harness()
    h.start()
    assert h.call("deSerializeFMUstate", b"\x00not json") == FMI_ERROR
    assert any("fmi2DeSerializeFMUstate" in m and "serialized state is not readable" in m for m in h.errors())
    # the instance goes on as before
    assert h.call("doStep", 0.0, 1e-3) == 0


def test_reset_gives_the_same_run(harness):
    h = harness()
    inputs = np.linspace(-1, 1, 300)
    first = _run(h, inputs)
    assert h.call("terminate") == 0
    assert h.call("reset") == 0
    assert np.array_equal(_run(h, inputs), first)


def test_two_instances_stay_independent(harness):
    a, b = harness(name="a"), harness(name="b")
    a.start()
    b.start(y3_start=7.0)
    ta = 0.0
    for i in range(300):
        a.set(u=0.5)
        b.set(u=-0.5)
        assert a.call("doStep", ta, 1e-3) == 0
        assert b.call("doStep", ta, 1e-3) == 0
        ta += 1e-3
    alone = harness(name="alone")
    ref = _run(alone, [0.5] * 300)
    assert np.array_equal(np.array(a.get("y1", "y2", "y3", "v1", "v2", "v3")), ref[-1])
    assert a.get("y3") != b.get("y3")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_an_error_naming_u(harness, value):
    h = harness()
    h.start()
    assert h.set(u=value) == FMI_ERROR
    assert any(m.startswith("u = ") and "finite" in m for m in h.errors())
    # the rejected value had no effect
    assert h.get("u") == [0.0]
    assert h.call("doStep", 0.0, 1e-3) == 0


@pytest.mark.parametrize("step", [0.0, -1e-3, math.nan, math.inf])
def test_bad_step_size_is_an_error(harness, step):
    h = harness()
    h.start()
    before = h.get("y1", "y2", "y3")
    assert h.call("doStep", 0.0, step) == FMI_ERROR
    assert any("communicationStepSize" in m for m in h.errors())
    assert h.get("y1", "y2", "y3") == before


def test_communication_point_must_continue_the_previous_step(harness):
    h = harness()
    h.start()
    assert h.call("doStep", 0.0, 1e-3) == 0
    assert h.call("doStep", 0.5, 1e-3) == FMI_ERROR
    assert any("currentCommunicationPoint = 0.5" in m for m in h.errors())
    assert h.call("doStep", 1e-3, 1e-3) == 0


def test_fixed_parameter_cannot_change_after_initialization(harness):
    h = harness()
    h.start()
    assert h.set(k=2.0) == FMI_ERROR
    assert any(m.startswith("k = 2.0 rejected") for m in h.errors())
    assert h.get("k") == [1.0]
    assert h.set(y1=1.0) == FMI_ERROR  # outputs are calculated


@pytest.mark.parametrize("name, value", [("m_c", 0.0), ("m_c", -0.1), ("k", 0.0), ("c", -0.5)])
def test_invalid_parameters_are_refused_at_initialization(harness, name, value):
    h = harness()
    assert h.call("setupExperiment", None, 0.0) == 0
    assert h.call("enterInitializationMode") == 0
    assert h.set(**{name: value}) == 0
    assert h.call("exitInitializationMode") == FMI_ERROR
    assert any(name in m and repr(value) in m for m in h.errors())
    assert h.call("doStep", 0.0, 1e-3) == FMI_ERROR


@pytest.mark.parametrize("calls", [
    [("doStep", 0.0, 1e-3)],
    [("exitInitializationMode",)],
    [("setupExperiment", None, 0.0), ("enterInitializationMode",), ("enterInitializationMode",)],
    [("setupExperiment", None, 0.0), ("enterInitializationMode",), ("exitInitializationMode",),
     ("exitInitializationMode",)],
    [("setupExperiment", None, 0.0), ("enterInitializationMode",), ("exitInitializationMode",),
     ("terminate",), ("terminate",)],
    [("setupExperiment", None, 0.0), ("enterInitializationMode",), ("exitInitializationMode",),
     ("terminate",), ("doStep", 0.0, 1e-3)],
])
def test_calls_out_of_order_are_errors(harness, calls):
    h = harness()
    statuses = [h.call(c[0], *c[1:]) for c in calls]
    assert statuses[:-1] == [0] * (len(calls) - 1)
    assert statuses[-1] == FMI_ERROR
    assert any("not allowed" in m for m in h.errors())


def test_five_masses_conserve_the_static_equilibrium(harness, fmu5):
    h = harness(fmu5)
    h.start()
    names = [f"y{i}" for i in range(1, 6)]
    y0 = np.array(h.get(*names))
    p = CableParams(n=5)
    u = equilibrium(p, 6.0)[1]
    t = 0.0
    for _ in range(1000):
        h.set(u=u)
        h.call("doStep", t, 1e-3)
        t += 1e-3
    y = np.array(h.get(*names))
    assert np.allclose(np.diff(y0), [(5 - i) * p.m_c * p.g / p.k for i in range(1, 5)], atol=1e-12)
    assert np.max(np.abs(y - y0)) < 1e-12


def test_cross_check_files_match_the_fmu(fmu3):
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, validate_result

    folder = fmu3.parent
    for name in ("CableFmu_in.csv", "CableFmu_ref.csv", "CableFmu_ref.opt", "ReadMe.txt"):
        assert (folder / name).is_file()
    ref = read_csv(str(folder / "CableFmu_ref.csv"))
    inputs = read_csv(str(folder / "CableFmu_in.csv"))
    res = simulate_fmu(str(fmu3), stop_time=10.0, step_size=1e-3, output_interval=1e-3, input=inputs,
                       output=["y1", "y2", "y3"])
    assert validate_result(res, ref) == 0
    assert np.max(np.abs(res["y3"] - ref["y3"])) < 6e-7  # _ref.csv holds 7 significant digits


def test_inputs_are_refused_after_terminate_and_read_back_before(harness):
    # fmi2SetReal(u) and fmi2GetReal take the launcher's shared-memory path in step mode;
    # the model's mode still decides
    h = harness()
    h.start()
    assert h.set(u=0.25) == 0 and h.get("u") == [0.25]
    assert h.call("doStep", 0.0, 1e-3) == 0
    assert h.call("terminate") == 0
    assert h.set(u=0.5) == FMI_ERROR
    assert any("fmi2SetReal is not allowed in terminated" in m for m in h.errors())
    assert h.get("u") == [0.25]


def test_inputs_set_before_initialization_are_used(harness):
    h = harness()
    assert h.set(u=1.5) == 0
    h.start()
    assert h.get("u") == [1.5]
    p = CableParams()
    model = CableModel(p, equilibrium(p, 6.0)[0])
    assert h.call("doStep", 0.0, 1e-2) == 0
    assert np.array_equal(h.get("y1", "y2", "y3"), model.step(1.5, 1e-2)[:3])


@pytest.mark.parametrize("step, u", [(1e200, 0.0), (1e200, 1.0)])
def test_a_step_that_would_overflow_is_refused_and_changes_nothing(harness, step, u):
    h = harness()
    h.start()
    assert h.set(u=u) == 0
    before = h.get("y1", "y2", "y3", "v1", "v2", "v3")
    assert h.call("doStep", 0.0, step) == FMI_ERROR
    assert any("non-finite state" in m for m in h.errors())
    assert h.get("y1", "y2", "y3", "v1", "v2", "v3") == before
    assert h.set(u=0.0) == 0
    assert h.call("doStep", 0.0, 1e-3) == 0


@pytest.mark.parametrize("n", [0, True, 2.0, "3"])
def test_build_refuses_a_mass_count_that_is_not_a_positive_integer(tmp_path, n):
    from plant_fmu.build import build_fmu

    with pytest.raises(ValueError, match=r"^n_masses must be an integer >= 1, got "):
        build_fmu(tmp_path, n)
    assert not any(tmp_path.iterdir())  # nothing built
