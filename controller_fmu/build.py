"""Build the controller FMU, ``CableController.fmu``, with :mod:`fmu_kit`'s build steps, launcher and runtime.

pythonfmu packs the slave (:mod:`controller_fmu.slave` with its parameter table
:mod:`controller_fmu.parameters`, entry module ``controller_slave.py``) with the
:mod:`controller` library, the two plant modules it imports (``plant_fmu/cable_model.py``,
``cable_core.py``) and the FMI glue (``fmu_kit/fmi_slave.py``, ``fmi_modes.py``) in ``resources/``,
staged by :func:`fmu_kit.build.staged_sources`; :func:`fmu_kit.build.finish_fmu` then completes the modelDescription (units, initial
dependencies, content GUID, version), installs the launcher (the generic proxy: the
controller shares no fast-path descriptor) and the self-contained runtime, which here also
carries numpy (``numpy.libs``: OpenBLAS, libgfortran, libquadmath, and libz; no scipy). The
parameters' start values, in ``resources/controller_config.json``, are the paper's scenario
unless :func:`build_controller_fmu` is given others (:func:`start_values`).
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from fmu_kit.build import (complete_model_description, finish_fmu, masses_arg, new_folder, pythonfmu_build,
                           staged_sources)

from .parameters import CONFIG_FILE, PARAMETERS, parameter_values
from .slave import MODEL_NAME

__all__ = ["build_controller_fmu", "source_digest", "start_values", "MODEL_NAME"]

HERE = Path(__file__).parent
ROOT = HERE.parent
ENTRY = "controller_slave.py"
# what goes into resources/ besides the entry module: (folder, files; None for every .py)
SOURCES = (("controller_fmu", ("__init__.py", "parameters.py", "slave.py")), ("controller", None),
           ("plant_fmu", ("__init__.py", "cable_model.py", "cable_core.py")),
           ("fmu_kit", ("__init__.py", "fmi_slave.py", "fmi_modes.py")))
# third-party packages the model imports, carried by the self-contained FMU
PACKAGES = ("numpy",)
UNITS = {
    "1": {},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m2": {"m": 2},
    "m2/s2": {"m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "kg": {"kg": 1},
    "N/m": {"kg": 1, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "Hz": {"s": -1},
}
# an output's initial value (after fmi2ExitInitializationMode) depends on these parameters
INITIAL_DEPENDENCIES = {"u": ["u0"], "F_ref": ["F0", "t0"]}
# the outputs' units (the parameters' are in the slave's table)
UNIT_OF = {"u": "N", "F_ref": "m"}
# sigma = e^(2N-1) + ... (eq. (24)), and its layers, in m/s^(2N-1); the gains W, W_r in m/s^(2N)
SIGMA_LIKE, SIGMA_RATE = ("sigma", "mu", "mu_r"), ("W", "W_r")


def _per_second(power: int) -> str:
    """The unit m/s^power (``m``, ``m/s``, ``m/s5``)."""
    return "m" if power == 0 else "m/s" if power == 1 else f"m/s{power}"


def units(n: int) -> dict:
    """The unit definitions of the FMU for ``n`` masses: :data:`UNITS` and those of sigma and W."""
    return {**UNITS, **{_per_second(k): {"m": 1, "s": -k} for k in (2 * n - 1, 2 * n)}}


def unit_of(name: str, n: int) -> str:
    """The unit of variable ``name`` of the FMU for ``n`` masses."""
    if name in SIGMA_LIKE or name in SIGMA_RATE:
        return _per_second(2 * n - 1 + (name in SIGMA_RATE))
    if name in UNIT_OF:
        return UNIT_OF[name]
    if name in PARAMETERS:
        return PARAMETERS[name].unit
    return "m" if name[0] == "y" else "m/s"


def _files():
    """``(path in resources/, source file)`` of every module the FMU carries, the entry module first."""
    yield ENTRY, HERE / ENTRY
    for folder, names in SOURCES:
        paths = sorted((ROOT / folder).glob("*.py")) if names is None else [ROOT / folder / n for n in names]
        for path in paths:
            yield f"{folder}/{path.name}", path


def source_digest(n_masses: int, start: dict | None = None, light: bool = False) -> str:
    """Hash of everything that goes into the FMU (sources, start values, launcher, numpy): stale caches are rebuilt."""
    import numpy
    import pythonfmu
    from fmu_kit import launcher

    h = hashlib.sha256(f"n={n_masses};pythonfmu={pythonfmu.__version__};numpy={numpy.__version__}".encode())
    h.update(json.dumps(start or {}, sort_keys=True).encode())
    for _, path in _files():
        h.update(path.read_bytes())
    h.update((HERE / "build.py").read_bytes())
    h.update((ROOT / "fmu_kit" / "build.py").read_bytes())
    h.update(launcher.digest(light))
    return h.hexdigest()[:16]


def start_values(scenario) -> dict:
    """The parameters' start values of a resolved scenario (:class:`cosim.scenario.load.Scenario`).

    The controller's settings, its model (``m_c``, ``k``, ``g``), the reference (``F0`` and
    ``segments``), the step ``h`` and start ``t0``, ``initial.u`` (``u0``) and the actuator
    (``u_max``, ``du_max``). Infinite values are written ``"inf"`` (JSON).
    """
    out = parameter_values(scenario.controller, scenario.model, h=scenario.simulation.step,
                           t0=scenario.simulation.start, u0=scenario.initial.u, F0=scenario.reference.F0,
                           segments=scenario.reference.segments, u_max=scenario.actuator.u_max,
                           du_max=scenario.actuator.du_max)
    return {k: (str(v) if isinstance(v, float) and math.isinf(v) else v) for k, v in out.items()}


def build_controller_fmu(out_dir, n_masses: int = 3, start: dict | None = None, light: bool = False) -> Path:
    """Build ``CableController.fmu`` for ``n_masses`` masses into ``out_dir`` and return its path.

    Parameters
    ----------
    out_dir : path-like
        Folder of the FMU (made if missing).
    n_masses : int
        N: the inputs ``y1..yN``, the outputs ``v1_hat..vN_hat``.
    start : dict, optional
        Parameter name -> start value (:func:`start_values` of a scenario); the paper's by default.
    light : bool
        Leave the Python runtime out, as ``cosim build --light``: hosts without Python of their
        own then need the Python (with numpy) this build ran with.
    """
    n_masses = masses_arg(n_masses)
    unknown = sorted(set(start or {}) - set(PARAMETERS))
    if unknown:
        raise ValueError(f"start: unknown parameters {', '.join(unknown)}; allowed: {', '.join(PARAMETERS)}")
    out_dir = Path(out_dir)
    config = {"n_masses": n_masses, "start": start or {}}
    with new_folder(out_dir), staged_sources("controller_fmu_", _files(), CONFIG_FILE, config) as (tmp, src):
        # one communication step only: h (the controller samples at h, CONTRACTS C3)
        raw = pythonfmu_build(src / ENTRY, tmp / "raw", [src / folder for folder, _ in SOURCES] + [src / CONFIG_FILE],
                              [ENTRY[:-3]], needsExecutionTool=light, canHandleVariableCommunicationStepSize=False)

        def complete(xml: bytes, sources: str) -> bytes:
            return complete_model_description(xml, sources, units=units(n_masses),
                                              unit_of=lambda name: unit_of(name, n_masses),
                                              initial_dependencies=lambda name: INITIAL_DEPENDENCIES.get(name, []))

        return finish_fmu(raw, out_dir, MODEL_NAME, source_digest(n_masses, start, light), light,
                          complete, packages=PACKAGES)
