"""What the FMI 3.0 checks drive an FMU with (:mod:`cosim.compliance.fmi3_checks`): an instance
whose every fmi3 call is traced and returns its status, and what a check knows of the FMU.

The FMU is driven through its raw fmi3 functions (fmpy loads the binary and declares their
types; every status is looked at, none raises). Each call is written to the trace before it is
made, so that a crash or a hang is located at it. Arrays are read and set whole.
"""
from __future__ import annotations

import ctypes
import math
import os
from pathlib import Path
from xml.etree import ElementTree as ET

from .harness import Failed
from .report import Problem

OK, WARNING, ERROR = 0, 1, 3


class Instance3:
    """One instance of the FMU, every fmi3 call traced and its status returned."""

    def __init__(self, root: Path, trace_fd, name: str = "check"):
        from fmpy import read_model_description
        from fmpy.fmi3 import FMU3Slave

        from .fmi3 import sizes, variables

        self.md = read_model_description(str(root))
        self.vars = variables(ET.parse(root / "modelDescription.xml").getroot())
        self.size = sizes(self.vars)
        self.trace_fd, self.log = trace_fd, []
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=str(root),
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.dll, self.name, self.c = self.slave.dll, name, None
        from fmpy.fmi3 import fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

        self._logger, self._no_update = fmi3LogMessageCallback(self._on_log), fmi3IntermediateUpdateCallback()

    def _on_log(self, env, status, category, message):
        self.log.append((status, (message or b"").decode(errors="replace")))

    def call(self, fn: str, *args, shown: str = "") -> int:
        if self.trace_fd is not None:
            os.write(self.trace_fd, f"{fn}({shown})\n".encode())
        return getattr(self.dll, fn)(*args)

    def instantiate(self):
        resources = (str(Path(self.slave.unzipDirectory) / "resources") + os.sep).encode()
        self.c = self.call("fmi3InstantiateCoSimulation", self.name.encode(), self.md.guid.encode(), resources, False,
                           False, False, False, None, 0, None, self._logger, self._no_update)
        if not self.c:
            raise Failed("fmi3InstantiateCoSimulation", f"returned NULL: {self.last()}")
        return self

    def last(self) -> str:
        return self.log[-1][1] if self.log else "no message"

    def start(self, t0: float):
        for fn, args in (("fmi3EnterInitializationMode", (self.c, False, 0.0, t0, False, 0.0)),
                         ("fmi3ExitInitializationMode", (self.c,))):
            s = self.call(fn, *args, shown=f"startTime={t0!r}" if "Enter" in fn else "")
            if s > WARNING:
                raise Failed(fn, f"returned {s}: {self.last()}")

    def float64(self, names, values=None) -> tuple[int, list[float]]:
        """fmi3GetFloat64 (``values`` None) or fmi3SetFloat64 of the whole variables ``names``."""
        vrs = [v["vr"] for v in self.vars if v["name"] in names]
        n = sum(self.size[v["name"]] for v in self.vars if v["name"] in names)
        refs = (ctypes.c_uint32 * len(vrs))(*vrs)
        buf = (ctypes.c_double * n)(*(values or []))
        fn = "fmi3GetFloat64" if values is None else "fmi3SetFloat64"
        s = self.call(fn, self.c, refs, len(vrs), buf, n, shown=", ".join(names) + ("" if values is None else
                                                                                       f" = {list(values)!r}"))
        return s, list(buf)

    def step(self, t: float, h: float) -> int:
        a, b, c, last = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()
        return self.call("fmi3DoStep", self.c, t, h, True, ctypes.byref(a), ctypes.byref(b), ctypes.byref(c),
                         ctypes.byref(last), shown=f"t={t!r}, h={h!r}")

    def free(self):
        if self.c:
            self.call("fmi3FreeInstance", self.c)
            self.c = None


class Ctx3:
    """What a check knows of the FMU: its variables, flags, DefaultExperiment, inputs and outputs."""

    def __init__(self, config: dict, trace_fd):
        self.root, self.options, self.trace_fd, self.note = Path(config["root"]), config.get("options", {}), trace_fd, ""
        probe = Instance3(self.root, None)
        self.md, self.vars, self.size = probe.md, probe.vars, probe.size
        de = self.md.defaultExperiment
        self.t0 = float(de.startTime or 0.0) if de else 0.0
        self.h = float(de.stepSize) if de and de.stepSize else 1e-3
        self.stop = float(de.stopTime) if de and de.stopTime else self.t0 + 1000 * self.h
        cs = ET.parse(self.root / "modelDescription.xml").getroot().find("CoSimulation")
        self.flags = {k: cs.get(k) == "true" for k in ("canGetAndSetFMUState", "canSerializeFMUState", "hasEventMode")}
        self.inputs = [v["name"] for v in self.vars if v["type"] == "Float64" and v["causality"] == "input"]
        self.outputs = [v["name"] for v in self.vars if v["type"] == "Float64" and v["causality"] == "output"]

    def opened(self, name="check") -> Instance3:
        return Instance3(self.root, self.trace_fd, name).instantiate()

    def drive(self, inst: Instance3, k: int):
        """A deterministic excitation of every Float64 input at step k (around its start value)."""
        values = []
        for name in self.inputs:
            start = [float(x) for x in (next(v for v in self.vars if v["name"] == name)["start"] or "0").split()]
            start = start * self.size[name] if len(start) == 1 else start
            values += [s + 0.1 * math.sin(0.37 * k + j) for j, s in enumerate(start)]
        if self.inputs:
            expect_ok(inst, inst.float64(self.inputs, values)[0])

    def run(self, inst: Instance3, first: int, n: int) -> list[tuple]:
        rows = []
        for k in range(first, first + n):
            self.drive(inst, k)
            expect_ok(inst, inst.step(self.t0 + k * self.h, self.h))
            s, y = inst.float64(self.outputs)
            expect_ok(inst, s)
            rows.append(tuple(y))
        return rows


def expect_ok(inst: Instance3, status: int):
    if status > WARNING:
        raise Failed("the last call", f"returned {status}: {inst.last()}")


def refused(inst: Instance3, status: int, what: str, rule: str) -> list[Problem]:
    if status >= ERROR:
        return []
    return [Problem("", what, f"returned {status}, expected fmi3Error: {rule}")]


def bits(rows) -> list[tuple]:
    import struct

    return [tuple(struct.pack("<d", x) for x in r) for r in rows]
