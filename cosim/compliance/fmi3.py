"""``cosim validate`` of an FMI 3.0 co-simulation FMU: the checks of the FMI 2.0 suite that apply.

Static (here): fmpy's validator, the modelDescription against the FMI 3.0 schema (vendored in
``fmi3_schema/`` with its BSD-2 licence; needs lxml), units, unique value references, array
dimensions, the DefaultExperiment, the binary and its fmi3 exports. Dynamic (each in a child
process, as for FMI 2.0: :mod:`cosim.compliance.fmi3_checks`): the DefaultExperiment run, the
cross-check against ``_ref.csv``, call order, NaN inputs, non-positive steps, state get/set and
serialization, reset, two instances and variable steps, bit for bit where FMI 2.0's are. A check that
does not apply (no input, no state functions declared, no reference) is skipped and says why.
"""
from __future__ import annotations

import json
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from xml.etree import ElementTree as ET

from .report import CheckResult, Problem, Report

SCHEMA = Path(__file__).parent / "fmi3_schema" / "fmi3ModelDescription.xsd"
PLATFORM = "binaries/x86_64-linux"
REQUIRED = ("fmi3GetVersion", "fmi3InstantiateCoSimulation", "fmi3FreeInstance", "fmi3EnterInitializationMode",
            "fmi3ExitInitializationMode", "fmi3Terminate", "fmi3DoStep", "fmi3GetFloat64", "fmi3SetFloat64")
STATE_FUNCTIONS = ("fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState")
SERIALIZE_FUNCTIONS = ("fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState")
TYPES = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64", "Boolean",
         "String", "Binary", "Clock", "Enumeration")


def is_fmi3(xml: bytes) -> bool:
    try:
        return ET.fromstring(xml).get("fmiVersion", "").startswith("3.")
    except ET.ParseError:
        return False


def variables(root: ET.Element) -> list[dict]:
    """Each variable as plain data: name, type, vr, causality, variability, start, unit, dims (value references)."""
    out = []
    for v in root.find("ModelVariables") or []:
        out.append({"name": v.get("name"), "type": v.tag, "vr": int(v.get("valueReference", -1)),
                    "causality": v.get("causality", "local"), "variability": v.get("variability", ""),
                    "start": v.get("start"), "unit": v.get("unit"),
                    "dims": [d.get("valueReference") or d.get("start") for d in v.findall("Dimension")],
                    "fixed_dims": [d.get("start") is not None for d in v.findall("Dimension")]})
    return out


def sizes(vs: list[dict]) -> dict[str, int]:
    """Each variable's number of values (its dimensions' product: a dimension by value reference is that
    variable's start value)."""
    by_vr = {v["vr"]: v for v in vs}
    out = {}
    for v in vs:
        n = 1
        for d, fixed in zip(v["dims"], v["fixed_dims"]):
            ref = None if fixed else by_vr.get(int(d))
            n *= int(d) if fixed else int(ref["start"]) if ref and (ref["start"] or "").isdigit() else 0
        out[v["name"]] = n
    return out


def static_checks3(fmu: Path, root_dir: Path, xml: bytes) -> list[CheckResult]:
    root = ET.fromstring(xml)
    vs = variables(root)
    return [_fmpy(fmu), _schema(xml), _units(root, vs), _value_references(vs), _dimensions(vs),
            _default_experiment(root), _binary(root_dir, root)]


def _fmpy(fmu: Path) -> CheckResult:
    from fmpy.validation import validate_fmu

    return CheckResult("xml.fmpy", [Problem("xml.fmpy", "modelDescription.xml", " ".join(str(m).split()))
                                    for m in validate_fmu(str(fmu))])


def _schema(xml: bytes) -> CheckResult:
    try:
        from lxml import etree
    except ImportError:
        return CheckResult("xml.schema", skipped=True, note="lxml is not installed (pip install lxml)")
    schema = etree.XMLSchema(etree.parse(str(SCHEMA)))
    doc = etree.fromstring(xml)
    schema.validate(doc)
    return CheckResult("xml.schema", [Problem("xml.schema", f"modelDescription.xml:{e.line}", e.message)
                                      for e in schema.error_log])


def _units(root: ET.Element, vs: list[dict]) -> CheckResult:
    defined = {u.get("name") for u in root.iter("Unit")}
    problems = [Problem("xml.units", f"variable {v['name']}", "a Float64 variable without a unit")
                for v in vs if v["type"] == "Float64" and not v["unit"]]
    problems += [Problem("xml.units", f"variable {v['name']}", f"unit {v['unit']} is not in UnitDefinitions")
                 for v in vs if v["unit"] and v["unit"] not in defined]
    return CheckResult("xml.units", problems)


def _value_references(vs: list[dict]) -> CheckResult:
    seen, problems = {}, []
    for v in vs:
        if v["vr"] in seen:
            problems.append(Problem("xml.value-references", f"variable {v['name']}",
                                    f"valueReference {v['vr']} is also {seen[v['vr']]}'s"))
        seen.setdefault(v["vr"], v["name"])
    return CheckResult("xml.value-references", problems)


def _dimensions(vs: list[dict]) -> CheckResult:
    """Dimensions name a UInt64 structural parameter or constant; array start values have the array's size."""
    by_vr, problems = {v["vr"]: v for v in vs}, []
    for v in vs:
        for d, fixed in zip(v["dims"], v["fixed_dims"]):
            ref = None if fixed else by_vr.get(int(d))
            if not fixed and (ref is None or ref["type"] != "UInt64" or
                              (ref["causality"] != "structuralParameter" and ref["variability"] != "constant")):
                problems.append(Problem("xml.dimensions", f"variable {v['name']}", f"Dimension valueReference {d} is "
                                        f"not a UInt64 structural parameter or constant"))
    n = sizes(vs)
    for v in vs:
        if v["dims"] and v["start"] is not None and len(v["start"].split()) not in (1, n[v["name"]]):
            problems.append(Problem("xml.dimensions", f"variable {v['name']}", f"{len(v['start'].split())} start "
                                    f"values for an array of {n[v['name']]}"))
    return CheckResult("xml.dimensions", problems)


def _default_experiment(root: ET.Element) -> CheckResult:
    de = root.find("DefaultExperiment")
    if de is None:
        return CheckResult("xml.default-experiment", [Problem("xml.default-experiment", "modelDescription.xml",
                                                              "no DefaultExperiment")])
    try:
        t0, stop, h = (float(de.get(k, d)) for k, d in (("startTime", "0"), ("stopTime", "nan"), ("stepSize", "nan")))
    except ValueError as e:
        return CheckResult("xml.default-experiment", [Problem("xml.default-experiment", "DefaultExperiment", str(e))])
    ok = stop > t0 and h > 0
    return CheckResult("xml.default-experiment", [] if ok else [Problem(
        "xml.default-experiment", "DefaultExperiment", f"startTime {t0}, stopTime {stop}, stepSize {h}: expected "
        f"startTime < stopTime and stepSize > 0")])


def binary_of(root_dir: Path, root: ET.Element) -> Path:
    return root_dir / PLATFORM / f"{root.find('CoSimulation').get('modelIdentifier')}.so"


def _binary(root_dir: Path, root: ET.Element) -> CheckResult:
    from .elf import exported_symbols

    path, cs = binary_of(root_dir, root), root.find("CoSimulation")
    if not path.is_file():
        return CheckResult("binary.exports", skipped=True, note=f"no {PLATFORM} binary")
    need = REQUIRED + (STATE_FUNCTIONS if cs.get("canGetAndSetFMUState") == "true" else ()) + \
        (SERIALIZE_FUNCTIONS if cs.get("canSerializeFMUState") == "true" else ())
    try:
        exported = exported_symbols(path)
    except Exception as e:  # not an ELF file of this machine
        return CheckResult("binary.exports", [Problem("binary.exports", path.name, f"cannot read its symbols: {e}")])
    return CheckResult("binary.exports", [Problem("binary.exports", path.name, f"does not export {f}")
                                          for f in need if f not in exported])


def validate3(fmu: Path, xml: bytes, input_csv, reference_csv, timeout: float, jobs, max_steps: int,
              only) -> Report:
    """The FMI 3.0 suite on ``fmu`` (its modelDescription ``xml``), as :func:`cosim.compliance.validate`."""
    from .archive import ArchiveError, extract
    from .fmi3_checks import CHECKS3
    from .suite import UsageError, _cross_check_options, _run_child

    root = ET.fromstring(xml)
    cs = root.find("CoSimulation")
    if cs is None:
        raise UsageError(f"{fmu} has no <CoSimulation> element; cosim validate checks co-simulation FMUs")
    de = root.find("DefaultExperiment")
    experiment = {k: float(de.get(k)) for k in ("startTime", "stopTime", "stepSize")
                  if de is not None and de.get(k)}
    cross_check = _cross_check_options(fmu, SimpleNamespace(default_experiment=experiment), input_csv,
                                       reference_csv, max_steps)
    report = Report(str(fmu))
    with tempfile.TemporaryDirectory(prefix="cosim_validate_") as tmp:
        work, root_dir = Path(tmp), Path(tmp) / "fmu"
        try:
            report.results.append(CheckResult("fmu.archive", extract(fmu, root_dir)))
        except ArchiveError as e:
            report.results.append(CheckResult(e.problem.check, [e.problem]))
            return report
        report.results += static_checks3(fmu, root_dir, xml)
        names = [n for n in CHECKS3 if only is None or n in only]
        if not binary_of(root_dir, root).is_file():
            report.results += [CheckResult(n, skipped=True, note=f"no {PLATFORM} binary") for n in names]
            return report
        options = {"max_steps": max_steps, **cross_check}
        (work / "config.json").write_text(json.dumps({"fmi": 3, "root": str(root_dir), "options": options}))
        with ThreadPoolExecutor(max_workers=jobs or max(2, os.cpu_count() or 1)) as pool:
            dynamic = list(pool.map(lambda n: _run_child(n, work, timeout), names))
        problem = options.get("cross_check_problem")
        for r in dynamic:
            if r.name == "run.cross-check" and problem:
                r.skipped, r.note, r.problems = False, "", [Problem(r.name, problem[0], problem[1])]
        report.results += dynamic
    return report
