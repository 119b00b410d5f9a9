"""The facts of a modelDescription.xml that the checks need, with source lines, as plain data.

Read with lxml (what fmpy uses), so every element keeps its line; the result is a
JSON-serialisable :class:`ModelInfo` that the child processes receive as it is.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
CS_FLAGS = ("needsExecutionTool", "canHandleVariableCommunicationStepSize", "canInterpolateInputs",
            "canRunAsynchronuously", "canBeInstantiatedOnlyOncePerProcess", "canNotUseMemoryManagementFunctions",
            "canGetAndSetFMUstate", "canSerializeFMUstate", "providesDirectionalDerivative")


class ModelError(ValueError):
    """The modelDescription cannot be read at all."""


@dataclass
class Variable:
    name: str
    vr: int
    type: str
    causality: str
    variability: str
    initial: str | None
    line: int
    start: str | None = None
    min: str | None = None
    max: str | None = None
    unit: str | None = None
    declared_type: str | None = None
    type_line: int = 0  # line of the <Real .../> element (where start, min and max are written)


@dataclass
class ModelInfo:
    fmi_version: str
    guid: str
    model_name: str
    model_identifier: str | None  # of the CoSimulation element; None if the FMU has none
    flags: dict = field(default_factory=dict)
    max_output_derivative_order: int = 0
    cs_line: int = 0
    default_experiment: dict | None = None  # startTime, stopTime, stepSize, tolerance (floats or None), line
    variables: list[Variable] = field(default_factory=list)
    units: dict = field(default_factory=dict)  # name -> line
    simple_types: dict = field(default_factory=dict)  # name -> {type, unit, min, max, line}
    malformed: list = field(default_factory=list)  # [check, line, message]: attributes that are not what FMI allows

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelInfo":
        d = dict(d)
        d["variables"] = [Variable(**v) for v in d["variables"]]
        return cls(**d)

    def of(self, causality: str, type_: str = "Real") -> list[Variable]:
        return [v for v in self.variables if v.causality == causality and v.type == type_]


def _bool(text: str | None) -> bool:
    return text in ("true", "1")


# how much of an attribute's value a problem quotes
QUOTE = 60


def quoted(text: str) -> str:
    """``text`` in double quotes, cut to :data:`QUOTE` characters (a value may be megabytes long)."""
    return f'"{text}"' if len(text) <= QUOTE else f'"{text[:QUOTE]}..." ({len(text):,} characters)'


def cut_quotes(message: str) -> str:
    """``message`` with every single-quoted value longer than :data:`QUOTE` cut (fmpy's schema
    messages quote an attribute's value whole)."""
    import re

    return re.sub(r"'([^']{%d,})'" % (QUOTE + 1), lambda m: quoted(m.group(1)).replace('"', "'", 2), message)


def _float(info: "ModelInfo", element, name: str, check: str):
    """The attribute ``name`` of ``element`` as an xs:double; ``None`` if absent or not one (a problem of ``check``)."""
    text = element.get(name)
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        info.malformed.append([check, element.sourceline, f"{element.tag} {name} = {quoted(text)} is not a number "
                                                          f"(xs:double)"])
        return None


def _unsigned(info: "ModelInfo", element, name: str, check: str, default: int = 0) -> int:
    """The attribute ``name`` of ``element`` as an xs:unsignedInt; ``default`` if absent or not one (a problem)."""
    text = element.get(name)
    if text is None:
        return default
    try:
        value = int(text.strip(), 10)
    except ValueError:  # not digits, or more than 4300 of them
        value = -1
    if not 0 <= value < 2**32:
        info.malformed.append([check, element.sourceline, f"{element.tag} {name} = {quoted(text)} is not an "
                                                          f"unsigned 32-bit integer (xs:unsignedInt)"])
        return default
    return value


def read_model_info(xml: bytes) -> ModelInfo:
    """Parse ``modelDescription.xml`` (bytes); raise :class:`ModelError` if it is not readable XML."""
    from lxml import etree

    try:
        root = etree.fromstring(xml)
    except (etree.XMLSyntaxError, ValueError) as e:
        raise ModelError(f"modelDescription.xml is not well-formed XML: {e}") from None
    if root.tag != "fmiModelDescription":
        raise ModelError(f"modelDescription.xml: the root element is <{str(root.tag)[:QUOTE]}>, "
                         f"not <fmiModelDescription>")
    cs = root.find("CoSimulation")
    info = ModelInfo(fmi_version=root.get("fmiVersion", ""), guid=root.get("guid", ""),
                     model_name=root.get("modelName", ""),
                     model_identifier=cs.get("modelIdentifier") if cs is not None else None)
    if cs is not None:
        info.flags = {f: _bool(cs.get(f)) for f in CS_FLAGS}
        info.max_output_derivative_order = _unsigned(info, cs, "maxOutputDerivativeOrder", "xml.co-simulation")
        info.cs_line = cs.sourceline
    de = root.find("DefaultExperiment")
    if de is not None:
        info.default_experiment = {k: _float(info, de, k, "xml.default-experiment")
                                   for k in ("startTime", "stopTime", "stepSize", "tolerance")}
        info.default_experiment["line"] = de.sourceline
    for unit in root.iterfind("UnitDefinitions/Unit"):
        info.units[unit.get("name")] = unit.sourceline
    for st in root.iterfind("TypeDefinitions/SimpleType"):
        for child in st:
            if child.tag in TYPES:
                info.simple_types[st.get("name")] = {"type": child.tag, "unit": child.get("unit"),
                                                     "min": child.get("min"), "max": child.get("max"),
                                                     "line": st.sourceline}
    for sv in root.iterfind("ModelVariables/ScalarVariable"):
        typed = next((c for c in sv if c.tag in TYPES), None)
        vr = _unsigned(info, sv, "valueReference", "xml.value-references", default=-1)
        v = Variable(name=sv.get("name", ""), vr=vr, type=typed.tag if typed is not None else "",
                     causality=sv.get("causality", "local"), variability=sv.get("variability", "continuous"),
                     initial=sv.get("initial"), line=sv.sourceline)
        if typed is not None:
            v.start, v.min, v.max = typed.get("start"), typed.get("min"), typed.get("max")
            v.unit, v.declared_type, v.type_line = typed.get("unit"), typed.get("declaredType"), typed.sourceline
        info.variables.append(v)
    return info
