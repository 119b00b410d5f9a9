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


def _float(element, name: str):
    text = element.get(name)
    return None if text is None else float(text)


def read_model_info(xml: bytes) -> ModelInfo:
    """Parse ``modelDescription.xml`` (bytes); raise :class:`ModelError` if it is not readable XML."""
    from lxml import etree

    try:
        root = etree.fromstring(xml)
    except etree.XMLSyntaxError as e:
        raise ModelError(f"modelDescription.xml is not well-formed XML: {e}") from None
    if root.tag != "fmiModelDescription":
        raise ModelError(f"modelDescription.xml: the root element is <{root.tag}>, not <fmiModelDescription>")
    cs = root.find("CoSimulation")
    info = ModelInfo(fmi_version=root.get("fmiVersion", ""), guid=root.get("guid", ""),
                     model_name=root.get("modelName", ""),
                     model_identifier=cs.get("modelIdentifier") if cs is not None else None)
    if cs is not None:
        info.flags = {f: _bool(cs.get(f)) for f in CS_FLAGS}
        info.max_output_derivative_order = int(cs.get("maxOutputDerivativeOrder", "0") or 0)
        info.cs_line = cs.sourceline
    de = root.find("DefaultExperiment")
    if de is not None:
        try:
            info.default_experiment = {k: _float(de, k) for k in ("startTime", "stopTime", "stepSize", "tolerance")}
        except ValueError as e:
            raise ModelError(f"modelDescription.xml line {de.sourceline}: DefaultExperiment: {e}") from None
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
        try:
            vr = int(sv.get("valueReference"))
        except (TypeError, ValueError):
            vr = -1  # the schema check reports it
        v = Variable(name=sv.get("name", ""), vr=vr, type=typed.tag if typed is not None else "",
                     causality=sv.get("causality", "local"), variability=sv.get("variability", "continuous"),
                     initial=sv.get("initial"), line=sv.sourceline)
        if typed is not None:
            v.start, v.min, v.max = typed.get("start"), typed.get("min"), typed.get("max")
            v.unit, v.declared_type, v.type_line = typed.get("unit"), typed.get("declaredType"), typed.sourceline
        info.variables.append(v)
    return info
