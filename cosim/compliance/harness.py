"""The harness of the dynamic checks: the check's context, and starting, stepping and observing an FMU.

A check (:mod:`cosim.compliance.dynamic`) gets a :class:`Context`, opens instances with
:meth:`Context.opened` (freed whatever happens), passes them through initialization
with :func:`start`, steps them with :func:`run_steps` and reads what it compares with
:func:`observe`. A call that does not return what FMI 2.0 asks for ends the check with
:class:`Failed`, naming the call; :class:`Skip` says the check does not apply.
"""
from __future__ import annotations

import math
import struct
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from .fmi2 import ERROR, WARNING, Instance, Library, status_name
from .model import ModelInfo
from .report import Problem


class Skip(Exception):
    """The check does not apply to this FMU (the reason is the message)."""


class Failed(Exception):
    """A problem that ends the check: ``location`` and ``message``."""

    def __init__(self, location: str, message: str):
        super().__init__(message)
        self.location, self.message = location, message


@dataclass
class Context:
    """What a check works with: the FMU's model info, its extracted folder, its loaded binary, the options."""

    info: ModelInfo
    root: Path
    lib: Library
    options: dict
    note: str = ""  # shown beside a check that ran but did less than its full job

    @contextmanager
    def opened(self, name: str = "instance") -> Iterator[Instance]:
        """A new :class:`Instance` (not yet instantiated), freed on leaving the block whatever happened."""
        inst = Instance(self.lib, self.info.guid, self.root / "resources", name)
        try:
            yield inst
        finally:
            inst.free_instance()

    @property
    def experiment(self) -> tuple[float, float, float]:
        """(startTime, stopTime, stepSize) of the DefaultExperiment, with defaults for what is missing.

        Whatever xs:double values the modelDescription holds (1e308, a stop before the start,
        a step of 1e-300), the three are finite, ``t0 < stop`` and ``0 < h <= stop - t0``; the
        number of steps ``(stop - t0) / h`` may still be ``inf``.
        """
        de = self.info.default_experiment or {}
        t0 = _finite(de.get("startTime"), 0.0)
        stop = _finite(de.get("stopTime"), None)
        if stop is None or not (stop > t0 and math.isfinite(stop - t0)):
            span = 1.0  # the smallest power of 2 >= 1 that time at t0 resolves
            while not t0 + span > t0:
                span *= 2.0
            t0, stop = (t0, t0 + span) if math.isfinite(t0 + span) else (0.0, 1.0)
        h = _finite(de.get("stepSize"), None)
        if h is None or not 0 < h <= stop - t0:
            h = (stop - t0) / 500
            if not h > 0.0:  # a span of a few subnormals: one step
                h = stop - t0
        return t0, stop, h

    @property
    def observed(self):
        """(type, value references, names) of what the checks compare: the outputs, else the Real locals."""
        groups = []
        for type_ in ("Real", "Integer", "Boolean", "Enumeration"):
            vs = self.info.of("output", type_)
            if vs:
                groups.append((type_, [v.vr for v in vs], [v.name for v in vs]))
        if not groups:
            vs = [v for v in self.info.of("local") if v.variability != "constant"]
            if vs:
                groups.append(("Real", [v.vr for v in vs], [v.name for v in vs]))
        return groups

    def require(self, flag: str) -> None:
        """:class:`Skip` unless the capability ``flag`` of the modelDescription is "true"."""
        if not self.info.flags.get(flag):
            raise Skip(f'{flag} is not "true"')

    @property
    def once(self) -> bool:
        """The FMU may be instantiated only once per process: checks use a single instance."""
        return bool(self.info.flags.get("canBeInstantiatedOnlyOncePerProcess"))

    @property
    def real_inputs(self):
        return [v for v in self.info.of("input") if v.variability in ("continuous", "discrete")]


def _finite(value, default):
    """``value`` if it is a finite number, else ``default``."""
    return value if isinstance(value, float) and math.isfinite(value) else default


def expect_ok(inst: Instance, status: int, why: str = "") -> None:
    if status > WARNING:
        raise Failed(inst.last, f"returned {status_name(status)}, expected fmi2OK{why}{inst.logged()}")


def expect_error(inst: Instance, status: int, rule: str) -> Problem | None:
    """A problem unless the last call returned fmi2Error or fmi2Fatal."""
    if status >= ERROR:
        return None
    return Problem("", inst.last, f"returned {status_name(status)}; {rule} must return fmi2Error or fmi2Fatal")


def instantiate_or_fail(inst: Instance) -> None:
    """fmi2Instantiate; :class:`Failed` if it returned NULL."""
    if not inst.instantiate():
        raise Failed(inst.last, "returned NULL: the FMU could not be instantiated" + inst.logged())


def start(ctx: Context, inst: Instance, t0: float | None = None, instantiate: bool = True,
          stop: float | None = None, initialize=None) -> None:
    """Instantiate (unless reset), set up the experiment and pass through initialization mode.

    ``t0`` and ``stop`` default to the DefaultExperiment's (:attr:`Context.experiment`);
    ``initialize(inst)``, if given, runs in initialization mode.
    """
    t0 = ctx.experiment[0] if t0 is None else t0
    stop = ctx.experiment[1] if stop is None else stop
    if instantiate:
        instantiate_or_fail(inst)
    expect_ok(inst, inst.setup_experiment(t0, stop))
    expect_ok(inst, inst.enter_initialization_mode())
    if initialize is not None:
        initialize(inst)
    expect_ok(inst, inst.exit_initialization_mode())


def observe(ctx: Context, inst: Instance, after: str = "") -> tuple:
    """The observed values; a non-finite Real is a problem (``after`` names the call it followed)."""
    row = []
    for type_, vrs, names in ctx.observed:
        status, values = inst.get(type_, vrs)
        expect_ok(inst, status)
        if type_ == "Real":
            for name, value in zip(names, values):
                if not math.isfinite(value):
                    raise Failed(after or inst.last, f"{name} = {value!r} after an accepted step: "
                                                     f"every output must be finite")
        row += values
    return tuple(row)


def excitation(ctx: Context, phase: float = 0.0):
    """Inputs for step i: start + a small sinusoid, inside [min, max]. ``None`` if the FMU has no Real input."""
    inputs = ctx.real_inputs
    if not inputs:
        return None

    def num(text, default):
        try:
            return float(text)
        except (TypeError, ValueError):
            return default

    def at(i: int) -> list[float]:
        out = []
        for k, v in enumerate(inputs):
            s = num(v.start, 0.0)
            value = s + 0.1 * max(abs(s), 1.0) * math.sin(0.37 * i + 1.3 * k + phase)
            lo, hi = num(v.min, -math.inf), num(v.max, math.inf)
            out.append(min(max(value, lo), hi))
        return out

    at.vrs = [v.vr for v in inputs]
    return at


def run_steps(ctx: Context, inst: Instance, first: int, n: int, h: float, drive=None, t0=None) -> list[tuple]:
    """Steps ``first .. first+n-1`` at t = t0 + i*h, inputs from ``drive``; the observed values after each."""
    t0 = ctx.experiment[0] if t0 is None else t0
    rows = []
    for i in range(first, first + n):
        if drive is not None:
            expect_ok(inst, inst.set("Real", drive.vrs, drive(i)))
        expect_ok(inst, inst.do_step(t0 + i * h, h))
        step = inst.last
        rows.append(observe(ctx, inst, after=step))
    return rows


def as_bits(row) -> tuple:
    """``row`` with every float as its 8 bytes, so that comparing tells -0.0 from 0.0 and NaN equals itself."""
    return tuple(struct.pack("<d", v) if isinstance(v, float) else v for v in row)


def first_difference(ctx: Context, a: list[tuple], b: list[tuple], first: int, h: float) -> str | None:
    """Where two runs first differ (bit for bit), as text; ``None`` if they are identical."""
    names = [n for _, _, ns in ctx.observed for n in ns]
    t0 = ctx.experiment[0]
    if len(a) != len(b):
        return f"the runs have {len(a)} and {len(b)} steps"
    for i, (ra, rb) in enumerate(zip(a, b)):
        if as_bits(ra) != as_bits(rb):
            j = next(k for k in range(len(ra)) if as_bits((ra[k],)) != as_bits((rb[k],)))
            return f"{names[j]} after the step to t = {t0 + (first + i + 1) * h!r}: {ra[j]!r} vs. {rb[j]!r}"
    return None
