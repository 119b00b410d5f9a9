"""Shared fixtures: FMUs built once per session into a temporary folder, and a raw FMI harness."""
from __future__ import annotations


import pytest

from plant_fmu.build import build_fmu


@pytest.fixture(scope="session")
def fmu3(tmp_path_factory):
    """The paper's 3-mass FMU, built by `cosim build`'s code path."""
    return build_fmu(tmp_path_factory.mktemp("fmu3"), 3)


@pytest.fixture(scope="session")
def fmu3_light(tmp_path_factory):
    """The 3-mass FMU of `cosim build --light`: no Python runtime inside, the build's Python recorded."""
    return build_fmu(tmp_path_factory.mktemp("fmu3_light"), 3, cross_check=False, light=True)


@pytest.fixture(scope="session")
def ctrl_fmu(tmp_path_factory):
    """The 3-mass controller FMU of `cosim build --controller`, paper defaults."""
    from controller_fmu.build import build_controller_fmu

    return build_controller_fmu(tmp_path_factory.mktemp("controller_fmu"), 3)


@pytest.fixture(scope="session")
def fmu5(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu5"), 5, cross_check=False)


class Harness:
    """One FMU instance driven call by call: every call returns its FMI status, logs are kept."""

    def __init__(self, fmu_path, name="h"):
        from fmpy import calloc, extract, free, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, \
            fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.md = read_model_description(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(fmu_path))
        self.messages = []
        self._log = fmi2CallbackLoggerTYPE(
            lambda env, inst, status, cat, msg: self.messages.append((status, msg.decode())))
        self.cb = fmi2CallbackFunctions()
        self.cb.logger = self._log
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate(callbacks=self.cb, loggingOn=False)

    def call(self, fname, *args):
        """Status of one FMI call (0 OK ... 4 Fatal)."""
        from fmpy.fmi1 import FMICallException

        try:
            getattr(self.s, fname)(*args)
            return 0
        except FMICallException as e:
            return e.status

    def set(self, **values):
        return self.call("setReal", [self.vr[k] for k in values], list(values.values()))

    def get(self, *names):
        return self.s.getReal([self.vr[k] for k in names])

    def start(self, t0=0.0, **params):
        assert self.call("setupExperiment", None, t0) == 0
        assert self.call("enterInitializationMode") == 0
        if params:
            assert self.set(**params) == 0
        assert self.call("exitInitializationMode") == 0

    def errors(self):
        return [m for s, m in self.messages if s >= 3]

    def close(self):
        import shutil

        try:
            self.s.terminate()
        except Exception:
            pass
        self.s.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def harness(request):
    """``make(path=None, name)``: a :class:`Harness` of ``path`` (else ``fmu3``), closed after the test."""
    made = []

    def make(path=None, name="h"):
        h = Harness(path or request.getfixturevalue("fmu3"), name)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()
