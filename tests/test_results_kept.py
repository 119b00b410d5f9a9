"""Issue 21: a finished run is never lost or silently changed, and every API parameter gets the CLI's line.

One table-driven test per class of the issue: a stop time that is not a whole number of
steps, numpy scalars, ``--force`` and what is not ours, what used to be found only after
the loop, and the Python API's parameters. (The interrupts at the edges: test_interrupt_edges.py.)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim

ROOT = Path(__file__).resolve().parents[1]
COSIM = [sys.executable, "-m", "cosim.cli"]
QUICK = dict(backend="inprocess", stop=0.3, figures=False, companion=False)
QUICK_ARGS = ["--backend", "inprocess", "--stop", "0.3", "--no-figures", "--no-companion"]


def cosim_cli(*args, cwd, env=None):
    return subprocess.run([*COSIM, *(os.fsdecode(a) if isinstance(a, (bytes, os.PathLike)) else str(a) for a in args)], capture_output=True, cwd=cwd, timeout=300,
                          env=None if env is None else {**os.environ, **env})


def refused(r, *words):
    """``r`` exited 2 with one line holding ``words``, no traceback, nothing on stdout."""
    err = r.stderr.decode(errors="replace")
    assert r.returncode == 2, (r.stdout, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert all(w in err for w in words), err
    assert r.stdout == b""


def tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None for p in sorted(folder.rglob("*"))}


def _sweep(grid=({"key": "plant.m_c", "values": [0.1]},), tables=None, **kw):
    spec = {"sweep": {"name": "t", "base": str(ROOT / "scenarios" / "paper.toml")},
            "set": {"simulation.backend": "inprocess", "simulation.stop": 0.3}, "grid": list(grid), **(tables or {})}
    return cosim.sweep(spec, **{"workers": 1, "figures": False, **kw})


# -- a stop time that is not a whole number of steps -----------------------------------------
@pytest.mark.parametrize("how, step, stop, nearest", [
    ("run", 6, 10, "12 (2 steps)"),
    ("run", 3, 10, "9 (3 steps)"),
    ("run", 0.0015, 10, "10.0005 (6667 steps)"),
    ("api", 0.003, 1, "0.999 (333 steps)"),
    ("export", 0.003, 10, "9.999 (3333 steps)"),
    ("sweep", 0.007, 0.3, "0.301 (43 steps)"),
])
def test_a_stop_that_is_not_a_whole_number_of_steps_is_refused(tmp_path, how, step, stop, nearest):
    words = [f"simulation.stop = {float(stop)!r}", f"simulation.step = {float(step)!r}", nearest]
    out = tmp_path / "out"
    if how in ("run", "export"):
        args = ["run", *QUICK_ARGS, "--step", step, "--stop", stop] if how == "run" else \
            ["export", "--set", f"simulation.step={step}", "--set", f"simulation.stop={stop}"]
        refused(cosim_cli(*args, "--out", out, cwd=tmp_path), *words)
    else:
        with pytest.raises(cosim.ScenarioError) as e:
            if how == "api":
                cosim.run(**{**QUICK, "stop": stop}, step=step, out=out)
            else:
                spec = {"sweep": {"name": "t", "base": str(ROOT / "scenarios" / "paper.toml")},
                        "set": {"simulation.backend": "inprocess", "simulation.stop": stop},
                        "grid": [{"key": "simulation.step", "values": [1e-3, step]}]}
                cosim.sweep(spec, out=out, workers=1, figures=False)
        assert all(w in str(e.value) for w in words), e.value
    assert not out.exists()


def test_a_whole_number_of_steps_within_rounding_runs_to_the_stop(tmp_path):
    # 0.3 / 0.1 is 2.9999999999999996 in float64: three steps, to the stop the scenario says
    run = cosim.run(**{**QUICK, "step": 0.1}, out=tmp_path / "out")
    assert run.metrics["steps"] == 3 and run.metrics["stop_time"] == pytest.approx(0.3, rel=1e-12)
    assert "stop = 0.3\n" in (tmp_path / "out" / "scenario.toml").read_text()


# -- numpy scalars ---------------------------------------------------------------------------
@pytest.mark.parametrize("key, value, held", [
    ("plant.n", np.int64(3), 3),
    ("noise.seed", np.int64(2), 2),
    ("simulation.input_delay", np.int32(1), 1),
    ("simulation.open_loop", np.bool_(False), False),
    ("controller.law", np.str_("equivalent"), "equivalent"),
    ("initial.y", np.array([2.95, 4.95, 6.05]), [2.95, 4.95, 6.05]),
])
def test_numpy_values_are_held_as_python_values(tmp_path, key, value, held):
    out = tmp_path / "out"
    run = cosim.run(set={key: value}, **QUICK, out=out)
    section, name = key.split(".")
    got = getattr(getattr(run.scenario, section), name)
    assert (list(got) if isinstance(got, tuple) else got) == held and type(held) in (list, type(got))
    written = cosim.run(out / "scenario.toml", **QUICK)  # scenario.toml is valid TOML and means the same
    assert written.metrics["final_abs_error"] == run.metrics["final_abs_error"]
    assert json.loads((out / "metrics.json").read_text())["steps"] == 300


@pytest.mark.parametrize("call", ["run fmpy", "build_fmu", "sweep", "sweep's spec.toml"])
def test_numpy_options_work_as_python_ones(tmp_path, call):
    if call == "run fmpy":
        run = cosim.run(set={"plant.n": np.int64(3)}, backend="fmpy", stop=np.float64(0.3), companion=False,
                        figures=False, out=tmp_path / "out")
        assert (tmp_path / "out" / "metrics.json").is_file() and run.scenario.n == 3
    elif call == "build_fmu":
        fmu = cosim.build_fmu(np.int64(1), tmp_path / "fmu", cross_check=np.bool_(False))
        assert fmu.name == "CableFmu.fmu" and fmu.is_file()
    elif call == "sweep's spec.toml":  # the copy of a dict spec is TOML that resumes the same sweep
        _sweep(grid=[{"key": "controller.law", "values": np.array(["sign", "equivalent"])}], out=tmp_path / "sw")
        r = cosim_cli("sweep", tmp_path / "sw" / "spec.toml", "--out", tmp_path / "sw", "--no-progress",
                      "--no-figures", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    else:
        mc = {"samples": np.int64(1), "seed": np.int64(5),
              "param": [{"key": "plant.k", "dist": "uniform", "low": np.float64(0.9), "high": 1.1}]}
        table = _sweep(grid=[{"key": "plant.m_c", "values": np.array([0.09, 0.1])}], workers=np.int64(1),
                       tables={"monte_carlo": mc}, out=tmp_path / "sw")
        assert list(table["plant.m_c"]) == [0.09, 0.1] and set(table["status"]) == {"ok"}
        assert json.loads((tmp_path / "sw" / "sweep.json").read_text())["spec"]["monte_carlo"]["samples"] == 1


# -- --force removes only what a run wrote ---------------------------------------------------
@pytest.mark.parametrize("name, content", [
    (".partial-notes/thesis.txt", b"x"),
    (".partial-123/thesis.txt", b"x"),          # named like a staging folder, holding what no run writes
    ("scenario.toml", b"[plant]\nk = 1.2\n"),   # the user's own scenario, not a resolved one
    ("results_thesis.csv", b'"time",1\n'),
    ("fig_mine.png", b"\x89PNG\r\n\x1a\n"),
    ("metrics.json", None),                     # a link to the user's file, where a run writes a file
    ("metrics.json", b'{"my": "notes"}\n'),      # the user's JSON, not a run's metrics
    ("results.csv", b'"time",my_measurements\n0,1\n'),
])
def test_force_clears_only_what_a_run_wrote(tmp_path, name, content):
    out = tmp_path / "fp"
    cosim.run(**QUICK, out=out)
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    if content is None:
        (tmp_path / "mine.json").write_text('{"steps": 1}')
        (out / name).unlink()
        (out / name).symlink_to(tmp_path / "mine.json")
    else:
        (out / name).write_bytes(content)
    before = tree(out)
    with pytest.raises(cosim.ScenarioError, match="--force clears only what a run writes"):
        cosim.run(**QUICK, out=out, force=True)
    r = cosim_cli("run", *QUICK_ARGS, "--out", out, "--force", cwd=tmp_path)
    refused(r, "--force clears only what a run writes", f"holds {name.split('/')[0]}")
    assert tree(out) == before


@pytest.mark.parametrize("name, content", [
    ("plant.fmu", "zip"),                       # the user's own FMU, not the one an export writes
    ("controller.fmu", "zip"),
    ("CableLoop.ssp", "zip"),                   # another system's archive
    ("OspSystemStructure.xml", b'<?xml version="1.0"?>\n<thesis/>\n'),
])
def test_export_force_clears_only_what_an_export_wrote(tmp_path, name, content):
    import zipfile
    out = tmp_path / "ex"
    out.mkdir()
    if content == "zip":
        with zipfile.ZipFile(out / name, "w") as z:
            z.writestr("modelDescription.xml", '<fmiModelDescription modelName="Mine"/>')
    else:
        (out / name).write_bytes(content)
    before = tree(out)
    r = cosim_cli("export", "--out", out, "--force", cwd=tmp_path)
    refused(r, "--force clears only what a run writes", f"holds {name}")
    assert tree(out) == before


def test_a_signal_the_caller_ignores_stays_ignored(tmp_path):
    """``trap '' INT`` (or a script's background job): cosim run does not turn an ignored SIGINT into an interrupt."""
    import signal
    import time

    p = subprocess.Popen([*COSIM, "run", "--backend", "inprocess", "--stop", "10", "--no-figures", "--out", "o"],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    while p.poll() is None:  # SIGINT every 50 ms, from the interpreter's start to the run's end
        p.send_signal(signal.SIGINT)
        time.sleep(0.05)
    assert p.returncode == 0, p.stderr.read()
    assert (tmp_path / "o" / "metrics.json").is_file()


# -- found late, after the run ---------------------------------------------------------------
def _scenario_in_non_utf8_folder(tmp_path):
    folder = Path(os.fsdecode(bytes(tmp_path) + b"/d\xff"))
    folder.mkdir()
    (folder / "f.csv").write_text("time,force\n0,0\n10,0\n")
    (folder / "sc.toml").write_text('[[disturbance]]\nkind = "csv"\nmass = 1\nfile = "f.csv"\n')
    return folder / "sc.toml"


@pytest.mark.parametrize("case", ["file at the stage", "link at the stage", "folder of other files at the stage",
                                  "non-UTF-8 scenario name", "non-UTF-8 disturbance path",
                                  "out through a missing folder", "out name too long", "stage name too long"])
def test_what_can_be_known_before_the_loop_is_checked_before_it(tmp_path, case):
    out = tmp_path / "out"
    if case.endswith("at the stage"):
        stage = tmp_path / f".out.partial-{os.getpid()}"
        if case.startswith("link"):
            stage.symlink_to(tmp_path / "nowhere")
        elif case.startswith("file"):
            stage.write_text("mine")
        else:
            stage.mkdir()
            (stage / "thesis.txt").write_text("mine")
        before = tree(tmp_path)
        with pytest.raises(cosim.ScenarioError, match=f"{stage.name}, where the run stages its files, is taken"):
            cosim.run(**QUICK, out=out)
        assert tree(tmp_path) == before and (stage.is_symlink() or stage.exists())
    elif case == "non-UTF-8 scenario name":
        scenario = Path(os.fsdecode(bytes(tmp_path) + b"/sc\xff.toml"))
        scenario.write_text("[plant]\nk = 1.2\n")
        r = cosim_cli("run", scenario, *QUICK_ARGS, "--out", out, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "sc\\xff.toml)" in (out / "scenario.toml").read_text()
        assert cosim.run(out / "scenario.toml", **QUICK).scenario.plant.k == 1.2
    elif case == "non-UTF-8 disturbance path":
        r = cosim_cli("run", _scenario_in_non_utf8_folder(tmp_path), *QUICK_ARGS, "--out", out, cwd=tmp_path)
        refused(r, "disturbance[0].file", "is not UTF-8 text", "scenario.toml")
        assert not out.exists()
    elif case.endswith("name too long"):  # the folder's own name, or only its stage's .NAME.partial-<pid>
        out = tmp_path / ("n" * (300 if case.startswith("out") else 250))
        with pytest.raises(cosim.ScenarioError, match="File name too long"):
            cosim.run(**QUICK, out=out)
        refused(cosim_cli("run", *QUICK_ARGS, "--out", out, cwd=tmp_path), "--out", "File name too long")
        assert list(tmp_path.iterdir()) == []
    else:
        (tmp_path / "real").mkdir()
        r = cosim_cli("run", *QUICK_ARGS, "--out", "real/../real2/../real3", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        last = Path(os.fsdecode(r.stdout.splitlines()[-1]))
        assert (last if last.is_absolute() else tmp_path / last).joinpath("metrics.json").is_file(), last


# -- the Python API's parameters -------------------------------------------------------------
def _run(**kw):
    return cosim.run(**{**QUICK, **kw})


def _save(folder):
    return cosim.run(**QUICK).save(folder)




@pytest.mark.parametrize("call, words", [
    (lambda: _run(max_memory=float("nan")), "max_memory: expected a size"),
    (lambda: _run(max_memory=-1), "max_memory: expected a size from 1 byte"),
    (lambda: _run(max_memory="lots"), "max_memory: expected a size such as 512M, 4G or 1T, got 'lots'"),
    (lambda: _run(max_memory="1K"), "above the memory budget of 1 KiB"),
    (lambda: _run(out=5), "out must be a path"),
    (lambda: _run(out=b"runs/x"), "out must be a path"),
    (lambda: _run(open_loop="no"), "open_loop must be true or false, got 'no'"),
    (lambda: _run(force=1), "force must be true or false, got 1"),
    (lambda: _save(None), "folder must be a path"),
    (lambda: cosim.validate(None), "fmu must be a path"),
    (lambda: cosim.validate(5), "fmu must be a path"),
    (lambda: cosim.build_fmu(3, out=7), "out must be a path"),
    (lambda: _sweep(scheduler=123), "scheduler must be a dask.distributed address"),
    (lambda: _sweep(scheduler=""), "scheduler must be a dask.distributed address"),  # not the local pool
    (lambda: _sweep(scheduler="  "), "scheduler must be a dask.distributed address"),
    (lambda: _sweep(max_memory=float("nan")), "max_memory: expected a size"),
])
def test_every_api_parameter_is_checked_as_its_cli_option(tmp_path, monkeypatch, call, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(cosim.ScenarioError) as e:
        call()
    assert words in str(e.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("call", ["max_memory 1G", "out empty", "save empty", "sweep max_memory 1G"])
def test_api_parameters_mean_what_the_cli_options_mean(tmp_path, monkeypatch, call):
    monkeypatch.chdir(tmp_path)
    if call == "max_memory 1G":
        assert _run(max_memory="1G").metrics["steps"] == 300
    elif call == "sweep max_memory 1G":
        assert len(_sweep(max_memory="1G", out=tmp_path / "sw")) == 1
    else:  # "" is a new folder under ./runs/, as `cosim run` with no --out (or --out "")
        run = _run(out="") if call == "out empty" else _save("")
        folder = run.folder if call == "out empty" else run
        assert folder.parent == Path("runs") and (tmp_path / folder / "metrics.json").is_file()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]
