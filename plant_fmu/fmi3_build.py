"""Build the cable FMU as FMI 3.0 co-simulation, ``CableFmu3.fmu``: the FMI 2.0 FMU's model, with arrays.

One model definition: the FMI 3.0 FMU is made from the FMI 2.0 FMU that :func:`plant_fmu.build.build_fmu`
builds (the same slave, descriptor, C step and bundled runtime, byte for byte), with

- an FMI 3.0 ``modelDescription.xml`` written from the FMI 2.0 one: the scalars ``y1..yN``,
  ``v1..vN``, ``d1..dN``, ``y1_start..``, ``v1_start..`` become the ``Float64`` arrays ``y``, ``v``,
  ``d``, ``y_start``, ``v_start`` of size ``n`` (a ``UInt64`` structural parameter with
  ``min = max = N``: the model's N is the build's), beside ``u``, ``m_c``, ``k``, ``g``, ``c``
  and ``time``, the independent variable; units, the DefaultExperiment, version and the
  log categories are the FMI 2.0 FMU's, the ``instantiationToken`` a content GUID;
- ``resources/fmi3_variables.txt``: which FMI 2.0 value references each FMI 3.0 one holds,
  read by the launcher's FMI 3.0 face (:mod:`fmu_kit.fmi3`), which replaces the launcher
  binary in ``binaries/x86_64-linux`` (the platform folder FMI 3.0 names), where the runtime
  moves too;
- ``documentation/index.html`` and ``terminalsAndIcons/icon.png`` (FMI 2.0's ``model.png``).

The FMI 2.0 FMU is not changed: this module only reads what the FMI 2.0 build wrote.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fmu_kit import build as kit
from fmu_kit import fmi3 as face

from . import build as fmi2_build

MODEL_NAME = "CableFmu3"
FMI2_IDENTIFIER = fmi2_build.MODEL_NAME
UNITS3 = {**fmi2_build.UNITS, "s": {"s": 1}}
ARRAY = re.compile(r"^([a-z]+)(\d+)(_start)?$")  # y2 -> y, v3_start -> v_start
TIME_VR, N_VR = 0, 1
# what FMI 3.0 calls the co-simulation capabilities (FMI 3.0, section 4.2.1); events: none
CAPABILITIES = {"canHandleVariableCommunicationStepSize": "true", "canBeInstantiatedOnlyOncePerProcess": "false",
                "canGetAndSetFMUState": "true", "canSerializeFMUState": "true",
                "providesDirectionalDerivatives": "false", "providesAdjointDerivatives": "false",
                "providesPerElementDependencies": "false", "maxOutputDerivativeOrder": "0",
                "providesIntermediateUpdate": "false", "mightReturnEarlyFromDoStep": "false",
                "canReturnEarlyAfterIntermediateUpdate": "false", "hasEventMode": "false",
                "providesEvaluateDiscreteStates": "false"}


def source_digest(n_masses: int) -> str:
    """Hash of everything that goes into the FMI 3.0 FMU: the FMI 2.0 FMU's sources, this module, the face."""
    h = hashlib.sha256(fmi2_build.source_digest(n_masses).encode())
    h.update(Path(__file__).read_bytes())
    h.update(face.digest().encode())
    return h.hexdigest()[:16]


def build_fmu3(out_dir: str | os.PathLike, n_masses: int = 3, cross_check: bool = True) -> Path:
    """Build ``CableFmu3.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    Self-contained as the FMI 2.0 FMU (``needsExecutionTool="false"``); a build that cannot carry the
    runtime raises :class:`fmu_kit.build.NotSelfContained` and writes nothing. With ``cross_check``
    the FMI cross-check files ``CableFmu3_in.csv``, ``_ref.csv``, ``_ref.opt`` and ``ReadMe.txt`` are
    written beside it (:func:`write_cross_check3`).
    """
    from fmu_kit.launcher import LauncherError

    n_masses = kit.masses_arg(n_masses)
    out_dir = Path(out_dir)
    with kit.new_folder(out_dir), tempfile.TemporaryDirectory(prefix="cable_fmu3_") as tmp:
        fmi2 = fmi2_build.build_fmu(tmp, n_masses, cross_check=False)
        with zipfile.ZipFile(fmi2) as z:
            entries = {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}
        try:
            binary = face.launcher3()
        except LauncherError as e:
            raise kit.NotSelfContained(str(e)) from None
        entries = fmi3_entries(entries, binary, source_digest(n_masses))
        part = Path(tmp) / f"{MODEL_NAME}.fmu"
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zout:
            for name in sorted(entries):
                zout.writestr(kit._zip_info(name), entries[name])
        dest, staged = out_dir / f"{MODEL_NAME}.fmu", out_dir / f".{MODEL_NAME}.fmu.part"
        shutil.copy2(part, staged)
        os.replace(staged, dest)
    if cross_check:
        write_cross_check3(out_dir, n_masses)
    return dest


def write_cross_check3(out_dir: Path, n_masses: int) -> None:
    """The FMI 2.0 FMU's cross-check files under this model's name, their columns named as FMI 3.0's
    structured names of array elements (``"y1"`` is ``"y[1]"``, from 1)."""
    from .cross_check import _atomic_write, write_cross_check

    write_cross_check(out_dir, n_masses, MODEL_NAME)
    for suffix in ("_in.csv", "_ref.csv"):
        path = out_dir / f"{MODEL_NAME}{suffix}"
        header, rest = path.read_text().split("\n", 1)
        _atomic_write(path, re.sub(r'"([a-z]+)(\d+)"', r'"\1[\2]"', header) + "\n" + rest)


def fmi3_entries(entries: dict, binary: bytes, sources: str) -> dict:
    """The FMI 3.0 FMU's entries (zip path -> bytes) from the FMI 2.0 FMU's ``entries``."""
    root2 = ET.fromstring(entries["modelDescription.xml"])
    md, table = model_description(root2, sources)
    token = ET.fromstring(md).get("instantiationToken")
    out = {}
    for name, data in entries.items():
        if name.startswith(face.FMI2_PLATFORM + "/"):
            name = face.FMI3_PLATFORM + name[len(face.FMI2_PLATFORM):]
        out[name] = data
    del out[f"{face.FMI3_PLATFORM}/{FMI2_IDENTIFIER}.so"]
    out[f"{face.FMI3_PLATFORM}/{MODEL_NAME}.so"] = binary
    record = entries["resources/python_runtime.txt"].decode().replace(face.FMI2_PLATFORM, face.FMI3_PLATFORM)
    record = record.replace(f"{FMI2_IDENTIFIER}.so", f"{MODEL_NAME}.so")
    record = re.sub(r"^model_identifier=.*$", f"model_identifier={MODEL_NAME}", record, flags=re.M)
    record = re.sub(r"^guid=.*$", f"guid={token}", record, flags=re.M)
    out["resources/python_runtime.txt"] = record.encode()
    out["resources/" + face.MAP_FILE] = table.encode()
    out["modelDescription.xml"] = md
    out["terminalsAndIcons/icon.png"] = out.pop("model.png")
    out["documentation/index.html"] = documentation_page(entries["documentation/index.html"].decode(), root2)
    return out


def _groups(root2: ET.Element) -> list[tuple[str, list[ET.Element]]]:
    """The FMI 2.0 variables grouped into the FMI 3.0 ones, in FMI 2.0 value-reference order."""
    groups: dict[str, list[ET.Element]] = {}
    for sv in root2.find("ModelVariables"):
        m = ARRAY.match(sv.get("name"))
        groups.setdefault(m.group(1) + (m.group(3) or "") if m else sv.get("name"), []).append(sv)
    return list(groups.items())


def model_description(root2: ET.Element, sources: str) -> tuple[bytes, str]:
    """The FMI 3.0 ``modelDescription.xml`` and ``fmi3_variables.txt`` of the FMI 2.0 one, ``root2``."""
    n = sum(1 for sv in root2.find("ModelVariables") if sv.get("causality") == "output")
    root = ET.Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": root2.get("modelName"),
                                              "instantiationToken": "", "description": root2.get("description"),
                                              "author": root2.get("author"), "version": root2.get("version"),
                                              "license": root2.get("license"),
                                              "generationTool": root2.get("generationTool"),
                                              "variableNamingConvention": "structured"})
    if root2.get("generationDateAndTime"):
        root.set("generationDateAndTime", root2.get("generationDateAndTime"))
    cs2 = root2.find("CoSimulation")
    ET.SubElement(root, "CoSimulation", {"modelIdentifier": MODEL_NAME,
                                         "needsExecutionTool": cs2.get("needsExecutionTool"), **CAPABILITIES})
    units = ET.SubElement(root, "UnitDefinitions")
    for name, exponents in UNITS3.items():
        ET.SubElement(ET.SubElement(units, "Unit", name=name), "BaseUnit", {k: str(v) for k, v in exponents.items()})
    categories = ET.SubElement(root, "LogCategories")
    for c in root2.find("LogCategories"):
        ET.SubElement(categories, "Category", name=c.get("name"), description=c.get("description").replace("fmi2", "fmi3"))
    ET.SubElement(root, "DefaultExperiment", dict(root2.find("DefaultExperiment").attrib))
    variables = ET.SubElement(root, "ModelVariables")
    ET.SubElement(variables, "Float64", name="time", valueReference=str(TIME_VR), causality="independent",
                  variability="continuous", description="simulation time", unit="s")
    ET.SubElement(variables, "UInt64", name="n", valueReference=str(N_VR), causality="structuralParameter",
                  variability="fixed", start=str(n), min=str(n), max=str(n),
                  description=f"number of masses N, the size of the arrays (this FMU: built for N = {n})")
    table = [f"{TIME_VR} time time 1", f"{N_VR} size n {n}"]
    vr_of, outputs = {}, []
    for k, (name, members) in enumerate(_groups(root2), start=2):
        first, real = members[0], members[0].find("Real")
        attrs = {"name": name, "valueReference": str(k), "description": _array_description(first, len(members) > 1)}
        attrs.update({key: first.get(key) for key in ("causality", "variability", "initial") if first.get(key)})
        if real.get("unit"):
            attrs["unit"] = real.get("unit")
        starts = [m.find("Real").get("start") for m in members]
        if all(starts):
            attrs["start"] = " ".join(starts)
        v = ET.SubElement(variables, "Float64", attrs)
        if len(members) > 1:
            ET.SubElement(v, "Dimension", valueReference=str(N_VR))
        vr_of[name] = k
        if first.get("causality") == "output":
            outputs.append(name)
        table.append(f"{k} float64 {name} {len(members)} " + " ".join(m.get("valueReference") for m in members))
    structure = ET.SubElement(root, "ModelStructure")
    for name in outputs:  # co-simulation outputs depend on the state only, as in the FMI 2.0 FMU
        ET.SubElement(structure, "Output", valueReference=str(vr_of[name]), dependencies="")
    for name in outputs:
        ET.SubElement(structure, "InitialUnknown", valueReference=str(vr_of[name]),
                      dependencies=str(vr_of[name + "_start"]), dependenciesKind="dependent")
    ET.indent(root)
    root.set("instantiationToken", "{" + kit.content_guid(root, sources) + "}")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True), "\n".join(table) + "\n"


def _array_description(sv: ET.Element, array: bool) -> str:
    text = sv.get("description", "")
    return re.sub(r"\bmass 1\b", "mass i = 1..n", text) if array else text


def documentation_page(fmi2_page: str, root2: ET.Element) -> bytes:
    """The FMI 2.0 FMU's page, with the FMI 3.0 names: the platform folder, the binary, the arrays."""
    page = fmi2_page.replace(face.FMI2_PLATFORM, face.FMI3_PLATFORM).replace(f"{FMI2_IDENTIFIER}.so", f"{MODEL_NAME}.so")
    note = ("<p><b>FMI 3.0.</b> This is the cable as an FMI 3.0 co-simulation FMU (<code>CableFmu3</code>). The "
            "scalars of the table below are elements of arrays here: <code>y1..yN</code> are <code>y[1..N]</code>, "
            "and so are <code>v</code>, <code>d</code>, <code>y_start</code> and <code>v_start</code>, each of "
            "size <code>n</code> (a structural parameter fixed at this build's N); <code>time</code> is the "
            "independent variable. No Event Mode, no clocks.</p>\n")
    at = page.find("<h2")
    return (page[:at] + note + page[at:] if at >= 0 else page + note).encode("utf-8")
