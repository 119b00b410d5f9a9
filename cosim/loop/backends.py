"""Ways to step the plant: through the FMU with fmpy or libcosim, or in-process.

Every backend has the same small interface, used by :func:`cosim.loop.master.run_loop`::

    backend.start(scenario) -> x0            # positions then velocities at t0
    backend.step(n, t, h, u, d) -> x         # hold u (and forces d) over [t, t + h]
    backend.close()

``x`` may be a buffer the backend reuses: copy what you keep.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import CosimError

INT64_MAX = 2 ** 63 - 1


def libcosim_problems(sim) -> list[str]:
    """What libcosim cannot run: it counts time in int64 nanoseconds, from 0.

    ``sim`` is the scenario's :class:`~cosim.scenario.sections.Simulation`; each problem is one line naming the key.
    """
    out = []
    if sim.start != 0.0:
        out.append(f"simulation.start must be 0 with backend libcosim (its clock starts at 0), got {sim.start!r}")
    h_ns = sim.step * 1e9
    # a whole number of ns up to float rounding (1e-6 ns, or 1e-12 relative for long steps)
    if not h_ns < INT64_MAX or round(h_ns) < 1 or abs(h_ns - round(h_ns)) > max(1e-6, 1e-12 * h_ns):
        out.append(f"simulation.step must be a whole number of nanoseconds (>= 1e-9 s) with backend libcosim "
                   f"(it counts time in integer ns), got {sim.step!r} s")
    if not sim.stop * 1e9 < INT64_MAX:
        out.append(f"simulation.stop must be < {INT64_MAX / 1e9:.4g} s with backend libcosim (int64 nanoseconds), "
                   f"got {sim.stop!r}")
    return out


def fmu_parameters(scenario) -> dict[str, float]:
    """Parameters and start values of the FMU for a scenario."""
    p = scenario.plant
    out = {k: float(getattr(p, k)) for k in ("m_c", "k", "g", "c")}
    for i, (y, v) in enumerate(zip(scenario.initial.y, scenario.initial.v)):
        out[f"y{i + 1}_start"] = y
        out[f"v{i + 1}_start"] = v
    return out


class InprocessBackend:
    """The pure plant model, no FMI: the baseline for overhead and fast design work."""

    name = "inprocess"

    def start(self, scenario):
        from plant_fmu.cable_model import CableModel

        self.model = CableModel(scenario.plant, scenario.initial.y, scenario.initial.v)
        model_step = self.model.step
        # the master's call goes straight to the model's step: one Python call a step less
        self.step = lambda n, t, h, u, d: model_step(u, h, d)
        return self.model.x.copy()

    def step(self, n, t, h, u, d):
        return self.model.step(u, h, d)

    def close(self):
        pass


class FmpyBackend:
    """The plant FMU through fmpy's FMU2Slave (or FMU3Slave), with raw ctypes calls in the loop."""

    name = "fmpy"

    def __init__(self, fmu_path: str | Path, logging_on: bool = False):
        self.fmu_path = Path(fmu_path)
        self.logging_on = logging_on
        self.fmu = None

    def start(self, scenario):
        from .fmu3_instance import open_instance

        n = scenario.n
        self.fmu = open_instance(self.fmu_path, logging_on=self.logging_on)  # FMI 2.0 or 3.0
        try:
            self.fmu.initialize(scenario.simulation.start, fmu_parameters(scenario))
            self._in_u = self.fmu.real_port(["u"])
            self._in_all = self.fmu.real_port(["u"] + [f"d{i + 1}" for i in range(n)])
            self._out = self.fmu.real_port([f"y{i + 1}" for i in range(n)] + [f"v{i + 1}" for i in range(n)])
            self._step_u = self.fmu.stepper(self._in_u, self._out)
            self._step_all = self.fmu.stepper(self._in_all, self._out)
            self._u = self._in_u.values
            return self.fmu.get_port(self._out).copy()
        except BaseException:
            self.close()
            raise

    def step(self, n, t, h, u, d):
        if d is None:
            self._u[0] = u
            return self._step_u(t, h)
        ud = self._in_all.values
        ud[0] = u
        ud[1:] = d
        return self._step_all(t, h)

    def close(self):
        if self.fmu is not None:
            self.fmu.close()
            self.fmu = None


class LibcosimBackend:
    """The same FMU stepped by DNV's libcosim (C++), through libcosimpy.

    libcosim counts time in integer nanoseconds, so ``h`` must be a whole number of ns.
    """

    name = "libcosim"

    def __init__(self, fmu_path: str | Path):
        self.fmu_path = Path(fmu_path)
        self.execution = None

    def start(self, scenario):
        try:
            from libcosimpy.CosimExecution import CosimExecution
            from libcosimpy.CosimSlave import CosimLocalSlave
            from libcosimpy.CosimObserver import CosimObserver
            from libcosimpy.CosimManipulator import CosimManipulator
            from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        except ImportError:
            raise CosimError("backend libcosim needs libcosimpy: pip install 'cable-cosim[libcosim]'") from None
        from fmpy import read_model_description

        sim = scenario.simulation
        problems = libcosim_problems(sim)  # load_scenario has reported these already
        if problems:
            raise CosimError(f"backend libcosim: {problems[0]}")
        h_ns = sim.step * 1e9
        log_output_level(CosimLogLevel.WARNING)
        md = read_model_description(str(self.fmu_path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        n = scenario.n
        self.execution = CosimExecution.from_step_size(step_size=int(round(h_ns)))
        slave = CosimLocalSlave(fmu_path=str(self.fmu_path), instance_name="plant")
        self.index = self.execution.add_local_slave(local_slave=slave)
        if self.index < 0:
            raise CosimError(f"backend libcosim could not load {self.fmu_path}")
        self.observer = CosimObserver.create_last_value()
        self.manipulator = CosimManipulator.create_override()
        self.execution.add_observer(observer=self.observer)
        self.execution.add_manipulator(manipulator=self.manipulator)
        for name, value in fmu_parameters(scenario).items():
            self.execution.real_initial_value(self.index, vr[name], value)
        self.execution.real_initial_value(self.index, vr["u"], float(scenario.initial.u))
        self._vr_u = [vr["u"]]
        self._vr_in = [vr["u"]] + [vr[f"d{i + 1}"] for i in range(n)]
        self._vr_out = [vr[f"y{i + 1}"] for i in range(n)] + [vr[f"v{i + 1}"] for i in range(n)]
        # one zero-length step would advance time; libcosim initialises on the first step,
        # so the initial outputs are the start values
        return np.array(list(scenario.initial.y) + list(scenario.initial.v), dtype=float)

    def step(self, n, t, h, u, d):
        if d is None:
            ok = self.manipulator.slave_real_values(self.index, self._vr_u, [float(u)])
        else:
            ok = self.manipulator.slave_real_values(self.index, self._vr_in, [float(u), *map(float, d)])
        if ok is False:
            raise CosimError("libcosim: setting the input failed")
        if not self.execution.step():
            raise CosimError(f"libcosim: step at t = {t!r} failed")
        return np.array(self.observer.last_real_values(self.index, self._vr_out), dtype=float)

    def close(self):
        if self.execution is not None:
            try:
                self.execution.stop()
            except Exception:
                pass
            self.execution = None


@dataclass(frozen=True)
class BackendInfo:
    """One way to step the plant: its name, whether it runs the FMU, and what it cannot run."""

    name: str
    needs_fmu: bool
    make: Callable        # (fmu_path) -> a backend
    describe: str         # for --help
    limits: Callable = lambda sim: []   # Simulation -> problems, one line each
    closes_loop: bool = False           # it steps the controller too (an exported system): its delay is fixed
    input_delay: int = 0                # steps from the controller's output to the plant's input (C1)


# every backend, the default first
REGISTRY = {b.name: b for b in (
    BackendInfo("fmpy", True, FmpyBackend, "fmpy (default)"),
    BackendInfo("libcosim", True, LibcosimBackend, "libcosim (libcosimpy)", libcosim_problems),
    BackendInfo("inprocess", False, lambda fmu_path: InprocessBackend(), "inprocess (pure model, no FMI)"),
    # the exported system (cosim.loop.system_export) in libcosim, closed by its own master (cosim.loop.system_run);
    # an open-loop run (the companion of Fig. 2) steps the plant FMU alone in libcosim
    BackendInfo("libcosim-ssp", True, LibcosimBackend,
                "libcosim-ssp (the exported SSP system: plant and controller FMUs in libcosim, input delay 1)",
                libcosim_problems, closes_loop=True, input_delay=1),
)}
BACKEND_NAMES = tuple(REGISTRY)


def resolve_input_delay(sim, grid_ok: bool = True):
    """``(sim, problems)``: ``simulation.input_delay`` resolved and checked against the backend.

    Not given (``None``), it is the backend's own delay. A backend that closes the loop
    itself has a fixed delay and refuses any other. With a valid time grid (``grid_ok``)
    the delay must not exceed the step count: the plant would never see the controller.
    """
    info, d = REGISTRY[sim.backend], sim.input_delay
    if d is None:
        return dataclasses.replace(sim, input_delay=info.input_delay), []
    fixed = info.input_delay
    if info.closes_loop and d != fixed:
        return sim, [f"simulation.input_delay must be {fixed} with backend {info.name} (its master moves the "
                     f"controller's output to the plant {fixed} step{'s' * (fixed != 1)} later), got {d}"]
    if grid_ok and d > sim.steps:
        return sim, [f"simulation.input_delay must be <= the step count {sim.steps} (the plant would never see "
                     f"the controller's output), got {d}"]
    return sim, []


def needs_fmu(name: str) -> bool:
    """Whether backend ``name`` steps the plant FMU (so a run needs its path)."""
    return REGISTRY[name].needs_fmu


def make_backend(name: str, fmu_path: str | Path | None = None):
    """A backend by name; FMU backends need ``fmu_path``."""
    if name not in REGISTRY:
        raise CosimError(f"--backend must be one of {', '.join(BACKEND_NAMES)}, got {name!r}")
    info = REGISTRY[name]
    if info.needs_fmu and fmu_path is None:
        raise CosimError(f"backend {name} steps the plant FMU: give its path (cosim.fmu_cache.ensure_fmu builds it)")
    return info.make(fmu_path)
