"""Thin FMI 2.0 co-simulation layer over fmpy.

The FMU is extracted once, the name to value-reference map is built once from
its modelDescription, and every FMI status is checked in :meth:`FmuInstance._check`.
The hot calls (``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``) go straight to the
ctypes functions with preallocated arrays: fmpy's wrappers convert lists on every
call, which costs more than the plant step itself.
"""
from __future__ import annotations

import ctypes
import logging
import shutil
from pathlib import Path

import numpy as np

from ..errors import CosimError

log = logging.getLogger("cosim.fmu")

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_LEVEL = (logging.INFO, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)


class FmuInstance:
    """One instance of an FMI 2.0 co-simulation FMU.

    Its owner calls :meth:`close`, which calls ``terminate`` and ``freeInstance``
    whatever state the instance is in: :class:`~cosim.loop.backends.FmpyBackend` does so in
    its ``close``, which the master loop calls in a ``finally``, so also after an FMI
    error, an exception or Ctrl-C.
    """

    def __init__(self, fmu_path: str | Path, instance_name: str = "plant", logging_on: bool = False):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free

        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise CosimError(f"FMU {self.path}: no such file")
        try:
            self.md = read_model_description(str(self.path))
        except Exception as e:  # fmpy raises plain Exceptions for broken archives and XML
            raise CosimError(f"FMU {self.path}: cannot read modelDescription.xml ({e})") from None
        if self.md.coSimulation is None:
            raise CosimError(f"FMU {self.path}: not a co-simulation FMU")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzip_dir = extract(str(self.path))
        self.last_message = ""
        self._logger = fmi2CallbackLoggerTYPE(self._on_log)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = self._logger
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._state = "new"
        try:
            self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                   modelIdentifier=self.md.coSimulation.modelIdentifier,
                                   instanceName=instance_name)
            self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as e:
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
            raise CosimError(f"FMU {self.path}: fmi2Instantiate failed ({self.last_message or e})") from None
        self._state = "instantiated"
        self.component = self.slave.component
        # the hot calls through PyDLL: ctypes keeps the GIL, so the FMU's Python (pythonfmu,
        # or the launcher's direct step) does not have to take it back on every call.
        # fmi2SetReal/fmi2GetReal get prebuilt ctypes arguments and no argtypes, which is
        # the cheapest call ctypes makes.
        dll = ctypes.PyDLL(self.slave.dll._name)
        self._comp = ctypes.c_void_p(self.component)
        self._set_real = dll.fmi2SetReal
        self._get_real = dll.fmi2GetReal
        self._do_step = dll.fmi2DoStep
        self._do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        for f in (self._set_real, self._get_real, self._do_step):
            f.restype = ctypes.c_int

    # -- logging and status ------------------------------------------------------------
    def _on_log(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        if status >= 3:
            self.last_message = text
        log.log(_LEVEL[status] if 0 <= status < len(_LEVEL) else logging.ERROR,
                "[%s] %s", STATUS[status] if 0 <= status < len(STATUS) else status, text)

    def _check(self, status: int, call: str) -> None:
        if status > 1:
            name = STATUS[status] if 0 <= status < len(STATUS) else str(status)
            detail = f": {self.last_message}" if self.last_message else ""
            raise CosimError(f"{call} returned fmi2{name}{detail}")

    def _call(self, call: str, fn, *args):
        from fmpy.fmi1 import FMICallException

        try:
            fn(*args)
        except FMICallException as e:
            self._check(e.status, call)

    # -- life cycle -------------------------------------------------------------------
    def initialize(self, start_time: float, parameters: dict[str, float]) -> None:
        """setupExperiment, set parameters/start values, enter and exit initialization mode."""
        self._call("fmi2SetupExperiment", self.slave.setupExperiment, None, start_time)
        self._call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)
        self._state = "initializing"
        port = self.real_port(list(parameters))
        port.values[:] = [float(v) for v in parameters.values()]
        self.set_port(port)
        self._call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)
        self._state = "stepping"

    def real_port(self, names) -> "RealPort":
        """Preallocated value references and values for :meth:`set_port` / :meth:`get_port`."""
        missing = [k for k in names if k not in self.vr]
        if missing:
            raise CosimError(f"FMU {self.path} has no variables named {', '.join(missing)}")
        return RealPort([self.vr[k] for k in names])

    def set_port(self, port: "RealPort") -> None:
        """fmi2SetReal of ``port.values``."""
        status = self._set_real(self._comp, port.refs_p, port.size, port.values_p)
        if status:
            self._check(status, "fmi2SetReal")

    def get_port(self, port: "RealPort") -> np.ndarray:
        """fmi2GetReal into ``port.values`` (returned; reused by the next call)."""
        status = self._get_real(self._comp, port.refs_p, port.size, port.values_p)
        if status:
            self._check(status, "fmi2GetReal")
        return port.values

    def stepper(self, inputs: "RealPort", outputs: "RealPort"):
        """``step(t, h) -> outputs.values``: set ``inputs.values``, do one step, get the outputs.

        The three calls of a fixed-step master with every lookup bound once; a status
        other than fmi2OK goes to :meth:`_check` like any other call.
        """
        set_real, do_step, get_real, comp = self._set_real, self._do_step, self._get_real, self._comp
        in_refs, n_in, in_vals = inputs.refs_p, inputs.size, inputs.values_p
        out_refs, n_out, out_vals = outputs.refs_p, outputs.size, outputs.values_p
        values = outputs.values
        check = self._check

        def step(t, h):
            status = set_real(comp, in_refs, n_in, in_vals)
            if status:
                check(status, "fmi2SetReal")
            status = do_step(comp, t, h, 1)
            if status:
                check(status, f"fmi2DoStep(t={t!r}, h={h!r})")
            status = get_real(comp, out_refs, n_out, out_vals)
            if status:
                check(status, "fmi2GetReal")
            return values

        return step

    def close(self) -> None:
        """Terminate (in step mode only, as FMI 2.0 allows) and free the instance; never raises twice."""
        if self._state == "closed":
            return
        try:
            if self._state == "stepping":
                try:
                    self.slave.terminate()
                except Exception as e:  # keep freeing: the instance must not leak
                    log.warning("fmi2Terminate failed: %s", e)
            if self._state != "new":
                self.slave.freeInstance()
        finally:
            self._state = "closed"
            shutil.rmtree(self.unzip_dir, ignore_errors=True)


class RealPort:
    """Value references and a value buffer, with their addresses taken once.

    Taking ``ndarray.ctypes.data`` costs about a microsecond, more than the FMI call;
    the addresses and the size are kept as ready ctypes arguments.
    """

    def __init__(self, refs):
        self.refs = np.array(refs, dtype=np.uint32)
        self.values = np.zeros(len(self.refs))
        self.size = ctypes.c_size_t(len(self.refs))
        self.refs_p = ctypes.c_void_p(self.refs.ctypes.data)
        self.values_p = ctypes.c_void_p(self.values.ctypes.data)
