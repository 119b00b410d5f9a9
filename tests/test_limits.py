"""Sizes and numbers: every oversized or out-of-range input is one line, exit status 2, nothing written.

Each test runs the CLI in-process (``cosim.cli.main``) with numpy's and Python's
RuntimeWarnings turned into errors, so that a warning reaching the user fails it too.
"""
import tracemalloc
import warnings

import numpy as np
import pytest

from cosim.cli import main


def refused(capsys, tmp_path, argv, *words, out_flag=True):
    """Run ``cosim ARGV``; assert exit 2, one stderr line holding ``words``, no traceback, nothing written."""
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            status = main([*argv, "--out", str(out)] if out_flag else list(argv))
        except SystemExit as e:  # argparse's usage errors
            status = e.code
    stdout, stderr = capsys.readouterr()
    lines = stderr.strip().splitlines()
    assert status == 2, stderr
    assert len(lines) == 1, stderr
    assert "internal error" not in stderr and "Traceback" not in stderr and "Warning" not in stderr
    for w in words:
        assert w in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())
    assert not list(tmp_path.glob(".*partial*"))
    return lines[0]


def scenario(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text('[simulation]\nbackend = "inprocess"\n' + text)
    return str(path)


def spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text('[set]\n"simulation.backend" = "inprocess"\n"simulation.stop" = 0.01\n' + text)
    return str(path)


# -- the memory budget ----------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--set", "simulation.step=1e-9", "--set", "simulation.stop=1e6"], ["1e+15 steps", "PiB"]),
    (["--set", "simulation.step=1e-300"], ["1e+301 steps"]),
    (["--step", "1e-12"], ["1e+13 steps", "PiB"]),
    (["--stop", "1e9", "--no-figures", "--no-companion"], ["1e+12 steps"]),
    (["--max-memory", "1M"], ["10000 steps", "MiB", "budget of 1 MiB"]),
    (["--max-memory", "20M", "--step", "1e-4", "--open-loop"], ["100000 steps", "budget of 20 MiB"]),
])
def test_a_run_above_the_memory_budget_is_refused_before_it_allocates(capsys, tmp_path, args, words):
    line = refused(capsys, tmp_path, ["run", "--backend", "inprocess", *args], "simulation:", "memory budget",
                   "--max-memory", *words)
    assert "would allocate" in line


def test_a_scenario_file_with_too_many_steps_is_refused(capsys, tmp_path):
    path = scenario(tmp_path, "step = 1e-9\nstop = 1e6\n")
    refused(capsys, tmp_path, ["run", path], "1e+15 steps", "PiB", "memory budget")


def test_max_memory_raises_the_budget(capsys, tmp_path):
    argv = ["run", "--backend", "inprocess", "--stop", "0.05", "--no-figures", "--no-companion"]
    refused(capsys, tmp_path, [*argv, "--max-memory", "2k"], "50 steps", "budget of 2 KiB")
    assert main([*argv, "--max-memory", "64G", "--out", str(tmp_path / "ok")]) == 0
    assert (tmp_path / "ok" / "metrics.json").is_file()


@pytest.mark.parametrize("value", ["abc", "0", "-1G", "2P", "4X", "", "1e3G", "inf", "nan"])
def test_a_bad_max_memory_is_a_usage_error(capsys, tmp_path, value):
    refused(capsys, tmp_path, ["run", f"--max-memory={value}"], "--max-memory", repr(value))
    refused(capsys, tmp_path, ["sweep", spec(tmp_path, ""), f"--max-memory={value}"], "--max-memory")


@pytest.mark.parametrize("text, size", [("512M", 512 << 20), ("4G", 4 << 30), ("1T", 1 << 40), ("1.5G", 3 << 29),
                                        ("64GiB", 64 << 30), ("4gb", 4 << 30), ("1000", 1000), (" 2 k ", 2048),
                                        ("1P", 1 << 50)])
def test_sizes_parse_in_units_of_1024(text, size):
    from cosim.scenario.budget import format_size, parse_size

    assert parse_size(text) == size
    assert format_size(7.11 * 2 ** 50) == "7.11 PiB"


@pytest.mark.parametrize("body, words", [
    ('[monte_carlo]\nsamples = 1000000000\nseed = 1\n[[monte_carlo.param]]\nkey = "noise.std"\n'
     'dist = "uniform"\nlow = 0.0\nhigh = 1e-3\n', ["1e+09 runs", "1000000000 samples"]),
    ('[[grid]]\nkey = "plant.m_c"\nstart = 0.05\nstop = 0.15\nnum = 10000\n'
     '[[grid]]\nkey = "plant.k"\nstart = 0.5\nstop = 1.5\nnum = 10000\n', ["100000000 runs", "10000 x 10000 grid"]),
    ('[[grid]]\nkey = "plant.m_c"\nstart = 0.05\nstop = 0.15\nnum = 1000000000000\n', ["1e+12 runs"]),
    ('[[case]]\nlabel = "a"\nset = { "controller.W" = 3000 }\n[[case]]\nlabel = "b"\nset = { "controller.W" = 4000 }\n'
     '[[grid]]\nkey = "plant.m_c"\nvalues = [0.08, 0.1, 0.12]\n[[grid]]\nkey = "plant.k"\nstart = 0.5\nstop = 1.5\n'
     'num = 100000000\n', ["600000000 runs", "2 cases x 3 x 100000000 grid points"]),
])
def test_a_sweep_above_the_budget_is_refused_before_it_is_expanded(capsys, tmp_path, body, words):
    refused(capsys, tmp_path, ["sweep", spec(tmp_path, body), "--no-progress"], "sweep:", "memory budget", *words)


def test_a_sweep_whose_runs_are_too_large_for_its_workers_is_refused(capsys, tmp_path):
    body = '"simulation.step" = 1e-9\n"simulation.stop" = 1e3\n[[grid]]\nkey = "plant.m_c"\nvalues = [0.09, 0.1]\n'
    path = tmp_path / "spec.toml"
    path.write_text('[set]\n"simulation.backend" = "inprocess"\n' + body)
    refused(capsys, tmp_path, ["sweep", str(path), "--workers", "2", "--no-progress"], "2 workers x run 0",
            "1e+12 steps", "memory budget")
    refused(capsys, tmp_path, ["sweep", spec(tmp_path, '[[grid]]\nkey = "plant.m_c"\nvalues = [0.09, 0.1]\n'),
                               "--max-memory", "20k", "--no-progress"], "memory budget of 20 KiB")


def test_the_estimate_bounds_the_arrays_a_run_allocates(tmp_path):
    """tracemalloc's peak grows per step by at most the estimate, and by more than half of it."""
    from cosim.scenario.budget import run_bytes
    from cosim.loop.runner import execute
    from cosim.scenario.load import load_scenario

    sets = {"simulation.backend": "inprocess", "simulation.stop": 1.0}
    grow = []
    for steps in (3_000, 9_000):
        s = load_scenario(None, {**sets, "simulation.step": 1.0 / steps})
        c = load_scenario(None, {**sets, "simulation.step": 1.0 / steps}, open_loop=True)
        tracemalloc.start()
        try:
            execute(s, tmp_path / f"run{steps}", figures=False, companion=c)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        grow.append((peak, run_bytes(s, c, figures=False)))
    measured = grow[1][0] - grow[0][0]
    estimated = grow[1][1] - grow[0][1]
    assert 0.5 * estimated < measured <= estimated


# -- step counts that are not finite, times that do not advance ---------------------------------------
@pytest.mark.parametrize("text, words", [
    ("start = -1e308\nstop = 1e308\n", ["simulation.stop - simulation.start", "overflows float64", "infinite"]),
    ("start = -1.7e308\nstop = 1.7e308\nstep = 1e300\n", ["overflows float64"]),
    ("stop = 1e300\nstep = 1e-10\n", ["simulation.step = 1e-10", "overflows float64", "infinite"]),
    ("stop = 0.5\nstep = 5e-324\n", ["simulation.step = 5e-324", "infinite"]),
    ("start = 1e16\nstop = 10000000000000010.0\nstep = 1e-3\n", ["float64 resolution", "would not increase"]),
    ("stop = nan\n", ["simulation.stop must be a finite number"]),
    ("step = -0.0\n", ["simulation.step must be finite and > 0"]),
    ("step = 20.0\n", ["simulation.step must be <= stop - start"]),
])
def test_a_step_count_that_overflows_is_one_line(capsys, tmp_path, text, words):
    refused(capsys, tmp_path, ["run", scenario(tmp_path, text)], *words)


# -- files that are not UTF-8 text ---------------------------------------------------------------------------
@pytest.mark.parametrize("data, words", [
    (b"[plant]\nn = 3 # \xff\xfe\n", ["not UTF-8", "0xff"]),
    (b"[plant]\nm_c = 0.1 # caf\xe9\n", ["not UTF-8", "0xe9"]),
    (b"\xff\xfe[\x00p\x00]\x00", ["not UTF-8"]),            # UTF-16
    (b"[plant]\nn = 3\n\x00\n", ["NUL"]),
    (b"a = " + b"[" * 100000 + b"]" * 100000, ["not valid TOML"]),
    (b"[plant]\ng = 1" + b"0" * 5000 + b"\n", ["not valid TOML"]),
], ids=["0xff", "latin-1", "utf-16", "nul", "nested-arrays", "5000-digits"])
def test_a_scenario_file_that_is_not_utf8_text_is_one_line(capsys, tmp_path, data, words):
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    refused(capsys, tmp_path, ["run", str(path)], "scenario file", str(path), *words)
    # the same file as a sweep spec, and as a sweep's base scenario
    refused(capsys, tmp_path, ["sweep", str(path)], "sweep spec", str(path), *words)
    base = tmp_path / "spec.toml"
    base.write_text('[sweep]\nbase = "bad.toml"\n[[grid]]\nkey = "plant.m_c"\nvalues = [0.1, 0.2]\n')
    refused(capsys, tmp_path, ["sweep", str(base)], "scenario file", *words)


@pytest.mark.parametrize("data, words", [
    (b"time,force\n0,1\n1,\xff\n", ["not UTF-8", "0xff"]),
    (b"time,force\n0,1\x00\n1,2\n", ["not a CSV text file"]),
    (b"time,force\n0,1e400\n", ["finite rows"]),
])
def test_a_disturbance_csv_that_is_not_utf8_text_is_one_line(capsys, tmp_path, data, words):
    (tmp_path / "force.csv").write_bytes(data)
    path = scenario(tmp_path, 'stop = 0.1\n[[disturbance]]\nkind = "csv"\nfile = "force.csv"\n')
    refused(capsys, tmp_path, ["run", path], "disturbance[0].file", "force.csv", *words)


def test_a_path_with_a_nul_character_is_one_line(capsys, tmp_path):
    path = scenario(tmp_path, '[[disturbance]]\nkind = "csv"\nfile = "a\\u0000b.csv"\n')
    refused(capsys, tmp_path, ["run", path], "disturbance[0].file", "NUL")
    bad = spec(tmp_path, '[sweep]\nbase = "a\\u0000b.toml"\n[[grid]]\nkey = "plant.m_c"\nvalues = [0.1, 0.2]\n')
    refused(capsys, tmp_path, ["sweep", bad], "sweep.base", "NUL")


# -- [[disturbance]] stop = inf ---------------------------------------------------------------------------
def test_a_disturbance_may_stop_at_inf(capsys, tmp_path):
    path = scenario(tmp_path, 'stop = 0.05\n[[disturbance]]\nkind = "step"\namplitude = 0.1\nstop = inf\n')
    assert main(["run", path, "--no-figures", "--no-companion", "--out", str(tmp_path / "ok")]) == 0
    assert (tmp_path / "ok" / "metrics.json").is_file()
    capsys.readouterr()


@pytest.mark.parametrize("value, words", [
    ("nan", ["disturbance[0].stop must be a number or inf, got nan"]),
    ("-inf", ["disturbance[0].stop must be a number or inf, got -inf"]),
    ('"later"', ["disturbance[0].stop must be a number or inf, got 'later'"]),
])
def test_a_disturbance_stop_that_is_not_a_number_or_inf_is_one_clear_line(capsys, tmp_path, value, words):
    path = scenario(tmp_path, f'[[disturbance]]\nkind = "step"\namplitude = 0.1\nstop = {value}\n')
    line = refused(capsys, tmp_path, ["run", path], *words)
    assert "a number (inf allowed)" not in line


# -- the libcosim backend's limits ---------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--set", "simulation.start=1"], ["simulation.start must be 0 with backend libcosim", "got 1.0"]),
    (["--set", "simulation.start=-0.5"], ["simulation.start must be 0"]),
    (["--step", "1.5e-10"], ["simulation.step must be a whole number of nanoseconds", "1.5e-10"]),
    (["--step", "1e-15"], ["simulation.step must be a whole number of nanoseconds", "1e-15"]),
    (["--step", "3.3333333e-4"], ["simulation.step must be a whole number of nanoseconds"]),
    (["--stop", "1e10", "--step", "1"], ["simulation.stop must be < 9.223e+09 s with backend libcosim"]),
])
def test_what_libcosim_cannot_run_is_refused_before_the_run(capsys, tmp_path, args, words):
    refused(capsys, tmp_path, ["run", "--backend", "libcosim", *args], *words)


def test_a_sweep_of_what_libcosim_cannot_run_is_refused(capsys, tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text('[set]\n"simulation.backend" = "libcosim"\n[[grid]]\nkey = "simulation.step"\n'
                    'values = [1e-3, 1.5e-10]\n')
    refused(capsys, tmp_path, ["sweep", str(path), "--no-progress"], "grid[0] simulation.step = 1.5e-10",
            "whole number of nanoseconds")


# -- numbers whose derived quantities overflow -----------------------------------------------------------------
@pytest.mark.parametrize("sets, key", [
    (["plant.g=1e308"], "plant.g = 1e+308"),
    (["plant.g=-1e308"], "plant.g = -1e+308"),
    (["plant.m_c=1e-308"], "plant.m_c = 1e-308"),
    (["plant.m_c=1e308"], "plant.m_c = 1e+308"),
    (["plant.k=1e308"], "plant.k = 1e+308"),
    (["plant.k=1e-308"], "plant.k = 1e-308"),
    (["plant.c=1e308"], "plant.c = 1e+308"),
    (["controller.model.g=1e308"], "controller.model.g = 1e+308"),
    (["noise.std=1e308"], "noise.std = 1e+308"),
    (["controller.W=1e308"], "controller.W = 1e+308"),
    (["controller.omega=1e308"], "controller.omega = 1e+308"),
    (["controller.estimator=\"observer\"", "controller.observer_q=1e308"], "controller.observer_q = 1e+308"),
    (["plant.n=30", "plant.m_c=1e-12"], "plant.m_c = 1e-12"),
    (["reference.F0=1e308"], "reference.segments[0]"),
    (["reference.segments=[[0.0, 1e-60, 5.0]]"], "reference.segments[0] = [0.0, 1e-60, 5.0]"),
    (["reference.segments=[[0.0, 1e-30, 5.0]]", "plant.n=6"], "reference.segments[0] = [0.0, 1e-30, 5.0]"),
    (["plant.g=1" + "0" * 400], "plant.g must be a finite number"),
    (["initial.y=[1, 2, 1" + "0" * 400 + "]"], "initial.y must be a list of finite numbers"),
])
def test_a_number_whose_derived_quantities_overflow_is_one_line_without_warnings(capsys, tmp_path, sets, key):
    argv = ["run", "--backend", "inprocess", "--stop", "0.5"] + [a for s in sets for a in ("--set", s)]
    refused(capsys, tmp_path, argv, key)


@pytest.mark.parametrize("sets, key", [
    (["plant.g=1e308"], "plant.g = 1e+308"),
    (["plant.m_c=1e-308"], "plant.m_c = 1e-308"),
    (["plant.c=1e308"], "plant.c = 1e+308"),
    (["reference.F0=1e308"], "reference.F0 = 1e+308"),
    (["plant.n=40", "plant.g=1e306"], "plant.g = 1e+306"),
])
def test_an_open_loop_whose_derived_quantities_overflow_is_one_line(capsys, tmp_path, sets, key):
    argv = ["run", "--backend", "inprocess", "--stop", "0.5", "--open-loop"]
    refused(capsys, tmp_path, argv + [a for s in sets for a in ("--set", s)], key)


def test_a_sweep_value_out_of_range_is_one_line(capsys, tmp_path):
    body = '[[grid]]\nkey = "plant.g"\nvalues = [9.81, 1e308]\n'
    refused(capsys, tmp_path, ["sweep", spec(tmp_path, body), "--no-progress"], "grid[0] plant.g = 1e+308",
            "out of range")


def test_an_error_message_holding_an_array_is_one_line(capsys, tmp_path):
    refused(capsys, tmp_path, ["run", "--backend", "inprocess", "--set", "plant.n=40"], "controller", "Hurwitz")


# -- the reference grid -------------------------------------------------------------------------------------------
def test_the_reference_grid_on_many_segments_equals_the_whole_schedule():
    """Evaluating each chunk on the moves that overlap it gives the same numbers, bit for bit."""
    from controller import Schedule
    from cosim.scenario.load import load_scenario
    from cosim.loop.signals import reference_grid, time_grid

    segs = [[0.1, 0.2, 3.0]] + [[0.5 + 0.01 * i, 0.5 + 0.01 * i + 0.004, float(i % 3)] for i in range(300)]
    segs += [[4.0, 4.0 + 1e-4, 7.0], [4.0 + 1e-4, 9.0, -1.0]]
    s = load_scenario(None, {"simulation.backend": "inprocess", "reference.segments": segs,
                             "simulation.step": 1e-4})
    t = time_grid(s)
    F, full = s.reference.F0, []
    for t0, t1, F1 in segs:
        full.append((t0, t1, F, F1))
        F = F1
    expected = Schedule(tuple(full), order=6).evaluate(t, 6)
    got = reference_grid(s, t, chunk=777)
    assert np.array_equal(got, expected)
    assert np.array_equal(reference_grid(s, t[:5000], chunk=64), expected[:5000])
