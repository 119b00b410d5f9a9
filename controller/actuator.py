"""The actuator between the controller and the plant: a rate limit, then a saturation.

The controller's command ``u_cmd[n]`` (held over ``[t_n, t_n+1)``) does not reach the
cable as it is: a real drive moves its force at most ``du_max`` per second and delivers at
most ``u_max`` in magnitude. The master (:func:`cosim.loop.master.run_loop`) and the controller
FMU pass every command through one :class:`Actuator` and tell the controller the result
(:meth:`controller.FlatnessController.applied`), so that its estimators believe the input
that was held and nothing winds up.
"""
from __future__ import annotations

import math

from .checks import POSITIVE, above, require

__all__ = ["Actuator"]


class Actuator:
    """Rate limit and saturation of the input, in plain floats.

    .. math::

        u_{act}[n] = \\mathrm{clip}\\big(\\mathrm{clip}(u_{cmd}[n],\\ u_{act}[n-1] - \\Delta u_{max} h,\\
            u_{act}[n-1] + \\Delta u_{max} h),\\ -u_{max},\\ u_{max}\\big), \\qquad u_{act}[-1] = u_0,

    with ``u_0`` the input held before ``t_0`` (``initial.u``). The saturation comes last, so
    ``|u_act| <= u_max`` always, and ``|u_act[n] - u_act[n-1]| <= du_max h`` whenever
    ``u_act[n-1]`` is itself within ``[-u_max, u_max]`` (always, after the first step from a
    ``u_0`` inside it). With both limits infinite ``u_act = u_cmd`` exactly.

    Parameters
    ----------
    u_max : float
        Saturation [N], > 0; ``inf`` for none.
    du_max : float
        Rate limit [N/s], > 0; ``inf`` for none.
    h : float
        Sampling period [s]: the input changes only at the samples.
    """

    def __init__(self, u_max: float = math.inf, du_max: float = math.inf, h: float = 1e-3):
        require([("u_max", u_max, above(0.0, "N", inf_ok=True)),
                 ("du_max", du_max, above(0.0, "N/s", inf_ok=True)), ("h", h, POSITIVE)], "actuator.")
        self.u_max, self.du_max, self.h = float(u_max), float(du_max), float(h)
        # the largest change of the input between two samples
        self.du_step = self.du_max * self.h
        self.u_act = 0.0

    def reset(self, u0: float) -> None:
        """Start a run: ``u0`` [N] is the input held before the first sample, ``u_act[-1]``."""
        self.u_act = float(u0)

    def apply(self, u_cmd: float) -> float:
        """``u_act[n]`` for the command ``u_cmd[n]`` (a float), by the formula above; remembered for ``n + 1``."""
        # the rate limit around the last applied input, then the saturation
        u = min(max(u_cmd, self.u_act - self.du_step), self.u_act + self.du_step)
        u = min(max(u, -self.u_max), self.u_max)
        self.u_act = u
        return u
