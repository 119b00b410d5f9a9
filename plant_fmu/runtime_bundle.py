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

Which modules the model imports is measured, not guessed: :func:`import_closure` runs
the FMU's own ``resources/`` in a child ``python -I -S`` that instantiates the slave and
drives it through every kind of call, then reads ``sys.modules``. Every encoding is
added (a host may run in any locale). :func:`check_bundle` then drives the slave again
with nothing but ``resources/`` and the bundle on ``sys.path``.

:func:`host_floor` reads, from the ELF files themselves, the highest ``GLIBC_`` and
``GLIBCXX_`` symbol versions that each shipped binary needs: the oldest Linux the FMU
runs on.
"""
from __future__ import annotations

import functools
import importlib.machinery
import re
import shutil
import struct
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["BundleError", "Runtime", "add_runtime", "package_dir", "import_closure", "check_bundle", "shared_libpython",
           "runtime_layout", "needed_libraries", "needed_versions", "host_floor", "describe_floor",
           "unshippable_extensions", "compile_sources", "PLATFORM_DIR"]

PLATFORM_DIR = "binaries/linux64"
# libraries of glibc itself: an extension module that needs only these runs wherever libpython runs
GLIBC_LIBRARIES = frozenset({"libc.so.6", "libm.so.6", "libpthread.so.0", "libdl.so.2", "librt.so.1",
                             "libutil.so.1", "ld-linux-x86-64.so.2"})
# a zip entry's time: a fixed one, so that the same sources give the same bytes
ZIP_TIME = (1980, 1, 1, 0, 0, 0)
# the child's own bookkeeping, not the model's
CHILD_MODULES = frozenset({"__main__"})
# left out on purpose: an FMU must not start programs inside its host's process. (pythonfmu's
# Fmi2Slave calls uuid.uuid1(), whose getnode() would run `ip link`; without subprocess it
# takes a random node, as RFC 4122 allows.)
NOT_SHIPPED = {"subprocess": "an FMU does not start programs in its host's process"}
# libraries a host has wherever pythonfmu's wrapper loads (it needs them itself): a shipped
# third-party package may need them too
CXX_RUNTIME = frozenset({"libstdc++.so.6", "libgcc_s.so.1"})
# parts of a shipped third-party package that its model never imports
PACKAGE_DROPPED_DIRS = frozenset({"tests", "testing", "f2py", "distutils", "include", "_pyinstaller",
                                  "__pycache__"})


class BundleError(RuntimeError):
    """The runtime cannot be bundled: the model needs more than the standard library, or a tool is missing."""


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


def shared_libpython() -> str:
    """The shared libpython of the running interpreter, resolved; '' if there is none.

    The versioned name (``libpython3.11.so.1.0``) comes first: runtime-only installs keep
    only that one. Distributions whose ``python3`` is linked statically (Debian, Ubuntu)
    may still ship the same build as a shared library in the multiarch folder.
    """
    var = sysconfig.get_config_var
    stem = f"libpython{var('LDVERSION') or sysconfig.get_python_version()}"
    names = [n for n in (var("INSTSONAME"), var("LDLIBRARY")) if n and ".so" in n]
    names += [f"{stem}.so.1.0", f"{stem}.so"]
    libdir = Path(var("LIBDIR") or sys.base_prefix + "/lib")
    folders = [libdir]
    if var("MULTIARCH"):
        folders += [libdir / var("MULTIARCH"), Path("/usr/lib") / var("MULTIARCH")]
    for folder in folders:
        for name in names:
            if (folder / name).is_file():
                return str((folder / name).resolve())
    return ""


def runtime_layout(libpython_name: str) -> dict[str, str]:
    """Zip paths of the bundled runtime: ``libpython``, ``home``, ``stdlib`` (the zip), ``dynload``."""
    home = f"{PLATFORM_DIR}/python{sys.version_info.major}.{sys.version_info.minor}"
    return {"libpython": f"{PLATFORM_DIR}/{libpython_name}", "home": home,
            "stdlib": f"{home}/stdlib.zip", "dynload": f"{home}/lib-dynload", "site": f"{home}/site-packages"}


# -- the import closure ------------------------------------------------------------------------

# Run as `python -I -S -c DRIVER resources out blocked only [path ...]`: instantiate the FMU's
# slave as pythonfmu's wrapper does and make every kind of call, then write "name<TAB>file" per
# module. `blocked` (comma-separated) are extension modules the FMU will not carry: they fail
# to import here too, so the model takes the same fallbacks as inside the FMU. With `only` = 1,
# sys.path is only resources and the paths (check_bundle); else the paths (the folders of the
# third-party packages the build allows) come after the standard library. The driver imports
# nothing itself beyond what interpreter start-up already holds.
DRIVER = r'''
import sys
resources, out, blocked, only, paths = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "1", sys.argv[5:]
for name in filter(None, blocked.split(",")):
    sys.modules[name] = None
if only:
    sys.path[:] = paths
    sys.path_importer_cache.clear()
else:
    sys.path.extend(paths)
sys.path.insert(0, resources)
with open(resources + "/slavemodule.txt") as f:
    module_name = f.readline().strip()
module = __import__(module_name)
# the class pythonfmu takes: the one with Fmi2Slave deepest in its MRO
cls = max((c for c in vars(module).values() if isinstance(c, type) and any(
    b.__name__ == "Fmi2Slave" for b in c.__mro__[1:])), key=lambda c: len(c.__mro__))
slave = cls(instance_name="closure", resources=resources, logger=0, visible=False)
slave._get_log_queue()
by_type = {}
for vr, var in slave.vars.items():
    by_type.setdefault(type(var).__name__, []).append((vr, var))
reals = by_type.get("Real", [])
inputs = [vr for vr, var in reals if getattr(var.causality, "name", "") == "input"]
def call(f, *args):
    try:
        return f(*args)
    except Exception:
        return None
# out of order first (the model logs why), then the normal sequence
call(slave.do_step, 0.0, 1e-3)
call(slave.setup_experiment, 0.0)
call(slave.enter_initialization_mode)
call(slave.exit_initialization_mode)
getters = {"Real": slave.get_real, "Integer": slave.get_integer, "Boolean": slave.get_boolean,
           "String": slave.get_string}
for kind, variables in by_type.items():
    call(getters[kind], [vr for vr, _ in variables])
call(slave.set_real, inputs, [0.25] * len(inputs))
call(slave.set_real, inputs[:1], [float("nan")])
t = 0.0
for h in (1e-3, 1e-3, 2e-3):
    call(slave.do_step, t, h)
    t += h
call(slave.do_step, t + 1.0, 1e-3)
call(slave.do_step, t, -1.0)
state = call(slave._get_fmu_state)
data = call(cls._fmu_state_to_bytes, state)
call(slave._set_fmu_state, call(cls._fmu_state_from_bytes, data))
call(cls._fmu_state_from_bytes, b"not a state")
call(slave.do_step, t, 1e-3)
call(slave.terminate)
call(slave._get_log_queue)
with open(out, "w") as f:
    for name, m in sorted(sys.modules.items()):
        if m is not None:
            f.write(name + "\t" + str(getattr(m, "__file__", None) or "") + "\n")
'''


def _run_driver(resources: Path, paths: list[str] | None = None, extra: list[str] | None = None) -> dict[str, str]:
    """Module name -> file ('' for built-in ones) after the driver ran in a child interpreter.

    ``paths``: sys.path is only these (and ``resources``); ``extra``: these follow the standard library.
    """
    blocked = ",".join(sorted({**unshippable_extensions(), **NOT_SHIPPED}))
    with tempfile.TemporaryDirectory(prefix="fmu_closure_") as tmp:
        out = Path(tmp) / "modules.txt"
        cmd = [sys.executable, "-I", "-S", "-c", DRIVER, str(resources), str(out), blocked,
               "1" if paths else "0", *(paths or extra or [])]
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise BundleError(f"running the FMU's model in a child Python failed: {e}") from None
        if run.returncode != 0 or not out.is_file():
            last = (run.stderr.strip().splitlines() or ["no output"])[-1]
            where = "with only the bundled runtime" if paths else "with only the standard library"
            raise BundleError(f"the FMU's model does not run {where} (python -I -S): {last}")
        modules = {}
        for line in out.read_text().splitlines():
            name, _, file = line.partition("\t")
            modules[name] = file
    return modules


@functools.lru_cache(maxsize=1)
def unshippable_extensions() -> dict[str, str]:
    """Extension modules of the build's standard library that need more than glibc: name -> why."""
    _, dynload = _stdlib_dirs()
    libpython = shared_libpython()
    allowed = GLIBC_LIBRARIES | ({_soname(libpython)} if libpython else set())
    out = {}
    for path in sorted(dynload.glob("*.so")):
        try:
            why = _needs_beyond(path, allowed)
        except ValueError:
            why = "needs an unreadable ELF file"
        if why:
            out[path.name.split(".")[0]] = why
    return out


def _needs_beyond(path: Path, allowed: frozenset[str]) -> str:
    """Why the extension module ``path`` cannot be shipped: the libraries it needs beyond ``allowed`` ('' if none)."""
    foreign = sorted(set(needed_libraries(path)) - allowed)
    return f"needs {', '.join(foreign)}" if foreign else ""


def package_dir(name: str) -> Path:
    """The folder of the build's third-party package ``name`` (e.g. numpy); :class:`BundleError` if absent."""
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise BundleError(f"the FMU's model needs the package {name}, which the build's Python does not have")
    return Path(list(spec.submodule_search_locations)[0]).resolve()


def import_closure(resources: Path, packages: tuple[str, ...] = ()) -> dict[str, str]:
    """Module name -> file of every module the FMU's model (in ``resources``) needs.

    The slave runs in a child ``python -I -S`` (no site-packages, no user site, no
    environment), so a model that needs a package outside the standard library fails
    here with its ``ImportError``; the folders of ``packages`` (third-party packages the
    build allows) follow the standard library there, and with them everything else installed
    beside them, which :func:`add_runtime` then refuses by name.
    """
    extra = sorted({str(package_dir(p).parent) for p in packages})
    return {name: file for name, file in _run_driver(Path(resources), extra=extra).items()
            if name not in CHILD_MODULES}


def check_bundle(resources: Path, stdlib_zip: Path, dynload: Path, site: Path | None = None) -> None:
    """Drive the slave again with only ``resources``, the stdlib zip, the extension folder (and ``site``) on ``sys.path``.

    Raises :class:`BundleError` naming the first module that cannot be imported.
    """
    _run_driver(Path(resources), [str(stdlib_zip), str(dynload), *([str(site)] if site else [])])


# -- what goes into the zip --------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _stdlib_dirs() -> tuple[Path, Path]:
    """The base installation's standard library and its extension-module folder (``lib-dynload``).

    Read from the base installation, never from the running environment's paths: in a venv
    ``sysconfig.get_paths()["platstdlib"]`` is the venv's own ``lib/python3.X``, which has no
    ``lib-dynload`` (issue 20). ``DESTSHARED`` is where the base installation keeps its
    extension modules; the base prefixes give the rest.
    """
    base = {"base": sys.base_prefix, "platbase": sys.base_exec_prefix,
            "installed_base": sys.base_prefix, "installed_platbase": sys.base_exec_prefix}
    paths = sysconfig.get_paths(vars=base)
    dynload = sysconfig.get_config_var("DESTSHARED") or str(Path(paths["platstdlib"]) / "lib-dynload")
    return Path(paths["stdlib"]).resolve(), Path(dynload).resolve()


def _classify(modules: dict[str, str], resources: Path,
              packages: tuple[str, ...] = ()) -> tuple[dict[str, Path], dict[str, Path]]:
    """Split the closure into pure-Python stdlib modules and extension modules (name -> file).

    Built-in modules need nothing; the model's own files are in ``resources``, those of the
    allowed third-party ``packages`` in their folders (shipped whole). Anything else outside the
    standard library is an error: the FMU ships only the standard library and those packages.
    """
    stdlib, dynload = _stdlib_dirs()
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
    stdlib, _ = _stdlib_dirs()
    folder = stdlib / "encodings"
    return {f"encodings.{p.stem}" if p.stem != "__init__" else "encodings": p for p in sorted(folder.glob("*.py"))}


def _encoding_extensions() -> dict[str, Path]:
    """The CJK codecs' extension modules, which some of those encodings import."""
    _, dynload = _stdlib_dirs()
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
    soname = _soname(Path(libpython)) or Path(libpython).name
    layout = runtime_layout(soname)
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
        allowed = GLIBC_LIBRARIES | {soname}
        shipped, left_out = [], []
        for name, path in sorted(ext.items()):
            why = _needs_beyond(path, allowed)
            if why:
                left_out.append((name, why))
                continue
            _strip(path, tmp / path.name)
            added[f"{layout['dynload']}/{path.name}"] = (tmp / path.name).read_bytes()
            shipped.append(name)
        _strip(Path(libpython), tmp / soname)
        added[layout["libpython"]] = (tmp / soname).read_bytes()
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


# -- ELF: what a shared library needs ------------------------------------------------------------

SHT_DYNAMIC, SHT_GNU_VERNEED = 6, 0x6FFFFFFE
DT_NEEDED, DT_SONAME = 1, 14


def _elf_sections(data: bytes, path) -> list[tuple]:
    """Section headers ``(name, type, flags, addr, offset, size, link, info, addralign, entsize)``."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError(f"{path} is not a 64-bit little-endian ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    return [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]


def _string(data: bytes, offset: int) -> str:
    return data[offset:data.index(b"\0", offset)].decode("ascii", "replace")


def _dynamic(path) -> list[tuple[int, str]]:
    """``(tag, string)`` of the DT_NEEDED and DT_SONAME entries of ``.dynamic``."""
    data = Path(path).read_bytes()
    sections = _elf_sections(data, path)
    out = []
    for s in sections:
        if s[1] != SHT_DYNAMIC:
            continue
        strtab = sections[s[6]][4]
        for pos in range(s[4], s[4] + s[5], 16):
            tag, value = struct.unpack_from("<qQ", data, pos)
            if tag in (DT_NEEDED, DT_SONAME):
                out.append((tag, _string(data, strtab + value)))
    return out


def needed_libraries(path) -> list[str]:
    """The shared libraries an ELF file names as NEEDED (what ``objdump -p`` lists)."""
    return [name for tag, name in _dynamic(path) if tag == DT_NEEDED]


def _soname(path) -> str:
    return next((name for tag, name in _dynamic(path) if tag == DT_SONAME), "")


def needed_versions(path) -> dict[str, set[str]]:
    """Library -> the symbol versions an ELF file needs from it (``.gnu.version_r``).

    These are the versions ``objdump -T`` shows on the file's undefined symbols, e.g.
    ``{"libc.so.6": {"GLIBC_2.2.5", "GLIBC_2.34"}}``.
    """
    data = Path(path).read_bytes()
    sections = _elf_sections(data, path)
    out: dict[str, set[str]] = {}
    for s in sections:
        if s[1] != SHT_GNU_VERNEED:
            continue
        strtab = sections[s[6]][4]
        pos = s[4]
        for _ in range(s[7]):  # sh_info: number of Verneed entries
            _, count, file, aux, following = struct.unpack_from("<HHIII", data, pos)
            versions = out.setdefault(_string(data, strtab + file), set())
            apos = pos + aux
            for _ in range(count):
                _, _, _, name, anext = struct.unpack_from("<IHHII", data, apos)
                versions.add(_string(data, strtab + name))
                apos += anext
            pos += following
    return out


def _version_key(version: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", version))


def host_floor(fmu_dir) -> dict[str, dict[str, str]]:
    """The newest ``GLIBC`` and ``GLIBCXX`` version that each ELF file under ``binaries/linux64`` needs.

    ``fmu_dir`` is an extracted FMU or an ``.fmu`` file. Returns zip path ->
    ``{"GLIBC": "2.35", "GLIBCXX": "3.4.30"}`` (a key is absent where the file needs
    none), plus ``"all"``, the highest over every file: what the host machine must have.
    """
    fmu_dir = Path(fmu_dir)
    if fmu_dir.is_file():
        with tempfile.TemporaryDirectory(prefix="fmu_floor_") as tmp:
            with zipfile.ZipFile(fmu_dir) as z:
                z.extractall(tmp)
            return host_floor(tmp)
    out: dict[str, dict[str, str]] = {}
    overall: dict[str, str] = {}
    for path in sorted((fmu_dir / PLATFORM_DIR).rglob("*.so*")):
        if not path.is_file() or path.read_bytes()[:4] != b"\x7fELF":
            continue
        floor: dict[str, str] = {}
        for versions in needed_versions(path).values():
            for v in versions:
                prefix, _, number = v.partition("_")
                if prefix in ("GLIBC", "GLIBCXX") and number[:1].isdigit():
                    if prefix not in floor or _version_key(number) > _version_key(floor[prefix]):
                        floor[prefix] = number
        out[path.relative_to(fmu_dir).as_posix()] = floor
        for prefix, number in floor.items():
            if prefix not in overall or _version_key(number) > _version_key(overall[prefix]):
                overall[prefix] = number
    out["all"] = overall
    return out


# the libstdc++ of GCC releases (GLIBCXX_ version -> GCC) and Linux releases (glibc, GLIBCXX_)
GCC_OF_GLIBCXX = {"3.4.28": "10", "3.4.29": "11", "3.4.30": "12", "3.4.31": "13"}
DISTRIBUTIONS = (("Ubuntu 20.04", "2.31", "3.4.28"), ("Debian 11", "2.31", "3.4.28"),
                 ("RHEL 9", "2.34", "3.4.29"), ("Ubuntu 22.04", "2.35", "3.4.30"),
                 ("Debian 12", "2.36", "3.4.30"))


def describe_floor(floor: dict[str, str]) -> str:
    """The host floor in words, e.g. ``{"GLIBC": "2.35", "GLIBCXX": "3.4.30"}`` ->
    "glibc >= 2.35 and libstdc++ from GCC >= 12 (GLIBCXX_3.4.30): Ubuntu 22.04, Debian 12 and newer"."""
    parts = []
    if "GLIBC" in floor:
        parts.append(f"glibc >= {floor['GLIBC']}")
    if "GLIBCXX" in floor:
        gcc = GCC_OF_GLIBCXX.get(floor["GLIBCXX"])
        parts.append(f"libstdc++ from GCC >= {gcc} (GLIBCXX_{floor['GLIBCXX']})" if gcc
                     else f"libstdc++ with GLIBCXX_{floor['GLIBCXX']}")
    glibc, glibcxx = _version_key(floor.get("GLIBC", "0")), _version_key(floor.get("GLIBCXX", "0"))
    fits = [name for name, g, x in DISTRIBUTIONS if _version_key(g) >= glibc and _version_key(x) >= glibcxx]
    text = " and ".join(parts) or "no versioned C library symbols"
    return f"{text}: {', '.join(fits)} and newer" if fits else text
