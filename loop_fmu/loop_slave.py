"""pythonfmu's entry module of the loop FMU (``resources/slavemodule.txt`` names it): the model class only.

The same form as ``controller_fmu/controller_slave.py``, for the same reasons (the class bound by
the last statement; ``_held`` for the namespace pythonfmu's wrapper releases): see
``plant_fmu/cable_slave.py``.
"""
globals().setdefault("_held", []).append(globals())
from loop_fmu.slave import CableLoop  # noqa: E402,F401 (the last statement, see above)
