"""The import closure of an FMU's model, measured: every module its slave imports when driven through each kind of call.

:func:`import_closure` runs the FMU's own ``resources/`` in a child ``python -I -S`` that
instantiates the slave and drives it (:data:`DRIVER`), then reads ``sys.modules``;
:func:`check_bundle` drives it again with nothing but ``resources/`` and the bundle on
``sys.path``. What the build's Python offers the bundle (:func:`shared_libpython`, the base
installation's standard library) is read here too. :mod:`fmu_kit.runtime_bundle` puts the result
into the FMU.
"""
from __future__ import annotations

import functools
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from .elf import needed_libraries, soname

# libraries of glibc itself: an extension module that needs only these runs wherever libpython runs
GLIBC_LIBRARIES = frozenset({"libc.so.6", "libm.so.6", "libpthread.so.0", "libdl.so.2", "librt.so.1",
                             "libutil.so.1", "ld-linux-x86-64.so.2"})
# the child's own bookkeeping, not the model's
CHILD_MODULES = frozenset({"__main__"})
# left out on purpose: an FMU must not start programs inside its host's process. (pythonfmu's
# Fmi2Slave calls uuid.uuid1(), whose getnode() would run `ip link`; without subprocess it
# takes a random node, as RFC 4122 allows.)
NOT_SHIPPED = {"subprocess": "an FMU does not start programs in its host's process"}


class BundleError(RuntimeError):
    """The runtime cannot be bundled: the model needs more than the standard library, or a tool is missing."""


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
    _, dynload = stdlib_dirs()
    libpython = shared_libpython()
    allowed = GLIBC_LIBRARIES | ({soname(libpython)} if libpython else set())
    out = {}
    for path in sorted(dynload.glob("*.so")):
        try:
            why = needs_beyond(path, allowed)
        except ValueError:
            why = "needs an unreadable ELF file"
        if why:
            out[path.name.split(".")[0]] = why
    return out


def needs_beyond(path: Path, allowed: frozenset[str]) -> str:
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



# sysconfig's variables of the base installation, whatever environment (venv, --user, --target) runs
BASE_VARS = {"base": sys.base_prefix, "platbase": sys.base_exec_prefix,
             "installed_base": sys.base_prefix, "installed_platbase": sys.base_exec_prefix}


@functools.lru_cache(maxsize=1)
def stdlib_dirs() -> tuple[Path, Path]:
    """The base installation's standard library and its extension-module folder (``lib-dynload``).

    Read from the base installation, never from the running environment's paths: in a venv
    ``sysconfig.get_paths()["platstdlib"]`` is the venv's own ``lib/python3.X``, which has no
    ``lib-dynload`` (issue 20). ``DESTSHARED`` is where the base installation keeps its
    extension modules; the base prefixes give the rest.
    """
    paths = sysconfig.get_paths(vars=BASE_VARS)
    dynload = sysconfig.get_config_var("DESTSHARED") or str(Path(paths["platstdlib"]) / "lib-dynload")
    return Path(paths["stdlib"]).resolve(), Path(dynload).resolve()
