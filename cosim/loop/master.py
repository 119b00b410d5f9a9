"""The fixed-step master: sample, control, limit, delay, hold, step.

At each communication point ``t_n = t0 + n h`` the master reads the positions (the
only measurements, plus the scenario's seeded noise), asks the controller for the
command, passes it through the actuator (``[actuator]``) and the input delay
(``simulation.input_delay``) and holds the result over ``[t_n, t_n+1)`` (zero-order
hold) while the backend steps the plant. Everything per step goes into preallocated
arrays: memory stays flat and nothing is allocated per step by the master.
"""
from __future__ import annotations

import math
import time
from array import array
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..errors import CosimError
from ..interrupt import INTERRUPT
from .signals import disturbance_grid, noise_grid, reference_grid, reference_schedule, time_grid


@dataclass
class RunResult:
    """Arrays of one run, row ``n`` at ``t_n``; ``u[n]`` is held over ``[t_n, t_n+1)``."""

    t: np.ndarray
    x: np.ndarray          # positions y1..yN then velocities v1..vN
    u: np.ndarray          # the input the plant held: the command limited by the actuator, then delayed
    sigma: np.ndarray      # NaN in open loop
    F_ref: np.ndarray      # the reference F*: the one the controller planned, where it replanned (robust)
    loop_seconds: float
    backend: str
    open_loop: bool
    controller: dict = field(default_factory=dict)
    u_cmd: np.ndarray | None = None   # the controller's command u_cmd[n] = f(y(t_n)); None in open loop
    F_paper: np.ndarray | None = None  # the scenario's reference, where the controller planned another (F_ref)

    @property
    def n(self) -> int:
        return self.x.shape[1] // 2

    @property
    def y(self) -> np.ndarray:
        return self.x[:, : self.n]

    @property
    def error(self) -> np.ndarray:
        """Tracking error as plotted in Fig. 4b: ``e_F = F* - F``."""
        return self.F_ref - self.x[:, self.n - 1]


def open_loop_input(scenario, F_ref: np.ndarray) -> np.ndarray:
    """Fig. 2's input: the static equilibrium force of the reference, the model's :func:`equilibrium_input`.

    ``u = k F* - N(N+1)/2 m_c g``; for ``N = 3`` this is ``u = k (F* - 5.886)`` with the paper's
    values, i.e. ``y0 = F* - 5.886``.
    """
    from plant_fmu.cable_model import equilibrium_input

    return equilibrium_input(scenario.model, F_ref)


def run_loop(scenario, backend, progress: bool = False) -> RunResult:
    """Run one scenario on a started-here ``backend``; the backend is always closed afterwards.

    At ``t_n = t0 + n h`` (``n = 0 .. steps - 1``), in this order:

    1. ``y_n``: the positions the backend returned for ``t_n`` (plus the seeded noise);
    2. ``u_cmd[n] = f(y_n)``: the controller's command (:meth:`controller.FlatnessController.step`);
    3. ``u_act[n]``: the command rate-limited and saturated by ``[actuator]``
       (:class:`controller.Actuator`, ``u_act[-1] = initial.u``); the controller is told
       ``u_act[n]`` (:meth:`~controller.FlatnessController.applied`), not the delayed value;
    4. ``u[n] = u_act[n - d]`` for ``n >= d``, ``initial.u`` for ``n < d``, with
       ``d = simulation.input_delay`` (a ring of ``d`` values);
    5. the backend holds ``u[n]`` over ``[t_n, t_n+1)`` and returns the state at ``t_n+1``.

    ``d = 0`` is the ideal sampled loop: the command computed from ``y(t_n)`` acts at once.
    ``d = 1`` is what a fixed-step Jacobi master (libcosim, Ecos) does with the plant and a
    controller FMU: both step over ``[t_n, t_n+1)`` on the inputs they were given at
    ``t_n``, and only then are outputs moved to inputs, so ``u_n`` reaches the plant at
    ``t_n+1`` (README, "Sampling and input delay"). Row ``steps`` holds the next command and
    the input that would be held next. ``RunResult.u`` is the applied ``u``, ``u_cmd`` the
    command. An open-loop run holds its prescribed input as it is (no actuator, no delay).

    A Ctrl-C or SIGTERM recorded by :data:`cosim.interrupt.INTERRUPT` raises
    ``KeyboardInterrupt`` after the step it arrived in, and in place of any error it caused.
    The first one is only recorded while the backend runs, so no exception is raised inside
    the FMU's own Python code (where pythonfmu would swallow it).
    """
    sim = scenario.simulation
    h, steps, n = sim.step, scenario.steps, scenario.n
    t = time_grid(scenario)
    ref = reference_grid(scenario, t)
    dist = disturbance_grid(scenario, t)
    noise = noise_grid(scenario, steps)
    X = np.empty((steps + 1, 2 * n))
    U = np.empty(steps + 1)
    S = np.full(steps + 1, np.nan)
    open_loop = bool(sim.open_loop)
    ctrl = actuator = U_cmd = None
    u0 = float(scenario.initial.u)
    delay = 0 if open_loop else int(sim.input_delay or 0)
    if not open_loop:
        from controller import Actuator, FlatnessController

        # the schedule beside its rows: the robust variant's plan covers all of it, whatever the stop time
        ctrl = FlatnessController(scenario.controller, scenario.model, h, ref,
                                  (scenario.actuator.u_max, scenario.actuator.du_max), float(sim.start),
                                  reference_schedule(scenario))
        U_cmd = np.empty(steps + 1)
        if scenario.actuator.limits:
            actuator = Actuator(scenario.actuator.u_max, scenario.actuator.du_max, h)
            actuator.reset(u0)
    # the last d actuator outputs, u_act[n - d] at index n % d (initial.u before the first)
    ring = array("d", [u0]) * delay
    # the controller has taken what it needs: keep F* only (memory stays flat in the loop)
    F_ref = ref[:, 0].copy()
    del ref
    if open_loop:
        U[:] = open_loop_input(scenario, F_ref)
    # while the backend runs, a first Ctrl-C/SIGTERM is only recorded: the loop looks after every step
    with polled_loop(steps, progress, backend.close) as (interrupt, bar):
        X[0] = backend.start(scenario)
        interrupt.check()
        y_meas = X[0, :n] if noise is None else X[0, :n] + noise[0]
        if ctrl is not None:
            ctrl.reset(y_meas.copy(), u0)
        # bound once: a lookup fewer per step for each (the in-process loop is a few microseconds a step);
        # the columns written through memoryviews and the times read as floats, a numpy scalar fewer each
        ctrl_step, backend_step, isfinite = (None if ctrl is None else ctrl.step), backend.step, math.isfinite
        u_col, s_col = memoryview(U), memoryview(S)
        cmd_col = None if U_cmd is None else memoryview(U_cmd)
        times, positions = t.tolist(), X[:, :n]
        begin = time.perf_counter()
        for k in range(steps):
            if ctrl is not None:
                y_meas = positions[k] if noise is None else positions[k] + noise[k]
                u, s_col[k] = ctrl_step(k, y_meas)
                if not isfinite(u):
                    raise CosimError(f"controller output u = {float(u)!r} at t = {times[k]!r}: the loop diverged")
                cmd_col[k] = u
                # the actuator limits the command, and the controller is told what it let through
                if actuator is not None:
                    u = actuator.apply(u)
                    ctrl.applied(u)
                # the delay: hold u_act[k - d] and keep u_act[k] in its place
                if delay:
                    j = k % delay
                    u, ring[j] = ring[j], u
                u_col[k] = u
            else:
                u = u_col[k]
            X[k + 1] = backend_step(k, times[k], h, u, None if dist is None else dist[k])
            if interrupt.signum is not None:
                raise KeyboardInterrupt
            if bar is not None and k % 2000 == 1999:
                bar.update(2000)
        loop_seconds = time.perf_counter() - begin
        if ctrl is not None:  # the last row: the next command and the input that would be held next
            y_meas = X[steps, :n] if noise is None else X[steps, :n] + noise[steps]
            U_cmd[steps], S[steps] = ctrl.step(steps, y_meas)
            u = U_cmd[steps] if actuator is None else actuator.apply(float(U_cmd[steps]))
            U[steps] = ring[steps % delay] if delay else u
    if not np.all(np.isfinite(X)):
        raise CosimError("the plant state became non-finite: the loop diverged")
    # the robust variant's error is against the reference it planned; the scenario's is kept beside it
    planned = None if ctrl is None else ctrl.planned_reference
    F_paper = None if planned is None else F_ref
    return RunResult(t=t, x=X, u=U, sigma=S, F_ref=F_ref if planned is None else planned, loop_seconds=loop_seconds,
                     backend=backend.name, open_loop=open_loop, controller={} if ctrl is None else ctrl.info(),
                     u_cmd=U_cmd, F_paper=F_paper)


def _progress(steps: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # shown only when the run takes longer than about 2 s
    return tqdm(total=steps, unit="step", delay=2.0, mininterval=0.5, leave=False)


@contextmanager
def polled_loop(steps: int, progress: bool, close):
    """The frame of a loop of ``steps`` steps that Ctrl-C or SIGTERM may stop; yields ``(interrupt, bar)``.

    Inside, a first signal is only recorded (:meth:`cosim.interrupt.Interrupt.polled`): the
    loop looks at ``interrupt.signum`` after each step and raises ``KeyboardInterrupt``
    itself, and advances ``bar`` (a progress bar, None without ``progress``); both stay in
    the loop's own lines, which then cost no call per step. A :class:`CosimError` raised
    while a signal is recorded becomes the interrupt (the FMI error it caused). The bar is
    closed and ``close()`` called in every case; a signal recorded by then raises
    ``KeyboardInterrupt`` once the loop is left.
    """
    bar = _progress(steps, progress)
    interrupt = INTERRUPT
    with interrupt.polled():
        try:
            yield interrupt, bar
        except CosimError:
            interrupt.check()  # an FMI error caused by an interrupt is the interrupt
            raise
        finally:
            if bar is not None:
                bar.close()
            close()
    interrupt.check()


# the scalar entries of metrics(): the ones a sweep can collect (its sweep.metrics)
SCALAR_METRICS = (
    "max_abs_error_after_transient",
    "final_abs_error",
    "rms_error",
    "rms_error_after_transient",
    "peak_abs_u",
    "u_total_variation_late",
    "loop_seconds",
    "us_per_step",
    "steps",
)


def metrics(result: RunResult, transient: float = 2.0, late: tuple[float, float] = (8.5, 10.0)) -> dict:
    """The figures a run is judged by (see README, "metrics.json")."""
    t, e, u = result.t, result.error, result.u
    after = t >= transient - 1e-12
    in_late = (t >= late[0] - 1e-12) & (t <= late[1] + 1e-12)
    out = {
        "steps": int(len(t) - 1),
        "h": float(t[1] - t[0]) if len(t) > 1 else 0.0,
        "stop_time": float(t[-1]),
        "backend": result.backend,
        "open_loop": result.open_loop,
        "loop_seconds": float(result.loop_seconds),
        "us_per_step": float(result.loop_seconds / max(1, len(t) - 1) * 1e6),
        "max_abs_error_after_transient": float(np.max(np.abs(e[after]))) if after.any() else None,
        "final_abs_error": float(abs(e[-1])),
        "rms_error": float(np.sqrt(np.mean(e ** 2))),
        "rms_error_after_transient": float(np.sqrt(np.mean(e[after] ** 2))) if after.any() else None,
        "peak_abs_u": float(np.max(np.abs(u))),
        "u_total_variation_late": float(np.sum(np.abs(np.diff(u[in_late])))) if in_late.sum() > 1 else None,
    }
    if result.open_loop:
        y = result.y
        late_rows = t >= 8.0
        out["residual_oscillation_after_8s"] = (
            [float(np.ptp(y[late_rows, i])) for i in range(result.n)] if late_rows.any() else None)
    else:
        out["controller"] = result.controller
    return out
