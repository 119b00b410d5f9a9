"""`cosim validate`: our FMU passes, broken copies fail with the right message, a third-party FMU passes."""
import json
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.compliance import validate
from cosim.compliance.dynamic import CHECKS

THIRD_PARTY = Path(__file__).parent / "third_party"
STATIC = ["fmu.archive", "xml.fmpy", "xml.co-simulation", "xml.units", "xml.value-references", "xml.start-values",
          "xml.default-experiment", "binary.exports"]
ALL_CHECKS = STATIC + list(CHECKS)


def _copy(src, dest: Path, xml=None, **files) -> Path:
    """A copy of the FMU ``src`` as ``dest``, with modelDescription.xml passed through ``xml`` and
    ``files`` (zip path with '/' written as '__', '.' as '_dot_') passed through their functions
    (``None`` deletes the file)."""
    edits = {k.replace("__", "/").replace("_dot_", "."): f for k, f in files.items()}
    if xml is not None:
        edits["modelDescription.xml"] = lambda b: xml(b.decode()).encode()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename in edits:
                if edits[item.filename] is None:
                    continue
                data = edits.pop(item.filename)(data)
            zout.writestr(item.filename, data)
    assert not [k for k, f in edits.items() if f is not None], f"no such files in {src}: {list(edits)}"
    return dest


def _sub(pattern, replacement, text, flags=re.S):
    """re.sub that must change ``text`` exactly once (so that a source change cannot make a test vacuous)."""
    out, n = re.subn(pattern, replacement, text, count=1, flags=flags)
    assert n == 1, f"{pattern!r} not found"
    return out


def _line_of(text: str, needle: str) -> int:
    return next(i + 1 for i, line in enumerate(text.splitlines()) if needle in line)


def _md(fmu) -> str:
    with zipfile.ZipFile(fmu) as z:
        return z.read("modelDescription.xml").decode()


def _failed(report) -> dict:
    return {r.name: r.problems for r in report.results if r.status == "failed"}


# -- our FMU -------------------------------------------------------------------------------
def test_our_fmu_passes_every_check(fmu3, tmp_path, capsys):
    out = tmp_path / "report.json"
    assert main(["validate", str(fmu3), "--report", str(out)]) == 0
    stdout = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["compliant"] is True and doc["problems"] == []
    statuses = {c["name"]: c["status"] for c in doc["checks"]}
    assert list(statuses) == ALL_CHECKS
    assert set(statuses.values()) == {"passed"}, statuses  # nothing skipped: cross-check files are beside it
    assert doc["summary"] == {"checks": 20, "passed": 20, "failed": 0, "skipped": 0, "problems": 0}
    assert stdout.splitlines()[-1].endswith("is compliant")
    assert "FAIL" not in stdout


def test_every_problem_is_printed_with_its_xml_line(fmu3, tmp_path, capsys):
    def break_xml(text):
        text = _sub(r'name="y2" valueReference="2"', 'name="y2" valueReference="1"', text)
        text = _sub(r'(name="u" [^>]*>\s*<Real start="0") unit="N"', r"\1", text)
        return _sub(r'<Real start="0.1" unit="kg"', '<Real start="0.1" min="0.5" unit="kg"', text)

    broken = _copy(fmu3, tmp_path / "Broken.fmu", xml=break_xml)
    text = _md(broken)
    report_file = tmp_path / "report.txt"
    assert main(["validate", str(broken), "--report", str(report_file)]) == 1
    stdout = capsys.readouterr().out
    assert report_file.read_text() == stdout
    y2, u = _line_of(text, 'name="y2"'), _line_of(text, 'name="u"')
    m_c = _line_of(text, 'min="0.5"')
    assert (f'modelDescription.xml line {y2}: variable "y2" has valueReference 1, already used by Real variable '
            f'"y1" (line {_line_of(text, chr(34) + "y1" + chr(34))}); value references must be unique per type') in stdout
    assert f'modelDescription.xml line {u}: Real variable "u" has no unit' in stdout
    assert f'modelDescription.xml line {m_c}: variable "m_c": start = 0.1 is below min = 0.5' in stdout
    failed = [line.split()[1] for line in stdout.splitlines() if line.startswith("FAIL")]
    assert failed == ["xml.units", "xml.value-references", "xml.start-values"]  # and nothing else
    assert "20 checks: 16 passed, 3 failed (3 problems), 1 skipped" in stdout.splitlines()[-1]  # no cross-check files


def test_start_value_above_max_and_bad_default_experiment(fmu3, tmp_path):
    def break_xml(text):
        text = _sub(r'<Real start="9.81" unit="m/s2"', '<Real start="9.81" max="5" unit="m/s2"', text)
        return _sub(r'stepSize="0.001"', 'stepSize="20"', text)

    report = validate(_copy(fmu3, tmp_path / "Bounds.fmu", xml=break_xml), only=[])
    failed = _failed(report)
    assert set(failed) == {"xml.start-values", "xml.default-experiment"}
    assert 'variable "g": start = 9.81 is above max = 5' in failed["xml.start-values"][0].message
    assert "stepSize = 20 must be <= stopTime - startTime = 10" in failed["xml.default-experiment"][0].message


def test_missing_binary_is_reported_and_dynamic_checks_are_skipped(fmu3, tmp_path):
    report = validate(_copy(fmu3, tmp_path / "NoBinary.fmu", binaries__linux64__CableFmu_dot_so=None))
    failed = _failed(report)
    assert list(failed) == ["binary.exports"]
    assert failed["binary.exports"][0].location == "binaries/linux64/CableFmu.so"
    assert "the binary for this platform is missing" in failed["binary.exports"][0].message
    assert {r.status for r in report.results if r.name in CHECKS} == {"skipped"}


def test_an_fmu_whose_do_step_raises_fails_the_run(fmu3, tmp_path):
    def patch(source: bytes) -> bytes:
        # the model's step raises (the first step is the model's: it computes the propagator)
        return _sub(r"(    def do_step\(self, current_time, step_size\):\n        \"\"\".*?\"\"\"\n)",
                    r'\1        raise RuntimeError("deliberate failure in do_step")\n', source.decode()).encode()

    broken = _copy(fmu3, tmp_path / "Raises.fmu", resources__cable_fmu_dot_py=patch)
    report = validate(broken, only=["run.default-experiment", "sequence.do-step-before-initialization"])
    failed = _failed(report)
    assert list(failed) == ["run.default-experiment"]
    (p,) = failed["run.default-experiment"]
    assert p.location.startswith("fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.001")
    assert re.match(r"returned fmi2(Error|Fatal), expected fmi2OK", p.message)
    assert "RuntimeError('deliberate failure in do_step')" in p.message  # what the FMU logged
    assert "\n" not in p.message


def test_an_fmu_that_accepts_nan_fails_the_nan_check(fmu3, tmp_path):
    def patch(source: bytes) -> bytes:
        # drop the input check, and the step's own guard against a non-finite state
        text = _sub(r"            if not math\.isfinite\(value\):\n                return rejected\(name, value, "
                    r"\"an input force must be finite\"\)\n", "", source.decode())
        return _sub(r"if not (step_into\(phi, s\.z\(cur\), s\.z\(1 - cur\), self\._desc\.rows, self\._desc\.width\)):",
                    r"if not [\1]:", text).encode()

    broken = _copy(fmu3, tmp_path / "AcceptsNan.fmu", resources__cable_fmu_dot_py=patch)
    report = validate(broken, only=["input.nan"])
    problems = _failed(report)["input.nan"]
    assert [p.location for p in problems] == [  # every Real input: u, d1, d2, d3
        f"fmi2SetReal(vr=[{vr}], value=[nan]) on instance 'nan-{name}'"
        for vr, name in [(0, "u"), (17, "d1"), (18, "d2"), (19, "d3")]]
    assert "the NaN input u was accepted" in problems[0].message
    assert "afterwards y1 = nan" in problems[0].message


def test_usage_errors_are_one_line_and_status_2(fmu3, tmp_path, capsys):
    not_zip = tmp_path / "notes.fmu"
    not_zip.write_text("not a zip")
    # FMI 3.0 FMUs are checked (tests/test_fmi3.py); an FMI 1.0 label is not
    fmi1 = _copy(fmu3, tmp_path / "Fmi1.fmu", xml=lambda t: _sub('fmiVersion="2.0"', 'fmiVersion="1.0"', t))
    for argv, says in ([str(tmp_path / "missing.fmu")], "no such file"), ([str(not_zip)], "not a zip archive"), \
            ([str(fmi1)], "is an FMI 1.0 FMU"), ([str(fmu3), "--input", str(tmp_path / "x.csv")], "no such file"), \
            ([str(fmu3), "--timeout", "0"], "--timeout must be finite and > 0 [s], got 0.0"):
        assert main(["validate", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err and "Traceback" not in err, err


# -- a third-party FMU, written in C against the FMI 2.0 standard ----------------------------
def _build_first_order(dest: Path, *defines: str) -> Path:
    """Compile tests/third_party/first_order.c with gcc and zip it with its modelDescription.xml."""
    from fmpy import platform

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None or platform != "linux64":
        pytest.skip("needs gcc on linux64")
    stage = dest / "stage"
    (stage / "binaries" / "linux64").mkdir(parents=True)
    run = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden",
                          *(f"-D{d}" for d in defines), "-o", str(stage / "binaries/linux64/FirstOrder.so"),
                          str(THIRD_PARTY / "first_order.c"), "-lm"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    fmu = dest / "FirstOrder.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(THIRD_PARTY / "modelDescription.xml", "modelDescription.xml")
        z.write(THIRD_PARTY / "first_order.c", "sources/first_order.c")
        z.write(stage / "binaries/linux64/FirstOrder.so", "binaries/linux64/FirstOrder.so")
    return fmu


INPUT_STEPS = ((0.0, 1.0), (1.0, -0.5), (3.0, 2.0))  # u held from each time on


def _write_cross_check(folder: Path, K=2.0, T=0.5, stop=5.0, h=0.01) -> None:
    """FirstOrder_in.csv, and the closed-form step response as FirstOrder_ref.csv (+ .opt)."""
    rows = ['"time","u"']
    for i, (t, u) in enumerate(INPUT_STEPS):
        if i:
            rows.append(f"{t!r},{INPUT_STEPS[i - 1][1]!r}")
        rows.append(f"{t!r},{u!r}")
    rows.append(f"{stop!r},{INPUT_STEPS[-1][1]!r}")
    (folder / "FirstOrder_in.csv").write_text("\n".join(rows) + "\n")
    t = np.arange(int(round(stop / h)) + 1) * h
    y, y_k = np.empty_like(t), 0.0
    edges = [a for a, _ in INPUT_STEPS] + [np.inf]
    for k, (t_k, u) in enumerate(INPUT_STEPS):
        seg = (t >= t_k - 1e-12) & (t < edges[k + 1] - 1e-12)
        y[seg] = K * u + (y_k - K * u) * np.exp(-(t[seg] - t_k) / T)
        y_k = K * u + (y_k - K * u) * np.exp(-(edges[k + 1] - t_k) / T) if k + 1 < len(INPUT_STEPS) else 0
    (folder / "FirstOrder_ref.csv").write_text('"time","y"\n' + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(t, y)) + "\n")
    (folder / "FirstOrder_ref.opt").write_text(f"StartTime, 0.0\nStopTime, {stop}\nStepSize, {h}\nRelTol, 1e-6\n")


@pytest.fixture(scope="module")
def first_order(tmp_path_factory):
    folder = tmp_path_factory.mktemp("first_order")
    fmu = _build_first_order(folder)
    _write_cross_check(folder)
    return fmu


def test_a_third_party_c_fmu_passes_every_check(first_order, capsys):
    assert main(["validate", str(first_order)]) == 0
    stdout = capsys.readouterr().out
    assert [line.split()[0] for line in stdout.splitlines()[1:-1]] == ["ok"] * 20, stdout
    assert stdout.splitlines()[-1].startswith("20 checks: 20 passed")


def test_a_wrong_reference_fails_the_cross_check(first_order, tmp_path):
    fmu = shutil.copy(first_order, tmp_path / "FirstOrder.fmu")
    _write_cross_check(tmp_path, K=3.0)  # fmpy's band is 10% of the range wide
    (p,) = _failed(validate(fmu, only=["run.cross-check"]))["run.cross-check"]
    assert p.location == "FirstOrder_ref.csv vs. the run driven by FirstOrder_in.csv (t = 0 .. 5 s, step 0.01 s)"
    assert "outside fmpy's validate_result band around the reference: y (" in p.message


def test_a_binary_without_promised_functions_fails(tmp_path):
    report = validate(_build_first_order(tmp_path, "OMIT_SERIALIZATION"), only=[])
    problems = _failed(report)["binary.exports"]
    assert [p.message for p in problems] == [
        f'does not export {f} (required by canSerializeFMUstate="true")'
        for f in ("fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate")]


def test_a_crashing_fmu_is_a_problem_not_a_crash(tmp_path):
    report = validate(_build_first_order(tmp_path, "DEFECT_SEGFAULT"),
                      only=["run.default-experiment", "sequence.do-step-before-initialization"])
    failed = _failed(report)
    assert list(failed) == ["run.default-experiment"]  # the refused early doStep never reaches the defect
    (p,) = failed["run.default-experiment"]
    assert p.message == "the FMU crashed the process (SIGSEGV)"
    assert p.location.startswith("during fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.01")


def test_a_hanging_fmu_is_a_problem(tmp_path):
    report = validate(_build_first_order(tmp_path, "DEFECT_HANG"), only=["run.default-experiment"], timeout=2)
    (p,) = _failed(report)["run.default-experiment"]
    assert p.message == "no answer after 2 s: the FMU hangs (the process was killed)"
    assert p.location.startswith("during fmi2DoStep(")
