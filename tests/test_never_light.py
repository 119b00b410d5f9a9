"""Never silently light (issue 20): a default build gives the self-contained FMU or fails with one line.

The bundle is made to fail on purpose: the closure run blocks a module the plant's model
imports (``math``), as it blocks the extension modules an FMU cannot carry. Then ``cosim build``
exits 1 with one line naming the cause and ``--light``, ``cosim.build_fmu`` raises
:class:`cosim.CosimError`, and ``cosim run`` runs the light FMU after one warning line saying
what the run loses; ``metrics.json`` records which FMU ran (``"fmu"``).
"""
from __future__ import annotations

import json
import logging
import re
import sys

import pytest

import cosim
from fmu_kit import launcher, runtime_bundle

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the self-contained FMU is built on Linux with a C compiler")

BLOCKED = "math"  # imported by the plant's model (cable_core)


@pytest.fixture
def blocked(monkeypatch, tmp_path):
    """The bundle fails (the model cannot import ``math``) and the FMU cache is a fresh one."""
    monkeypatch.setitem(runtime_bundle.NOT_SHIPPED, BLOCKED, "blocked by the test")
    monkeypatch.setenv("CABLE_COSIM_CACHE", str(tmp_path / "cache"))


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_cosim_build_exits_1_with_one_line_naming_the_cause_and_light(blocked, tmp_path, capsys, caplog):
    from cosim.cli import main

    assert main(["build", "--out", str(tmp_path / "out")]) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("cosim build: error: the FMU cannot carry its Python runtime: ")
    assert re.search(rf"\b{BLOCKED}\b", lines[0]) and "--light" in lines[0]
    assert captured.out == "" and _warnings(caplog) == []
    assert not list((tmp_path / "out").glob("*.fmu"))  # no light FMU written instead


def test_cosim_build_controller_exits_1_too(blocked, tmp_path, capsys):
    from cosim.cli import main

    assert main(["build", "--controller", "--out", str(tmp_path / "out")]) == 1
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "--light" in lines[0] and re.search(rf"\b{BLOCKED}\b", lines[0]), lines
    assert not list((tmp_path / "out").glob("*.fmu"))


def test_api_build_fmu_raises_cosim_error(blocked, tmp_path):
    with pytest.raises(cosim.CosimError, match=r"--light") as e:
        cosim.build_fmu(out=tmp_path / "out")
    assert BLOCKED in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(cosim.CosimError, match=r"--light"):
        cosim.build_fmu()  # the cached one: not light either
    assert not list((tmp_path / "cache").glob("*.fmu"))


def test_cosim_run_falls_back_to_the_light_fmu_with_one_line_and_records_it(blocked, tmp_path, caplog, capsys):
    from cosim.cli import main

    out = tmp_path / "run"
    assert main(["run", "--stop", "0.05", "--no-figures", "--no-companion", "--out", str(out)]) == 0
    warnings = _warnings(caplog)
    assert len(warnings) == 1, warnings
    assert BLOCKED in warnings[0] and "light FMU" in warnings[0] and "cannot load" in warnings[0]
    assert json.loads((out / "metrics.json").read_text())["fmu"] == "light"
    assert [p.name.split("-")[2] for p in (tmp_path / "cache").glob("*.fmu")] == ["light"]


def test_metrics_record_which_fmu_ran(fmu3, fmu3_light, tmp_path):
    from cosim.fmu_cache import fmu_kind

    assert (fmu_kind(fmu3), fmu_kind(fmu3_light), fmu_kind(None)) == ("self-contained", "light", "none")
    run = cosim.run(stop=0.01, backend="inprocess", out=tmp_path / "inprocess")
    assert run.metrics["fmu"] == "none"  # the inprocess backend steps the model's Python, no FMU
