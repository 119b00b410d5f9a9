"""The plant FMU with start values of its own: ``CableFmu.fmu`` whose parameters and inputs start at
given values (a scenario's, for ``cosim export``), so that a host which sets nothing runs them.

:func:`build_started_fmu` builds the plant as :func:`plant_fmu.build.build_fmu` does (the same
sources, units, docs page, launcher and runtime), with the start values in
``resources/cable_config.json`` and the entry module ``cable_started_slave.py``, whose class
(:mod:`plant_fmu.cable_started`) sets them at instantiation. The modelDescription's ``start``
attributes are those values, and the content GUID follows them: other start values, another
GUID; the same ones, the same bytes. The default build is not touched by this module (the FMU
``cosim build`` writes keeps its bytes).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

from fmu_kit import build as kit

from . import build as plain

HERE = Path(__file__).parent
ENTRY = "cable_started_slave.py"
# the started FMU's modules: the plain ones but pythonfmu's entry, and the class that sets the start values
FILES = ("cable_started.py", ENTRY)
CONFIG_FILE = "cable_config.json"  # cable_fmu.CONFIG_FILE, which the model reads
# the parameters in the descriptor's order (cable_descriptor.PARAMETERS, which imports the model flat)
PARAMETERS = ("m_c", "k", "g", "c")


def start_names(n_masses: int) -> list[str]:
    """The variables a start value may be given for: parameters, start state and inputs."""
    n = range(1, n_masses + 1)
    return [*PARAMETERS, *(f"y{i}_start" for i in n), *(f"v{i}_start" for i in n), "u", *(f"d{i}" for i in n)]


def _files():
    return [f for f in plain._files() if f[0] != "cable_slave.py"] + [(name, HERE / name) for name in FILES]


def source_digest(n_masses: int, start: dict, light: bool = False) -> str:
    """Hash of everything in the FMU: the plain build's sources, these modules and the start values."""
    h = hashlib.sha256(plain.source_digest(n_masses, light).encode())
    h.update(json.dumps({k: float(v) if isinstance(v, (int, float)) else repr(v) for k, v in start.items()},
                        sort_keys=True).encode())
    for path in [HERE / name for name in FILES] + [HERE / "started.py"]:
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def build_started_fmu(out_dir: str | os.PathLike, n_masses: int, start: dict, light: bool = False) -> Path:
    """Build ``CableFmu.fmu`` for ``n_masses`` whose variables start at ``start`` (name -> finite float).

    ``ValueError`` names a variable that is not in :func:`start_names` or a value that is not a
    finite number. See :func:`plant_fmu.build.build_fmu` for ``light`` and the atomic write.
    """
    from . import docs_page

    n_masses = kit.masses_arg(n_masses)
    allowed = start_names(n_masses)
    unknown = sorted(set(start) - set(allowed))
    if unknown:
        raise ValueError(f"start: unknown variables {', '.join(unknown)}; allowed: {', '.join(allowed)}")
    bad = [name for name, v in start.items() if isinstance(v, bool) or not isinstance(v, (int, float))
           or not math.isfinite(v)]
    if bad:
        raise ValueError(f"start: {bad[0]} = {start[bad[0]]!r} must be a finite number")
    start = {name: float(start[name]) for name in allowed if name in start}
    out_dir, files = Path(out_dir), _files()
    config = {"n_masses": n_masses, "start": start}
    with kit.new_folder(out_dir), kit.staged_sources("cable_fmu_", files, CONFIG_FILE, config) as (tmp, src):
        raw = kit.pythonfmu_build(src / ENTRY, tmp / "raw",
                                  [src / rel for rel, _ in files if rel != ENTRY] + [src / CONFIG_FILE],
                                  [rel[:-3] for rel, _ in files], canGetAndSetFMUstate=True,
                                  canSerializeFMUstate=True, needsExecutionTool=light)

        def complete(xml: bytes, sources: str) -> bytes:
            return plain.complete_model_description(exact_starts(xml, start), sources)

        return kit.finish_fmu(raw, out_dir, plain.MODEL_NAME, source_digest(n_masses, start, light), light,
                              complete, document=docs_page.documentation)


def exact_starts(xml: bytes, start: dict) -> bytes:
    """pythonfmu's modelDescription with the ``start`` of each given variable written by ``repr``.

    pythonfmu writes a Real with 16 significant digits, which does not read back to every double
    (0.30000000000000004 becomes 0.3); ``repr`` does, so a host that sets the start values it reads
    sets the ones the model holds.
    """
    from xml.etree import ElementTree as ET

    root = ET.fromstring(xml)
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if sv.get("name") in start and real is not None and real.get("start") is not None:
            real.set("start", repr(start[sv.get("name")]))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
