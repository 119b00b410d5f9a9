"""The plant and controller FMUs, built on demand into a cache keyed by a hash of their sources."""
from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """``$CABLE_COSIM_CACHE``, else ``$XDG_CACHE_HOME/cable-cosim``, else ``~/.cache/cable-cosim``."""
    if os.environ.get("CABLE_COSIM_CACHE"):
        return Path(os.environ["CABLE_COSIM_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "cable-cosim"


def _intact(path: Path) -> bool:
    """A readable zip whose entries all pass their CRC (a damaged cache entry is rebuilt)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return z.testzip() is None and "modelDescription.xml" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def ensure_fmu(n_masses: int = 3, allow_light: bool = False, start: dict | None = None) -> Path:
    """Path of an up-to-date ``CableFmu.fmu`` for ``n_masses``, building it if missing or stale.

    The file name carries a hash of the plant sources, the launcher and the pythonfmu
    version, so an FMU older than the sources is never used; a damaged one is rebuilt. Concurrent callers (sweep
    workers) may both build; each renames its own complete file into place. The FMU is the
    self-contained one; when it cannot be built, :class:`~cosim.errors.CosimError` (one line:
    the cause and ``--light``), or with ``allow_light`` (``cosim run``, ``sweep``, ``export``) the
    light FMU, with one warning line saying what the run loses.

    With ``start`` (name -> value), the plant whose parameters and inputs start at those values
    (:func:`plant_fmu.started.build_started_fmu`, ``cosim export``), cached apart
    (``CableFmu-n3-started-*``); without, the FMU ``cosim build`` writes.
    """
    from plant_fmu.build import build_fmu, source_digest

    if start is not None:
        from plant_fmu import started

        def cached(light: bool) -> Path:
            name = f"CableFmu-n{n_masses}{LIGHT[light]}-started-{started.source_digest(n_masses, start, light)}.fmu"
            return _cached(cache_dir() / name, lambda folder: started.build_started_fmu(folder, n_masses, start, light))

        return _self_contained(cached, allow_light)

    def cached(light: bool) -> Path:
        target = cache_dir() / f"CableFmu-n{n_masses}{LIGHT[light]}-{source_digest(n_masses, light)}.fmu"
        return _cached(target, lambda folder: build_fmu(folder, n_masses, cross_check=False, light=light))

    return _self_contained(cached, allow_light)


def ensure_fmu3(n_masses: int = 3) -> Path:
    """Path of an up-to-date ``CableFmu3.fmu`` (FMI 3.0) for ``n_masses``, cached as :func:`ensure_fmu`.

    Self-contained only (there is no light FMI 3.0 FMU): :class:`~cosim.errors.CosimError` if it cannot be built.
    """
    from plant_fmu.fmi3_build import build_fmu3, source_digest

    target = cache_dir() / f"CableFmu3-n{n_masses}-{source_digest(n_masses)}.fmu"
    return checked_build(_cached, target, lambda folder: build_fmu3(folder, n_masses, cross_check=False))


def ensure_controller_fmu(n_masses: int = 3, start: dict | None = None, allow_light: bool = False) -> Path:
    """Path of an up-to-date ``CableController.fmu`` for ``n_masses`` and the parameters' ``start`` values.

    ``start`` is :func:`controller_fmu.build.start_values` of a scenario (the paper's when None).
    Cached as :func:`ensure_fmu`: the file name carries a hash of the controller's and the
    plant's sources, the launcher, the numpy version and the start values.
    """
    from controller_fmu.build import build_controller_fmu, source_digest

    def cached(light: bool) -> Path:
        target = cache_dir() / f"CableController-n{n_masses}{LIGHT[light]}-{source_digest(n_masses, start, light)}.fmu"
        return _cached(target, lambda folder: build_controller_fmu(folder, n_masses, start, light=light))

    return _self_contained(cached, allow_light)


def ensure_disturbance_fmu(n_masses: int = 3, allow_light: bool = False) -> Path:
    """Path of an up-to-date ``CableDisturbance.fmu`` (outputs d1..dN = 0, the exported system's
    source of the plant's disturbance inputs; :mod:`plant_fmu.disturbance`), cached as :func:`ensure_fmu`."""
    from plant_fmu.disturbance import build_disturbance_fmu, source_digest

    def cached(light: bool) -> Path:
        target = cache_dir() / f"CableDisturbance-n{n_masses}{LIGHT[light]}-{source_digest(n_masses, light)}.fmu"
        return _cached(target, lambda folder: build_disturbance_fmu(folder, n_masses, light=light))

    return _self_contained(cached, allow_light)


# a light FMU's cache entries are a kind of their own (kept and pruned apart)
LIGHT = {False: "", True: "-light"}


def checked_build(build, *args, **kwargs) -> Path:
    """``build(*args, **kwargs)`` (a plant or controller FMU build); a default build that cannot be
    self-contained raises :class:`~cosim.errors.CosimError` with its one line (exit 1 in the CLI)."""
    from fmu_kit.build import NotSelfContained

    from .errors import CosimError

    try:
        return build(*args, **kwargs)
    except NotSelfContained as e:
        raise CosimError(str(e)) from None


def _self_contained(cached, allow_light: bool) -> Path:
    """``cached(False)``, the self-contained FMU; else, with ``allow_light``, ``cached(True)`` and one warning."""
    from fmu_kit.build import NotSelfContained

    if not allow_light:
        return checked_build(cached, False)
    try:
        return cached(False)
    except NotSelfContained as e:
        log.warning("%s: this run uses the light FMU, which runs only where this Python (%s) is installed; "
                    "hosts and machines without it cannot load that FMU", e.cause, sys.executable)
        return cached(True)


def fmu_kind(path) -> str:
    """What metrics.json records of the plant FMU a run stepped: ``"self-contained"``, ``"light"``,
    or ``"none"`` (no FMU: the ``inprocess`` backend steps the model's Python directly)."""
    import zipfile

    if path is None:
        return "none"
    with zipfile.ZipFile(path) as z:
        text = z.read("modelDescription.xml").decode()
    return "light" if 'needsExecutionTool="true"' in text else "self-contained"


KEEP = 4  # cache entries kept per FMU and N: the most recently used


def _cached(target: Path, build) -> Path:
    """``target`` if it is there and intact, else ``build(folder)``'s FMU renamed to it.

    Either way ``target`` becomes the most recently used entry of its kind (``CableFmu-n3-``,
    ``CableController-n3-``, ...); of the others, all but the ``KEEP - 1`` used last are
    deleted, so that the cache does not grow with every version of the sources.
    """
    if target.is_file() and _intact(target):
        _touch(target)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
            os.replace(build(tmp), target)
    _prune(target)
    return target


def _touch(path: Path) -> None:
    try:
        os.utime(path)
    except OSError:  # a read-only cache: the entry is used, only not marked
        pass


def _prune(target: Path) -> None:
    """Delete the entries of ``target``'s kind beyond the ``KEEP`` used last (``target`` stays)."""
    kind = target.name.rsplit("-", 1)[0] + "-"

    def used(path: Path) -> float:
        try:
            return path.stat().st_mtime
        except OSError:  # deleted meanwhile
            return -1.0

    # of this kind only: CableFmu-n3-* also matches the light entries CableFmu-n3-light-*
    others = sorted((p for p in target.parent.glob(f"{kind}*.fmu") if p != target and p.name.rsplit("-", 1)[0] + "-" == kind),
                    key=used, reverse=True)
    for path in others[KEEP - 1:]:
        try:
            path.unlink()
        except OSError:  # deleted by a concurrent caller, or a read-only cache
            pass
