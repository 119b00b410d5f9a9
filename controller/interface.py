"""The one interface every controller pipeline declares, and the input it takes the plant to hold.

A pipeline (:mod:`controller.pipeline`, :class:`controller.robust.RobustPipeline`) is what
:class:`controller.FlatnessController` steps. From outside, only these are read or called:

``reset(y0, u0)``
    start a run: the cable at rest at ``y0``, ``u0`` held before the first sample;
``step(n, y) -> (u, sigma)``
    the input to hold over ``[t_n, t_(n+1))`` and ``sigma_n``, from the positions at ``t_n``;
``applied(u_act)``
    the input actually held after the last step (an actuator limited the command);
``u_prev``
    the input held before the next sample: the last ``u``, or the ``u_act`` of :meth:`applied`;
``v_hat``
    the velocities the pipeline estimated at the last sample, a list of ``N`` floats (zero
    after ``reset``, before the first step).

``input_delay = d`` is given at construction: the plant holds over ``[t_n, t_(n+1))`` the output
of sample ``n - d`` (``u0`` before it), and the estimators that use the held input take that one.
"""
from __future__ import annotations

from collections import deque

__all__ = ["Pipeline"]


class Pipeline:
    """The declared interface of a controller pipeline (see the module docstring).

    Subclasses call ``super().__init__(input_delay)`` and define :meth:`reset`, :meth:`step`
    and ``v_hat`` (an attribute or a property, ``N`` floats); at reset they call :meth:`_start_pending`, and at each sample
    :meth:`_held` gives the input the plant held over the last period.
    """

    u_prev = 0.0
    v_hat: list  # the velocities estimated at the last sample
    _pending = None  # input_delay > 0: the outputs not yet applied, oldest first

    def __init__(self, input_delay: int = 0):
        self.input_delay = int(input_delay or 0)

    def reset(self, y0, u0: float = 0.0) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, n: int, y) -> tuple[float, float]:  # pragma: no cover - interface
        raise NotImplementedError

    def applied(self, u_act: float) -> None:
        """The input held after the last step was ``u_act`` (an actuator limited the command)."""
        self.u_prev = u_act

    def _start_pending(self, u0: float) -> None:
        """At reset: the plant holds ``u0`` over the first ``input_delay`` periods."""
        self._pending = deque([float(u0)] * self.input_delay) if self.input_delay else None

    def _held(self) -> float:
        """The input the plant held over ``[t_(n-1), t_n)``, at sample ``n`` (once per sample)."""
        pending = self._pending
        if pending is None:
            return self.u_prev
        pending.append(self.u_prev)
        return pending.popleft()
