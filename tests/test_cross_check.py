"""The FMI cross-check files and what an FMI user finds inside the FMU (docs, icon, version, GUID).

The build is laid out as the fmi-cross-check repository expects and checked with fmpy's
own ``validate_vendor_repo``, with an fmpy import result beside it.
"""
import re
import struct
import subprocess
import sys
import zipfile
from importlib.metadata import version
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from plant_fmu.build import MODEL_NAME, build_fmu
from plant_fmu.cross_check import (CROSS_CHECK_STEP, CROSS_CHECK_STOP, REF_OUTPUTS, cross_check_input,
                                   reference_trajectory, write_cross_check)

UUID = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")
STEPS = int(round(CROSS_CHECK_STOP / CROSS_CHECK_STEP))


def _vendor_repo(root, n_masses):
    """Build into ``fmus/2.0/cs/linux64/cable-cosim/<version>/CableFmu/`` under ``root``; the model folder."""
    folder = root / "fmus" / "2.0" / "cs" / "linux64" / "cable-cosim" / version("cable-cosim") / MODEL_NAME
    build_fmu(folder, n_masses)
    return folder


@pytest.fixture(scope="module", params=[3, 40])
def built(request, tmp_path_factory):
    """(N, repository root, model folder): one build per N for the whole module."""
    root = tmp_path_factory.mktemp(f"xc{request.param}")
    return request.param, root, _vendor_repo(root, request.param)


def _csv(path):
    from fmpy.util import read_csv

    return read_csv(str(path))


def _md(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.fixture(scope="module")
def fmpy_run(built):
    """fmpy's run of the FMU driven by ``_in.csv``, as ``_ref.opt`` asks: the ``_ref.csv`` columns."""
    from fmpy import simulate_fmu

    _, _, folder = built
    names = list(_csv(folder / f"{MODEL_NAME}_ref.csv").dtype.names[1:])
    return simulate_fmu(str(folder / f"{MODEL_NAME}.fmu"), stop_time=CROSS_CHECK_STOP, step_size=CROSS_CHECK_STEP,
                        output_interval=CROSS_CHECK_STEP, input=_csv(folder / f"{MODEL_NAME}_in.csv"), output=names)


def test_the_vendor_repository_validates_with_zero_problems(built, fmpy_run):
    import fmpy
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    _, root, folder = built
    # an fmpy import result beside it, so the validator also checks the run against _ref.csv
    res = fmpy_run
    out = root / "results" / "2.0" / "cs" / "linux64" / "FMPy" / fmpy.__version__ / "cable-cosim" / \
        version("cable-cosim") / MODEL_NAME
    out.mkdir(parents=True)
    names = res.dtype.names
    rows = "".join(",".join(f"{v:.7g}" for v in row) + "\n" for row in res.tolist())
    (out / f"{MODEL_NAME}_out.csv").write_text(",".join(f'"{c}"' for c in names) + "\n" + rows)
    (out / "passed").touch()
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [f"{MODEL_NAME}.fmu", f"{MODEL_NAME}_in.csv", f"{MODEL_NAME}_ref.csv", f"{MODEL_NAME}_ref.opt", "ReadMe.txt"])
    assert validate_repo(str(root)) == (1, 1, [])


def test_in_csv_holds_every_input_of_the_fmu(built):
    n, _, folder = built
    inputs = [v.get("name") for v in _md(folder / f"{MODEL_NAME}.fmu").find("ModelVariables")
              if v.get("causality") == "input"]
    table = _csv(folder / f"{MODEL_NAME}_in.csv")
    assert list(table.dtype.names) == ["time", "u", *[f"d{i}" for i in range(1, n + 1)]]
    assert sorted(table.dtype.names[1:]) == sorted(inputs)
    assert np.ptp(table[f"d{n}"]) > 0  # the disturbance input is exercised too


def test_input_changes_fall_strictly_between_communication_points(built):
    n, _, folder = built
    table = _csv(folder / f"{MODEL_NAME}_in.csv")
    times = table["time"]
    values = np.column_stack([table[c] for c in table.dtype.names[1:]])
    assert np.all(np.diff(times) > 0)  # no jump rows: fmpy would step to them as input events
    for a in np.flatnonzero(np.any(np.diff(values, axis=0) != 0, axis=1)):
        k = np.floor(times[a] / CROSS_CHECK_STEP)
        inside = [(t / CROSS_CHECK_STEP - k) for t in (times[a], times[a + 1])]
        assert 0.1 < inside[0] < inside[1] < 0.9, (times[a], times[a + 1])
    # what an importer reads at each communication point, with time counted n*h or accumulated
    # (the Compliance Checker), by linear interpolation or holding the last row: the ZOH input
    u, d = cross_check_input(n, np.arange(STEPS + 1) * CROSS_CHECK_STEP)
    expected = np.column_stack([u, d])
    accumulated = np.cumsum(np.r_[0.0, np.full(STEPS, CROSS_CHECK_STEP)])
    for t in (np.arange(STEPS + 1) * CROSS_CHECK_STEP, accumulated):
        linear = np.column_stack([np.interp(t, times, values[:, j]) for j in range(values.shape[1])])
        held = values[np.searchsorted(times, t, side="right") - 1]
        assert np.array_equal(linear, expected) and np.array_equal(held, expected)


def test_fmpy_driven_by_in_csv_gives_the_exact_reference(built, fmpy_run):
    n, _, folder = built
    ref = _csv(folder / f"{MODEL_NAME}_ref.csv")
    names, res = list(ref.dtype.names[1:]), fmpy_run
    # fmpy stepped on the communication grid only: no input event between the points
    grid = np.arange(STEPS + 1) * CROSS_CHECK_STEP
    assert len(res) == STEPS + 1 and np.allclose(res["time"], grid, rtol=0, atol=1e-12)
    assert np.allclose(ref["time"], grid, rtol=0, atol=1e-12)
    t, _, _, y = reference_trajectory(n)
    for name in names:
        exact = y[:, int(name[1:]) - 1]
        # to rounding (a switch applied half a step off moves y by ~1e-3 m)
        assert np.max(np.abs(res[name] - exact)) <= 1e-10 * np.max(np.abs(exact)), name
        # the file holds 7 significant digits of it
        assert np.all(np.abs(ref[name] - exact) <= 5e-7 * np.abs(exact) + 1e-300), name


@pytest.mark.parametrize("n", [1, 3, 9, 10, 40])
def test_ref_csv_keeps_every_point_in_under_1_mb_and_10_columns(tmp_path, n):
    write_cross_check(tmp_path, n, MODEL_NAME)
    path = tmp_path / f"{MODEL_NAME}_ref.csv"
    ref = _csv(path)
    names = ref.dtype.names
    assert path.stat().st_size < 1e6
    assert len(names) <= 10 and names[0] == "time"
    assert names[1] == "y1" and names[-1] == f"y{n}" and len(set(names)) == len(names)
    assert all(re.fullmatch(r"y\d+", c) and 1 <= int(c[1:]) <= n for c in names[1:])
    assert len(names) - 1 == min(n, REF_OUTPUTS)
    assert np.allclose(ref["time"], np.arange(STEPS + 1) * CROSS_CHECK_STEP, rtol=0, atol=1e-12)


def test_cosim_validate_passes_the_cross_check(built):
    from cosim.compliance.suite import validate

    _, _, folder = built
    report = validate(folder / f"{MODEL_NAME}.fmu", only=["run.cross-check"])
    (check,) = [r for r in report.results if r.name == "run.cross-check"]
    assert not check.skipped and check.problems == []


def test_fmpy_validate_prints_no_problems_found(built):
    _, _, folder = built
    r = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(folder / f"{MODEL_NAME}.fmu")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout, r.stdout + r.stderr


def test_the_guid_comes_from_the_content_and_every_copy_agrees(built, tmp_path):
    n, _, folder = built
    fmu = folder / f"{MODEL_NAME}.fmu"
    guid = _md(fmu).get("guid")
    again = build_fmu(tmp_path / "again", n, cross_check=False)
    assert _md(again).get("guid") == guid
    other = build_fmu(tmp_path / "other", n + 1, cross_check=False)
    assert _md(other).get("guid") != guid
    # every text file that names a GUID names this one (the launcher's record among them)
    with zipfile.ZipFile(fmu) as z:
        record = z.read("resources/python_runtime.txt").decode()
        assert f"guid={guid}" in record.splitlines()
        for name in z.namelist():
            if name.endswith((".txt", ".json", ".xml", ".html", ".cfg")):
                assert set(UUID.findall(z.read(name))) <= {guid.encode()}, name


def test_version_and_generation_tool_name_the_project_and_pythonfmu(built):
    _, _, folder = built
    root = _md(folder / f"{MODEL_NAME}.fmu")
    assert root.get("version") == version("cable-cosim")
    assert root.get("generationTool") == f"cable-cosim {version('cable-cosim')} (pythonfmu {version('pythonfmu')})"


def test_the_fmu_documents_every_variable_and_carries_an_icon(built):
    n, _, folder = built
    fmu = folder / f"{MODEL_NAME}.fmu"
    root = _md(fmu)
    with zipfile.ZipFile(fmu) as z:
        page = z.read("documentation/index.html").decode()
        png = z.read("model.png")
    for sv in root.find("ModelVariables"):
        cells = [sv.get("name"), sv.get("causality", "local"), sv[0].get("unit"), sv[0].get("start")]
        row = next(r for r in page.split("<tr>") if r.startswith(f"<td>{sv.get('name')}</td>"))
        assert all(f"<td>{c}</td>" in row for c in cells if c is not None), row
    for words in ("m_c y_i''", "zero-order-hold", "Running without Python", "Host requirements", "glibc"):
        assert words in page
    # a valid PNG: signature, then the IHDR chunk with a square image, under 50 kB
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR" and len(png) < 50_000
    width, height = struct.unpack(">II", png[16:24])
    assert width == height >= 64
