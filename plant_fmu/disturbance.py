"""Build the disturbance source of the exported system, ``CableDisturbance.fmu`` (outputs d1..dN = 0).

The same steps as the plant's build (:mod:`fmu_kit.build`: staging, pythonfmu, the
modelDescription's completion and content GUID, the launcher and the self-contained runtime),
for the model :mod:`plant_fmu.cable_disturbance`. ``cosim export`` wires it
``disturbance.d_i -> plant.d_i``, so that every input of the plant is connected in the SSD.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from fmu_kit import build as kit

HERE = Path(__file__).parent
KIT = Path(kit.__file__).parent
MODEL_NAME = "CableDisturbance"
ENTRY = "cable_disturbance_slave.py"
CONFIG_FILE = "disturbance_config.json"  # cable_disturbance.CONFIG_FILE


def _files():
    return [(name, HERE / name) for name in (ENTRY, "cable_disturbance.py")] + \
           [(name, KIT / name) for name in ("fmi_slave.py", "fmi_modes.py")]


def source_digest(n_masses: int, light: bool = False) -> str:
    """Hash of everything that goes into the FMU: stale caches are rebuilt when it changes."""
    import pythonfmu
    from fmu_kit import launcher

    h = hashlib.sha256(f"n={n_masses};pythonfmu={pythonfmu.__version__}".encode())
    for path in [p for _, p in _files()] + [HERE / "disturbance.py", KIT / "build.py"]:
        h.update(path.read_bytes())
    h.update(launcher.digest(light))
    return h.hexdigest()[:16]


def build_disturbance_fmu(out_dir: str | os.PathLike, n_masses: int = 3, light: bool = False) -> Path:
    """Build ``CableDisturbance.fmu`` for ``n_masses`` into ``out_dir`` and return its path (self-contained
    unless ``light``, as :func:`plant_fmu.build.build_fmu`)."""
    n_masses = kit.masses_arg(n_masses)
    out_dir, files = Path(out_dir), _files()
    with kit.new_folder(out_dir), kit.staged_sources("cable_disturbance_", files, CONFIG_FILE,
                                                     {"n_masses": n_masses}) as (tmp, src):
        raw = kit.pythonfmu_build(src / ENTRY, tmp / "raw", [src / rel for rel, _ in files if rel != ENTRY]
                                  + [src / CONFIG_FILE], [rel[:-3] for rel, _ in files], needsExecutionTool=light)

        def complete(xml: bytes, sources: str) -> bytes:
            return kit.complete_model_description(xml, sources, {"N": {"kg": 1, "m": 1, "s": -2}},
                                                  lambda name: "N", lambda name: [])

        return kit.finish_fmu(raw, out_dir, MODEL_NAME, source_digest(n_masses, light), light, complete)
