"""A minimal ctypes binding of the FMI 2.0 co-simulation API for the child processes.

Every call returns the FMU's status instead of raising, remembers itself as
``fmi2DoStep(currentCommunicationPoint=0.0, ...)`` for problem locations, and writes
that line to the trace file *before* calling, so that the parent can name the call
during which a child crashed or hung. Functions are looked up when first called, so
an FMU that lacks an optional function can still be loaded.
"""
from __future__ import annotations

import ctypes
import os
from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
STATUS = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
CO_SIMULATION = 1

LOGGER = ctypes.CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
ALLOCATE = ctypes.CFUNCTYPE(c_void_p, c_size_t, c_size_t)
FREE = ctypes.CFUNCTYPE(None, c_void_p)
STEP_FINISHED = ctypes.CFUNCTYPE(None, c_void_p, c_int)


class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ALLOCATE), ("freeMemory", FREE),
                ("stepFinished", STEP_FINISHED), ("componentEnvironment", c_void_p)]


def status_name(status) -> str:
    return STATUS[status] if isinstance(status, int) and 0 <= status < len(STATUS) else f"status {status}"


def _fmt(value) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


class Library:
    """The FMU's shared library, loaded once per child process."""

    def __init__(self, path: Path, trace_file=None):
        self.path = Path(path)
        self.dll = ctypes.CDLL(str(self.path))
        self.trace = trace_file
        libc = ctypes.CDLL(None)
        self.calloc = ALLOCATE(("calloc", libc))
        self.free = FREE(("free", libc))
        self._functions = {}

    def function(self, name, restype, argtypes):
        f = self._functions.get(name)
        if f is None:
            f = getattr(self.dll, name)  # AttributeError if the binary lacks it
            f.restype, f.argtypes = restype, argtypes
            self._functions[name] = f
        return f

    def note(self, line: str) -> None:
        if self.trace is not None:
            os.write(self.trace, (line.replace("\n", " ") + "\n").encode())


class Instance:
    """One FMU instance. ``last`` is the most recent call, ``messages`` what the FMU logged."""

    def __init__(self, lib: Library, guid: str, resource_dir: Path, name: str = "instance"):
        self.lib, self.guid, self.name = lib, guid, name
        self.resource_uri = Path(resource_dir).resolve().as_uri()
        self.messages: list[tuple[int, str]] = []
        self.last = ""
        self._mark = 0
        self.c = None
        self._logger = LOGGER(self._log)
        self.callbacks = Callbacks(logger=self._logger, allocateMemory=lib.calloc, freeMemory=lib.free)

    def _log(self, env, instance_name, status, category, message):
        self.messages.append((status, (message or b"").decode("utf-8", "replace")))

    def logged(self) -> str:
        """What the FMU logged as a warning or worse during the last call, for a problem text."""
        serious = [m for s, m in self.messages[self._mark:] if s >= WARNING]
        text = " | ".join(" ".join(m.split()) for m in serious[-3:])  # one line, whatever the FMU wrote
        return f"; the FMU logged: {text}" if serious else ""

    def _begin(self, name: str, **args) -> None:
        shown = ", ".join(f"{k}={_fmt(v)}" for k, v in args.items())
        self.last = f"{name}({shown}) on instance '{self.name}'"
        self._mark = len(self.messages)
        self.lib.note(self.last)

    # -- life cycle -------------------------------------------------------------------
    def instantiate(self) -> bool:
        self._begin("fmi2Instantiate", instanceName=self.name, fmuType="fmi2CoSimulation", fmuGUID=self.guid,
                    visible="fmi2False", loggingOn="fmi2False")
        f = self.lib.function("fmi2Instantiate", c_void_p,
                              [c_char_p, c_int, c_char_p, c_char_p, POINTER(Callbacks), c_int, c_int])
        self.c = f(self.name.encode(), CO_SIMULATION, self.guid.encode(), self.resource_uri.encode(),
                   byref(self.callbacks), 0, 0)
        return bool(self.c)

    def free_instance(self) -> None:
        if self.c:
            self._begin("fmi2FreeInstance")
            self.lib.function("fmi2FreeInstance", None, [c_void_p])(self.c)
            self.c = None

    def _status(self, name: str, argtypes, *values, **shown) -> int:
        self._begin(name, **shown)
        return self.lib.function(name, c_int, [c_void_p, *argtypes])(self.c, *values)

    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None):
        shown = {"startTime": start_time}
        if stop_time is not None:
            shown["stopTime"] = stop_time
        if tolerance is not None:
            shown["tolerance"] = tolerance
        return self._status("fmi2SetupExperiment", [c_int, c_double, c_double, c_int, c_double],
                            int(tolerance is not None), tolerance or 0.0, start_time,
                            int(stop_time is not None), stop_time or 0.0, **shown)

    def enter_initialization_mode(self) -> int:
        return self._status("fmi2EnterInitializationMode", [])

    def exit_initialization_mode(self) -> int:
        return self._status("fmi2ExitInitializationMode", [])

    def terminate(self) -> int:
        return self._status("fmi2Terminate", [])

    def reset(self) -> int:
        return self._status("fmi2Reset", [])

    def do_step(self, t: float, h: float, no_set_prior: bool = False) -> int:
        return self._status("fmi2DoStep", [c_double, c_double, c_int], t, h, int(no_set_prior),
                            currentCommunicationPoint=t, communicationStepSize=h,
                            noSetFMUStatePriorToCurrentPoint="fmi2True" if no_set_prior else "fmi2False")

    # -- values -----------------------------------------------------------------------
    _CTYPES = {"Real": c_double, "Integer": c_int, "Boolean": c_int, "Enumeration": c_int}

    def get(self, type_: str, vrs) -> tuple[int, list]:
        ct = self._CTYPES[type_]
        n = len(vrs)
        values = (ct * n)()
        status = self._status(f"fmi2Get{'Integer' if type_ == 'Enumeration' else type_}",
                              [POINTER(c_uint), c_size_t, POINTER(ct)], (c_uint * n)(*vrs), n, values,
                              vr=list(vrs))
        return status, list(values)

    def set(self, type_: str, vrs, values) -> int:
        ct = self._CTYPES[type_]
        n = len(vrs)
        return self._status(f"fmi2Set{'Integer' if type_ == 'Enumeration' else type_}",
                            [POINTER(c_uint), c_size_t, POINTER(ct)], (c_uint * n)(*vrs), n,
                            (ct * n)(*values), vr=list(vrs), value=list(values))

    # -- FMU state --------------------------------------------------------------------
    def get_state(self) -> tuple[int, c_void_p]:
        state = c_void_p()
        return self._status("fmi2GetFMUstate", [POINTER(c_void_p)], byref(state)), state

    def set_state(self, state) -> int:
        return self._status("fmi2SetFMUstate", [c_void_p], state)

    def free_state(self, state) -> int:
        return self._status("fmi2FreeFMUstate", [POINTER(c_void_p)], byref(state))

    def serialize(self, state) -> tuple[int, bytes]:
        size = c_size_t()
        status = self._status("fmi2SerializedFMUstateSize", [c_void_p, POINTER(c_size_t)], state, byref(size))
        if status > WARNING:
            return status, b""
        buffer = ctypes.create_string_buffer(size.value)
        status = self._status("fmi2SerializeFMUstate", [c_void_p, c_void_p, c_size_t], state, buffer, size.value,
                              size=size.value)
        return status, buffer.raw

    def deserialize(self, data: bytes) -> tuple[int, c_void_p]:
        state = c_void_p()
        buffer = ctypes.create_string_buffer(data, len(data))
        status = self._status("fmi2DeSerializeFMUstate", [c_void_p, c_size_t, POINTER(c_void_p)],
                              buffer, len(data), byref(state), size=len(data))
        return status, state
