"""The plant FMU with start values of its own (:mod:`plant_fmu.started` builds it; ``cosim export`` uses it).

The plain model (:class:`cable_fmu.CableFmu`) starts from the defaults and the equilibrium of
F = 6 m. This one then sets the start values the build wrote into ``resources/cable_config.json``
(``"start"``: name -> value, parameters and inputs) through its own ``fmi2SetReal``, as a host
would set them before ``fmi2EnterInitializationMode``: the same checks, the same effect, at every
``fmi2Instantiate`` and ``fmi2Reset``. pythonfmu reads the variables once built this way, so the
modelDescription's ``start`` attributes are these values too. Standard library and pythonfmu only
(imported flat inside the FMU, beside ``cable_fmu.py``).
"""
import json
import os

from cable_fmu import CONFIG_FILE
from cable_fmu import CableFmu as _Plant


def read_start(resources):
    """``{name: value}`` of ``resources/cable_config.json``'s ``"start"`` ({} without one)."""
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            return dict(json.load(f).get("start") or {})
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


class CableFmu(_Plant):

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        start = read_start(self.resources)
        vr = {v.name: v.value_reference for v in self.vars.values()}
        known = [name for name in start if name in vr]
        if known:
            self.set_real([vr[name] for name in known], [float(start[name]) for name in known])
