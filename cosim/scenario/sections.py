"""The typed sections of a resolved scenario, beside ``CableParams`` (plant) and ``ControllerConfig``.

Each is a frozen dataclass whose defaults are the paper's (section 4); the keys, their
types and ranges are in :mod:`cosim.scenario.schema`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Simulation:
    """The time grid ``t_n = start + n step`` up to ``stop`` [s], and how the plant is stepped.

    ``input_delay = d`` steps: the plant holds ``u_applied[n] = u_act[n - d]`` over
    ``[t_n, t_n+1)``, ``initial.u`` for ``n < d`` (:func:`cosim.loop.master.run_loop`). ``None``
    (not given) resolves to the backend's own delay (``BackendInfo.input_delay``).
    """

    start: float = 0.0
    stop: float = 10.0
    step: float = 1e-3
    backend: str = "fmpy"
    open_loop: bool = False
    input_delay: int | None = None

    @property
    def steps(self) -> int:
        return int(round((self.stop - self.start) / self.step))


@dataclass(frozen=True)
class Initial:
    """The state at ``start``: positions ``y`` [m], velocities ``v`` [m/s], the input ``u`` held before [N]."""

    y: tuple = ()
    v: tuple = ()
    u: float = 0.0


@dataclass(frozen=True)
class Reference:
    """``F*``: ``F0`` [m], then moves ``(t_start, t_end, F_end)`` (:mod:`controller.reference`)."""

    F0: float = 6.0
    segments: tuple = ((1.0, 4.0, 2.0), (5.0, 8.0, 6.0))


@dataclass(frozen=True)
class Actuator:
    """Between controller and plant: rate limit ``du_max`` [N/s], then saturation ``u_max`` [N].

    ``inf`` (the default) is no limit; the formula is :class:`controller.Actuator`'s.
    """

    u_max: float = math.inf
    du_max: float = math.inf

    @property
    def limits(self) -> bool:
        """Whether any limit is finite."""
        return math.isfinite(self.u_max) or math.isfinite(self.du_max)


@dataclass(frozen=True)
class Noise:
    """Seeded white measurement noise of standard deviation ``std`` [m] on every position."""

    std: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Disturbance:
    """An external force eta(t) [N] on one mass (1-based), held over each step."""

    kind: str = "step"
    mass: int = 1
    amplitude: float = 0.0
    start: float = 0.0
    stop: float = math.inf
    frequency: float = 1.0
    phase: float = 0.0
    file: str = ""


def table(section) -> dict:
    """A section as a TOML-ready table: tuples as lists."""
    return {k: _plain(v) for k, v in dataclasses.asdict(section).items()}


def _plain(v):
    return [_plain(x) for x in v] if isinstance(v, (tuple, list)) else v
