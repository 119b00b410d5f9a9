"""Which cable-cosim a process runs: its version and a fingerprint of its installed sources.

A sweep's rows are comparable only when every worker ran the same code as the client. The
version alone does not say so (a patched copy keeps its version), so each process also hashes
the files of the five packages as installed (:data:`PACKAGES`, the files a wheel ships:
:data:`SUFFIXES`), once, and a worker whose fingerprint differs from the client's is refused
(:mod:`cosim.study.cluster`; the local pool's workers lose the run, :func:`cosim.study.pools.run_one`).
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

PACKAGES = ("fmu_kit", "plant_fmu", "controller", "controller_fmu", "cosim")
SUFFIXES = (".py", ".c", ".h", ".toml")
SHOWN = 12  # hex digits of a fingerprint in messages


def _files(package: str) -> list[tuple[str, Path]]:
    """``(name inside the package, path)`` of every source file of ``package`` as installed."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return []
    root = Path(next(iter(spec.submodule_search_locations)))
    found = [p for p in root.rglob("*") if p.suffix in SUFFIXES and "__pycache__" not in p.parts and p.is_file()]
    return sorted((f"{package}/{p.relative_to(root).as_posix()}", p) for p in found)


@functools.lru_cache(maxsize=1)
def fingerprint() -> str:
    """SHA-256 (hex) of every installed source file of :data:`PACKAGES`, names and contents; computed once."""
    h = hashlib.sha256()
    for package in PACKAGES:
        for name, path in _files(package):
            h.update(name.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def identity() -> tuple[str, str]:
    """``(version, fingerprint)`` of this process's cable-cosim (read once per process)."""
    from fmu_kit.build import package_version

    return package_version(), fingerprint()


def described(ident: tuple[str, str]) -> str:
    """``cable-cosim 0.1.0, sources 1a2b3c4d5e6f``."""
    version, fp = ident
    return f"cable-cosim {version}, sources {fp[:SHOWN]}"
