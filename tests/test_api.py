"""The Python API (`cosim.run`, `cosim.sweep`, `cosim.build_fmu`, `cosim.validate`) against the CLI it wraps."""
import csv
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.study.summary import cell
from fmu_kit.build import package_version

ROOT = Path(__file__).resolve().parents[1]
# the CLI of this source tree, whatever copy of the package is installed
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
# what metrics.json holds that is a time measurement, not a result
TIMING = ("loop_seconds", "us_per_step")


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=ENV, timeout=600)


def read_results(path):
    """results.csv as {column: array}, read independently of cosim (csv module, float())."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def untimed(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in TIMING}


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """The paper run twice: `cosim run --out cli` and `cosim.run(out=api)` (both the fmpy backend, the default)."""
    base = tmp_path_factory.mktemp("paper")
    r = cli("run", "--out", str(base / "cli"))
    assert r.returncode == 0, r.stderr
    return base / "cli", cosim.run(out=base / "api")


def test_run_metrics_equal_the_cli_metrics_json_to_the_bit(paper):
    cli_dir, run = paper
    written = json.loads((cli_dir / "metrics.json").read_text())
    # every key but the two timings, every float bit for bit (== on floats; no NaN among them)
    assert untimed(run.metrics) == untimed(written)
    assert set(run.metrics) == set(written) and all(k in written for k in TIMING)
    assert run.metrics["backend"] == "fmpy" and "open_loop_companion" in run.metrics
    assert run.metrics["version"] == package_version()
    assert run.metrics == json.loads((run.folder / "metrics.json").read_text())


def test_out_writes_exactly_what_the_cli_writes(paper):
    cli_dir, run = paper
    assert sorted(p.name for p in run.folder.iterdir()) == sorted(p.name for p in cli_dir.iterdir())
    for name in ("results.csv", "results_open_loop.csv", "scenario.toml"):
        assert (run.folder / name).read_bytes() == (cli_dir / name).read_bytes(), name


def test_run_arrays_equal_results_csv(paper):
    cli_dir, run = paper
    data = read_results(cli_dir / "results.csv")
    assert np.array_equal(run.t, data["time"])
    for i in range(3):
        assert np.array_equal(run.y[:, i], data[f"y{i + 1}"])
        assert np.array_equal(run.v[:, i], data[f"v{i + 1}"])
    for name in ("u", "F_ref", "e", "sigma"):
        assert np.array_equal(getattr(run, name), data[name], equal_nan=True), name
    assert np.array_equal(run.u_cmd, data["u_cmd"])  # the command, before the actuator and the delay
    assert run.y.shape == (10001, 3) and not run.open_loop


def test_to_pandas_has_the_columns_and_values_of_results_csv(paper):
    cli_dir, run = paper
    data = read_results(cli_dir / "results.csv")
    frame = run.to_pandas()
    assert list(frame.columns) == list(data)
    for name, values in data.items():
        assert np.array_equal(frame[name].to_numpy(), values, equal_nan=True), name


def test_without_pandas_to_pandas_and_sweep_say_how_to_install_it(paper, monkeypatch, tmp_path):
    _, run = paper
    monkeypatch.setitem(sys.modules, "pandas", None)  # `import pandas` now raises ImportError
    with pytest.raises(ModuleNotFoundError) as e:
        run.to_pandas()
    assert str(e.value) == ("Run.to_pandas() needs pandas, an optional extra: pip install 'cable-cosim[pandas]' "
                            "(or pip install pandas)")
    with pytest.raises(ModuleNotFoundError, match=r"^cosim.sweep\(\) needs pandas, .*cable-cosim\[pandas\]"):
        cosim.sweep(ROOT / "scenarios" / "sweep-smoke.toml", out=tmp_path / "s")
    assert not (tmp_path / "s").exists()  # refused before anything ran


def test_plot_returns_the_papers_figures(paper):
    from matplotlib.figure import Figure

    _, run = paper
    figures = run.plot()
    assert list(figures) == ["fig2", "fig3_4a", "fig4b", "fig5a", "fig5b"]
    assert all(isinstance(f, Figure) for f in figures.values())
    # what is drawn is the run's arrays
    (line,) = run.plot("fig4b").axes[0].get_lines()
    assert np.array_equal(line.get_ydata(), run.e)
    assert np.array_equal(run.plot("fig3").axes[0].get_lines()[-1].get_ydata(), run.y[:, 2])
    with pytest.raises(cosim.ScenarioError, match="kind must be one of fig2, fig3_4a, fig4b, fig5a, fig5b"):
        run.plot("fig6")


def test_save_writes_the_run_folder_again(paper, tmp_path):
    _, run = paper
    out = run.save(tmp_path / "again", figures=False)
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "results.csv", "results_open_loop.csv",
                                                     "scenario.toml"]
    assert (out / "results.csv").read_bytes() == (paper[1].folder / "results.csv").read_bytes()
    with pytest.raises(cosim.ScenarioError, match="the folder is not empty"):
        run.save(out)


def test_scenario_as_toml_text_a_dict_a_path_or_a_run_scenario_is_the_same_run(tmp_path):
    text = '[plant]\nk = 1.1\n[controller]\nlaw = "equivalent"\n'
    (tmp_path / "s.toml").write_text(text)
    options = dict(backend="inprocess", stop=2.5, companion=False)
    runs = [cosim.run(text, **options), cosim.run({"plant": {"k": 1.1}, "controller": {"law": "equivalent"}},
                                                 **options),
            cosim.run(tmp_path / "s.toml", **options), cosim.run(str(tmp_path / "s.toml"), **options),
            cosim.run(set={"plant.k": 1.1, "controller.law": "equivalent"}, **options)]
    runs.append(cosim.run(runs[0].scenario, **options))
    for r in runs[1:]:
        assert np.array_equal(r.u, runs[0].u) and np.array_equal(r.y, runs[0].y)
    assert runs[0].scenario.plant.k == 1.1 and runs[0].metrics["controller"]["law"] == "equivalent"
    assert runs[0].metrics["scenario_source"] == "TOML text given to cosim.run"


def test_open_loop_and_backends_pass_through():
    run = cosim.run(open_loop=True, backend="inprocess", stop=3.0)
    assert run.open_loop and run.u_cmd is None and np.isnan(run.sigma).all()
    assert list(run.plot()) == ["fig2"]
    # False is "not given": an open-loop scenario file stays open loop
    again = cosim.run(ROOT / "scenarios" / "paper-open-loop.toml", backend="inprocess", stop=3.0, open_loop=False)
    assert again.open_loop and np.array_equal(again.y, run.y)
    from cosim.loop.backends import REGISTRY

    assert set(REGISTRY) >= {"fmpy", "inprocess"}  # every registered name is accepted: the schema checks it


@pytest.mark.parametrize("kwargs, args, expected", [
    (dict(set={"plant.k": -1}), ["--set", "plant.k=-1"], "plant.k must be finite and > 0, got -1"),
    (dict(set={"plant.spring": 2}), ["--set", "plant.spring=2"], "plant.spring: unknown key"),
    (dict(scenario="missing.toml"), ["missing.toml"], "scenario file missing.toml: cannot be read"),
    (dict(step=-1.0), ["--step", "-1"], None),
])
def test_errors_are_the_clis_one_line_messages(kwargs, args, expected, tmp_path):
    with pytest.raises(cosim.ScenarioError) as e:
        cosim.run(**kwargs, out=tmp_path / "o")
    r = cli("run", *args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert r.stderr.splitlines() == [f"cosim run: error: {p}" for p in e.value.problems]
    assert expected is None or expected in e.value.problems[0]
    assert not (tmp_path / "o").exists()


def test_bad_api_arguments_are_one_line_scenario_errors(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    cases = [
        (lambda: cosim.run(3), "run: expected a path, a TOML string or a dict, got int 3"),
        (lambda: cosim.run(set=["plant.k=2"]), "set must be a dict of {dotted key: value}"),
        (lambda: cosim.run(set={"plant..k": 2}), "set key must be a dotted key such as plant.m_c, got 'plant..k'"),
        (lambda: cosim.run("[plant\nk = 1\n"), "run: the TOML text is not valid TOML"),
        (lambda: cosim.run(backend="inprocess", out=tmp_path / "full"),
         f"--out {tmp_path / 'full'}: the folder is not empty (it holds x)"),
        (lambda: cosim.build_fmu(0), "masses must be an integer >= 1 and <= 40, got 0"),
        (lambda: cosim.build_fmu(3, light=True), "light=True needs out"),
        (lambda: cosim.validate(tmp_path / "none.fmu"), f"{tmp_path / 'none.fmu'}: no such file"),
        (lambda: cosim.sweep(ROOT / "scenarios" / "sweep-smoke.toml", workers=0), "workers must be an integer >= 1"),
    ]
    for call, message in cases:
        with pytest.raises(cosim.ScenarioError) as e:
            call()
        assert len(e.value.problems) == 1 and e.value.problems[0].startswith(message), (message, e.value.problems)


def test_bad_options_are_the_clis_messages_without_the_dashes(tmp_path):
    """The API's options and the commands' are checked by the same rules (cosim.api.arguments)."""
    smoke = ROOT / "scenarios" / "sweep-smoke.toml"
    none = tmp_path / "none.fmu"
    cases = [
        (lambda: cosim.build_fmu(0), ["build", "--masses", "0"]),
        (lambda: cosim.build_fmu(41), ["build", "--masses", "41"]),
        (lambda: cosim.sweep(smoke, workers=0), ["sweep", str(smoke), "--out", str(tmp_path / "s"), "--workers", "0"]),
        (lambda: cosim.validate(none, timeout=0.0), ["validate", str(none), "--timeout", "0"]),
        (lambda: cosim.validate(none, timeout=-1.5, jobs=0),
         ["validate", str(none), "--timeout", "-1.5", "--jobs", "0"]),
    ]
    for call, args in cases:
        with pytest.raises(cosim.ScenarioError) as e:
            call()
        r = cli(*args)
        assert r.returncode == 2, args
        assert r.stderr.splitlines() == [f"cosim {args[0]}: error: --{p}" for p in e.value.problems], args
    assert not (tmp_path / "s").exists()


# -- sweep -------------------------------------------------------------------------------------
SPEC = """
[sweep]
name = "api-tiny"
base = "{base}"
metrics = ["final_abs_error", "max_abs_error_after_transient", "u_total_variation_late", "steps", "loop_seconds"]

[set]
"simulation.backend" = "inprocess"
"simulation.stop" = 3.0

[[grid]]
key = "plant.m_c"
values = [0.09, 0.11]

[[grid]]
key = "controller.law"
values = ["boundary_layer", "equivalent"]

[monte_carlo]
samples = 2
seed = 3

[[monte_carlo.param]]
key = "noise.std"
dist = "loguniform"
low = 1e-7
high = 1e-5
"""
# columns that differ between two invocations of the same run: which worker, how long
UNTIMED = ("seconds", "worker", "loop_seconds")


def read_summary(folder):
    with open(folder / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_sweep_equals_the_cli_summary_csv_and_resumes(tmp_path):
    spec = tmp_path / "tiny.toml"
    text = SPEC.format(base=(ROOT / "scenarios" / "paper.toml").as_posix())
    spec.write_text(text)
    r = cli("sweep", str(spec), "--out", str(tmp_path / "cli"), "--workers", "2", "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = {row["run_id"]: row for row in read_summary(tmp_path / "cli")}
    frame = cosim.sweep(spec, out=tmp_path / "api", workers=2)
    assert list(frame["index"]) == list(range(8)) and len(rows) == 8
    header = list(next(iter(rows.values())))
    assert list(frame.columns) == header
    for record in frame.to_dict("records"):
        row = rows[record["run_id"]]
        for c in header:
            if c not in UNTIMED:
                # the cell the sweep's writer would write for the frame's value: floats bit for bit
                value = record[c]
                assert cell(None if isinstance(value, float) and np.isnan(value) else value) == row[c], c
    assert frame["status"].eq("ok").all() and frame["controller.law"].tolist()[:2] == ["boundary_layer"] * 2

    # resume: drop three rows of summary.csv; only those three run again, the rest are kept as they were
    path = tmp_path / "api" / "summary.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-3]))
    kept = {row["run_id"]: row for row in read_summary(tmp_path / "api")}
    again = cosim.sweep(spec, out=tmp_path / "api", workers=1)
    assert len(again) == 8 and again["run_id"].tolist() == frame["run_id"].tolist()
    for record in again.to_dict("records"):
        if record["run_id"] in kept:
            assert record["worker"] == kept[record["run_id"]]["worker"]
            assert cell(record["seconds"]) == kept[record["run_id"]]["seconds"]
    metrics = ["final_abs_error", "max_abs_error_after_transient", "u_total_variation_late", "steps"]
    assert again[metrics].equals(frame[metrics])

    # the same spec as TOML text or a dict, in a temporary folder: the same results
    import tomllib

    for given in (text, tomllib.loads(text)):
        other = cosim.sweep(given, workers=1)
        assert other[metrics].equals(frame[metrics]) and other["run_id"].tolist() == frame["run_id"].tolist()


# -- the FMU, the version ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return cosim.build_fmu(masses=3, out=tmp_path_factory.mktemp("fmu"))


def test_build_fmu_carries_the_version_and_validates(built):
    from xml.etree import ElementTree as ET

    assert built.is_absolute() and built.name == "CableFmu.fmu" and (built.parent / "CableFmu_ref.csv").is_file()
    with zipfile.ZipFile(built) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert root.get("version") == package_version() and package_version() in root.get("generationTool")
    report = cosim.validate(built)
    assert report.ok and report.problems == []
    doc = report.to_dict()
    assert doc["compliant"] is True and doc["summary"]["failed"] == 0 and doc["fmu"] == str(built)
    assert "is compliant" in str(report)


def test_validate_reports_problems_of_a_broken_fmu(built, tmp_path):
    # the FMU without its Linux binary: one static problem, the dynamic checks are skipped
    bad = tmp_path / "NoBinary.fmu"
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            if item.filename != "binaries/linux64/CableFmu.so":
                dst.writestr(item, src.read(item))
    report = cosim.validate(bad)
    assert not report.ok and len(report.problems) == 1
    assert report.problems[0].startswith("binary.exports: binaries/linux64/CableFmu.so: ")
    doc = report.to_dict()
    assert doc["compliant"] is False and [p["check"] for p in doc["problems"]] == ["binary.exports"]


def test_version_everywhere():
    r = cli("--version")
    assert r.returncode == 0 and r.stdout == f"cosim (cable-cosim) {package_version()}\n"
    assert cosim.__version__ == package_version()


def test_import_cosim_loads_neither_fmpy_nor_matplotlib():
    code = ("import sys, cosim; before = sorted(m for m in ('fmpy', 'matplotlib', 'cosim.api') if m in sys.modules); "
            "cosim.run; cosim.Run; after = sorted(m for m in ('fmpy', 'matplotlib') if m in sys.modules); "
            "print(before, after, 'run' in dir(cosim))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT)
    assert r.stdout.split("\n")[0] == "[] [] True", r.stderr


def test_cosim_sweep_stays_the_function_when_the_machinery_is_imported():
    """The sweep machinery is the subpackage ``cosim.study``: importing it does not rebind ``cosim.sweep``."""
    import cosim.study.store as store

    import cosim.api

    assert cosim.sweep is cosim.api.sweep and callable(cosim.sweep) and callable(store.columns)


def test_the_fmu_does_not_import_cosim():
    import ast

    from plant_fmu.build import _files

    for name, path in _files():
        tree = ast.parse(path.read_text())
        imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & {"cosim", "controller"}, (name, imported)
