"""What the self-contained FMU carries: the Python runtime its model needs (issue 11).

A host without Python of its own (a C program, fmusim, the FMU Compliance Checker)
gets the interpreter from the FMU itself. :func:`add_runtime` puts into the FMU

- the build's shared libpython, stripped: ``binaries/linux64/libpython3.11.so.1.0``;
- the standard-library modules the model imports, compiled, in one stored zip:
  ``binaries/linux64/python3.11/stdlib.zip``;
- the extension modules among them whose libraries are glibc's own:
  ``binaries/linux64/python3.11/lib-dynload/``;
- only when the build names them (``packages``, e.g. the controller FMU's numpy): whole
  third-party packages, compiled and pruned (no tests, f2py, headers, stubs), with the
  libraries their wheel vendors (``numpy.libs``: OpenBLAS, libgfortran, libquadmath) and
  those libraries' own needs beyond glibc and the C++ runtime (libz):
  ``binaries/linux64/python3.11/site-packages/``.

Which modules the model imports is measured, not guessed (:mod:`fmu_kit.closure`): :func:`import_closure` runs
the FMU's own ``resources/`` in a child ``python -I -S`` that instantiates the slave and
drives it through every kind of call, then reads ``sys.modules``. Every encoding is
added (a host may run in any locale). :func:`check_bundle` then drives the slave again
with nothing but ``resources/`` and the bundle on ``sys.path``.

:func:`host_floor` (:mod:`fmu_kit.elf`) reads, from the ELF files themselves, the highest ``GLIBC_`` and
``GLIBCXX_`` symbol versions that each shipped binary needs: the oldest Linux the FMU
runs on.
"""
from __future__ import annotations

import importlib.machinery
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .closure import (CHILD_MODULES, GLIBC_LIBRARIES, NOT_SHIPPED, BundleError, needs_beyond,  # noqa: F401
                      stdlib_dirs, check_bundle, import_closure, package_dir, shared_libpython, unshippable_extensions)
from .elf import (PLATFORM_DIR, describe_floor, host_floor, needed_libraries, needed_versions,  # noqa: F401
                  soname)

# a zip entry's time: a fixed one, so that the same sources give the same bytes
ZIP_TIME = (1980, 1, 1, 0, 0, 0)

__all__ = ["BundleError", "Runtime", "add_runtime", "package_dir", "import_closure", "check_bundle", "shared_libpython",
           "runtime_layout", "needed_libraries", "needed_versions", "host_floor", "describe_floor",
           "unshippable_extensions", "compile_sources", "PLATFORM_DIR"]

# libraries a host has wherever pythonfmu's wrapper loads (it needs them itself): a shipped
# third-party package may need them too
CXX_RUNTIME = frozenset({"libstdc++.so.6", "libgcc_s.so.1"})
# parts of a shipped third-party package that its model never imports
PACKAGE_DROPPED_DIRS = frozenset({"tests", "testing", "f2py", "distutils", "include", "_pyinstaller",
                                  "__pycache__"})


@dataclass(frozen=True)
class Runtime:
    """What :func:`add_runtime` put into the FMU (zip paths) and what it left out, with why."""

    libpython: str
    home: str
    stdlib: str
    dynload: str
    modules: tuple[str, ...]
    extensions: tuple[str, ...]
    left_out: tuple[tuple[str, str], ...]
    site: str = ""
    packages: tuple[str, ...] = ()


def runtime_layout(libpython_name: str) -> dict[str, str]:
    """Zip paths of the bundled runtime: ``libpython``, ``home``, ``stdlib`` (the zip), ``dynload``."""
    home = f"{PLATFORM_DIR}/python{sys.version_info.major}.{sys.version_info.minor}"
    return {"libpython": f"{PLATFORM_DIR}/{libpython_name}", "home": home,
            "stdlib": f"{home}/stdlib.zip", "dynload": f"{home}/lib-dynload", "site": f"{home}/site-packages"}


# -- what goes into the zip --------------------------------------------------------------------

def _classify(modules: dict[str, str], resources: Path,
              packages: tuple[str, ...] = ()) -> tuple[dict[str, Path], dict[str, Path]]:
    """Split the closure into pure-Python stdlib modules and extension modules (name -> file).

    Built-in modules need nothing; the model's own files are in ``resources``, those of the
    allowed third-party ``packages`` in their folders (shipped whole). Anything else outside the
    standard library is an error: the FMU ships only the standard library and those packages.
    """
    stdlib, dynload = stdlib_dirs()
    resources = resources.resolve()
    allowed = [package_dir(p) for p in packages]
    pure, ext = {}, {}
    outside = []
    for name, file in sorted(modules.items()):
        if not file:
            continue
        path = Path(file).resolve()
        if path.is_relative_to(resources) or any(path.is_relative_to(d) for d in allowed):
            continue
        if path.name.split(".")[0] not in (name.rpartition(".")[2], "__init__") or name.startswith("_frozen_importlib"):
            continue  # a module known under another name too (_frozen_importlib_external)
        if path.is_relative_to(dynload) or (path.suffix == ".so" and path.is_relative_to(stdlib)):
            ext[name] = path
        elif path.is_relative_to(stdlib) and "site-packages" not in path.parts and path.suffix == ".py":
            pure[name] = path
        else:
            outside.append(f"{name} ({path})")
    if outside:
        raise BundleError("the FMU's model imports modules from outside the standard library, which a "
                          f"self-contained FMU cannot carry: {', '.join(outside)}")
    return pure, ext


def _all_encodings() -> dict[str, Path]:
    """Every module of the ``encodings`` package (a host process may run in any locale)."""
    stdlib, _ = stdlib_dirs()
    folder = stdlib / "encodings"
    return {f"encodings.{p.stem}" if p.stem != "__init__" else "encodings": p for p in sorted(folder.glob("*.py"))}


def _encoding_extensions() -> dict[str, Path]:
    """The CJK codecs' extension modules, which some of those encodings import."""
    _, dynload = stdlib_dirs()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    names = ["_multibytecodec"] + [f"_codecs_{k}" for k in ("cn", "hk", "iso2022", "jp", "kr", "tw")]
    return {n: dynload / f"{n}{suffix}" for n in names if (dynload / f"{n}{suffix}").is_file()}


def _pyc_name(name: str, source: Path) -> str:
    """The zip path of the stdlib module ``name`` (from ``source``) compiled: ``json/__init__.pyc``."""
    return name.replace(".", "/") + ("/__init__" if source.name == "__init__.py" else "") + ".pyc"


# Run as `python -S -s -c COMPILER` with a JSON list of [source, cfile, dfile] on stdin
COMPILER = r'''
import json, py_compile, sys
for source, cfile, dfile in json.load(sys.stdin):
    py_compile.compile(source, cfile=cfile, dfile=dfile, doraise=True, optimize=0,
                       invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
'''


def compile_sources(jobs: dict[str, Path], tmp: Path) -> dict[str, bytes]:
    """``jobs`` (the .pyc's path in the FMU -> source) compiled: unchecked hash-based .pyc files (PEP 552).

    Their bytes depend on the sources only, so that two builds give the same FMU (issue 20):
    no time stamp, and a fresh child interpreter with ``PYTHONHASHSEED=0`` that has imported
    nothing else. In the building process they would not: marshal writes a frozenset
    constant in its iteration order, which depends on the hash seed, and marks an object
    referenced more than once (``FLAG_REF``) by its reference count, which depends on what that
    process holds. Docstrings and asserts are kept (optimisation level 0).
    """
    import json

    out_dir = tmp / "pyc"
    out_dir.mkdir(parents=True, exist_ok=True)
    table = [[str(source), str(out_dir / rel), rel[:-1]] for rel, source in sorted(jobs.items())]
    try:
        run = subprocess.run([sys.executable, "-S", "-s", "-c", COMPILER], input=json.dumps(table), text=True,
                             capture_output=True, env={"PYTHONHASHSEED": "0"}, cwd=tmp, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise BundleError(f"compiling the FMU's modules in a child Python failed: {e}") from None
    if run.returncode != 0:
        raise BundleError(f"compiling the FMU's modules failed: {(run.stderr.strip().splitlines() or ['?'])[-1]}")
    return {rel: (out_dir / rel).read_bytes() for rel in sorted(jobs)}


def _stored_zip(files: dict[str, bytes]) -> bytes:
    """A zip of ``files``, stored (the zipimport of a Python without zlib reads it; the FMU compresses it)."""
    with tempfile.SpooledTemporaryFile() as buf:
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for name in sorted(files):
                z.writestr(zipfile.ZipInfo(name, ZIP_TIME), files[name])
        buf.seek(0)
        return buf.read()


def _strip(path: Path, out: Path) -> None:
    """Copy the shared library ``path`` to ``out`` without its symbol table and debug sections."""
    tool = shutil.which("strip")
    if tool is None:
        raise BundleError("`strip` (GNU binutils) is not on the PATH: without it libpython does not fit "
                          "into the 10 MB an FMU may have")
    run = subprocess.run([tool, "--strip-unneeded", "-o", str(out), str(path)], capture_output=True, text=True)
    if run.returncode != 0:
        raise BundleError(f"strip failed on {path}: {run.stderr.strip()}")


# pythonfmu's package in the FMU imports its builder (argparse, zipfile, shutil, ...) on import,
# which the model never uses at run time: the FMU's copy imports it on first use instead
PYTHONFMU_INIT = "resources/pythonfmu/__init__.py"
EAGER_BUILDER = b"from .builder import FmuBuilder\n"
LAZY_BUILDER = b"""\
def __getattr__(name):
    # cable-cosim: the builder is needed when building an FMU only, not inside one
    if name == "FmuBuilder":
        from .builder import FmuBuilder
        return FmuBuilder
    raise AttributeError(f"module 'pythonfmu' has no attribute {name!r}")
"""


def add_runtime(entries: dict[str, bytes], packages: tuple[str, ...] = ()) -> Runtime:
    """Put the Python runtime that the FMU's model needs into ``entries`` (zip path -> bytes).

    ``packages`` are the third-party packages the model may import (e.g. ``("numpy",)``),
    shipped whole (:func:`_package_files`); by default only the standard library.

    Raises :class:`BundleError` (and changes nothing) when the build's Python has no
    shared libpython, when the model needs modules outside the standard library and
    ``packages``, or when the bundle does not run the model.
    """
    libpython = shared_libpython()
    if not libpython:
        raise BundleError(f"{sys.executable} has no shared libpython (build Python with --enable-shared)")
    libname = soname(Path(libpython)) or Path(libpython).name
    layout = runtime_layout(libname)
    added: dict[str, bytes] = {}
    if EAGER_BUILDER in entries.get(PYTHONFMU_INIT, b""):
        added[PYTHONFMU_INIT] = entries[PYTHONFMU_INIT].replace(EAGER_BUILDER, b"") + LAZY_BUILDER
    with tempfile.TemporaryDirectory(prefix="fmu_runtime_") as tmp:
        tmp = Path(tmp)
        resources = tmp / "resources"
        for name, data in {**entries, **added}.items():
            if name.startswith("resources/"):
                (tmp / name).parent.mkdir(parents=True, exist_ok=True)
                (tmp / name).write_bytes(data)
        closure = import_closure(resources, packages)
        pure, ext = _classify(closure, resources, packages)
        pure.update(_all_encodings())
        ext.update(_encoding_extensions())
        # the stdlib, compiled
        added[layout["stdlib"]] = _stored_zip(compile_sources({_pyc_name(n, p): p for n, p in pure.items()}, tmp))
        # extension modules that need glibc only (and libpython itself), stripped
        allowed = GLIBC_LIBRARIES | {libname}
        shipped, left_out = [], []
        for name, path in sorted(ext.items()):
            why = needs_beyond(path, allowed)
            if why:
                left_out.append((name, why))
                continue
            _strip(path, tmp / path.name)
            added[f"{layout['dynload']}/{path.name}"] = (tmp / path.name).read_bytes()
            shipped.append(name)
        _strip(Path(libpython), tmp / libname)
        added[layout["libpython"]] = (tmp / libname).read_bytes()
        # third-party packages, whole, with their wheels' libraries
        for package in packages:
            for rel, data in _package_files(package, allowed, tmp, closure).items():
                added[f"{layout['site']}/{rel}"] = data
        # the model runs with nothing else
        (tmp / "stdlib.zip").write_bytes(added[layout["stdlib"]])
        dynload = tmp / "lib-dynload"
        dynload.mkdir()
        for name, data in added.items():
            if name.startswith(layout["dynload"] + "/"):
                (dynload / Path(name).name).write_bytes(data)
            elif name.startswith(layout["site"] + "/"):
                (tmp / "site" / name[len(layout["site"]) + 1:]).parent.mkdir(parents=True, exist_ok=True)
                (tmp / "site" / name[len(layout["site"]) + 1:]).write_bytes(data)
        check_bundle(resources, tmp / "stdlib.zip", dynload, tmp / "site" if packages else None)
    entries.update(added)
    return Runtime(libpython=layout["libpython"], home=layout["home"], stdlib=layout["stdlib"],
                   dynload=layout["dynload"], modules=tuple(sorted(pure)), extensions=tuple(shipped),
                   left_out=tuple(left_out), site=layout["site"] if packages else "", packages=tuple(packages))


def _package_files(package: str, allowed: frozenset[str], tmp: Path, closure: dict[str, str]) -> dict[str, bytes]:
    """The files of the third-party ``package`` the FMU carries (path below ``site-packages`` -> bytes).

    Its top-level modules and the subpackages the model imports (``closure``: measured, as for
    the standard library; numpy's ``random``, ``fft``, ``ma`` ... stay out when unused), whole,
    but of the extension modules only those imported (not numpy's ``_simd`` or test modules).
    Its modules compiled (sourceless ``.pyc`` beside where the ``.py`` was: the folder may be
    read-only, nothing is compiled at run time), its extension modules and the libraries its
    wheel vendors in ``<package>.libs`` as they are (a wheel's libraries are stripped already,
    and stripping what auditwheel patched breaks its load commands); not its tests, f2py, headers, stubs (``.pyi``)
    or anything else that is not code. A library one of those needs beyond glibc, libpython
    and the C++ runtime is copied from the build machine into ``<package>.libs`` (found by
    ``$ORIGIN``); anything still missing is a :class:`BundleError`.
    """
    root = package_dir(package)
    libs = root.parent / f"{package}.libs"
    used = {name.split(".")[1] for name in closure if name.startswith(package + ".")}
    out: dict[str, bytes] = {}
    sources: dict[str, Path] = {}
    vendored = {p.name: p for p in sorted(libs.iterdir())} if libs.is_dir() else {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root.parent)
        if not path.is_file() or PACKAGE_DROPPED_DIRS & set(rel.parts[1:-1]) or (len(rel.parts) > 2
                                                                                and rel.parts[1] not in used):
            continue
        if path.suffix == ".py":
            sources[rel.with_suffix(".pyc").as_posix()] = path
        elif path.suffix == ".so" and ".".join([*rel.parts[:-1], path.name.split(".")[0]]) in closure:
            out[rel.as_posix()] = path.read_bytes()
    out.update(compile_sources(sources, tmp / "pkg"))
    # the vendored libraries the shipped modules need, and what those need beyond glibc and the C++ runtime
    base = allowed | CXX_RUNTIME
    queue = sorted({lib for rel in out if rel.endswith(".so") for lib in needed_libraries(root.parent / rel)})
    shipped: dict[str, Path] = {}
    while queue:
        lib = queue.pop()
        if lib in base or lib in shipped:
            continue
        found = vendored.get(lib) or _system_library(lib)
        if found is None:
            raise BundleError(f"the package {package} needs {lib}, which is neither in {libs.name} nor on this machine")
        shipped[lib] = found
        queue += needed_libraries(found)
    for lib, path in sorted(shipped.items()):
        out[f"{libs.name}/{lib}"] = path.read_bytes()
    return out


def _system_library(name: str) -> Path | None:
    """The build machine's shared library ``name`` (as ``ldconfig -p`` lists it), or None."""
    try:
        listing = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        listing = ""
    for line in listing.splitlines():
        head, _, target = line.partition("=>")
        if head.split() and head.split()[0] == name and "x86-64" in head and Path(target.strip()).is_file():
            return Path(target.strip()).resolve()
    return None
