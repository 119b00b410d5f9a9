"""The package's one build step beyond pyproject.toml (which holds all metadata): the FMU launcher.

``pip wheel .`` and ``pip install .`` (also from the sdist) compile fmu_kit/launcher's C
sources once, into the package (``fmu_kit/launcher/cable-launcher.so``; see
fmu_kit/launcher/compile.py), and the same sources with fmu_kit/fmi3/fmi3.c as the FMI 3.0
launcher (``fmu_kit/fmi3/cable-launcher3.so``; fmu_kit/fmi3/compile.py), so that building an
FMU later, FMI 2.0 or 3.0, needs no C compiler. The
launcher links no libpython and needs glibc only, but takes ``PyConfig``'s layout from this
Python's headers: the wheel is tagged for this CPython minor version, no ABI, and the
manylinux floor of the glibc symbol versions the binary really needs, e.g.
``cp311-none-manylinux_2_14_x86_64``. Without a compiler or Python's headers the package
is built without it (a pure wheel) and an FMU build compiles the launcher itself. An
editable install (``pip install -e .``) compiles nothing: FMU builds compile from the checkout.
"""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.dist import Distribution

try:  # setuptools >= 70.1 has its own; before, the wheel package's (absent: an sdist is built, no wheel)
    from setuptools.command.bdist_wheel import bdist_wheel
except ImportError:  # pragma: no cover
    try:
        from wheel.bdist_wheel import bdist_wheel
    except ImportError:
        bdist_wheel = None

HERE = Path(__file__).parent
LAUNCHER = Path("fmu_kit", "launcher")
FMI3 = Path("fmu_kit", "fmi3")


def _load(name: str, path: Path):
    """A module of the package by its file, without importing the package (numpy is not here)."""
    spec = importlib.util.spec_from_file_location(name, HERE / path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


compile_ = _load("_cable_launcher_compile", LAUNCHER / "compile.py")
compile3 = _load("_cable_launcher3_compile", FMI3 / "compile.py")  # after compile_, which it uses


class BuildPy(build_py):
    """build_py, then the FMI 2.0 and 3.0 launchers compiled into the built package (not for an editable install)."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for what, module, folder in (("FMU launcher", compile_, LAUNCHER), ("FMI 3.0 launcher", compile3, FMI3)):
            why = module.build_prebuilt(Path(self.build_lib) / folder)
            if why:
                print(f"cable-cosim: the package carries no compiled {what}: {why}; an FMU build will "
                      f"compile it", file=sys.stderr)


def launcher_expected() -> bool:
    """Whether build_py will compile the launcher here (else the wheel is pure)."""
    return compile_.supported() is None and compile_.find_compiler() is not None \
        and bool(compile_.python_include_flags())


class BinaryDistribution(Distribution):
    """Platform-specific when it carries the launcher: installed to platlib, a platform wheel."""

    def has_ext_modules(self):
        return launcher_expected()


class BdistWheel(bdist_wheel or object):
    """The platform wheel's tag: what the launcher binary needs."""

    def get_tag(self):
        if self.root_is_pure:
            return super().get_tag()
        build_lib = Path(self.get_finalized_command("build_py").build_lib)
        binaries = [build_lib / LAUNCHER / compile_.PREBUILT, build_lib / FMI3 / compile3.PREBUILT]
        binaries = [b for b in binaries if b.is_file()]
        if not binaries:  # an editable install: build_py compiled nothing (a failed compile raised)
            return super().get_tag()
        elf = _load("_cable_elf", Path("fmu_kit", "elf.py"))
        glibc = [tuple(map(int, re.findall(r"\d+", v))) for binary in binaries
                 for lib, versions in elf.needed_versions(binary).items() for v in versions if v.startswith("GLIBC_")]
        major, minor = max(glibc, default=(2, 5))[:2]
        return f"cp{sys.version_info[0]}{sys.version_info[1]}", "none", f"manylinux_{major}_{minor}_x86_64"


setup(distclass=BinaryDistribution,
      cmdclass={"build_py": BuildPy, **({"bdist_wheel": BdistWheel} if bdist_wheel else {})})
