"""Scenario files: defaults, precedence, and one clear line per problem."""
import pytest

from cosim.errors import ScenarioError
from plant_fmu.cable_model import CableParams

from cosim.commands.common import parse_overrides
from cosim.scenario.load import load_scenario
from cosim.scenario.sections import Initial

import tomli_w


def test_defaults_are_the_papers():
    s = load_scenario()
    assert s.plant == CableParams(n=3, m_c=0.1, k=1.0, g=9.81, c=0.0)
    assert s.initial == Initial(y=(2.95, 4.95, 6.05), v=(0.0, 0.0, 0.0), u=0.0)
    assert s.simulation.step == 1e-3 and s.simulation.stop == 10.0 and s.steps == 10000
    assert s.controller.W == 5000.0 and s.controller.mu == 5e-4
    assert s.model == CableParams(n=3, m_c=0.1, k=1.0, g=9.81, c=0.0)


def test_open_loop_starts_from_the_equilibrium():
    s = load_scenario(open_loop=True)
    assert s.initial.y == pytest.approx([3.057, 5.019, 6.0])
    assert s.initial.u == pytest.approx(0.114)


def test_file_then_flags_then_set(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[simulation]\nstep = 2e-3\nstop = 4.0\n[controller]\nW = 3000.0\n")
    s = load_scenario(f, {"controller.W": 2000, "controller.law": "equivalent"}, stop=5.0)
    assert s.simulation.step == 2e-3 and s.simulation.stop == 5.0
    assert s.controller.W == 2000.0 and s.controller.law == "equivalent"


def test_resolved_scenario_round_trips(tmp_path):
    s = load_scenario(None, {"plant.m_c": 0.11, "controller.model.m_c": 0.1, "noise.std": 1e-6})
    f = tmp_path / "resolved.toml"
    f.write_text(tomli_w.dumps(s.to_dict()))
    again = load_scenario(f)
    assert again.to_dict() == s.to_dict()
    assert again.plant.m_c == 0.11 and again.model.m_c == 0.1


@pytest.mark.parametrize("text, expected", [
    ("[plant]\nmass = 1.0\n", "plant.mass: unknown key; allowed: n, m_c, k, g, c"),
    ("[plant]\nk = \"stiff\"\n", "plant.k must be finite and > 0, got 'stiff'"),
    ("[plant]\nk = -1.0\n", "plant.k must be finite and > 0, got -1.0"),
    ("[plant]\nn = 2.5\n", "plant.n must be an integer >= 1 and <= 40, got 2.5"),
    ("[controller]\nW = -5.0\n", "controller.W must be finite and > 0, got -5.0"),
    ("[controller]\nlaw = \"pid\"\n", "controller.law must be one of 'sign', 'boundary_layer', 'equivalent', got 'pid'"),
    ("[simulation]\nbackend = \"simulink\"\n", "simulation.backend must be one of 'fmpy', 'libcosim', 'inprocess'"),
    ("[simulation]\nstep = 0.0\n", "simulation.step must be finite and > 0, got 0.0"),
    ("[simulation]\nstop = -1.0\n", "simulation.stop must be > simulation.start"),
    ("[solver]\nx = 1\n", "solver: unknown section"),
    ("[initial]\ny = [1.0, 2.0]\n", "initial.y must hold plant.n = 3 values"),
    ("[reference]\nsegments = [[4.0, 1.0, 2.0]]\n", "reference.segments must be a list of [t_start, t_end, F_end]"),
    ("[[disturbance]]\nkind = \"step\"\nmass = 4\n", "disturbance[0].mass must be >= 1 and <= plant.n = 3, got 4"),
    ("[[disturbance]]\nkind = \"csv\"\nfile = \"missing.csv\"\n", "disturbance[0].file must be an existing CSV"),
    ("[noise]\nstd = -1e-3\n", "noise.std must be finite and >= 0 [m], got -0.001"),
    ("plant = 3\n", "plant: expected a table, got 3"),
])
def test_bad_scenarios_name_the_key_value_and_what_is_allowed(tmp_path, text, expected):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert len(info.value.problems) == 1
    assert expected in info.value.problems[0]
    assert "\n" not in info.value.problems[0]


@pytest.mark.parametrize("key", ["plant.k", "simulation.step", "controller.W", "controller.model.k"])
def test_a_scenario_key_and_a_controller_setting_break_the_same_rule_in_the_same_words(key):
    from controller.checks import POSITIVE

    with pytest.raises(ScenarioError) as info:
        load_scenario(overrides={key: -1.0})
    assert info.value.problems == [POSITIVE.problem(key, -1.0)]


def test_every_problem_is_reported_not_just_the_first(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[plant]\nk = -1.0\nm_c = 0.0\nfoo = 1\n[simulation]\nstep = -1.0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert len(info.value.problems) == 4


def test_invalid_toml_and_missing_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("[plant\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="cannot be read"):
        load_scenario(tmp_path / "nope.toml")


def test_overrides_parse_as_toml_or_bare_strings():
    assert parse_overrides(["controller.W=3000", "controller.law=equivalent", "initial.y=[1, 2, 3]"]) == {
        "controller.W": 3000, "controller.law": "equivalent", "initial.y": [1, 2, 3]}
    with pytest.raises(ScenarioError, match="expected key=value"):
        parse_overrides(["controller.W"])


def test_non_hurwitz_roots_are_rejected():
    with pytest.raises(ScenarioError, match=r"roots: every root must have a negative real part, got \[3"):
        load_scenario(None, {"controller.gains_form": "roots", "controller.roots": [-1, -2, 3, -4, -5]})
