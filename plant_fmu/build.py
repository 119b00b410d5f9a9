"""Build the cable FMU with pythonfmu and complete its modelDescription.

pythonfmu 0.7.0 writes neither units nor ``InitialUnknowns`` nor output
dependencies; :func:`build_fmu` adds them, so that ``fmpy validate`` finds no
problem, and installs the launcher binary when a C compiler is available. It
also replaces pythonfmu's time-and-MAC GUID by one derived from the content, sets
``version`` and ``generationTool``, and adds ``documentation/index.html`` and
``model.png`` (:mod:`plant_fmu.docs_page`).
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import os
import re
import shutil
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from .cable_model import CableModel, CableParams, equilibrium

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
MODEL_NAME = "CableFmu"
SOURCES = ("cable_core.py", "cable_fmu.py")  # what the FMU's model imports: no numpy

# unit name -> SI base-unit exponents (FMI 2.0, section 2.2.2)
UNITS = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "kg": {"kg": 1},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
}

# the documented cross-check input, as changes (input, time [s], value [N]) from the start:
# u relative to the input that holds the start equilibrium, "dN" the force on the last mass.
# Every change lies strictly inside a communication step (see cross_check_rows).
CROSS_CHECK_CHANGES = (("u", 1.0005, 1.0), ("u", 3.0005, -0.5), ("u", 5.0005, 0.0),
                       ("dN", 7.0005, 0.2), ("dN", 8.0005, 0.0))
CROSS_CHECK_STOP, CROSS_CHECK_STEP = 10.0, 1e-3
# _ref.csv: time and at most REF_OUTPUTS positions (the rules: at most 10 variables), to
# REF_DIGITS significant digits (about 90 bytes a row), so that it stays under 1 MB for every N
REF_OUTPUTS, REF_DIGITS = 8, 7
# the namespace of the content-derived GUIDs (uuid5 of the sources and the modelDescription)
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "urn:cable-cosim:CableFmu")


def source_digest(n_masses: int, light: bool = False) -> str:
    """Hash of everything that goes into the FMU: stale caches are rebuilt when it changes."""
    import pythonfmu
    from . import launcher

    h = hashlib.sha256(f"n={n_masses};pythonfmu={pythonfmu.__version__}".encode())
    for name in SOURCES + ("build.py", "docs_page.py", "README.md"):
        h.update((HERE / name).read_bytes())
    h.update(launcher.digest(light))
    return h.hexdigest()[:16]


def package_version() -> str:
    """The cable-cosim version: the installed distribution's, else ``pyproject.toml``'s beside the package."""
    try:
        return importlib.metadata.version("cable-cosim")
    except importlib.metadata.PackageNotFoundError:
        pass
    pyproject = HERE.parent / "pyproject.toml"
    m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), flags=re.M) if pyproject.is_file() else None
    return m.group(1) if m else "0+unknown"


def build_fmu(out_dir: str | os.PathLike, n_masses: int = 3, cross_check: bool = True,
              light: bool = False) -> Path:
    """Build ``CableFmu.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    By default the FMU is self-contained: it carries the Python runtime its model needs
    (:mod:`plant_fmu.runtime_bundle`) and says ``needsExecutionTool="false"``. With
    ``light`` it relies on the installed Python it was built with, in hosts without one,
    and says ``needsExecutionTool="true"``.

    The FMU is written to a temporary name and renamed, so that a reader never
    sees a half-written file. With ``cross_check``, the FMI cross-check files
    ``CableFmu_in.csv``, ``CableFmu_ref.csv``, ``CableFmu_ref.opt`` and
    ``ReadMe.txt`` are written beside it.
    """
    from pythonfmu import FmuBuilder

    if not isinstance(n_masses, int) or n_masses < 1:
        raise ValueError(f"n_masses must be an integer >= 1, got {n_masses!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cable_fmu_") as tmp:
        tmp = Path(tmp)
        src = tmp / "src"
        src.mkdir()
        for name in SOURCES:
            shutil.copy2(HERE / name, src / name)
        (src / "cable_config.json").write_text(json.dumps({"n_masses": n_masses}))
        saved_path = list(sys.path)
        try:
            raw = FmuBuilder.build_FMU(
                src / "cable_fmu.py", dest=tmp / "raw",
                project_files=[src / "cable_core.py", src / "cable_config.json"],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True, needsExecutionTool=light,
            )
        finally:
            # pythonfmu imports the sources from the temporary folder: forget them
            sys.path[:] = saved_path
            for name in SOURCES:
                sys.modules.pop(name[:-3], None)
        final = tmp / f"{MODEL_NAME}.fmu"
        _rewrite(Path(raw), final, source_digest(n_masses, light), light)
        dest = out_dir / f"{MODEL_NAME}.fmu"
        part = out_dir / f".{MODEL_NAME}.fmu.part"
        shutil.copy2(final, part)
        os.replace(part, dest)
    if cross_check:
        write_cross_check(out_dir, n_masses)
    return dest


def _rewrite(raw: Path, dest: Path, sources: str, light: bool = False) -> None:
    from . import docs_page, launcher

    with zipfile.ZipFile(raw) as zin:
        md = complete_model_description(zin.read("modelDescription.xml"), sources)
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist() if not i.is_dir()}
    entries["modelDescription.xml"] = md
    launcher.install(entries, MODEL_NAME, light=light)
    if not light and not launcher.is_self_contained(entries):
        # the runtime could not be bundled (install said why): the FMU needs an installed Python,
        # and gets the GUID of that modelDescription, in its record too
        root = ET.fromstring(entries["modelDescription.xml"])
        root.find("CoSimulation").set("needsExecutionTool", "true")
        old, new = root.get("guid"), content_guid(root, sources)
        root.set("guid", new)
        entries["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
        record = f"resources/{launcher.RECORD_FILE}"
        entries[record] = entries[record].replace(f"guid={old}\n".encode(), f"guid={new}\n".encode())
    # documentation/index.html and model.png, from the final modelDescription
    entries.update(docs_page.documentation(entries["modelDescription.xml"], launcher.host_requirements(entries)))
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            zout.writestr(_zip_info(name), entries[name])


def _zip_info(name: str) -> zipfile.ZipInfo:
    """A zip entry readable by everyone who extracts the FMU (libraries executable), with a fixed
    date, so that the same sources give the same FMU bytes."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    mode = 0o755 if name.startswith("binaries/") and name.endswith((".so", ".dll")) else 0o644
    info.external_attr = (0o100000 | mode) << 16
    return info


def complete_model_description(xml: bytes, sources: str = "") -> bytes:
    """Complete pythonfmu's XML: units, output dependencies, InitialUnknowns, version and GUID.

    ``version`` is the package version and ``generationTool`` names this project and
    pythonfmu. The GUID is :func:`content_guid` of ``sources`` (:func:`source_digest`) and
    of the completed XML, not pythonfmu's time-and-MAC ``uuid1``.
    """
    import pythonfmu

    root = ET.fromstring(xml)
    root.set("generationTool", f"cable-cosim {package_version()} (pythonfmu {pythonfmu.__version__})")
    root.set("version", package_version())
    variables = root.find("ModelVariables")
    index = {sv.get("name"): i + 1 for i, sv in enumerate(variables)}

    # UnitDefinitions go right after CoSimulation (schema order)
    units = ET.Element("UnitDefinitions")
    for name, exponents in UNITS.items():
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
    root.insert(list(root).index(root.find("CoSimulation")) + 1, units)

    for sv in variables:
        real = sv.find("Real")
        real.set("unit", _unit_of(sv.get("name")))
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for sv in variables:
        if sv.get("causality") != "output":
            continue
        # co-simulation outputs depend on the state only: no direct feedthrough of u
        ET.SubElement(outputs, "Unknown", index=str(index[sv.get("name")]), dependencies="")
        start = index[sv.get("name") + "_start"]
        ET.SubElement(initial, "Unknown", index=str(index[sv.get("name")]),
                      dependencies=str(start), dependenciesKind="dependent")
    ET.indent(root)
    root.set("guid", content_guid(root, sources))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def content_guid(root: ET.Element, sources: str) -> str:
    """A UUID (version 5) of the model's content: the sources' digest and the modelDescription.

    The modelDescription is hashed without its ``guid`` and ``generationDateAndTime``, so
    the same sources and N give the same GUID, on any machine and at any time, and any
    change to them gives another.
    """
    canonical = ET.fromstring(ET.tostring(root))
    for volatile in ("guid", "generationDateAndTime"):
        canonical.attrib.pop(volatile, None)
    digest = hashlib.sha256(sources.encode() + b"\0" + ET.tostring(canonical, encoding="UTF-8")).hexdigest()
    return str(uuid.uuid5(GUID_NAMESPACE, digest))


def _unit_of(name: str) -> str:
    if name == "u" or name[0] == "d":
        return "N"
    if name in ("m_c", "k", "g", "c"):
        return {"m_c": "kg", "k": "N/m", "g": "m/s2", "c": "N.s/m"}[name]
    return "m/s" if name.startswith("v") else "m"


def cross_check_input(n_masses: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The documented cross-check input in force at times ``t``: ``u`` and ``d`` (``len(t) x N``) [N].

    :data:`CROSS_CHECK_CHANGES` applied to the start: ``u`` holds the start equilibrium
    (``y_N = 6`` m) until its first change, every ``d_i`` is 0. A change at ``t_c`` is in
    force from ``t_c`` on, so a master sampling at ``t_n = n h`` holds over
    ``[t_n, t_n+1)`` the value in force at ``t_n``.
    """
    p = CableParams(n=n_masses)
    u_eq = equilibrium(p, 6.0)[1]
    t = np.asarray(t, dtype=float)
    u = np.full(t.shape, u_eq)
    d = np.zeros(t.shape + (n_masses,))
    for name, t_c, value in CROSS_CHECK_CHANGES:
        later = t >= t_c
        if name == "u":
            u[later] = u_eq + value
        else:  # "dN", the last mass
            d[later, n_masses - 1] = value
    return u, d


def cross_check_rows(n_masses: int, stop: float = CROSS_CHECK_STOP, step: float = CROSS_CHECK_STEP):
    """Header and rows of ``_in.csv``: time, u and d1..dN, one row per breakpoint.

    Each change becomes a ramp inside the communication step ``(t_n, t_n+1)`` that holds it,
    from ``t_n + h/4`` (the old values) to ``t_n + 3h/4`` (the new ones). Read with linear
    interpolation (the cross-check rules), or as a hold of the last row, the file gives at
    every ``t_n`` the input of :func:`cross_check_input`, even when ``t_n`` is accumulated with
    rounding (the Compliance Checker). A jump (two rows at one time) would instead be an
    input event: fmpy, since the FMU can vary its step, steps to it and applies it mid-step.
    """
    names = ["u", *[f"d{i + 1}" for i in range(n_masses)]]
    # (breakpoint, the communication point whose input it carries)
    points = [(0.0, 0.0)]
    for _, t_c, _ in CROSS_CHECK_CHANGES:
        n = int(np.floor(t_c / step))
        if not (n * step < t_c < (n + 1) * step < stop) or (n + 0.25) * step <= points[-1][0]:
            raise ValueError(f"cross-check change at t = {t_c} s must lie strictly between two communication "
                             f"points (step {step} s), one change per step, before the stop time {stop} s")
        points += [(round((n + 0.25) * step, 12), n * step), (round((n + 0.75) * step, 12), (n + 1) * step)]
    points.append((stop, stop))
    u, d = cross_check_input(n_masses, [at for _, at in points])
    rows = [(t, float(u[i]), *map(float, d[i])) for i, (t, _) in enumerate(points)]
    return names, rows


def reference_outputs(n_masses: int) -> list[int]:
    """The masses ``i`` whose ``y_i`` go into ``_ref.csv``: all, or y1, yN and evenly spaced ones between."""
    if n_masses <= REF_OUTPUTS:
        return list(range(1, n_masses + 1))
    return [int(i) for i in np.unique(np.rint(np.linspace(1, n_masses, REF_OUTPUTS)))]


def reference_trajectory(n_masses: int, stop: float = CROSS_CHECK_STOP, step: float = CROSS_CHECK_STEP):
    """Times ``t_n = n h``, inputs ``u``, ``d`` and positions ``y`` of the pure model under the cross-check input.

    The exact zero-order-hold response: ``u_n, d_n`` (in force at ``t_n``) held over ``[t_n, t_n+1)``.
    """
    p = CableParams(n=n_masses)
    model = CableModel(p, equilibrium(p, 6.0)[0])
    steps = int(round(stop / step))
    t = np.arange(steps + 1) * step
    u, d = cross_check_input(n_masses, t)
    y = np.empty((steps + 1, n_masses))
    y[0] = model.positions
    for i in range(steps):
        model.step(float(u[i]), step, d[i])
        y[i + 1] = model.positions
    return t, u, d, y


def write_cross_check(out_dir: Path, n_masses: int) -> None:
    """FMI cross-check files for the documented input (fmi-cross-check rules, version 4.1).

    ``_in.csv`` holds every input (:func:`cross_check_rows`); ``_ref.csv`` time and at most
    :data:`REF_OUTPUTS` positions (:func:`reference_outputs`) at every communication point,
    to :data:`REF_DIGITS` significant digits: under the rules' 10 variables and 1 MB for any N.
    """
    names, rows = cross_check_rows(n_masses)
    text = ",".join(f'"{c}"' for c in ["time", *names]) + "\n"
    text += "".join(",".join(f"{v!r}" for v in row) + "\n" for row in rows)
    _atomic_write(out_dir / f"{MODEL_NAME}_in.csv", text)
    t, u, _, y = reference_trajectory(n_masses)
    keep = reference_outputs(n_masses)
    columns = np.column_stack([y[:, i - 1] for i in keep])
    text = ",".join(f'"{c}"' for c in ["time", *[f"y{i}" for i in keep]]) + "\n"
    text += "".join(f"{t[n]:.12g}," + ",".join(f"{v:.{REF_DIGITS}g}" for v in columns[n]) + "\n"
                    for n in range(len(t)))
    _atomic_write(out_dir / f"{MODEL_NAME}_ref.csv", text)
    _atomic_write(out_dir / f"{MODEL_NAME}_ref.opt",
                  f"StartTime, 0.0\nStopTime, {CROSS_CHECK_STOP}\nStepSize, {CROSS_CHECK_STEP}\nRelTol, 1e-6\n")
    h = CROSS_CHECK_STEP
    changes = "; ".join(_change_text(*change, n_masses) for change in CROSS_CHECK_CHANGES)
    _atomic_write(out_dir / "ReadMe.txt",
                  f"CableFmu ({n_masses} masses), FMI 2.0 co-simulation cross-check.\n"
                  f"Start at the default equilibrium (y{n_masses} = 6 m), step {h} s to {CROSS_CHECK_STOP} s.\n"
                  f"Input ({MODEL_NAME}_in.csv: u and d1..d{n_masses}): u = u_eq = {float(u[0])!r} N (the input that "
                  f"holds the start equilibrium) and every d_i = 0, then {changes}.\n"
                  f"Each change is a linear ramp inside one communication step (from t_n + h/4 to t_n + 3h/4, "
                  f"h = {h} s), so every importer that samples the inputs at the communication points "
                  f"(with linear interpolation, as the rules ask) holds the new value from the next point on.\n"
                  f"The reference ({MODEL_NAME}_ref.csv: {', '.join(f'y{i}' for i in keep)}, {REF_DIGITS} significant "
                  f"digits) is the exact zero-order-hold solution: the inputs in force at t_n held over "
                  f"[t_n, t_n + h).\n")


def _change_text(name: str, t_c: float, value: float, n_masses: int) -> str:
    """One change of :data:`CROSS_CHECK_CHANGES` in words: "u = u_eq + 1.0 N from t = 1.0005 s"."""
    if name == "u":
        what = "u = u_eq" + (f" {'+-'[value < 0]} {abs(value)} N" if value else "")
    else:
        what = f"d{n_masses} = {value} N"
    return f"{what} from t = {t_c} s"


def _atomic_write(path: Path, text: str) -> None:
    part = path.with_name("." + path.name + ".part")
    part.write_text(text)
    os.replace(part, path)
