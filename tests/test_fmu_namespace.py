"""The entry module's namespace keeps at least as many references as it has holders, in a Python host.

pythonfmu 0.7.0's wrapper releases, at every fmi2Instantiate that imports the entry module
(``resources/slavemodule.txt``), a reference to that module's namespace it never took. The
launcher takes one for it after the call (fmu_kit/launcher/fastpath.c, ``pay_for_namespace``).
Taken only when the module was already imported, the first instantiation went unpaid: the
namespace had one reference fewer than its holders (the module and ``_held``), so releasing them
(a module dropped from ``sys.modules``, the interpreter's exit) freed it while ``_held`` still
pointed at it, and the full suite aborted at exit with glibc's "corrupted double-linked list".
Checked in a fresh interpreter, where the first instantiation imports the module.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

CHILD = r"""
import gc, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from cosim.fmu_cache import ensure_controller_fmu, ensure_fmu

def surplus(namespace):
    # references the namespace has, less those its GC holders hold (a list holding it twice counts twice)
    gc.collect()
    held = sum(sum(1 for x in r if x is namespace) if isinstance(r, list) else 1 for r in gc.get_referrers(namespace))
    return sys.getrefcount(namespace) - 1 - held

for fmu, module in ((ensure_fmu(3), "cable_slave"), (ensure_controller_fmu(3), "controller_slave")):
    md, folder = read_model_description(str(fmu)), extract(str(fmu))
    for k in range(3):
        s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"i{k}")
        s.instantiate()
        s.freeInstance()
        print(module, k + 1, surplus(sys.modules[module].__dict__), flush=True)
"""


def test_every_instantiation_pays_for_the_namespace_reference_pythonfmu_releases():
    pytest.importorskip("fmpy")
    run = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    rows = [line.split() for line in run.stdout.splitlines()]
    assert [(m, int(k)) for m, k, _ in rows] == [(m, k) for m in ("cable_slave", "controller_slave") for k in (1, 2, 3)]
    # never fewer references than holders (it was -1 from the first instantiation on)
    assert all(int(s) >= 0 for _, _, s in rows), run.stdout
