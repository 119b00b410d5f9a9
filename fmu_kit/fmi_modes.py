"""The call-order table of an FMI 2.0 co-simulation slave: which call may reach the model in which mode.

Shared by the plant's slave (``cable_fmu.py``, which imports it flat inside its FMU) and the
controller's (``controller_fmu/slave.py``, as ``fmu_kit.fmi_modes``); standard library only.
"""
# state-machine modes (FMI 2.0 co-simulation, section 4.2.4); a refused call keeps the mode
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED, ERROR = range(5)
MODE_NAMES = ("instantiated", "initialization mode", "step mode", "terminated", "error")
ALL_MODES = frozenset(range(5))
# where inputs and fixed parameters may be set (FMI 2.0.4, section 2.2.7: variability "fixed")
INPUT_MODES = frozenset({INSTANTIATED, INITIALIZATION, STEPPING})
PARAMETER_MODES = frozenset({INSTANTIATED, INITIALIZATION})
# FMI call -> the modes in which it reaches the model. fmi2GetReal is also allowed when just
# instantiated (the standard's table does not list it), so that start values can be read.
ALLOWED = {
    "fmi2SetupExperiment": frozenset({INSTANTIATED}),
    "fmi2EnterInitializationMode": frozenset({INSTANTIATED}),
    "fmi2ExitInitializationMode": frozenset({INITIALIZATION}),
    "fmi2DoStep": frozenset({STEPPING}),
    "fmi2Terminate": frozenset({STEPPING}),
    "fmi2GetReal": ALL_MODES,
    "fmi2GetInteger": ALL_MODES,
    "fmi2GetBoolean": ALL_MODES,
    "fmi2GetString": ALL_MODES,
    "fmi2SetReal": INPUT_MODES,
    "fmi2SetInteger": INPUT_MODES,
    "fmi2SetBoolean": INPUT_MODES,
    "fmi2SetString": INPUT_MODES,
    "fmi2GetFMUstate": ALL_MODES,
    "fmi2SetFMUstate": ALL_MODES,
}


# call -> the modes it is allowed in, as a refusal names them
WHERE = {call: ", ".join(MODE_NAMES[m] for m in sorted(modes)) for call, modes in ALLOWED.items()}


def refusal(call, mode):
    """The error a refused ``call`` logs in ``mode``, or None if :data:`ALLOWED` lets it reach the model."""
    if mode in ALLOWED[call]:
        return None
    return f"{call} is not allowed in {MODE_NAMES[mode]} (only in {WHERE[call]})"


def unsigned(vr):
    """A valueReference as the host passed it (pythonfmu hands it over as a signed int)."""
    return int(vr) & 0xFFFFFFFF
