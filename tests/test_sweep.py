"""`cosim sweep`: spec checks, deterministic expansion, local and dask execution, nothing lost on resume."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.errors import ScenarioError
from cosim.study import expand, parse_spec
from cosim.study.expand import samples

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "scenarios" / "sweep-smoke.toml"
PAPER = ROOT / "scenarios" / "paper.toml"
SMOKE_RUNS = 12
COSIM = [sys.executable, "-m", "cosim.cli"]
TIMING = ("loop_seconds", "seconds", "worker")  # columns that differ between two runs of the same sweep


def cosim(*args, timeout=180):
    return subprocess.run([*COSIM, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def start(*args):
    return subprocess.Popen([*COSIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)


def rows(out: Path) -> list[dict]:
    with open(out / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def results(out: Path) -> dict:
    """run_id -> the row without its timing columns."""
    return {r["run_id"]: {k: v for k, v in r.items() if k not in TIMING} for r in rows(out)}


def data_lines(out: Path) -> int:
    try:
        return max(0, (out / "summary.csv").read_bytes().count(b"\n") - 1)
    except OSError:
        return 0


def wait_for_rows(out: Path, n: int, proc, timeout=60.0) -> None:
    """Poll until ``summary.csv`` holds ``n`` rows (the sweep is then under way)."""
    end = time.monotonic() + timeout
    while data_lines(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "the sweep wrote no rows"
        time.sleep(0.02)


def spec_text(**tables) -> str:
    import tomli_w

    return tomli_w.dumps(tables)


def minimal(**extra):
    spec = {"sweep": {"name": "t", "base": str(PAPER)}, "set": {"simulation.backend": "inprocess"},
            "grid": [{"key": "plant.m_c", "values": [0.09, 0.1]}]}
    spec.update(extra)
    return spec


# -- the spec ------------------------------------------------------------------------------
@pytest.mark.parametrize("change, expected", [
    ({"grid": [{"key": "plant.m_c"}]}, "grid[0] (plant.m_c): give values = [...], or start, stop and num"),
    ({"grid": [{"key": "plant.m_c", "values": []}]}, "grid[0] (plant.m_c).values must be a non-empty list"),
    ({"grid": [{"key": "plant.m_c", "values": [0.1, 0.1]}]}, "grid[0] (plant.m_c).values lists 0.1 more than once"),
    ({"grid": [{"key": "noise.std", "start": 0.0, "stop": 1e-3, "num": 5, "scale": "log"}]},
     "start and stop must be > 0 with scale = \"log\""),
    ({"grid": [{"key": "plant.m_c", "values": [0.1], "step": 2}]}, "grid[0] (plant.m_c).step: unknown key"),
    ({"monte_carlo": {"samples": 0, "seed": 1, "param": [{"key": "noise.std", "dist": "uniform", "low": 0.0,
                                                          "high": 1.0}]}},
     "monte_carlo.samples must be an integer >= 1, got 0"),
    ({"monte_carlo": {"samples": 4, "param": [{"key": "noise.std", "dist": "uniform", "low": 0.0, "high": 1.0}]}},
     "monte_carlo.seed must be an integer >= 0"),
    ({"monte_carlo": {"samples": 4, "seed": 1, "param": [{"key": "noise.std", "dist": "gamma"}]}},
     "monte_carlo.param[0] (noise.std).dist must be one of 'uniform', 'normal', 'loguniform', got 'gamma'"),
    ({"monte_carlo": {"samples": 4, "seed": 1, "param": [{"key": "noise.std", "dist": "loguniform", "low": 0.0,
                                                          "high": 1.0}]}},
     "low must be > 0 for dist = \"loguniform\""),
    ({"monte_carlo": {"samples": 4, "seed": 1, "param": [{"key": "plant.k", "dist": "normal", "mean": 1.0}]}},
     "dist = \"normal\" takes mean and std (missing std)"),
    ({"sweep": {"name": "t", "metrics": ["tracking"]}}, "sweep.metrics[0] must be one of 'max_abs_error_after_transient'"),
    ({"sweep": {"name": "t", "base": "nowhere.toml"}}, "sweep.base must be an existing scenario file"),
    ({"figures": {"heatmap": ["plant.m_c", "plant.k"]}}, "figures.heatmap: 'plant.k' is not varied by this spec"),
    ({"grids": []}, "grids: unknown table"),
    ({"grid": {"key": "plant.m_c"}}, "grid must be an array of tables ([[grid]]), got {'key': 'plant.m_c'}"),
    ({"case": [{"set": {"controller.W": 1.0}}]}, "case[0].label must be a non-empty string, got nothing"),
    ({"sweep": {"name": "t", "metrics": ["steps", "steps"]}}, "sweep.metrics must list each name once, got"),
    ({"monte_carlo": {"samples": 4, "seed": 1}},
     "monte_carlo.param must be a non-empty array of tables ([[monte_carlo.param]]), got nothing"),
    ({"grid": []}, "varies nothing"),
])
def test_a_bad_spec_names_the_item_the_value_and_what_is_expected(change, expected):
    with pytest.raises(ScenarioError) as e:
        parse_spec(minimal(**change), source="t.toml", base_dir=ROOT)
    assert any(expected in p for p in e.value.problems), e.value.problems
    assert all("\n" not in p for p in e.value.problems)


def test_every_problem_is_collected_at_once():
    spec = minimal(grid=[{"key": "plant.m_c", "values": []}, {"key": "plant.k", "start": 1.0, "num": 3}],
                   monte_carlo={"samples": -1, "seed": 1, "param": [{"key": "noise.std", "dist": "x"}]})
    with pytest.raises(ScenarioError) as e:
        parse_spec(spec, base_dir=ROOT)
    assert len(e.value.problems) == 4, e.value.problems


def test_cli_bad_spec_is_one_line_per_problem_exit_2_and_writes_nothing(tmp_path):
    spec = tmp_path / "bad.toml"
    # a bad scenario key, a bad scenario value and an unknown metric
    spec.write_text(spec_text(**minimal(sweep={"name": "bad", "base": str(PAPER), "metrics": ["nope"]},
                                        grid=[{"key": "plant.spring", "values": [1.0, 2.0]},
                                              {"key": "plant.k", "values": [1.0, -1.0]}])))
    out = tmp_path / "out"
    r = cosim("sweep", spec, "--out", out)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == [line for line in lines if line.startswith("cosim sweep: error: ")]
    assert "Traceback" not in r.stderr
    assert any("sweep.metrics[0] must be one of" in line and "got 'nope'" in line for line in lines)
    r = cosim("sweep", spec.with_name("bad2.toml"), "--out", out)
    assert r.returncode == 2 and "cannot be read" in r.stderr
    spec.write_text(spec_text(**minimal(grid=[{"key": "plant.spring", "values": [1.0, 2.0]},
                                              {"key": "plant.k", "values": [1.0, -1.0]}])))
    r = cosim("sweep", spec, "--out", out)
    assert r.returncode == 2
    assert "grid[0] plant.spring = 1.0: plant.spring: unknown key" in r.stderr
    assert "grid[1] plant.k = -1.0: plant.k must be finite and > 0, got -1.0" in r.stderr
    assert not out.exists()
    r = cosim("sweep", SMOKE, "--out", out, "--workers", "0")
    assert r.returncode == 2 and "--workers must be an integer >= 1, got 0" in r.stderr
    assert not out.exists()


def test_help_says_what_is_written_where():
    r = cosim("sweep", "--help")
    assert r.returncode == 0
    for name in ("summary.csv", "sweep.json", "runs.csv", "heatmap.png", "pareto.png", "--scheduler", "--workers"):
        assert name in r.stdout


# -- expansion -----------------------------------------------------------------------------
def test_expansion_is_deterministic_and_complete():
    spec = parse_spec(minimal(
        case=[{"label": "a", "set": {"controller.law": "sign"}}, {"label": "b", "set": {"controller.law": "equivalent"}}],
        grid=[{"key": "plant.m_c", "values": [0.09, 0.1, 0.11]},
              {"key": "plant.k", "start": 0.7, "stop": 1.3, "num": 4}],
        monte_carlo={"samples": 5, "seed": 3, "param": [
            {"key": "noise.std", "dist": "loguniform", "low": 1e-7, "high": 1e-3},
            {"key": "controller.W", "dist": "normal", "mean": 5000.0, "std": 3000.0, "low": 1000.0},
            {"key": "controller.mu", "dist": "uniform", "low": 1e-4, "high": 1e-3}]}), base_dir=ROOT)
    runs = expand(spec)
    assert len(runs) == 2 * 3 * 4 * 5
    assert [r.index for r in runs] == list(range(len(runs)))
    assert len({r.run_id for r in runs}) == len(runs)
    assert [r.run_id for r in runs] == [r.run_id for r in expand(spec)]
    assert [a.values for a in spec.grid][1] == (0.7, 0.9, 1.1, 1.3)
    for r in runs:
        p = dict(r.params)
        assert 1e-7 <= p["noise.std"] <= 1e-3 and p["controller.W"] >= 1000.0 and 1e-4 <= p["controller.mu"] <= 1e-3
    # each Monte Carlo parameter has its own seeded stream
    fewer = parse_spec(minimal(monte_carlo={"samples": 5, "seed": 3, "param": [
        {"key": "noise.std", "dist": "loguniform", "low": 1e-7, "high": 1e-3}]}), base_dir=ROOT)
    assert [s["noise.std"] for s in samples(fewer)] == [s["noise.std"] for s in samples(spec)]


def test_run_ids_do_not_depend_on_the_process():
    code = ("from cosim.study import load_spec, expand; "
            f"print(' '.join(r.run_id for r in expand(load_spec({str(SMOKE)!r}))))")
    env = dict(os.environ, PYTHONHASHSEED="123")
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    from cosim.study import load_spec

    assert other.stdout.split() == [r.run_id for r in expand(load_spec(SMOKE))]


# -- running ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smoke_local(tmp_path_factory):
    """The smoke sweep on 2 local workers, run once for the module."""
    out = tmp_path_factory.mktemp("smoke") / "local"
    r = cosim("sweep", SMOKE, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out, r


def test_smoke_sweep_on_two_local_workers(smoke_local):
    out, r = smoke_local
    got = rows(out)
    assert len(got) == SMOKE_RUNS and len({x["run_id"] for x in got}) == SMOKE_RUNS
    assert all(x["status"] == "ok" and x["error"] == "" for x in got)
    header = (out / "summary.csv").read_text().splitlines()[0]
    assert header.startswith('"run_id","index","status","plant.m_c","controller.law","noise.std"')
    assert len({x["worker"] for x in got}) == 2  # two processes, each its own FMU instances
    nominal = [x for x in got if x["plant.m_c"] == "0.1"]
    heavy = [x for x in got if x["plant.m_c"] == "0.11"]
    assert max(float(x["max_abs_error_after_transient"]) for x in nominal) < 0.05
    assert min(float(x["final_abs_error"]) for x in heavy) > 0.1  # the nominal model's steady error
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["project_version"] and manifest["runs"] == SMOKE_RUNS
    # the copy is the spec, its base made absolute: it resumes the sweep from any folder
    # the base made absolute, resolved (scenarios/ is a link to cosim/scenarios/)
    assert (out / "spec.toml").read_text() == SMOKE.read_text().replace('base = "paper.toml"', f'base = "{PAPER.resolve()}"')
    assert len((out / "runs.csv").read_text().splitlines()) == SMOKE_RUNS + 1
    for name in ("error_vs_plant_m_c.png", "error_vs_controller_law.png", "error_vs_noise_std.png"):
        assert (out / name).stat().st_size > 1000
    assert r.stdout.strip().splitlines()[-1] == str(out)
    # a second invocation finds nothing to do and writes no row
    again = cosim("sweep", SMOKE, "--out", out, "--no-figures")
    assert again.returncode == 0 and f"{SMOKE_RUNS} already" in again.stdout
    assert len(rows(out)) == SMOKE_RUNS


def _descendants(pid: int) -> list[tuple[int, int]]:
    """(pid, depth) of every process below ``pid``, from /proc."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, frontier, depth = [], [pid], 0
    while frontier:
        depth += 1
        frontier = [p for p, pp in parents.items() if pp in frontier]
        out += [(p, depth) for p in frontier]
    return out


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL", "worker"])
def test_interrupted_sweep_resumes_with_nothing_lost_and_nothing_twice(tmp_path, smoke_local, how):
    out = tmp_path / "out"
    proc = start("sweep", SMOKE, "--out", out, "--workers", "2", "--no-figures", "--no-progress")
    wait_for_rows(out, 1, proc)
    if how == "worker":
        # kill one worker process (below the forkserver): the pool is rebuilt, the sweep goes on
        workers = [p for p, depth in _descendants(proc.pid) if depth == 2]
        assert workers
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    else:
        proc.send_signal(getattr(signal, how))
        _, err = proc.communicate(timeout=60)
        if how == "SIGTERM":
            assert proc.returncode in (0, 143), err  # 0 if it finished first; 128 + SIGTERM
            assert "Traceback" not in err
        if how == "SIGKILL":  # a torn last line, as a crash in the middle of a write leaves
            with open(out / "summary.csv", "a") as f:
                f.write("deadbeef0000,3,ok,0.0")
        first = data_lines(out)
        assert 1 <= first <= SMOKE_RUNS
        r = cosim("sweep", SMOKE, "--out", out, "--workers", "2", "--no-figures")
        assert r.returncode == 0, r.stderr
        assert f"{first} already" in r.stdout
    got = rows(out)
    ids = [x["run_id"] for x in got]
    assert len(ids) == len(set(ids)) == SMOKE_RUNS
    assert results(out) == results(smoke_local[0])


def test_a_failing_run_is_recorded_and_the_others_go_on(tmp_path):
    spec = tmp_path / "fail.toml"
    # a reaching rate of 1e5 /s at h = 1e-3 s makes the sampled loop unstable: it diverges at t = 0.18 s
    spec.write_text(spec_text(**minimal(set={"simulation.backend": "inprocess", "simulation.stop": 3.0,
                                             "controller.law": "equivalent"},
                                        grid=[{"key": "controller.reach_rate", "values": [0.0, 1e5, 10.0]}])))
    out = tmp_path / "out"
    r = cosim("sweep", spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "1 failed" in r.stdout
    got = {x["controller.reach_rate"]: x for x in rows(out)}
    assert got["100000.0"]["status"] == "failed"
    assert got["100000.0"]["error"].startswith("CosimError:") and "diverged" in got["100000.0"]["error"]
    assert got["100000.0"]["max_abs_error_after_transient"] == ""
    assert got["0.0"]["status"] == got["10.0"]["status"] == "ok"
    # recorded: a rerun does not run it again
    again = cosim("sweep", spec, "--out", out, "--no-figures")
    assert again.returncode == 0 and "3 already" in again.stdout and len(rows(out)) == 3


def test_resuming_with_a_different_spec_is_refused(tmp_path, smoke_local):
    out = smoke_local[0]
    before = (out / "summary.csv").read_bytes()
    other = tmp_path / "other.toml"
    other.write_text(SMOKE.read_text().replace("values = [0.09, 0.1, 0.11]", "values = [0.08, 0.1, 0.12]")
                     .replace('base = "paper.toml"', f"base = {json.dumps(str(PAPER))}"))
    r = cosim("sweep", other, "--out", out)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "from another spec" in r.stderr and "grid[0].values" in r.stderr and "spec.toml" in r.stderr
    assert (out / "summary.csv").read_bytes() == before
    # comments and the description are not part of what a run computes
    cosmetic = tmp_path / "cosmetic.toml"
    cosmetic.write_text("# another comment\n" + SMOKE.read_text().replace('base = "paper.toml"',
                                                                          f"base = {json.dumps(str(PAPER))}"))
    r = cosim("sweep", cosmetic, "--out", out, "--no-figures")
    assert r.returncode == 0 and f"{SMOKE_RUNS} already" in r.stdout
    # a folder that is not a sweep's
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    r = cosim("sweep", SMOKE, "--out", tmp_path / "taken")
    assert r.returncode == 2 and "is not a sweep folder" in r.stderr
    assert sorted(p.name for p in (tmp_path / "taken").iterdir()) == ["notes.txt"]


def test_dask_cluster_gives_the_same_summary_as_local(tmp_path, smoke_local):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        r = cosim("sweep", SMOKE, "--out", out, "--scheduler", cluster.scheduler_address, "--no-figures")
    assert r.returncode == 0, r.stderr
    assert "dask scheduler" in r.stderr and "2 workers" in r.stderr
    assert len(rows(out)) == SMOKE_RUNS
    assert results(out) == results(smoke_local[0])
