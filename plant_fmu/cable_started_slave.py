"""pythonfmu's entry module of the plant FMU built with start values of its own (:mod:`plant_fmu.started`).

The same form as ``cable_slave.py``, for the same reasons (the class bound by the last statement;
``_held`` for the namespace pythonfmu's wrapper releases): see there.
"""
globals().setdefault("_held", []).append(globals())
from cable_started import CableFmu  # noqa: E402,F401 (the last statement, see cable_slave.py)
