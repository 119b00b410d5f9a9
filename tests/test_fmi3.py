"""The plant as an FMI 3.0 co-simulation FMU (issue 26): ``cosim build --fmi 3``, ``CableFmu3.fmu``.

Built once per session (about 10 s: the FMI 2.0 FMU it is made from, then the FMI 3.0 launcher).
It must be standard (fmpy's validator, the FMI 3.0 schema vendored in tests/data/fmi3 with its
BSD-2 licence), the FMI 2.0 FMU's plant bit for bit (fmpy, the C host with every Python hidden,
``cosim run --fmi 3``), refuse what the FMI 2.0 FMU refuses, and round-trip its state bit for bit.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from fmu_kit import launcher
from fmu_hosts import BARE_ENV, H, N_MASSES, STEPS, U, extract, statuses, trajectory
from hidden_python import _namespace_error, run_without_python

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the FMI 3.0 FMU is built on Linux with a C compiler")

HERE = Path(__file__).parent
SCHEMA = HERE.parent / "cosim" / "compliance" / "fmi3_schema" / "fmi3ModelDescription.xsd"
HOST3 = HERE / "c_host" / "host3.c"
HEADERS = HERE.parent / "fmu_kit" / "fmi3"


@pytest.fixture(scope="session")
def fmi3_fmu(tmp_path_factory) -> Path:
    """``cosim build --fmi 3 --out DIR``: the FMU, with its cross-check files beside it."""
    import contextlib
    import io

    from cosim.cli import main

    out, printed = tmp_path_factory.mktemp("fmi3"), io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["build", "--fmi", "3", "--masses", str(N_MASSES), "--out", str(out)]) == 0
    fmu = Path(printed.getvalue().splitlines()[-1])
    assert fmu == (out / "CableFmu3.fmu").resolve() and (out / "CableFmu3_ref.csv").is_file()
    return fmu


@pytest.fixture(scope="session")
def fmi3_dir(fmi3_fmu, tmp_path_factory) -> Path:
    return extract(fmi3_fmu, tmp_path_factory.mktemp("fmi3_x"))


@pytest.fixture(scope="session")
def md3(fmi3_fmu):
    from fmpy import read_model_description

    return read_model_description(str(fmi3_fmu))


@pytest.fixture(scope="session")
def host3(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("c_host3") / "host3"
    cmd = [*launcher.find_compiler(), "-O2", "-Wall", "-I", str(HEADERS), "-o", str(exe), str(HOST3), "-ldl", "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return exe


def _vr(md) -> dict:
    return {v.name: v.valueReference for v in md.modelVariables}


def _host_args(host3, fmi3_dir, md3, scenario, *extra) -> list[str]:
    vr = _vr(md3)
    return [str(host3), str(fmi3_dir), md3.coSimulation.modelIdentifier, md3.guid, str(vr["u"]), str(vr["y"]),
            str(N_MASSES), scenario, *extra]


def _slave(md, fmu_dir, fmi: int):
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    cls = FMU3Slave if fmi == 3 else FMU2Slave
    slave = cls(guid=md.guid, unzipDirectory=str(fmu_dir), modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="plant")
    slave.instantiate()
    if fmi == 3:
        slave.enterInitializationMode(startTime=0.0)
    else:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave


def _drive(slave, vr, fmi: int, steps: int, u, d) -> np.ndarray:
    """Rows ``y1..yN, v1..vN`` after each step with inputs ``u[i]``, ``d[i]`` (``None``: not set)."""
    rows = []
    for i in range(steps):
        if fmi == 3:
            slave.setFloat64([vr["u"]], [u[i]])
            if d is not None:
                slave.setFloat64([vr["d"]], list(d[i]))
            slave.doStep(currentCommunicationPoint=i * H, communicationStepSize=H)
            rows.append(slave.getFloat64([vr["y"], vr["v"]], nValues=2 * N_MASSES))
        else:
            slave.setReal([vr["u"]], [u[i]])
            if d is not None:
                slave.setReal([vr[f"d{k + 1}"] for k in range(N_MASSES)], list(d[i]))
            slave.doStep(currentCommunicationPoint=i * H, communicationStepSize=H)
            rows.append(slave.getReal([vr[f"y{k + 1}"] for k in range(N_MASSES)] +
                                      [vr[f"v{k + 1}"] for k in range(N_MASSES)]))
    slave.terminate()
    slave.freeInstance()
    return np.array(rows)


def test_fmpy_and_the_fmi3_schema_find_no_problem(fmi3_fmu):
    from fmpy.validation import validate_fmu
    from lxml import etree

    assert validate_fmu(str(fmi3_fmu)) == []
    schema = etree.XMLSchema(etree.parse(str(SCHEMA)))
    with zipfile.ZipFile(fmi3_fmu) as z:
        ok = schema.validate(etree.fromstring(z.read("modelDescription.xml")))
    assert ok, schema.error_log
    assert "BSD 2-Clause" in (SCHEMA.parent / "LICENSE.txt").read_text()


def test_variables_units_and_metadata_are_the_fmi2_fmus(fmi3_fmu, fmu3, md3):
    from fmpy import read_model_description

    md2 = read_model_description(str(fmu3))
    by_name = {v.name: v for v in md3.modelVariables}
    assert by_name["time"].causality == "independent"
    n = by_name["n"]
    with zipfile.ZipFile(fmi3_fmu) as z:
        xml = ET.fromstring(z.read("modelDescription.xml"))
    assert xml.find("ModelVariables/UInt64").attrib == {
        "name": "n", "valueReference": str(n.valueReference), "causality": "structuralParameter", "variability": "fixed",
        "start": str(N_MASSES), "min": str(N_MASSES), "max": str(N_MASSES), "description": n.description}
    for name in ("y", "v", "d", "y_start", "v_start"):
        assert by_name[name].shape == (N_MASSES,) and by_name[name].dimensions[0].valueReference == n.valueReference
    units2 = {re.sub(r"\d+", "", v.name): v.unit for v in md2.modelVariables}
    assert {name: by_name[name].unit for name in units2} == units2
    assert by_name["y_start"].start == " ".join(v.start for v in md2.modelVariables if v.name.endswith("_start")
                                                and v.name.startswith("y"))
    assert md3.coSimulation.needsExecutionTool is False
    assert (md3.version, md3.defaultExperiment.stepSize, md3.defaultExperiment.stopTime) == \
        (md2.version, md2.defaultExperiment.stepSize, md2.defaultExperiment.stopTime)
    with zipfile.ZipFile(fmi3_fmu) as z:
        names = z.namelist()
        record = z.read("resources/python_runtime.txt").decode()
        icon = z.read("terminalsAndIcons/icon.png")
    with zipfile.ZipFile(fmu3) as z:
        assert icon == z.read("model.png")
    assert "documentation/index.html" in names and f"guid={md3.guid}" in record
    assert not [name for name in names if name.startswith("binaries/") and not name.startswith("binaries/x86_64-linux/")]
    assert fmi3_fmu.stat().st_size < 10_000_000


def test_same_positions_as_the_fmi2_fmu_bit_for_bit(fmu3, fmi3_fmu, md3, tmp_path):
    from fmpy import read_model_description

    md2 = read_model_description(str(fmu3))
    dir2, dir3 = extract(fmu3, tmp_path / "f2"), extract(fmi3_fmu, tmp_path / "f3")
    steps = 1500
    u = 0.114 + np.sin(np.arange(steps) * 0.01)
    d = np.outer(np.cos(np.arange(steps) * 0.003), [0.0, 0.01, -0.02])
    rows2 = _drive(_slave(md2, dir2, 2), _vr(md2), 2, steps, u, d)
    rows3 = _drive(_slave(md3, dir3, 3), _vr(md3), 3, steps, u, d)
    assert rows3.shape == (steps, 2 * N_MASSES)
    assert np.array_equal(rows2, rows3)
    assert np.ptp(rows3[:, 0]) > 1e-3


def test_c_host_without_python_is_fmpys_trajectory_bit_for_bit(host3, fmi3_dir, md3):
    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    run, sanity = run_without_python(_host_args(host3, fmi3_dir, md3, "run", str(STEPS)))
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    rows = trajectory(run.stdout)
    reference = _drive(_slave(md3, fmi3_dir, 3), _vr(md3), 3, STEPS, np.full(STEPS, U), None)[:, :N_MASSES]
    assert rows.shape == (STEPS, 1 + N_MASSES)
    assert np.array_equal(rows[:, 1:], reference)
    assert statuses(run.stdout)["Terminate"] == 0


FMUSIM_SOURCES = HERE / "third_party" / "fmusim"  # Reference-FMUs' fmusim before its removal (BSD-2, README.md there)
# what fmusim's sources include beyond libc, and the Debian package that has it (.ci/run installs them)
FMUSIM_HEADERS = {"libxml2/libxml/parser.h": "libxml2-dev", "zlib.h": "zlib1g-dev", "minizip/unzip.h": "libminizip-dev"}
FMUSIM_LIBS = ("-lxml2", "-lz", "-lminizip", "-ldl", "-lm")
# SUNDIALS' CVODE (Model Exchange only) where its headers are here, else our stub of its four functions
CVODE_LIBS = ("-lsundials_cvode", "-lsundials_nvecserial", "-lsundials_sunlinsoldense", "-lsundials_sunmatrixdense")


@pytest.fixture(scope="session")
def fmusim(tmp_path_factory) -> str:
    """fmusim: $FMUSIM if set, else compiled from tests/third_party/fmusim (about 10 s); skipped, naming the
    Debian packages, where a library it needs has no headers here."""
    if os.environ.get("FMUSIM"):
        return os.environ["FMUSIM"]
    missing = sorted({pkg for header, pkg in FMUSIM_HEADERS.items() if not (Path("/usr/include") / header).is_file()})
    if missing:
        pytest.skip(f"fmusim is compiled from tests/third_party/fmusim with Debian's {', '.join(missing)}, not "
                    f"installed here (apt-get install {' '.join(missing)}; .ci/run does)")
    src = FMUSIM_SOURCES
    sources = sorted(str(p.relative_to(src)) for p in [*src.glob("fmusim/*.c"), *src.glob("src/*.c")])
    cvode = Path("/usr/include/cvode/cvode.h").is_file()
    if not cvode:
        sources = [f for f in sources if f != "fmusim/FMICVode.c"] + ["absent/FMICVodeAbsent.c"]
    exe = tmp_path_factory.mktemp("fmusim") / "fmusim"
    cmd = [*launcher.find_compiler(), "-O1", "-w", "-DSUN_COMM_NULL=NULL", "-I", "include", "-I", "fmusim",
           "-I", "/usr/include/minizip", "-I", "/usr/include/libxml2", "-o", str(exe), *sources, *FMUSIM_LIBS,
           *(CVODE_LIBS if cvode else ())]
    run = subprocess.run(cmd, cwd=src, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    return str(exe)


@pytest.mark.parametrize("fmi", [2, 3])
def test_fmusim_without_python_gives_fmpys_trajectory(fmusim, fmi, fmu3, fmi3_fmu, tmp_path):
    """fmusim, a C host, with every Python hidden: CableFmu.fmu and CableFmu3.fmu step as in fmpy, to 1e-13
    (fmusim's CSV prints 16 significant digits)."""
    from fmpy import read_model_description

    reason = _namespace_error()
    if reason:
        pytest.skip(reason)
    fmu = fmi3_fmu if fmi == 3 else fmu3
    md = read_model_description(str(fmu))
    out = tmp_path / "fmusim.csv"
    run, sanity = run_without_python([fmusim, "--interface-type", "cs", "--stop-time", str(STEPS * H),
                                      "--output-interval", str(H), "--start-value", "u", str(U), "--output-file",
                                      str(out), str(fmu)])
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert all(rc != "0" for _, rc in sanity), sanity
    lines = out.read_text().splitlines()
    # the outputs: y1..y3, or the array y, its elements in one field
    assert lines[0].replace('"', "").split(",") == ["time", *(["y"] if fmi == 3 else ["y1", "y2", "y3"])], lines[0]
    rows = np.array([[float(x) for x in line.replace('"', "").replace(",", " ").split()] for line in lines[1:]])
    reference = _drive(_slave(md, extract(fmu, tmp_path / "x"), fmi), _vr(md), fmi, STEPS, np.full(STEPS, U),
                       None)[:, :N_MASSES]
    assert rows.shape == (STEPS + 1, 1 + N_MASSES)
    assert np.max(np.abs(rows[1:, 1:] - reference)) <= 1e-13
    assert np.ptp(rows[:, 1]) > 1e-4  # it moved


def test_refuses_what_the_fmi2_fmu_refuses_with_fmi3_statuses(host3, fmi3_dir, md3):
    run = subprocess.run(_host_args(host3, fmi3_dir, md3, "errors"), env=BARE_ENV, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    got = statuses(run.stdout)
    refused = ("DoStepBeforeInit", "SetSizeOutsideConfiguration", "SetOtherSize", "InitInConfiguration",
               "ExitInitBeforeEnter", "EnterEventMode", "SetNaN", "SetNullValues", "GetNullRefs", "GetWrongCount",
               "DoStepNullOutput", "DoStepWrongTime", "DoStepNegative", "NullInstance", "DoStepAfterTerminate")
    accepted = ("EnterConfigurationMode", "SetSameSize", "ExitConfigurationMode", "EnterInit", "ExitInit", "GoodStep",
                "Terminate")
    assert {k: got[k] for k in refused} == {k: 3 for k in refused}  # fmi3Error
    assert {k: got[k] for k in accepted} == {k: 0 for k in accepted}
    messages = [line for line in run.stdout.splitlines() if line.startswith("LOG 3")]
    assert len(messages) == len(refused) - 1  # every refusal says why (a NULL instance has no logger)
    assert not [m for m in messages if "fmi2" in m]  # FMI 3.0 names only
    assert any("u = nan" in m for m in messages) and any("outside its range [3, 3]" in m for m in messages)


def test_state_round_trip_is_bit_for_bit(host3, fmi3_dir, md3):
    run = subprocess.run(_host_args(host3, fmi3_dir, md3, "states"), env=BARE_ENV, capture_output=True, text=True,
                         timeout=120)
    got = statuses(run.stdout)
    assert got["same"] == 1, run.stdout[-2000:]
    assert got["freed_is_null"] == 1
    assert all(got[k] == 0 for k in ("GetFMUState", "SerializedFMUStateSize", "SerializeFMUState",
                                     "DeserializeFMUState", "SetFMUState", "FreeFMUState"))


@pytest.fixture
def both_cached(fmu3, fmi3_fmu, tmp_path, monkeypatch) -> Path:
    """A fresh FMU cache holding the FMI 2.0 and 3.0 plant FMUs `cosim run` would build (the session's)."""
    from plant_fmu.build import source_digest
    from plant_fmu.fmi3_build import source_digest as source_digest3

    cache = tmp_path / "cache"
    cache.mkdir()
    shutil.copy(fmu3, cache / f"CableFmu-n3-{source_digest(3)}.fmu")
    shutil.copy(fmi3_fmu, cache / f"CableFmu3-n3-{source_digest3(3)}.fmu")
    monkeypatch.setenv("CABLE_COSIM_CACHE", str(cache))
    return cache


def test_cosim_run_fmi3_is_the_fmi2_run_bit_for_bit(both_cached, tmp_path, capsys):
    from cosim.cli import main
    from plant_fmu.build import source_digest
    from plant_fmu.fmi3_build import source_digest as source_digest3

    cache = both_cached
    for fmi in (2, 3):
        assert main(["run", "--fmi", str(fmi), "--no-figures", "--out", str(tmp_path / f"run{fmi}")]) == 0
    for name in ("results.csv", "results_open_loop.csv"):
        assert (tmp_path / "run2" / name).read_bytes() == (tmp_path / "run3" / name).read_bytes()
    assert '"fmi_version": "3.0"' in (tmp_path / "run3" / "metrics.json").read_text()
    assert sorted(p.name for p in cache.iterdir()) == sorted([f"CableFmu-n3-{source_digest(3)}.fmu",
                                                              f"CableFmu3-n3-{source_digest3(3)}.fmu"])
    capsys.readouterr()
    assert main(["run", "--fmi", "3", "--backend", "inprocess", "--out", str(tmp_path / "bad")]) == 2
    assert "fmpy backend only" in capsys.readouterr().err
    assert main(["build", "--fmi", "3", "--light", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_api_run_fmi_version_3_is_the_fmi2_run_bit_for_bit(both_cached):
    import cosim
    from cosim.errors import ScenarioError

    runs = {fmi: cosim.run(stop=3.0, fmi_version=fmi) for fmi in (2, 3)}
    for name in ("t", "y", "v", "u", "u_cmd", "sigma", "e"):
        assert np.array_equal(getattr(runs[2], name), getattr(runs[3], name), equal_nan=True), name
    assert runs[3].metrics["fmi_version"] == "3.0" and "fmi_version" not in runs[2].metrics
    assert runs[2].y.shape == (3001, N_MASSES) and np.ptp(runs[2].y[:, -1]) > 1e-3
    for bad in (4, True, 3.0, "3"):
        with pytest.raises(ScenarioError) as refused:
            cosim.run(fmi_version=bad)
        assert str(refused.value) == f"fmi_version must be 2 or 3 (the plant FMU's FMI version), got {bad!r}"
    with pytest.raises(ScenarioError, match="fmpy backend only"):
        cosim.run(fmi_version=3, backend="inprocess")


def test_cosim_validate_checks_fmi3_fmus(fmi3_fmu):
    import cosim

    report = cosim.validate(fmi3_fmu)
    checks = report.to_dict()["checks"]
    assert report.ok, report.problems
    assert {c["status"] for c in checks} == {"passed"} and len(checks) == 21
    names = {c["name"] for c in checks}
    assert {"xml.schema", "xml.units", "xml.dimensions", "run.cross-check", "sequence.do-step-before-initialization",
            "input.nan", "state.get-set", "state.serialize"} <= names
    assert "largest deviation from the reference" in next(c["note"] for c in checks if c["name"] == "run.cross-check")


def test_cosim_validate_finds_what_is_wrong_with_a_broken_fmi3_fmu(fmi3_fmu, tmp_path):
    from cosim.compliance import validate

    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(fmi3_fmu) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode().replace('initial="calculated" unit="m">', 'initial="calculated">', 1)
                data = re.sub(r'(name="v" .*?<Dimension valueReference=")1"', r'\g<1>5"', text, flags=re.S).encode()
            zout.writestr(item, data)
    report = validate(broken, only=())  # the static checks
    failed = {r.name: [p.location for p in r.problems] for r in report.results if r.problems}
    # fmpy's validator sees the dimension too
    assert failed == {"xml.fmpy": ["modelDescription.xml"], "xml.units": ["variable y"],
                      "xml.dimensions": ["variable v"]}, failed
    assert not report.compliant
