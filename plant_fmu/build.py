"""Build the cable FMU with pythonfmu and complete its modelDescription.

pythonfmu 0.7.0 writes neither units nor ``InitialUnknowns`` nor output
dependencies; :func:`build_fmu` adds them, so that ``fmpy validate`` finds no
problem, and installs the launcher binary when a C compiler is available.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from .cable_model import CableModel, CableParams, equilibrium

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
MODEL_NAME = "CableFmu"
SOURCES = ("cable_model.py", "cable_fmu.py")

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

# the documented cross-check input: u held piecewise constant (time [s], u [N])
CROSS_CHECK_INPUT = ((0.0, 0.114), (1.0, 1.0), (3.0, -0.5), (5.0, 0.114))
CROSS_CHECK_STOP, CROSS_CHECK_STEP = 10.0, 1e-3


def source_digest(n_masses: int) -> str:
    """Hash of everything that goes into the FMU: stale caches are rebuilt when it changes."""
    import pythonfmu
    from . import launcher

    h = hashlib.sha256(f"n={n_masses};pythonfmu={pythonfmu.__version__}".encode())
    for name in SOURCES + ("build.py",):
        h.update((HERE / name).read_bytes())
    h.update(launcher.digest())
    return h.hexdigest()[:16]


def build_fmu(out_dir: str | os.PathLike, n_masses: int = 3, cross_check: bool = True) -> Path:
    """Build ``CableFmu.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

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
                project_files=[src / "cable_model.py", src / "cable_config.json"],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            )
        finally:
            # pythonfmu imports the sources from the temporary folder: forget them
            sys.path[:] = saved_path
            for name in SOURCES:
                sys.modules.pop(name[:-3], None)
        final = tmp / f"{MODEL_NAME}.fmu"
        _rewrite(Path(raw), final)
        dest = out_dir / f"{MODEL_NAME}.fmu"
        part = out_dir / f".{MODEL_NAME}.fmu.part"
        shutil.copy2(final, part)
        os.replace(part, dest)
    if cross_check:
        write_cross_check(out_dir, n_masses)
    return dest


def _rewrite(raw: Path, dest: Path) -> None:
    from . import launcher

    with zipfile.ZipFile(raw) as zin:
        md = complete_model_description(zin.read("modelDescription.xml"))
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist() if not i.is_dir()}
    entries["modelDescription.xml"] = md
    launcher.install(entries, MODEL_NAME)
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            zout.writestr(name, entries[name])


def complete_model_description(xml: bytes) -> bytes:
    """Add units, output dependencies and InitialUnknowns to pythonfmu's XML."""
    root = ET.fromstring(xml)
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
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _unit_of(name: str) -> str:
    if name == "u" or name[0] == "d":
        return "N"
    if name in ("m_c", "k", "g", "c"):
        return {"m_c": "kg", "k": "N/m", "g": "m/s2", "c": "N.s/m"}[name]
    return "m/s" if name.startswith("v") else "m"


def cross_check_input(t: np.ndarray) -> np.ndarray:
    """The documented cross-check input, sampled (right-continuous) at times ``t``."""
    times = np.array([a for a, _ in CROSS_CHECK_INPUT])
    values = np.array([b for _, b in CROSS_CHECK_INPUT])
    return values[np.searchsorted(times, t + 1e-12, side="right") - 1]


def reference_trajectory(n_masses: int, stop: float = CROSS_CHECK_STOP, step: float = CROSS_CHECK_STEP):
    """Times, inputs and positions of the pure model under the cross-check input."""
    p = CableParams(n=n_masses)
    model = CableModel(p, equilibrium(p, 6.0)[0])
    steps = int(round(stop / step))
    t = np.arange(steps + 1) * step
    u = cross_check_input(t)
    y = np.empty((steps + 1, n_masses))
    y[0] = model.positions
    for i in range(steps):
        model.step(float(u[i]), step)
        y[i + 1] = model.positions
    return t, u, y


def write_cross_check(out_dir: Path, n_masses: int) -> None:
    """FMI cross-check files for the documented input (fmi-cross-check layout)."""
    t, u, y = reference_trajectory(n_masses)
    names = [f"y{i + 1}" for i in range(n_masses)]
    rows_in = ['"time","u"']
    for (a, b) in CROSS_CHECK_INPUT:
        if a > 0:  # a jump is two rows at the same time
            rows_in.append(f"{a!r},{float(cross_check_input(np.array([a - 1e-9]))[0])!r}")
        rows_in.append(f"{a!r},{b!r}")
    rows_in.append(f"{CROSS_CHECK_STOP!r},{CROSS_CHECK_INPUT[-1][1]!r}")
    _atomic_write(out_dir / f"{MODEL_NAME}_in.csv", "\n".join(rows_in) + "\n")
    header = ",".join(f'"{c}"' for c in ["time", *names])
    body = "\n".join(",".join(repr(float(v)) for v in (t[i], *y[i])) for i in range(len(t)))
    _atomic_write(out_dir / f"{MODEL_NAME}_ref.csv", header + "\n" + body + "\n")
    _atomic_write(out_dir / f"{MODEL_NAME}_ref.opt",
                  f"StartTime, 0.0\nStopTime, {CROSS_CHECK_STOP}\nStepSize, {CROSS_CHECK_STEP}\nRelTol, 1e-6\n")
    schedule = ", ".join(f"u = {b} N from t = {a} s" for a, b in CROSS_CHECK_INPUT)
    _atomic_write(out_dir / "ReadMe.txt",
                  f"CableFmu ({n_masses} masses), FMI 2.0 co-simulation cross-check.\n"
                  f"Input (piecewise constant, held over each step): {schedule}.\n"
                  f"Start at the default equilibrium (y{n_masses} = 6 m), step {CROSS_CHECK_STEP} s "
                  f"to {CROSS_CHECK_STOP} s. The reference is the exact zero-order-hold solution.\n")


def _atomic_write(path: Path, text: str) -> None:
    part = path.with_name("." + path.name + ".part")
    part.write_text(text)
    os.replace(part, path)
