"""The `cosim` console script as a user meets it."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

COSIM = [sys.executable, "-m", "cosim.cli"]


def cosim(*args, cwd=None, env=None):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([*COSIM, *args], capture_output=True, text=True, cwd=cwd, env=e, timeout=600)


def test_run_writes_a_complete_folder(tmp_path):
    out = tmp_path / "run"
    r = cosim("run", "--backend", "inprocess", "--stop", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(out)
    names = {p.name for p in out.iterdir()}
    assert {"results.csv", "metrics.json", "scenario.toml", "results_open_loop.csv", "fig2_open_loop.png",
            "fig3_4a_tracking.png", "fig4b_error.png", "fig5a_input.png", "fig5b_sigma.png"} <= names
    assert not any(n.startswith(".partial") for n in names)
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header.startswith('"time","y1","y2","y3"')
    for col in ('"F_ref"', '"u"', '"sigma"', '"e"'):
        assert col in header
    from fmpy.util import read_csv

    data = read_csv(str(out / "results.csv"))
    assert len(data) == 3001 and data["time"][-1] == 3.0
    assert np.allclose(data["e"], data["F_ref"] - data["y3"], atol=1e-15)
    m = json.loads((out / "metrics.json").read_text())
    for key in ("steps", "loop_seconds", "max_abs_error_after_transient", "final_abs_error", "rms_error",
                "peak_abs_u", "u_total_variation_late", "backend", "controller"):
        assert key in m
    assert m["controller"]["kappa"] == [15.0, 125.0, 625.0, 1875.0, 3125.0]
    # the resolved scenario repeats the run
    again = tmp_path / "again"
    r2 = cosim("run", str(out / "scenario.toml"), "--out", str(again), "--no-figures", "--no-companion")
    assert r2.returncode == 0, r2.stderr
    assert (again / "results.csv").read_text() == (out / "results.csv").read_text()


@pytest.mark.parametrize("args, expected", [
    (["run", "--bogus"], "unrecognized arguments: --bogus"),
    (["run", "--step", "abc"], "argument --step: invalid float value: 'abc'"),
    (["run", "--backend", "simulink"], "argument --backend: invalid choice: 'simulink'"),
    (["run", "--set", "plant.k=-1"], "plant.k must be finite and > 0, got -1"),
    (["run", "--set", "controller.W=0"], "controller.W must be finite and > 0, got 0"),
    (["run", "--set", "plant.spring=2"], "plant.spring: unknown key"),
    (["run", "missing.toml"], "scenario file missing.toml: cannot be read"),
    (["build", "--masses", "0"], "--masses must be an integer >= 1"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, expected):
    out = tmp_path / "out"
    r = cosim(*args, "--out", str(out), cwd=tmp_path) if args[0] == "run" else cosim(*args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_bad_scenario_file_lists_every_problem(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[plant]\nk = -1.0\nm_c = 0.0\n")
    r = cosim("run", str(f), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert r.stderr.count("cosim run: error:") == 2


def test_help_says_what_is_written_where():
    r = cosim("run", "--help")
    assert r.returncode == 0
    for word in ("results.csv", "metrics.json", "scenario.toml", "fig2_open_loop.png", "./runs/"):
        assert word in r.stdout
    b = cosim("build", "--help")
    assert "CableFmu_ref.csv" in b.stdout and "last" in b.stdout


def test_build_prints_the_fmu_path_last(tmp_path):
    r = cosim("build", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last == str((tmp_path / "CableFmu.fmu").resolve())
    for name in ("CableFmu_in.csv", "CableFmu_ref.csv", "CableFmu_ref.opt", "ReadMe.txt"):
        assert (tmp_path / name).is_file()


def test_default_run_uses_the_fmu_cache_and_a_new_runs_folder(tmp_path):
    env = {"CABLE_COSIM_CACHE": str(tmp_path / "cache")}
    r = cosim("run", "--stop", "0.5", "--no-figures", cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    out = tmp_path / r.stdout.strip().splitlines()[-1]
    assert out.parent.name == "runs" and (out / "metrics.json").is_file()
    cached = list((tmp_path / "cache").glob("CableFmu-n3-*.fmu"))
    assert len(cached) == 1
    inode = cached[0].stat().st_ino  # a rebuild renames a new file into place
    r = cosim("run", "--stop", "0.5", "--no-figures", cwd=tmp_path, env=env)
    assert r.returncode == 0 and cached[0].stat().st_ino == inode  # reused, not rebuilt
    # a damaged cache entry is rebuilt, not used
    cached[0].write_bytes(cached[0].read_bytes()[:4000])
    r = cosim("run", "--stop", "0.5", "--no-figures", cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    import zipfile

    assert zipfile.ZipFile(cached[0]).testzip() is None


def test_out_of_memory_is_one_line_not_a_traceback(monkeypatch, capsys):
    # a --max-memory above what the machine really has ends in MemoryError inside the run
    import cosim.cli as cli

    def exhausted(args):
        raise MemoryError

    parser = cli.build_parser
    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(parser(), exhausted))
    assert cli.main(["run"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of memory" in err[0] and "internal error" not in err[0]


def _with_func(parser, func):
    parser.set_defaults(func=func)
    for action in parser._subparsers._group_actions:
        for sub in action.choices.values():
            sub.set_defaults(func=func)
    return parser
