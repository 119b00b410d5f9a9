"""Build the cable FMU with pythonfmu and complete its modelDescription.

pythonfmu 0.7.0 writes neither units nor ``InitialUnknowns`` nor output
dependencies; :func:`build_fmu` adds them, so that ``fmpy validate`` finds no
problem, and installs the launcher binary when a C compiler is available. It
also replaces pythonfmu's time-and-MAC GUID by one derived from the content, sets
``version`` and ``generationTool``, and adds ``documentation/index.html`` and
``model.png`` (:mod:`plant_fmu.docs_page`). The FMI cross-check files written beside
the FMU come from :mod:`plant_fmu.cross_check`.

The steps that are not the plant's own (:func:`staged_sources`, :func:`pythonfmu_build`,
:func:`finish_fmu`, :func:`complete_model_description` with the model's units and initial
dependencies, :func:`content_guid`) also build the controller FMU (:mod:`controller_fmu.build`).
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import numbers
import os
import re
import shutil
import sys
import tempfile
import time
import uuid
import zipfile
from contextlib import contextmanager
from pathlib import Path
from xml.etree import ElementTree as ET

from .cross_check import write_cross_check

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
MODEL_NAME = "CableFmu"
# what the FMU's model imports (no numpy), and pythonfmu's entry module, which names its class
SOURCES = ("cable_core.py", "cable_fmu.py", "fmi_modes.py", "cable_slave.py")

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


class NotSelfContained(RuntimeError):
    """A default (not ``light``) build cannot carry the Python runtime: no FMU is written.

    The message is one line: the cause, and the way out (``--light``).
    """

    def __init__(self, cause: str):
        self.cause = cause
        super().__init__(f"the FMU cannot carry its Python runtime: {cause}; build with --light for an FMU "
                         f"that needs this Python installed (hosts without Python cannot load it)")


def build_fmu(out_dir: str | os.PathLike, n_masses: int = 3, cross_check: bool = True,
              light: bool = False) -> Path:
    """Build ``CableFmu.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    By default the FMU is self-contained: it carries the Python runtime its model needs
    (:mod:`plant_fmu.runtime_bundle`) and says ``needsExecutionTool="false"``. With
    ``light`` it relies on the installed Python it was built with, in hosts without one,
    and says ``needsExecutionTool="true"``. A default build that cannot carry the runtime
    raises :class:`NotSelfContained` and writes nothing: it never turns light silently.

    The FMU is written to a temporary name and renamed, so that a reader never
    sees a half-written file. With ``cross_check``, the FMI cross-check files
    ``CableFmu_in.csv``, ``CableFmu_ref.csv``, ``CableFmu_ref.opt`` and
    ``ReadMe.txt`` are written beside it (:func:`plant_fmu.cross_check.write_cross_check`).
    """
    n_masses = masses_arg(n_masses)
    out_dir = Path(out_dir)
    files = [(name, HERE / name) for name in SOURCES]
    with new_folder(out_dir), staged_sources("cable_fmu_", files, "cable_config.json", {"n_masses": n_masses}) \
            as (tmp, src):
        raw = pythonfmu_build(src / "cable_slave.py", tmp / "raw",
                              [src / "cable_fmu.py", src / "cable_core.py", src / "fmi_modes.py",
                               src / "cable_config.json"],
                              [name[:-3] for name in SOURCES], canGetAndSetFMUstate=True,
                              canSerializeFMUstate=True, needsExecutionTool=light)
        dest = finish_fmu(raw, out_dir, MODEL_NAME, source_digest(n_masses, light), light,
                          complete_model_description)
    if cross_check:
        write_cross_check(out_dir, n_masses, MODEL_NAME)
    return dest


def masses_arg(n_masses) -> int:
    """``n_masses`` as an ``int`` (a numpy integer too); ``ValueError`` unless it is an integer >= 1."""
    if not isinstance(n_masses, numbers.Integral) or isinstance(n_masses, bool) or n_masses < 1:
        raise ValueError(f"n_masses must be an integer >= 1, got {n_masses!r}")
    return int(n_masses)


@contextmanager
def new_folder(path):
    """The folder ``path``, made with its missing parents; those still empty are removed if the build fails.

    An interrupted ``cosim build --out bb`` leaves no empty ``bb/``.
    """
    path = Path(path)
    missing = [p for p in (path, *path.parents) if not (p.exists() or p.is_symlink())]
    path.mkdir(parents=True, exist_ok=True)
    try:
        yield path
    except BaseException:
        for p in missing:  # the innermost first
            try:
                p.rmdir()
            except OSError:
                break
        raise


@contextmanager
def staged_sources(prefix: str, files, config_file: str, config: dict):
    """A temporary folder ``tmp`` holding an FMU's sources in ``tmp/src``; yields ``(tmp, src)``.

    ``files`` are ``(path in src/, source file)`` pairs, copied with their folders;
    ``config`` is written as JSON to ``src/<config_file>``, which the model reads from
    ``resources/``. pythonfmu builds from there (:func:`pythonfmu_build`) into ``tmp``; the
    folder is removed afterwards.
    """
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        tmp = Path(tmp)
        src = tmp / "src"
        # the sources, each in its folder below src/, and the model's configuration beside them
        for rel, path in files:
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, src / rel)
        (src / config_file).write_text(json.dumps(config))
        yield tmp, src


def pythonfmu_build(script: Path, dest: Path, project_files: list, modules: list[str], **options) -> Path:
    """pythonfmu's FMU of the entry module ``script`` with ``project_files`` (files or folders).

    pythonfmu imports the sources from their temporary folder: ``sys.path`` is restored and the
    ``modules`` it imported (top-level names) are forgotten afterwards.
    """
    from pythonfmu import FmuBuilder

    saved_path = list(sys.path)
    try:
        return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=project_files, **options))
    finally:
        sys.path[:] = saved_path
        for name in modules:
            sys.modules.pop(name, None)


def finish_fmu(raw: Path, out_dir: Path, model_name: str, sources: str, light: bool, complete,
               packages: tuple[str, ...] = (), documented: bool = True) -> Path:
    """Turn pythonfmu's ``raw`` FMU into ``out_dir/<model_name>.fmu`` and return its path.

    ``complete(xml, sources) -> xml`` completes the modelDescription; the launcher and the
    runtime (with the third-party ``packages`` the model may import) go in, and, if
    ``documented``, the documentation page. The FMU is written to a temporary name and renamed,
    so that a reader never sees a half-written file. Unless ``light``, the FMU is
    self-contained, with only the platform it is self-contained on (``binaries/linux64``), or
    :class:`NotSelfContained` is raised.
    """
    final = Path(raw).parent / f".{model_name}.final.fmu"
    _rewrite(Path(raw), final, sources, light, model_name, complete, packages, documented)
    dest = Path(out_dir) / f"{model_name}.fmu"
    part = Path(out_dir) / f".{model_name}.fmu.part"
    shutil.copy2(final, part)
    os.replace(part, dest)
    return dest


def _rewrite(raw: Path, dest: Path, sources: str, light: bool, model_name: str, complete,
             packages: tuple[str, ...], documented: bool) -> None:
    from . import docs_page, launcher

    with zipfile.ZipFile(raw) as zin:
        md = complete(zin.read("modelDescription.xml"), sources)
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist() if not i.is_dir()}
    entries["modelDescription.xml"] = md
    problem = launcher.install(entries, model_name, light=light, packages=packages)
    if not light and (problem or not launcher.is_self_contained(entries)):
        raise NotSelfContained(problem or "the launcher did not add the runtime")
    if problem and f"{launcher.PLATFORM_DIR}/{launcher.INNER_LIBRARY}" not in entries:
        log.warning("%s: the FMU keeps pythonfmu's plain binary, which loads only in Python hosts "
                    "(fmpy, libcosimpy), not in C hosts", problem)
    if not light:  # only the platform it is self-contained on: pythonfmu's win64 binary needs a Python
        entries = {name: data for name, data in entries.items()
                   if not name.startswith("binaries/") or name.startswith(launcher.PLATFORM_DIR + "/")}
    # documentation/index.html and model.png, from the final modelDescription
    if documented:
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


def complete_model_description(xml: bytes, sources: str = "", units: dict | None = None, unit_of=None,
                               initial_dependencies=None) -> bytes:
    """Complete pythonfmu's XML: units, output dependencies, InitialUnknowns, version and GUID.

    ``version`` is the package version and ``generationTool`` names this project and
    pythonfmu. The GUID is :func:`content_guid` of ``sources`` (:func:`source_digest`) and
    of the completed XML, not pythonfmu's time-and-MAC ``uuid1``. By default the units and
    dependencies are the plant's: :data:`UNITS`, each Real variable's unit from its name, and
    each output's initial value depending on its ``<name>_start``; another model passes
    ``units`` (name -> SI exponents), ``unit_of(name)`` ('' for none) and
    ``initial_dependencies(name)`` (the names an output's initial value depends on).
    Infinite start values are written as ``INF`` (xs:double), not Python's ``inf``.
    """
    units = UNITS if units is None else units
    unit_of = unit_of or _unit_of
    initial_dependencies = initial_dependencies or (lambda name: [name + "_start"])
    import pythonfmu

    root = ET.fromstring(xml)
    version = package_version()
    root.set("generationTool", f"cable-cosim {version} (pythonfmu {pythonfmu.__version__})")
    root.set("version", version)
    variables = root.find("ModelVariables")
    index = {sv.get("name"): i + 1 for i, sv in enumerate(variables)}

    # UnitDefinitions go right after CoSimulation (schema order)
    definitions = ET.Element("UnitDefinitions")
    for name, exponents in units.items():
        unit = ET.SubElement(definitions, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
    root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)

    for sv in variables:
        real = sv.find("Real")
        if real is None:
            continue
        unit_name = unit_of(sv.get("name"))
        if unit_name:
            real.set("unit", unit_name)
        if real.get("start") in ("inf", "-inf"):
            real.set("start", real.get("start").upper())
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
        known = [str(index[name]) for name in initial_dependencies(sv.get("name"))]
        ET.SubElement(initial, "Unknown", index=str(index[sv.get("name")]), dependencies=" ".join(known),
                      dependenciesKind=" ".join(["dependent"] * len(known)))
    _generation_time(root)
    ET.indent(root)
    root.set("guid", content_guid(root, sources))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _generation_time(root: ET.Element) -> None:
    """``generationDateAndTime`` from ``$SOURCE_DATE_EPOCH`` (reproducible builds), else none.

    pythonfmu writes the build's clock time, so that two builds of the same sources differed;
    the attribute is optional (FMI 2.0, section 2.2.1).
    """
    stamp = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if stamp.isdigit():
        root.set("generationDateAndTime", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(int(stamp))))
    else:
        root.attrib.pop("generationDateAndTime", None)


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
