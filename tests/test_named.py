"""Scenarios and sweep specs by name (issue 24): ``cosim run robust`` after ``pip install``, from any folder.

The shipped TOML files are package data (``cosim/scenarios/``; the repository's
``scenarios/`` links to them). A text holding a ``/`` or ending in ``.toml`` is a file's
path, any other a shipped name; an unknown name is one line listing the names (exit 2).
"""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest

import cosim
from cosim.cli import main
from cosim.scenario.named import SHIPPED, names, resolve, summary

ROOT = Path(__file__).parent.parent
JUNK = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
                              "runs", "*.fmu", "cable-launcher*")
QUICK = ("--stop", "0.05", "--backend", "inprocess", "--no-figures", "--no-companion")


def test_every_shipped_file_has_a_name_and_the_repository_path_still_works():
    files = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    assert files and sorted(names()) == files
    assert {"robust", "paper", "sweep-robust", "sweep-smoke"} <= set(names())
    # README commands such as `cosim run scenarios/robust.toml` name the same files from a clone
    assert (ROOT / "scenarios" / "robust.toml").resolve() == (SHIPPED / "robust.toml").resolve()


def test_cosim_scenarios_lists_each_name_with_its_first_comment_line(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == names()
    first = (SHIPPED / "robust.toml").read_text().splitlines()[0].lstrip("# ")
    (robust,) = [line for line in lines if line.split()[0] == "robust"]
    assert robust.endswith(first) and summary("robust") == first


def test_the_rule_a_slash_or_toml_suffix_is_a_path(tmp_path, monkeypatch):
    assert resolve("robust") == SHIPPED / "robust.toml"
    assert resolve("robust.toml") == Path("robust.toml")   # a file in the current folder, not the shipped one
    assert resolve("./robust") == Path("./robust")
    # a user's own robust.toml is the file, not the shipped scenario
    monkeypatch.chdir(tmp_path)
    (tmp_path / "robust.toml").write_text("[simulation]\nstop = 0.05\nbackend = \"inprocess\"\n")
    run = cosim.run("robust.toml", companion=False)
    assert run.scenario.source == "robust.toml" and run.scenario.simulation.stop == 0.05
    assert not run.scenario.controller.robust
    assert cosim.run("robust", stop=0.05, backend="inprocess", companion=False).scenario.controller.robust


@pytest.mark.parametrize("argv", [["run", "robsut"], ["export", "robsut", "--out", "x"],
                                  ["build", "--controller", "robsut"], ["sweep", "robsut", "--out", "x"]])
def test_an_unknown_name_is_one_line_that_lists_the_names(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    out, err = capsys.readouterr()
    (line,) = err.splitlines()
    assert f"cosim {argv[0]}: error: " in line and "'robsut'" in line
    assert all(name in line for name in names())
    assert list(tmp_path.iterdir()) == []   # nothing written


@pytest.mark.parametrize("argv, told", [(["run", "sweep-robust"], "cosim sweep sweep-robust --out DIR"),
                                         (["sweep", "robust", "--out", "x"], "cosim run robust")])
def test_a_shipped_name_of_the_other_kind_is_one_line(argv, told, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.endswith(told) and list(tmp_path.iterdir()) == []


def test_the_api_takes_names(tmp_path):
    with pytest.raises(cosim.ScenarioError) as e:
        cosim.run("robsut")
    assert "sweep-robust" in e.value.problems[0]
    with pytest.raises(cosim.ScenarioError):
        cosim.sweep("sweep-robsut")
    from cosim.api.sweeps import plan_sweep

    plan, _ = plan_sweep(resolve("sweep-smoke", "sweep spec"), tmp_path / "s", workers=1)
    assert plan.spec.name and len(plan.runs) == 12


def test_a_spec_may_name_a_shipped_base(tmp_path):
    from cosim.study.spec import load_spec

    spec = tmp_path / "mine.toml"
    spec.write_text('[sweep]\nbase = "robust"\n[[grid]]\nkey = "plant.m_c"\nvalues = [0.1, 0.12]\n')
    assert Path(load_spec(spec).base) == (SHIPPED / "robust.toml").resolve()


def _can_build_wheels() -> bool:
    """Whether this interpreter has a setuptools with bdist_wheel (its own from 70.1, or the wheel package's)."""
    if importlib.util.find_spec("setuptools") is None:
        return False
    import setuptools

    return importlib.util.find_spec("wheel") is not None or \
        tuple(int(x) for x in setuptools.__version__.split(".")[:2]) >= (70, 1)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the package installed from a copy of the tree (not editable, ``--no-deps``).

    Its dependencies are the test session's own (a .pth line naming our site-packages, after the venv's
    own), so nothing is downloaded; the venv's cosim is the one installed there.
    """
    tmp = tmp_path_factory.mktemp("installed")
    shutil.copytree(ROOT, tmp / "src", ignore=JUNK, symlinks=True)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", tmp / "venv"], check=True)
    py = tmp / "venv" / "bin" / "python"
    purelib = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    # the session's setuptools when it can build a wheel (no download), else pip's build isolation
    isolation = ["--no-build-isolation"] if _can_build_wheels() else []
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps", *isolation,
                          tmp / "src"], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr[-2000:]
    return tmp / "venv" / "bin"


def test_cosim_run_robust_from_an_empty_folder_after_a_non_editable_install(installed, tmp_path):
    env = {**os.environ, "PYTHONPATH": ""}
    where = subprocess.run([installed / "python", "-c", "import cosim; print(cosim.__file__)"], cwd=tmp_path,
                           capture_output=True, text=True, env=env, check=True).stdout.strip()
    assert where.startswith(str(installed.parent)) and not where.startswith(str(ROOT))
    run = subprocess.run([installed / "cosim", "run", "robust", *QUICK, "--out", "r"], cwd=tmp_path,
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["scenario_source"] == "robust" and metrics["controller"]["robust"] is True
    listed = subprocess.run([installed / "cosim", "scenarios"], cwd=tmp_path, capture_output=True, text=True,
                            env=env)
    assert listed.returncode == 0 and "sweep-robust" in listed.stdout
    bad = subprocess.run([installed / "cosim", "run", "robsut"], cwd=tmp_path, capture_output=True, text=True,
                         env=env)
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1 and "robust" in bad.stderr
