"""pythonfmu's entry module of the controller FMU (``resources/slavemodule.txt`` names it): the model class only.

It binds the class in its last statement, for the faults of pythonfmu 0.7.0's second run of the
entry module that ``plant_fmu/cable_slave.py`` describes: a run cut short must bind no class, and
the reference to this namespace that the wrapper releases without having taken it is paid for by
the FMU's launcher after each fmi2Instantiate (``_held`` only keeps the namespace alive where the
plain pythonfmu binary runs).
"""
globals().setdefault("_held", []).append(globals())
from controller_fmu.slave import CableController  # noqa: E402,F401 (the last statement, see above)
