"""Build the loop FMU, ``CableLoop.fmu``, with :mod:`fmu_kit`'s build steps, launcher and runtime.

pythonfmu packs the slave (:mod:`loop_fmu.slave`, entry module ``loop_slave.py``) with what the
controller FMU carries (:data:`controller_fmu.build.SOURCES`: the controller FMU's slave and
parameter table, the :mod:`controller` library, the plant's model ``cable_core.py`` and
``cable_model.py``, the FMI glue); :func:`fmu_kit.build.finish_fmu` completes the
modelDescription (units, initial dependencies, content GUID, version), installs the launcher
(the generic proxy) and the self-contained runtime with numpy, so ``needsExecutionTool="false"``.
The start values go into ``resources/controller_config.json`` (the controller's, read by its
slave) and ``resources/loop_config.json`` (the plant's); the modelDescription's ``start``
attributes are those values written by ``repr``, and the GUID follows them: the same values,
the same bytes.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import controller_fmu.build as ctrl_build
from controller_fmu.parameters import CONFIG_FILE as CONTROLLER_CONFIG
from controller_fmu.parameters import PARAMETERS
from fmu_kit.build import complete_model_description, finish_fmu, masses_arg, new_folder, pythonfmu_build, staged_sources
from plant_fmu import build as plant_build
from plant_fmu.started import exact_starts

from .slave import CONFIG_FILE, CONTROLLER, MODEL_NAME, PLANT, plant_names

__all__ = ["build_loop_fmu", "source_digest", "MODEL_NAME"]

HERE = Path(__file__).parent
ROOT = HERE.parent
ENTRY = "loop_slave.py"
LOOP_SOURCES = ("__init__.py", "slave.py")
# the folders below resources/: this package and the controller FMU's
FOLDERS = ("loop_fmu", *(folder for folder, _ in ctrl_build.SOURCES))
# an output's initial value (after fmi2ExitInitializationMode) depends on these parameters
INITIAL_DEPENDENCIES = {"u": [CONTROLLER + "u0"], "F_ref": [CONTROLLER + "F0", CONTROLLER + "t0"]}


def _files():
    """``(path in resources/, source file)`` of every module the FMU carries: the entry module, this
    package's slave, and what the controller FMU carries but its entry module."""
    yield ENTRY, HERE / ENTRY
    for name in LOOP_SOURCES:
        yield f"loop_fmu/{name}", HERE / name
    yield from (f for f in ctrl_build._files() if f[0] != ctrl_build.ENTRY)


def source_digest(n_masses: int, plant: dict, controller: dict, light: bool = False) -> str:
    """Hash of everything in the FMU: the controller FMU's digest (its sources, start values, launcher,
    numpy), this package and the plant's start values."""
    h = hashlib.sha256(ctrl_build.source_digest(n_masses, controller, light).encode())
    h.update(json.dumps(plant, sort_keys=True).encode())
    for _, path in _files():
        h.update(path.read_bytes())
    h.update((HERE / "build.py").read_bytes())
    return h.hexdigest()[:16]


def unit_of(name: str, n: int) -> str:
    """The unit of variable ``name``: the plant's for ``plant.*``, ``y<i>`` and ``d<i>``, else the controller's."""
    if name.startswith(PLANT):
        return plant_build.unit_of(name[len(PLANT):])
    if name.startswith(CONTROLLER):
        return ctrl_build.unit_of(name[len(CONTROLLER):], n)
    return plant_build.unit_of(name) if name[0] in "yd" else ctrl_build.unit_of(name, n)


def _plant_start(n: int, plant: dict) -> dict:
    allowed = plant_names(n)
    unknown = sorted(set(plant) - set(allowed))
    if unknown:
        raise ValueError(f"plant: unknown variables {', '.join(unknown)}; allowed: {', '.join(allowed)}")
    bad = [k for k, v in plant.items() if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
    if bad:
        raise ValueError(f"plant: {bad[0]} = {plant[bad[0]]!r} must be a finite number")
    return {k: float(plant[k]) for k in allowed if k in plant}


def build_loop_fmu(out_dir, n_masses: int = 3, plant: dict | None = None, controller: dict | None = None,
                   document=None, light: bool = False) -> Path:
    """Build ``CableLoop.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    Parameters
    ----------
    plant : dict, optional
        The plant's start values (:func:`loop_fmu.slave.plant_names`: ``m_c``, ``k``, ``g``, ``c``,
        ``y<i>_start``, ``v<i>_start``); the defaults at rest in the equilibrium of F = 6 m otherwise.
    controller : dict, optional
        The controller's parameters (:func:`controller_fmu.build.start_values`); the paper's otherwise.
    document : callable, optional
        ``document(model_description, host_requirements) -> {zip path: bytes}``, the documentation.
    light : bool
        Leave the Python runtime out (as ``cosim build --light``).
    """
    n_masses = masses_arg(n_masses)
    plant, controller = _plant_start(n_masses, plant or {}), dict(controller or {})
    unknown = sorted(set(controller) - set(PARAMETERS))
    if unknown:
        raise ValueError(f"controller: unknown parameters {', '.join(unknown)}; allowed: {', '.join(PARAMETERS)}")
    out_dir = Path(out_dir)
    config = {"n_masses": n_masses, "plant": plant}
    with new_folder(out_dir), staged_sources("loop_fmu_", _files(), CONFIG_FILE, config) as (tmp, src):
        (src / CONTROLLER_CONFIG).write_text(json.dumps({"n_masses": n_masses, "start": controller}))
        raw = pythonfmu_build(src / ENTRY, tmp / "raw",
                              [src / f for f in FOLDERS] + [src / CONFIG_FILE, src / CONTROLLER_CONFIG],
                              [ENTRY[:-3]], needsExecutionTool=light, canHandleVariableCommunicationStepSize=False)
        starts = {PLANT + k: v for k, v in plant.items()}
        starts.update({CONTROLLER + k: float(v) for k, v in controller.items()
                       if PARAMETERS[k].kind.__name__ == "Real" and not isinstance(v, str)})

        def complete(xml: bytes, sources: str) -> bytes:
            return complete_model_description(exact_starts(xml, starts), sources,
                                              units={**ctrl_build.units(n_masses), **plant_build.UNITS},
                                              unit_of=lambda name: unit_of(name, n_masses),
                                              initial_dependencies=lambda name: _initial(name))

        return finish_fmu(raw, out_dir, MODEL_NAME, source_digest(n_masses, plant, controller, light), light,
                          complete, packages=ctrl_build.PACKAGES, document=document)


def _initial(name: str) -> list[str]:
    """The parameters an output's initial value depends on."""
    if name[0] == "y":
        return [f"{PLANT}{name}_start"]
    return INITIAL_DEPENDENCIES.get(name, [])
