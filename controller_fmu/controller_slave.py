"""pythonfmu's entry module of the controller FMU (``resources/slavemodule.txt`` names it): the model class only.

It binds the class in its last statement and holds a reference to its own namespace, for the
two faults of pythonfmu 0.7.0's second run of the entry module that ``plant_fmu/cable_slave.py``
describes (a run cut short must bind no class; the wrapper releases a reference it never took).
"""
globals().setdefault("_held", []).append(globals())
from controller_fmu.slave import CableController  # noqa: E402,F401 (the last statement, see above)
