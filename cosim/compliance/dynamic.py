"""Dynamic checks: each drives the FMU through FMI calls and returns the problems it found.

They run in a child process (``child.py``), one check per process, so that an FMU that
crashes or hangs takes only that check down; ``suite.py`` reports that as a problem.
Every location is the FMI call, with its arguments, at which the problem showed; the
child fills in the check's name. What they share (the context, starting, stepping and
observing an instance) is :mod:`cosim.compliance.harness`.
"""
from __future__ import annotations

import math
from pathlib import Path

from .fmi2 import ERROR
from .harness import (Context, Failed, Skip, as_bits, excitation, expect_error, expect_ok, first_difference,
                      instantiate_or_fail, observe, run_steps, start)
from .report import Problem

WARM_UP, COMPARE = 5, 20       # steps before a state is saved, steps compared after it
SHORT_RUN = 50                 # steps of the reset and two-instance runs
LAG = 3                        # steps the second instance lags behind the first
VARIABLE_STEPS = (1.0, 0.5, 2.0, 0.25, 1.75, 3.0, 0.1, 1.4)  # factors of h, cycled
MAX_NAN_INPUTS = 10


# -- the checks --------------------------------------------------------------------------------
def check_default_experiment_run(ctx: Context) -> list[Problem]:
    """A plain run of the DefaultExperiment: every call fmi2OK, every output finite, then terminate."""
    t0, stop, h = ctx.experiment
    ratio = (stop - t0) / h  # may be 1e300, or inf (stopTime = 1e308, stepSize = 1e-3)
    cap = int(ctx.options.get("max_steps", 100_000))
    steps = int(round(ratio)) if ratio <= cap else cap + 1
    if steps > cap:
        of = f"{round(ratio)}" if ratio < 1e15 else "more than 1e15" if math.isinf(ratio) else f"{ratio:.3g}"
        ctx.note = f"the first {cap} of {of} steps"
    with ctx.opened("plain") as inst:
        start(ctx, inst)
        observe(ctx, inst)
        run_steps(ctx, inst, 0, min(steps, cap), h)
        expect_ok(inst, inst.terminate())
    return []


def check_cross_check(ctx: Context) -> list[Problem]:
    """The FMI cross-check: drive with ``_in.csv``, compare with ``_ref.csv`` by fmpy's rule."""
    import numpy as np
    from fmpy.util import read_csv, validate_result, validate_signal

    cc = ctx.options.get("cross_check")
    if not cc:
        raise Skip(ctx.options.get("cross_check_note", "no cross-check reference"))
    ref_path = Path(cc["reference"])
    in_path = Path(cc["input"]) if cc.get("input") else None
    t0, stop, h = cc["start"], cc["stop"], cc["step"]
    by_name = {v.name: v for v in ctx.info.variables}
    problems = []
    reference = read_csv(str(ref_path))
    names = [n for n in reference.dtype.names[1:]]
    for n in names:
        if n not in by_name:
            problems.append(Problem("", f"{ref_path.name} column \"{n}\"", "is not a variable of the FMU"))
    names = [n for n in names if n in by_name]
    table, drives, parameters = None, [], []
    if in_path is not None:
        table = read_csv(str(in_path))
        for n in table.dtype.names[1:]:
            v = by_name.get(n)
            if v is not None and v.causality == "input":
                drives.append(v)
            elif v is not None and v.causality == "parameter":
                parameters.append(v)  # set once, in initialization mode
            else:
                problems.append(Problem("", f"{in_path.name} column \"{n}\"", "is not an input of the FMU"))
    if problems:
        return problems
    times = np.asarray(table[table.dtype.names[0]], dtype=float) if table is not None else None

    def value_at(v, t):
        col = np.asarray(table[v.name], dtype=float)
        i = max(int(np.searchsorted(times, t + 1e-12 * max(1.0, abs(t)), side="right")) - 1, 0)
        if v.type == "Real" and v.variability == "continuous" and i + 1 < len(times) and times[i + 1] > times[i]:
            w = (t - times[i]) / (times[i + 1] - times[i])
            return float(col[i] + w * (col[i + 1] - col[i]))
        return float(col[i]) if v.type == "Real" else int(col[i])

    def apply(inst, t, variables=drives):
        for v in variables:
            expect_ok(inst, inst.set(v.type, [v.vr], [value_at(v, t)]))

    def sample(inst):
        row = []
        for n in names:
            v = by_name[n]
            status, values = inst.get(v.type, [v.vr])
            expect_ok(inst, status)
            row.append(values[0])
        return row

    steps = int(round((stop - t0) / h))
    rows = []
    with ctx.opened("cross-check") as inst:
        start(ctx, inst, t0, stop=stop, initialize=lambda inst: apply(inst, t0, parameters + drives))
        rows.append([t0, *sample(inst)])
        for i in range(steps):
            t = t0 + i * h
            apply(inst, t)
            expect_ok(inst, inst.do_step(t, h))
            rows.append([t0 + (i + 1) * h, *sample(inst)])
        expect_ok(inst, inst.terminate())
    result = np.array([tuple(r) for r in rows], dtype=[("time", float)] + [(n, float) for n in names])
    rel_out = validate_result(result, reference.copy(), stop_time=stop)
    if rel_out > 0:
        worst = []
        t_ref = reference[reference.dtype.names[0]]
        for n in names:
            *_, outliers = validate_signal(t=result["time"], y=result[n], t_ref=t_ref.copy(),
                                           y_ref=reference[n])
            if np.any(outliers):
                worst.append(f"{n} ({100 * np.mean(outliers):.1f}% outside)")
        source = f" driven by {in_path.name}" if in_path else ""
        problems.append(Problem("", f"{ref_path.name} vs. the run{source} (t = {t0:g} .. {stop:g} s, step {h:g} s)",
                                f"{100 * rel_out:.1f}% of the samples lie outside fmpy's validate_result band "
                                f"around the reference: {', '.join(worst) or 'result too short'}"))
    return problems


def check_do_step_before_initialization(ctx: Context) -> list[Problem]:
    t0, _, h = ctx.experiment
    with ctx.opened("early-step") as inst:
        instantiate_or_fail(inst)
        p = expect_error(inst, inst.do_step(t0, h), "fmi2DoStep before initialization (right after fmi2Instantiate)")
    return [p] if p else []


def check_exit_initialization_twice(ctx: Context) -> list[Problem]:
    with ctx.opened("exit-twice") as inst:
        start(ctx, inst)
        p = expect_error(inst, inst.exit_initialization_mode(), "a second fmi2ExitInitializationMode")
    return [p] if p else []


def check_terminate_twice(ctx: Context) -> list[Problem]:
    _, _, h = ctx.experiment
    with ctx.opened("terminate-twice") as inst:
        start(ctx, inst)
        run_steps(ctx, inst, 0, 1, h)
        expect_ok(inst, inst.terminate())
        p = expect_error(inst, inst.terminate(), "a second fmi2Terminate")
    return [p] if p else []


def check_nan_input(ctx: Context) -> list[Problem]:
    """Setting NaN to each Real input must be refused by fmi2SetReal or by the following fmi2DoStep."""
    inputs = ctx.real_inputs
    if not inputs:
        raise Skip("no Real input")
    t0, _, h = ctx.experiment
    problems = []
    for v in inputs[:1 if ctx.once else MAX_NAN_INPUTS]:
        with ctx.opened(f"nan-{v.name}") as inst:
            start(ctx, inst)
            if inst.set("Real", [v.vr], [math.nan]) >= ERROR:
                continue
            set_call = inst.last
            if inst.do_step(t0, h) >= ERROR:
                continue
            after = ""
            try:
                observe(ctx, inst)
            except Failed as e:
                after = f"; afterwards {e.message.split(' after')[0]}"
            problems.append(Problem("", set_call, f"the NaN input {v.name} was accepted: fmi2SetReal and the "
                                    f"following fmi2DoStep returned no error (one of them must return fmi2Error "
                                    f"or fmi2Fatal){after}"))
    return problems


def check_non_positive_step(ctx: Context) -> list[Problem]:
    t0, _, h = ctx.experiment
    problems = []
    for bad in (0.0,) if ctx.once else (0.0, -h):
        with ctx.opened("bad-step") as inst:
            start(ctx, inst)
            run_steps(ctx, inst, 0, 1, h)
            p = expect_error(inst, inst.do_step(t0 + h, bad), f"fmi2DoStep with communicationStepSize = {bad!r}")
            if p:
                problems.append(p)
    return problems


def _warmed_up_state(ctx: Context, inst):
    """Start ``inst``, run the warm-up steps and take its FMU state (checked to be fmi2OK).

    Returns the state, the step size and the input drive (:func:`excitation`) of the run.
    """
    _, _, h = ctx.experiment
    drive = excitation(ctx)
    start(ctx, inst)
    run_steps(ctx, inst, 0, WARM_UP, h, drive)
    status, state = inst.get_state()
    expect_ok(inst, status)
    return state, h, drive


def check_state_round_trip(ctx: Context) -> list[Problem]:
    """fmi2GetFMUstate, run on, fmi2SetFMUstate, run again: the two runs are identical bit for bit."""
    ctx.require("canGetAndSetFMUstate")
    problems = []
    with ctx.opened("state") as inst:
        state, h, drive = _warmed_up_state(ctx, inst)
        saved = observe(ctx, inst)
        first = run_steps(ctx, inst, WARM_UP, COMPARE, h, drive)
        expect_ok(inst, inst.set_state(state))
        set_call = inst.last
        restored = observe(ctx, inst)
        if as_bits(restored) != as_bits(saved):
            problems.append(Problem("", set_call, f"after restoring, the outputs are {list(restored)}, "
                                    f"not the saved {list(saved)}"))
        second = run_steps(ctx, inst, WARM_UP, COMPARE, h, drive)
        diff = first_difference(ctx, first, second, WARM_UP, h)
        if diff:
            problems.append(Problem("", set_call, f"the run after fmi2SetFMUstate differs from the run after "
                                    f"fmi2GetFMUstate (bit for bit): {diff}"))
        expect_ok(inst, inst.free_state(state))
    return problems


def check_state_serialization(ctx: Context) -> list[Problem]:
    """Serialise a state, run on, deserialise it (here and into a second instance): identical runs."""
    ctx.require("canSerializeFMUstate")
    problems = []
    with ctx.opened("serialize") as inst, ctx.opened("deserialize") as other:
        state, h, drive = _warmed_up_state(ctx, inst)
        status, data = inst.serialize(state)
        expect_ok(inst, status)
        if not data:
            raise Failed(inst.last, "the serialized FMU state is empty (fmi2SerializedFMUstateSize gave 0)")
        expect_ok(inst, inst.free_state(state))
        first = run_steps(ctx, inst, WARM_UP, COMPARE, h, drive)
        for target in (inst,) if ctx.once else (inst, other):
            if target is other:
                start(ctx, other)
            status, restored = target.deserialize(data)
            expect_ok(target, status)
            expect_ok(target, target.set_state(restored))
            set_call = target.last
            again = run_steps(ctx, target, WARM_UP, COMPARE, h, drive)
            diff = first_difference(ctx, first, again, WARM_UP, h)
            if diff:
                where = "the same instance" if target is inst else "a second instance"
                problems.append(Problem("", set_call, f"the run after fmi2DeSerializeFMUstate into {where} differs "
                                        f"from the run after serialising (bit for bit): {diff}"))
            expect_ok(target, target.free_state(restored))
    return problems


def check_reset(ctx: Context) -> list[Problem]:
    """A run, fmi2Reset (in step mode, and after fmi2Terminate), the same run: identical results."""
    _, _, h = ctx.experiment
    drive = excitation(ctx)
    problems = []
    with ctx.opened("reset") as inst:
        start(ctx, inst)
        first = [observe(ctx, inst)] + run_steps(ctx, inst, 0, SHORT_RUN, h, drive)
        for terminate in (False, True):
            if terminate:
                expect_ok(inst, inst.terminate())
            expect_ok(inst, inst.reset())
            reset_call = inst.last
            start(ctx, inst, instantiate=False)
            again = [observe(ctx, inst)] + run_steps(ctx, inst, 0, SHORT_RUN, h, drive)
            diff = first_difference(ctx, first, again, -1, h)
            if diff:
                problems.append(Problem("", reset_call, f"the run after fmi2Reset"
                                        f"{' (after fmi2Terminate)' if terminate else ' (in step mode)'} differs "
                                        f"from the first run: {diff}"))
    return problems


def check_two_instances(ctx: Context) -> list[Problem]:
    """Two instances stepped in turn, with different inputs, give what each gives alone."""
    if ctx.once:
        raise Skip('canBeInstantiatedOnlyOncePerProcess is "true"')
    _, _, h = ctx.experiment
    drives = {"a": excitation(ctx, 0.0), "b": excitation(ctx, 2.0)}
    together = {"a": [], "b": []}
    with ctx.opened("a") as a, ctx.opened("b") as b:
        start(ctx, a)
        start(ctx, b)
        for i in range(SHORT_RUN + LAG):
            if i < SHORT_RUN:
                together["a"] += run_steps(ctx, a, i, 1, h, drives["a"])
            if i >= LAG:
                together["b"] += run_steps(ctx, b, i - LAG, 1, h, drives["b"])
    problems = []
    for name in ("a", "b"):
        with ctx.opened(f"{name}-alone") as alone:
            start(ctx, alone)
            solo = run_steps(ctx, alone, 0, SHORT_RUN, h, drives[name])
        diff = first_difference(ctx, solo, together[name], 0, h)
        if diff:
            problems.append(Problem("", f"instance '{name}' stepped in turn with instance "
                                    f"'{'b' if name == 'a' else 'a'}' (fmi2DoStep, step {h!r})",
                                    f"differs from the same run alone: {diff}"))
    return problems


def check_variable_steps(ctx: Context) -> list[Problem]:
    """Varying communication steps (0.1 h .. 3 h) run with fmi2OK and finite outputs."""
    ctx.require("canHandleVariableCommunicationStepSize")
    t0, stop, h = ctx.experiment
    end = min(stop, t0 + SHORT_RUN * h)
    drive = excitation(ctx)
    with ctx.opened("variable-steps") as inst:
        start(ctx, inst)
        t, i = t0, 0
        while t < end - 1e-12 * max(1.0, abs(end)):
            dt = min(VARIABLE_STEPS[i % len(VARIABLE_STEPS)] * h, end - t)
            if drive is not None:
                expect_ok(inst, inst.set("Real", drive.vrs, drive(i)))
            expect_ok(inst, inst.do_step(t, dt))
            observe(ctx, inst, after=inst.last)
            t, i = t + dt, i + 1
        expect_ok(inst, inst.terminate())
    return []


def binary_exports(ctx: Context) -> list[str]:
    """The fmi2 functions the loaded binary offers (for binaries whose symbols cannot be read statically)."""
    from .static import CORE_FUNCTIONS, FLAG_FUNCTIONS

    names = set(CORE_FUNCTIONS) | {f for fs in FLAG_FUNCTIONS.values() for f in fs} | {"fmi2GetRealOutputDerivatives"}
    return sorted(n for n in names if hasattr(ctx.lib.dll, n))


# check name -> function, in report order
CHECKS = {
    "run.default-experiment": check_default_experiment_run,
    "run.cross-check": check_cross_check,
    "sequence.do-step-before-initialization": check_do_step_before_initialization,
    "sequence.exit-initialization-twice": check_exit_initialization_twice,
    "sequence.terminate-twice": check_terminate_twice,
    "input.nan": check_nan_input,
    "step.non-positive": check_non_positive_step,
    "state.get-set": check_state_round_trip,
    "state.serialize": check_state_serialization,
    "reset.same-run": check_reset,
    "instances.independent": check_two_instances,
    "step.variable": check_variable_steps,
}
