"""The dynamic checks of an FMI 3.0 co-simulation FMU, each run in a child process (``child.py``).

The FMU is driven through its raw fmi3 functions (fmpy loads the binary and declares their
types; every status is looked at here, none raises). Each call is written to the trace before it
is made, so that a crash or a hang is located at it. Arrays are read and set whole; the
cross-check's columns name their elements as ``y[1]`` (FMI 3.0's structured names, from 1).
"""
from __future__ import annotations

import ctypes
import math
import os
import re
from pathlib import Path
from xml.etree import ElementTree as ET

from .harness import Failed, Skip
from .report import Problem

OK, WARNING, ERROR = 0, 1, 3
WARM_UP, COMPARE, SHORT_RUN = 5, 20, 50
VARIABLE_STEPS = (1.0, 0.5, 2.0, 0.25, 1.75, 3.0, 0.1, 1.4)  # factors of h, cycled (as for FMI 2.0)
ELEMENT = re.compile(r"^(.+)\[(\d+)\]$")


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


def check_default_experiment(ctx: Ctx3) -> list[Problem]:
    steps = int(round((ctx.stop - ctx.t0) / ctx.h))
    cap = int(ctx.options.get("max_steps", 100_000))
    if steps > cap:
        ctx.note, steps = f"the first {cap} of {steps} steps", cap
    inst = ctx.opened()
    inst.start(ctx.t0)
    rows = ctx.run(inst, 0, steps)
    bad = [i for i, r in enumerate(rows) if not all(map(math.isfinite, r))]
    expect_ok(inst, inst.call("fmi3Terminate", inst.c))
    inst.free()
    return [Problem("", f"after step {bad[0]}", "an output is not finite")] if bad else []


def check_cross_check(ctx: Ctx3) -> list[Problem]:
    import numpy as np
    from fmpy.util import read_csv, validate_result

    cc = ctx.options.get("cross_check")
    if not cc:
        raise Skip(ctx.options.get("cross_check_note", "no cross-check reference"))
    reference = read_csv(cc["reference"])
    table = read_csv(cc["input"]) if cc.get("input") else None
    names = list(reference.dtype.names[1:])
    problems = [Problem("", f"{Path(cc['reference']).name} column {n}", "is not an output of the FMU (or an "
                        "element of one)") for n in names if _base(n) not in ctx.outputs]
    if problems:
        return problems
    t0, stop, h = cc["start"], cc["stop"], cc["step"]
    inst = ctx.opened("cross-check")
    inst.start(t0)
    current = dict(zip(ctx.inputs, [None] * len(ctx.inputs)))
    for name in ctx.inputs:
        current[name] = inst.float64([name])[1]

    def apply(t):
        if table is None:
            return
        times = np.asarray(table[table.dtype.names[0]], dtype=float)
        i = max(int(np.searchsorted(times, t + 1e-12 * max(1.0, abs(t)), side="right")) - 1, 0)
        for col in table.dtype.names[1:]:
            m = ELEMENT.match(col)
            name, k = (m.group(1), int(m.group(2)) - 1) if m else (col, 0)
            current[name][k] = float(table[col][i])
        for name in ctx.inputs:
            expect_ok(inst, inst.float64([name], current[name])[0])

    def sample():
        s, y = inst.float64(ctx.outputs)
        expect_ok(inst, s)
        flat, at = {}, 0
        for name in ctx.outputs:
            for k in range(ctx.size[name]):
                flat[f"{name}[{k + 1}]"] = y[at + k]
            flat[name] = y[at]
            at += ctx.size[name]
        return [flat[n] for n in names]

    rows = [[t0, *sample()]]
    steps = int(round((stop - t0) / h))
    for i in range(steps):
        apply(t0 + i * h)
        expect_ok(inst, inst.step(t0 + i * h, h))
        rows.append([t0 + (i + 1) * h, *sample()])
    inst.free()
    result = np.array([tuple(r) for r in rows], dtype=[("time", float)] + [(n, float) for n in names])
    rel_out = validate_result(result, reference.copy(), stop_time=stop)
    if rel_out > 0:
        return [Problem("", f"{Path(cc['reference']).name} vs. the run", f"{100 * rel_out:.1f}% of the samples lie "
                        f"outside fmpy's validate_result band around the reference")]
    ref = np.column_stack([np.interp(result["time"], reference["time"], reference[n]) for n in names])
    got = np.column_stack([result[n] for n in names])
    ctx.note = f"largest deviation from the reference {np.max(np.abs(got - ref)):.2g}"
    return []


def _base(column: str) -> str:
    m = ELEMENT.match(column)
    return m.group(1) if m else column


def _refusal(ctx: Ctx3, calls_before: tuple, fn: str, what: str, rule: str) -> list[Problem]:
    """An instance taken through ``calls_before`` (``"start"`` or an fmi3 function of the instance alone),
    then ``fn``, which must return fmi3Error."""
    inst = ctx.opened()
    for before in calls_before:
        if before == "start":
            inst.start(ctx.t0)
        else:
            expect_ok(inst, inst.call(before, inst.c))
    status = inst.step(ctx.t0, ctx.h) if fn == "fmi3DoStep" else inst.call(fn, inst.c)
    problems = refused(inst, status, what, rule)
    inst.free()
    return problems


def check_event_mode(ctx: Ctx3) -> list[Problem]:
    if ctx.flags["hasEventMode"]:
        raise Skip("the FMU declares an Event Mode")
    return _refusal(ctx, ("start",), "fmi3EnterEventMode", "fmi3EnterEventMode", 'hasEventMode="false"')


def check_nan_input(ctx: Ctx3) -> list[Problem]:
    if not ctx.inputs:
        raise Skip("no Float64 input")
    inst, problems = ctx.opened(), []
    inst.start(ctx.t0)
    for name in ctx.inputs:
        before = inst.float64([name])[1]
        s, _ = inst.float64([name], [math.nan] * ctx.size[name])
        problems += refused(inst, s, f"fmi3SetFloat64({name} = NaN)", "an input must be finite")
        if bits([inst.float64([name])[1]]) != bits([before]):
            problems.append(Problem("", f"fmi3SetFloat64({name} = NaN)", "the refused call changed the input"))
    inst.free()
    return problems


def check_non_positive_step(ctx: Ctx3) -> list[Problem]:
    inst, problems = ctx.opened(), []
    inst.start(ctx.t0)
    for h in (0.0, -ctx.h, math.nan):
        problems += refused(inst, inst.step(ctx.t0, h), f"fmi3DoStep(h={h!r})", "the step must be > 0")
    inst.free()
    return problems


def _round_trip(ctx: Ctx3, serialize: bool) -> list[Problem]:
    flag = "canSerializeFMUState" if serialize else "canGetAndSetFMUState"
    if not ctx.flags[flag]:
        raise Skip(f"{flag} is false")
    inst = ctx.opened()
    inst.start(ctx.t0)
    ctx.run(inst, 0, WARM_UP)
    state = ctypes.c_void_p()
    expect_ok(inst, inst.call("fmi3GetFMUState", inst.c, ctypes.byref(state)))
    if serialize:
        size = ctypes.c_size_t()
        expect_ok(inst, inst.call("fmi3SerializedFMUStateSize", inst.c, state, ctypes.byref(size)))
        data = (ctypes.c_uint8 * size.value)()
        expect_ok(inst, inst.call("fmi3SerializeFMUState", inst.c, state, data, size))
        expect_ok(inst, inst.call("fmi3FreeFMUState", inst.c, ctypes.byref(state)))
    first = ctx.run(inst, WARM_UP, COMPARE)
    if serialize:
        state = ctypes.c_void_p()
        expect_ok(inst, inst.call("fmi3DeserializeFMUState", inst.c, data, size, ctypes.byref(state)))
    expect_ok(inst, inst.call("fmi3SetFMUState", inst.c, state))
    again = ctx.run(inst, WARM_UP, COMPARE)
    expect_ok(inst, inst.call("fmi3FreeFMUState", inst.c, ctypes.byref(state)))
    inst.free()
    return _first_difference(first, again, "after the state was set")


def _short_run(ctx: Ctx3, inst: Instance3) -> list[tuple]:
    inst.start(ctx.t0)
    return ctx.run(inst, 0, SHORT_RUN)


def _first_difference(a, b, what: str) -> list[Problem]:
    diff = next((k for k, (x, y) in enumerate(zip(bits(a), bits(b))) if x != y), None)
    return [] if diff is None else [Problem("", f"step {diff} {what}", "the outputs differ (not bit for bit)")]


def check_reset(ctx: Ctx3) -> list[Problem]:
    inst = ctx.opened()
    first = _short_run(ctx, inst)
    expect_ok(inst, inst.call("fmi3Reset", inst.c))
    again = _short_run(ctx, inst)
    inst.free()
    return _first_difference(first, again, "after fmi3Reset")


def check_two_instances(ctx: Ctx3) -> list[Problem]:
    """Two instances stepped in turn give what one alone gives."""
    alone = ctx.opened("alone")
    reference = _short_run(ctx, alone)
    alone.free()
    a, b = ctx.opened("a"), ctx.opened("b")
    a.start(ctx.t0)
    b.start(ctx.t0)
    rows_a, rows_b = [], []
    for k in range(SHORT_RUN):
        rows_a += ctx.run(a, k, 1)
        rows_b += ctx.run(b, k, 1)
    a.free()
    b.free()
    return _first_difference(reference, rows_a, "of the first of two instances") + \
        _first_difference(reference, rows_b, "of the second of two instances")


def check_variable_steps(ctx: Ctx3) -> list[Problem]:
    inst = ctx.opened()
    inst.start(ctx.t0)
    t = ctx.t0
    for k, factor in enumerate(VARIABLE_STEPS * 4):
        ctx.drive(inst, k)
        expect_ok(inst, inst.step(t, factor * ctx.h))
        t += factor * ctx.h
        s, y = inst.float64(ctx.outputs)
        expect_ok(inst, s)
        if not all(map(math.isfinite, y)):
            inst.free()
            return [Problem("", f"after fmi3DoStep(t={t!r})", "an output is not finite")]
    inst.free()
    return []


CHECKS3 = {
    "run.default-experiment": check_default_experiment,
    "run.cross-check": check_cross_check,
    "sequence.do-step-before-initialization": lambda ctx: _refusal(
        ctx, (), "fmi3DoStep", "fmi3DoStep before fmi3EnterInitializationMode", "only in Step Mode"),
    "sequence.exit-initialization-twice": lambda ctx: _refusal(
        ctx, ("start",), "fmi3ExitInitializationMode", "a second fmi3ExitInitializationMode",
        "only in Initialization Mode"),
    "sequence.terminate-twice": lambda ctx: _refusal(
        ctx, ("start", "fmi3Terminate"), "fmi3Terminate", "a second fmi3Terminate", "not in Terminated"),
    "sequence.event-mode-undeclared": check_event_mode,
    "input.nan": check_nan_input,
    "step.non-positive": check_non_positive_step,
    "state.get-set": lambda ctx: _round_trip(ctx, False),
    "state.serialize": lambda ctx: _round_trip(ctx, True),
    "reset.same-run": check_reset,
    "instances.independent": check_two_instances,
    "step.variable": check_variable_steps,
}


def run_check(check: str, config: dict, trace_fd) -> dict:
    """One check, in the child: its problems, or why it was skipped (``child.run`` for ``config["fmi"] == 3``)."""
    from dataclasses import asdict

    try:
        ctx = Ctx3(config, trace_fd)
        problems = CHECKS3[check](ctx)
    except Skip as e:
        return {"skipped": True, "note": str(e)}
    except Failed as e:
        problems, ctx = [Problem(check, e.location, e.message)], None
    return {"problems": [dict(asdict(p), check=check) for p in problems], "note": ctx.note if ctx else ""}
