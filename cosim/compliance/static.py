"""Static checks: the modelDescription and the binary, without running any FMU code.

Everything fmpy's ``validate_fmu`` checks (``xml.fmpy``), plus units, value references,
start values within bounds, the DefaultExperiment, and the platform binary's exports.
Each check returns a :class:`CheckResult` listing every problem it found.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

from .elf import ElfError, exported_symbols
from .model import ModelInfo, cut_quotes, quoted
from .report import CheckResult, Problem

MD = "modelDescription.xml"
# what a modelIdentifier may be: it names the binary, binaries/<platform>/<modelIdentifier>.so
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*", re.ASCII)

# FMI 2.0 co-simulation functions every FMU exports (FMI 2.0.4, sections 2.1 and 4.2)
CORE_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2DoStep", "fmi2GetStatus", "fmi2GetRealStatus",
    "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus",
)
# capability flag -> the functions it promises
FLAG_FUNCTIONS = {
    "canGetAndSetFMUstate": ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate"),
    "canSerializeFMUstate": ("fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"),
    "providesDirectionalDerivative": ("fmi2GetDirectionalDerivative",),
    "canInterpolateInputs": ("fmi2SetRealInputDerivatives",),
    "canRunAsynchronuously": ("fmi2CancelStep",),
}


def where(line) -> str:
    return f"{MD} line {line}" if line else MD


def required_functions(info: ModelInfo) -> list[tuple[str, str]]:
    """(function, why) for every fmi2 function the FMU must export."""
    out = [(f, "every FMI 2.0 co-simulation FMU") for f in CORE_FUNCTIONS]
    for flag, functions in FLAG_FUNCTIONS.items():
        if info.flags.get(flag):
            out += [(f, f"{flag}=\"true\"") for f in functions]
    if info.max_output_derivative_order > 0:
        out.append(("fmi2GetRealOutputDerivatives", f"maxOutputDerivativeOrder=\"{info.max_output_derivative_order}\""))
    return out


def check_fmpy(fmu_path: Path) -> CheckResult:
    """fmpy's ``validate_fmu``: the XML schema, names, ModelStructure, start values, units."""
    from fmpy.validation import validate_fmu

    r = CheckResult("xml.fmpy")
    for message in validate_fmu(str(fmu_path)):
        m = re.search(r"line (\d+)", message)
        r.problems.append(Problem(r.name, where(int(m.group(1)) if m else 0), cut_quotes(message.strip())))
    return r


def check_units(info: ModelInfo) -> CheckResult:
    """Every Real has a unit (its own or its declared type's), and the unit is defined."""
    r = CheckResult("xml.units")
    for v in info.variables:
        if v.type != "Real":
            continue
        unit = v.unit
        if unit is None and v.declared_type in info.simple_types:
            unit = info.simple_types[v.declared_type]["unit"]
        if not unit:
            r.problems.append(Problem(r.name, where(v.line), f'Real variable "{v.name}" has no unit '
                                      f"(neither a unit attribute nor a declaredType with one)"))
        elif unit not in info.units:
            r.problems.append(Problem(r.name, where(v.type_line or v.line), f'the unit "{unit}" of variable '
                                      f'"{v.name}" is not defined in UnitDefinitions'))
    for name, st in info.simple_types.items():
        if st["unit"] and st["unit"] not in info.units:
            r.problems.append(Problem(r.name, where(st["line"]), f'the unit "{st["unit"]}" of SimpleType '
                                      f'"{name}" is not defined in UnitDefinitions'))
    return r


def check_value_references(info: ModelInfo) -> CheckResult:
    """No two variables of one type share a value reference (aliases are not accepted either)."""
    r = CheckResult("xml.value-references")
    seen: dict[tuple[str, int], object] = {}
    for v in info.variables:
        if v.vr < 0:  # missing or malformed: the schema check (or ModelInfo.malformed) reports it
            continue
        key = ("Integer" if v.type == "Enumeration" else v.type, v.vr)
        first = seen.setdefault(key, v)
        if first is not v:
            r.problems.append(Problem(r.name, where(v.line), f'variable "{v.name}" has valueReference {v.vr}, '
                                      f'already used by {first.type} variable "{first.name}" (line {first.line}); '
                                      f"value references must be unique per type"))
    return r


def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def check_start_values(info: ModelInfo) -> CheckResult:
    """min <= max, and every start value lies in [min, max] (the declared type's when not given)."""
    r = CheckResult("xml.start-values")
    for v in info.variables:
        if v.type not in ("Real", "Integer", "Enumeration"):
            continue
        st = info.simple_types.get(v.declared_type, {})
        lo, hi = _number(v.min if v.min is not None else st.get("min")), \
            _number(v.max if v.max is not None else st.get("max"))
        line = where(v.type_line or v.line)
        if lo is not None and hi is not None and lo > hi:
            r.problems.append(Problem(r.name, line, f'variable "{v.name}": min = {lo:g} is greater than max = {hi:g}'))
        if v.start is None:
            continue
        start = _number(v.start)
        if start is None or math.isnan(start):
            r.problems.append(Problem(r.name, line, f'variable "{v.name}": start = {quoted(v.start)} is not a number'))
            continue
        if lo is not None and start < lo:
            r.problems.append(Problem(r.name, line, f'variable "{v.name}": start = {v.start} is below min = {lo:g}'))
        if hi is not None and start > hi:
            r.problems.append(Problem(r.name, line, f'variable "{v.name}": start = {v.start} is above max = {hi:g}'))
    return r


def check_default_experiment(info: ModelInfo) -> CheckResult:
    """startTime < stopTime, 0 < stepSize <= stopTime - startTime, tolerance > 0."""
    r = CheckResult("xml.default-experiment")
    de = info.default_experiment
    if de is None:
        r.skipped, r.note = True, "no DefaultExperiment"
        return r
    line = where(de["line"])
    start, stop, step, tol = (de.get(k) for k in ("startTime", "stopTime", "stepSize", "tolerance"))
    t0 = 0.0 if start is None else start
    for name, value in (("startTime", start), ("stopTime", stop), ("stepSize", step), ("tolerance", tol)):
        if value is not None and not math.isfinite(value):
            r.problems.append(Problem(r.name, line, f"DefaultExperiment {name} = {value!r} must be finite"))
    if r.problems:
        return r
    if stop is not None and not t0 < stop:
        r.problems.append(Problem(r.name, line, f"DefaultExperiment stopTime = {stop:g} must be greater than "
                                  f"startTime = {t0:g}"))
    if step is not None:
        if step <= 0:
            r.problems.append(Problem(r.name, line, f"DefaultExperiment stepSize = {step:g} must be > 0"))
        elif stop is not None and stop > t0 and step > stop - t0:
            r.problems.append(Problem(r.name, line, f"DefaultExperiment stepSize = {step:g} must be <= "
                                      f"stopTime - startTime = {stop - t0:g}"))
    if tol is not None and tol <= 0:
        r.problems.append(Problem(r.name, line, f"DefaultExperiment tolerance = {tol:g} must be > 0"))
    return r


def check_capabilities(info: ModelInfo) -> CheckResult:
    """The FMU is for co-simulation, FMI 2.0, its modelIdentifier is a plain identifier, and its
    capability flags are consistent."""
    r = CheckResult("xml.co-simulation")
    if info.fmi_version != "2.0":
        r.problems.append(Problem(r.name, where(1), f'fmiVersion = "{info.fmi_version}"; this suite checks FMI 2.0'))
    if info.model_identifier is None:
        r.problems.append(Problem(r.name, MD, "there is no <CoSimulation> element: not a co-simulation FMU"))
        return r
    if not plain_identifier(info.model_identifier):
        r.problems.append(Problem(r.name, where(info.cs_line), f"CoSimulation modelIdentifier = "
                                  f"{info.model_identifier!r} is not a plain identifier ({IDENTIFIER.pattern}); "
                                  f"it names the binary, so no binary is loaded"))
    if info.flags.get("canSerializeFMUstate") and not info.flags.get("canGetAndSetFMUstate"):
        r.problems.append(Problem(r.name, where(info.cs_line), 'canSerializeFMUstate="true" needs '
                                  'canGetAndSetFMUstate="true" (a serialised state is got and set)'))
    return r


def plain_identifier(model_identifier: str | None) -> bool:
    """A C identifier: no path separator, no ``..``, no NUL, not empty."""
    return model_identifier is not None and IDENTIFIER.fullmatch(model_identifier) is not None


def platform_binary(root: Path, info: ModelInfo) -> Path:
    from fmpy import platform, sharedLibraryExtension

    return root / "binaries" / platform / f"{info.model_identifier}{sharedLibraryExtension}"


def outside(root: Path, path: Path) -> Path | None:
    """``path`` with every symbolic link followed, if that leaves the folder ``root``; else ``None``."""
    real = Path(os.path.realpath(path))
    return None if real.is_relative_to(os.path.realpath(root)) else real


def binary_refusal(root: Path, info: ModelInfo) -> str | None:
    """Why the platform binary must not be opened (a modelIdentifier that is not a plain
    identifier, a path that resolves outside the extracted FMU ``root``), or ``None``."""
    if not plain_identifier(info.model_identifier):
        return "the modelIdentifier is not a plain identifier (xml.co-simulation)"
    path = platform_binary(root, info)
    real = outside(root, path)
    return None if real is None else f"{path.relative_to(root).as_posix()} resolves to {real}, outside the FMU"


def check_binary(root: Path, info: ModelInfo, exports=None) -> CheckResult:
    """The binary for this platform is there and exports every function the capability flags require.

    ``exports`` (a set of names) is what a child process found by loading the binary, for
    binaries whose ELF symbol table cannot be read.
    """
    r = CheckResult("binary.exports")
    if info.model_identifier is None:
        r.skipped, r.note = True, "no CoSimulation modelIdentifier"
        return r
    if not plain_identifier(info.model_identifier):
        r.skipped, r.note = True, f"{binary_refusal(root, info)}: no binary is opened"
        return r
    path = platform_binary(root, info)
    rel = path.relative_to(root).as_posix()
    real = outside(root, path)
    if real is not None:
        r.problems.append(Problem(r.name, rel, f"resolves to {real}, outside the FMU; not opened"))
        return r
    if not path.is_file():
        present = sorted(p.relative_to(root).as_posix() for p in (root / "binaries").rglob("*") if p.is_file()) \
            if (root / "binaries").is_dir() else []
        r.problems.append(Problem(r.name, rel, "the binary for this platform is missing "
                                  f"(binaries present: {', '.join(present) or 'none'})"))
        return r
    if exports is None:
        try:
            exports = exported_symbols(path)
        except ElfError as e:
            r.problems.append(Problem(r.name, rel, f"cannot read its exported symbols: {e}"))
            return r
    for function, why in required_functions(info):
        if function not in exports:
            r.problems.append(Problem(r.name, rel, f"does not export {function} (required by {why})"))
    return r


def static_checks(fmu_path: Path, root: Path, info: ModelInfo) -> list[CheckResult]:
    """All static checks on the FMU file ``fmu_path``, extracted into ``root``.

    An attribute that is not what FMI allows (:attr:`ModelInfo.malformed`) is a problem of the
    check it belongs to, before that check's own problems.
    """
    results = [check_fmpy(fmu_path), check_capabilities(info), check_units(info), check_value_references(info),
               check_start_values(info), check_default_experiment(info), check_binary(root, info)]
    by_name = {r.name: r for r in results}
    for check, line, message in reversed(info.malformed):
        r = by_name[check]
        r.problems.insert(0, Problem(check, where(line), message))
        r.skipped, r.note = False, ""
    return results
