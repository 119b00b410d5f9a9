"""Hosts for the plant FMU in tests: the C host of tests/c_host/host.c, and fmpy slaves.

Shared by tests/test_launcher.py and tests/test_fmu_standard.py; the fixtures below are
imported into each of them.
"""
from __future__ import annotations

import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_kit import launcher

HERE = Path(__file__).parent
HOST_SOURCE = HERE / "c_host" / "host.c"
N_MASSES, STEPS, H, U = 3, 2000, 1e-3, 0.5
# only PATH: no LD_PRELOAD, PYTHONHOME, PYTHONPATH, VIRTUAL_ENV, and no venv on the PATH
BARE_ENV = {"PATH": "/usr/local/bin:/usr/bin:/bin"}
FMI_ERROR = 3


def extract(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    return dest


@pytest.fixture(scope="session")
def fmu(fmu3) -> Path:
    return fmu3


@pytest.fixture(scope="session")
def fmu_dir(fmu, tmp_path_factory) -> Path:
    return extract(fmu, tmp_path_factory.mktemp("launcher_fmu_x"))


@pytest.fixture(scope="session")
def md(fmu):
    from fmpy import read_model_description
    return read_model_description(str(fmu))


@pytest.fixture(scope="session")
def vr(md) -> dict:
    return {v.name: v.valueReference for v in md.modelVariables}


@pytest.fixture(scope="session")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("c_host") / "host"
    cmd = [*launcher.find_compiler(), "-O2", "-Wall", "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return exe


def model_id(fmu_dir: Path) -> str:
    return re.search(r'modelIdentifier="([^"]+)"', (fmu_dir / "modelDescription.xml").read_text()).group(1)


def guid_of(fmu_dir: Path) -> str:
    return re.search(r'guid="([^"]+)"', (fmu_dir / "modelDescription.xml").read_text()).group(1)


def run_host(host: Path, fmu_dir: Path, guid: str, vr_u: int, vr_y: list[int], scenario: str,
             *extra: str, uri: str | None = None) -> subprocess.CompletedProcess:
    """The C host on an extracted FMU, in a bare environment; ``uri`` picks the resource URI form."""
    args = [str(host), *(["--uri", uri] if uri else []), str(fmu_dir), model_id(fmu_dir), guid, str(vr_u),
            ",".join(map(str, vr_y)), scenario, *extra]
    return subprocess.run(args, env=BARE_ENV, capture_output=True, text=True, timeout=300)


def statuses(stdout: str) -> dict:
    """``what status`` lines of the host's output."""
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+) (-?\d+)$", stdout, re.M)}


def log_lines(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("LOG ")]


def trajectory(stdout: str) -> np.ndarray:
    """The ``t y1 ..`` rows the host's ``run`` scenario prints."""
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines() if line[:1].isdigit()])


class Messages:
    """fmpy callbacks that keep the FMU's log messages as (status, text)."""

    def __init__(self):
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free
        from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

        self.log = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def _logger(self, env, name, status, category, message):
        self.log.append((status, message.decode()))


def fmpy_slave(md, fmu_dir: Path, messages: Messages | None = None, name: str = "plant"):
    from fmpy.fmi2 import FMU2Slave

    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(fmu_dir),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    slave.instantiate(callbacks=messages.callbacks if messages else None)
    return slave


def fmpy_trajectory(md, vr, fmu_dir: Path, steps: int) -> np.ndarray:
    """Rows ``t, y1..yN`` after each step of the held input ``u = U``."""
    slave = fmpy_slave(md, fmu_dir)
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.setReal([vr["u"]], [U])
    vr_y = [vr[f"y{i + 1}"] for i in range(N_MASSES)]
    rows = []
    for i in range(steps):
        slave.doStep(currentCommunicationPoint=i * H, communicationStepSize=H)
        rows.append([(i + 1) * H, *slave.getReal(vr_y)])
    slave.terminate()
    slave.freeInstance()
    return np.array(rows)


@pytest.fixture(scope="session")
def fmpy_reference(md, vr, fmu_dir) -> np.ndarray:
    return fmpy_trajectory(md, vr, fmu_dir, STEPS)
