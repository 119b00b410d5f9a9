"""Build the cable FMU, ``CableFmu.fmu``: the plant's build front over :mod:`fmu_kit.build`.

The plant supplies what is its own: its sources (the model ``cable_core.py``, the slave
``cable_fmu.py`` with its descriptor, state and variable modules, pythonfmu's entry module
``cable_slave.py``) and, from :mod:`fmu_kit`, the FMI glue they import flat
(``fmi_slave.py``, ``fmi_modes.py``); its units (:data:`UNITS`, :func:`unit_of`) and initial
dependencies (each output's initial value depends on its ``<name>_start``); its documentation
page (:mod:`plant_fmu.docs_page`). The generic steps (staging, pythonfmu, the modelDescription's
completion, the content GUID, the launcher and runtime) are :mod:`fmu_kit.build`'s. The FMI
cross-check files written beside the FMU come from :mod:`plant_fmu.cross_check`.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from fmu_kit import build as kit
from fmu_kit.build import NotSelfContained, masses_arg, new_folder, package_version  # noqa: F401 (the plant's API)

from .cross_check import write_cross_check

HERE = Path(__file__).parent
KIT = Path(kit.__file__).parent
MODEL_NAME = "CableFmu"
# what the FMU's model imports (no numpy), and pythonfmu's entry module, which names its class
SOURCES = ("cable_core.py", "cable_fmu.py", "cable_descriptor.py", "cable_state.py", "cable_variables.py",
           "cable_slave.py")
# the FMI glue from fmu_kit (standard library and pythonfmu only), flat beside them
KIT_SOURCES = ("fmi_slave.py", "fmi_modes.py")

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


def _files():
    """``(path in resources/, source file)`` of every module the FMU carries."""
    return [(name, HERE / name) for name in SOURCES] + [(name, KIT / name) for name in KIT_SOURCES]


def source_digest(n_masses: int, light: bool = False) -> str:
    """Hash of everything that goes into the FMU: stale caches are rebuilt when it changes."""
    import pythonfmu
    from fmu_kit import launcher

    h = hashlib.sha256(f"n={n_masses};pythonfmu={pythonfmu.__version__}".encode())
    for _, path in _files():
        h.update(path.read_bytes())
    for path in (HERE / "build.py", HERE / "docs_page.py", HERE / "README.md", KIT / "build.py"):
        h.update(path.read_bytes())
    h.update(launcher.digest(light))
    return h.hexdigest()[:16]


def build_fmu(out_dir: str | os.PathLike, n_masses: int = 3, cross_check: bool = True,
              light: bool = False) -> Path:
    """Build ``CableFmu.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    By default the FMU is self-contained: it carries the Python runtime its model needs
    (:mod:`fmu_kit.runtime_bundle`) and says ``needsExecutionTool="false"``. With
    ``light`` it relies on the installed Python it was built with, in hosts without one,
    and says ``needsExecutionTool="true"``. A default build that cannot carry the runtime
    raises :class:`NotSelfContained` and writes nothing: it never turns light silently.

    The FMU is written to a temporary name and renamed, so that a reader never
    sees a half-written file. With ``cross_check``, the FMI cross-check files
    ``CableFmu_in.csv``, ``CableFmu_ref.csv``, ``CableFmu_ref.opt`` and
    ``ReadMe.txt`` are written beside it (:func:`plant_fmu.cross_check.write_cross_check`).
    """
    from . import docs_page

    n_masses = masses_arg(n_masses)
    out_dir = Path(out_dir)
    files = _files()
    with new_folder(out_dir), kit.staged_sources("cable_fmu_", files, "cable_config.json", {"n_masses": n_masses}) \
            as (tmp, src):
        entry = "cable_slave.py"
        raw = kit.pythonfmu_build(src / entry, tmp / "raw",
                                  [src / rel for rel, _ in files if rel != entry] + [src / "cable_config.json"],
                                  [rel[:-3] for rel, _ in files], canGetAndSetFMUstate=True,
                                  canSerializeFMUstate=True, needsExecutionTool=light)
        dest = kit.finish_fmu(raw, out_dir, MODEL_NAME, source_digest(n_masses, light), light,
                              complete_model_description, document=docs_page.documentation)
    if cross_check:
        write_cross_check(out_dir, n_masses, MODEL_NAME)
    return dest


def complete_model_description(xml: bytes, sources: str = "") -> bytes:
    """pythonfmu's XML completed with the plant's units and initial dependencies.

    :func:`fmu_kit.build.complete_model_description` with :data:`UNITS`, :func:`unit_of` and each
    output's initial value depending on its ``<name>_start``.
    """
    return kit.complete_model_description(xml, sources, UNITS, unit_of, lambda name: [name + "_start"])


def unit_of(name: str) -> str:
    """The unit of the plant's variable ``name``."""
    if name == "u" or name[0] == "d":
        return "N"
    if name in ("m_c", "k", "g", "c"):
        return {"m_c": "kg", "k": "N/m", "g": "m/s2", "c": "N.s/m"}[name]
    return "m/s" if name.startswith("v") else "m"
