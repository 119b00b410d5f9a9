"""pythonfmu's entry module of the disturbance source (:mod:`plant_fmu.cable_disturbance`).

The same form as ``cable_slave.py``, for the same reasons (the class bound by the last statement;
``_held`` for the namespace pythonfmu's wrapper releases): see there.
"""
globals().setdefault("_held", []).append(globals())
from cable_disturbance import CableDisturbance  # noqa: E402,F401 (the last statement, see cable_slave.py)
