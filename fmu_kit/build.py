"""The generic steps that build an FMI 2.0 co-simulation FMU with pythonfmu, for any model of the project.

pythonfmu 0.7.0 writes neither units nor ``InitialUnknowns`` nor output dependencies, and a
time-and-MAC GUID: :func:`complete_model_description` adds the units and dependencies the model
passes, a content-derived GUID (:func:`content_guid`), ``version`` (:func:`package_version`) and
``generationTool``. :func:`staged_sources` stages the model's files, :func:`pythonfmu_build` packs
them, :func:`finish_fmu` installs the launcher and the self-contained runtime
(:mod:`fmu_kit.launcher`, :mod:`fmu_kit.runtime_bundle`), adds the model's documentation page
and writes the FMU atomically. Everything model-specific (units, variables, docs page) is an
argument: this module knows no model. The plant (:mod:`plant_fmu.build`) and the controller
(:mod:`controller_fmu.build`) call it.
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

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
# the namespace of the content-derived GUIDs (uuid5 of the sources and the modelDescription)
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "urn:cable-cosim:CableFmu")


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

    The build finds pythonfmu's builder even where a Python host (fmpy, a notebook) runs one of our
    FMUs in this process: pythonfmu's wrapper puts that FMU's ``resources/`` first on ``sys.path``,
    and its copy of pythonfmu, which has no builder, may then stand for the package
    (:func:`_fmu_builder`).
    """
    FmuBuilder = _fmu_builder()
    saved_path = list(sys.path)
    try:
        return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=project_files, **options))
    finally:
        sys.path[:] = saved_path
        for name in modules:
            sys.modules.pop(name, None)


def _fmu_builder():
    """pythonfmu's ``FmuBuilder``; where the imported pythonfmu is an FMU's copy without the builder,
    the installed package's folder joins that package's ``__path__``, so that the builder (and any
    module the copy lacks) comes from the installation while the modules already imported, whose
    ``Fmi2Slave`` the host's classes derive from, stay as they are."""
    try:
        from pythonfmu import FmuBuilder
    except ImportError:
        package = sys.modules.get("pythonfmu")
        installed = str(importlib.metadata.distribution("pythonfmu").locate_file("pythonfmu"))
        if package is None or installed in getattr(package, "__path__", [installed]):
            raise
        package.__path__.append(installed)
        from pythonfmu import FmuBuilder
    return FmuBuilder


def finish_fmu(raw: Path, out_dir: Path, model_name: str, sources: str, light: bool, complete,
               packages: tuple[str, ...] = (), document=None) -> Path:
    """Turn pythonfmu's ``raw`` FMU into ``out_dir/<model_name>.fmu`` and return its path.

    ``complete(xml, sources) -> xml`` completes the modelDescription; the launcher and the
    runtime (with the third-party ``packages`` the model may import) go in, and, if given,
    the model's documentation: ``document(model_description, host_requirements)`` returns the
    entries to add (name -> bytes). The FMU is written to a temporary name and renamed,
    so that a reader never sees a half-written file. Unless ``light``, the FMU is
    self-contained, with only the platform it is self-contained on (``binaries/linux64``), or
    :class:`NotSelfContained` is raised.
    """
    final = Path(raw).parent / f".{model_name}.final.fmu"
    _rewrite(Path(raw), final, sources, light, model_name, complete, packages, document)
    dest = Path(out_dir) / f"{model_name}.fmu"
    part = Path(out_dir) / f".{model_name}.fmu.part"
    shutil.copy2(final, part)
    os.replace(part, dest)
    return dest


def _rewrite(raw: Path, dest: Path, sources: str, light: bool, model_name: str, complete,
             packages: tuple[str, ...], document) -> None:
    from . import launcher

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
    # the model's documentation (the plant's documentation/index.html and model.png), from the final modelDescription
    if document is not None:
        entries.update(document(entries["modelDescription.xml"], launcher.host_requirements(entries)))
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


def complete_model_description(xml: bytes, sources: str, units: dict, unit_of, initial_dependencies) -> bytes:
    """Complete pythonfmu's XML: units, output dependencies, InitialUnknowns, version and GUID.

    ``version`` is the package version and ``generationTool`` names this project and
    pythonfmu. The GUID is :func:`content_guid` of ``sources`` (the model's source digest) and
    of the completed XML, not pythonfmu's time-and-MAC ``uuid1``. The model passes its
    ``units`` (name -> SI base-unit exponents), ``unit_of(name)`` (a Real variable's unit, ''
    for none) and ``initial_dependencies(name)`` (the names an output's initial value depends on).
    Infinite start values are written as ``INF`` (xs:double), not Python's ``inf``.
    """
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
