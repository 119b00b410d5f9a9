"""The disturbance source of the exported system: an FMI 2.0 co-simulation FMU whose outputs are the
disturbance forces d1..dN on the plant's masses, all 0 (``CableDisturbance.fmu``, instance
``disturbance``; :mod:`plant_fmu.disturbance` builds it).

``cosim export`` refuses ``[[disturbance]]``, so the exported plant's inputs d1..dN are 0; this
component says so in the SSD itself (``disturbance.d_i -> plant.d_i``) instead of leaving
them unconnected, and a user who wants disturbances replaces ``resources/disturbance.fmu`` with a
source of their own. The FMI glue (call order, lookups, refusals) is :mod:`fmi_slave`'s.
Standard library and pythonfmu only (imported flat inside the FMU).
"""
import json
import math
import os

from pythonfmu import Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial

from fmi_modes import INITIALIZATION, INSTANTIATED, STEPPING, TERMINATED
from fmi_slave import FmiSlave, fmi_call

CONFIG_FILE = "disturbance_config.json"
MODEL_NAME = "CableDisturbance"


def _read_n(resources):
    """N of ``resources/disturbance_config.json`` (written by the build), 3 without one."""
    path = os.path.join(resources or "", CONFIG_FILE)
    with open(path) if os.path.isfile(path) else open(os.devnull) as f:
        text = f.read()
    return int(json.loads(text).get("n_masses", 3)) if text else 3


def _none_of(call, fallback=None):
    """The entry point of ``call`` for a type the FMU has no variables of: one error per call given any
    value reference; a getter (``fallback`` given) returns that many ``fallback`` values."""
    @fmi_call(call, refused=None)
    def method(self, vrs, values=None):
        self.no_such(call, vrs)
        return None if fallback is None else [fallback] * len(vrs)

    return method


class CableDisturbance(FmiSlave):

    description = ("Disturbance forces d1..dN on the masses of the lumped-mass cable, all 0: "
                   "the source of the plant's disturbance inputs in the exported system.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n = _read_n(self.resources)
        self.modelName = MODEL_NAME
        self._mode = INSTANTIATED
        self._time = 0.0
        for i in range(self.n):
            self.register_variable(Real(f"d{i + 1}", causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous, initial=Fmi2Initial.calculated,
                                        description=f"disturbance force on mass {i + 1} (0)",
                                        getter=lambda: 0.0, setter=None))

    def fmi_mode(self):
        return self._mode

    @fmi_call("fmi2GetReal", refused=None)
    def get_real(self, vrs):
        return [0.0] * len(vrs) if self.variables(vrs, "fmi2GetReal", Real) is not None else None

    @fmi_call("fmi2SetReal", refused=None)
    def set_real(self, vrs, values):
        found = self.variables(vrs, "fmi2SetReal", Real)
        if found:
            self.log_all([self.calculated_refusal(var, value) for var, value in zip(found, values)])

    # it has Real variables only: the other types' calls name the value references they were given
    get_integer = _none_of("fmi2GetInteger", 0)
    get_boolean = _none_of("fmi2GetBoolean", False)
    get_string = _none_of("fmi2GetString", "")
    set_integer = _none_of("fmi2SetInteger")
    set_boolean = _none_of("fmi2SetBoolean")
    set_string = _none_of("fmi2SetString")

    @fmi_call("fmi2SetupExperiment", refused=None)
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if not math.isfinite(start_time):
            return self._error(f"fmi2SetupExperiment: startTime = {start_time!r} must be finite")
        self._time = float(start_time)

    @fmi_call("fmi2EnterInitializationMode", refused=None)
    def enter_initialization_mode(self):
        self._mode = INITIALIZATION

    @fmi_call("fmi2ExitInitializationMode", refused=None)
    def exit_initialization_mode(self):
        self._mode = STEPPING

    @fmi_call("fmi2DoStep", refused=False)
    def do_step(self, current_time, step_size):
        if not (0.0 < step_size < math.inf):
            return self._error(f"fmi2DoStep: communicationStepSize = {step_size!r} must be finite and > 0")
        self._time = current_time + step_size
        return True

    @fmi_call("fmi2Terminate", refused=None)
    def terminate(self):
        self._mode = TERMINATED
