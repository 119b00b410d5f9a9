"""The dynamic checks of an FMI 3.0 co-simulation FMU, each run in a child process (``child.py``).

Each drives the FMU through :mod:`cosim.compliance.fmi3_harness` (every fmi3 call traced, its
status looked at) and returns the problems it found. The cross-check's columns name array
elements as ``y[1]`` (FMI 3.0's structured names, from 1).
"""
from __future__ import annotations

import ctypes
import math
import re
from pathlib import Path

from .fmi3_harness import Ctx3, Instance3, bits, expect_ok, refused
from .harness import Failed, Skip
from .report import Problem

WARM_UP, COMPARE, SHORT_RUN = 5, 20, 50
VARIABLE_STEPS = (1.0, 0.5, 2.0, 0.25, 1.75, 3.0, 0.1, 1.4)  # factors of h, cycled (as for FMI 2.0)
ELEMENT = re.compile(r"^(.+)\[(\d+)\]$")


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
