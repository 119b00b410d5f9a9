"""The closed loop as one FMI 2.0 co-simulation slave (pythonfmu): the controller FMU's slave and the plant's step.

Nothing of the loop's maths is written here. The controller is the controller FMU's own slave,
:class:`controller_fmu.slave.CableController`, held inside and driven through its FMI methods
(its parameters, checks, reference, actuator and refusals, with its log lines as this FMU's);
the plant is :mod:`plant_fmu.cable_core`, the one definition of its model (the propagator of
the exact zero-order hold and its step in the order that defines it).

Step semantics (``input_delay = 1``, as ``cosim run --set simulation.input_delay=1`` and a
fixed-step Jacobi master of the two FMUs). ``fmi2DoStep(t_n, h)``:

1. the controller takes the sample ``n`` of the positions ``y(t_n)``: ``u_n = f(y(t_n))``
   (:meth:`CableController.do_step`, which also refuses a step other than its ``h``, or one that
   does not start where the last one ended);
2. the plant holds ``u_(n-1)`` over ``[t_n, t_n+1)`` (``controller.u0``, the scenario's
   ``initial.u``, over the first step) and the disturbance inputs ``d1..dN``;
3. the outputs are then ``y(t_n+1)``, ``u = u_n`` (the force the plant holds over the next
   step), ``sigma_n``, ``F*(t_n)`` and the velocities the controller estimated at ``t_n``.

Parameters: the plant's ``plant.m_c``, ``plant.k``, ``plant.g``, ``plant.c``,
``plant.y<i>_start``, ``plant.v<i>_start``, and every parameter of the controller FMU as
``controller.<name>``; their start values are the build's (``resources/loop_config.json``,
``resources/controller_config.json``). Nothing raises (pythonfmu would turn an exception into
``fmi2Fatal``): a refused call logs one error and has no effect.
"""
import json
import math
import os

from controller_fmu.slave import CableController
from fmu_kit.fmi_modes import ERROR, INITIALIZATION, INSTANTIATED, STEPPING, TERMINATED
from fmu_kit.fmi_slave import FmiSlave, fmi_call, getter, rejected, setter
from plant_fmu.cable_core import ROWS, WIDTH, CableParams, equilibrium, propagator, step_into
from pythonfmu import Boolean, Fmi2Causality, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial

MODEL_NAME = "CableLoop"
CONFIG_FILE = "loop_config.json"
PLANT, CONTROLLER = "plant.", "controller."
PLANT_PARAMETERS = ("m_c", "k", "g", "c")
# the outputs that are the controller's own (read from it), besides v<i>_hat
CONTROLLER_OUTPUTS = ("u", "sigma", "F_ref")


def plant_names(n):
    """The plant's parameters in this FMU, without the ``plant.`` prefix."""
    return [*PLANT_PARAMETERS, *(f"y{i + 1}_start" for i in range(n)), *(f"v{i + 1}_start" for i in range(n))]


def read_plant_start(resources, n):
    """The plant's start values: the defaults at rest in the equilibrium of F = 6 m, then the build's."""
    p = CableParams(n=n)
    y, _ = equilibrium(p, 6.0)
    values = {"m_c": p.m_c, "k": p.k, "g": p.g, "c": p.c}
    values.update({f"y{i + 1}_start": float(y[i]) for i in range(n)})
    values.update({f"v{i + 1}_start": 0.0 for i in range(n)})
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            start = dict(json.load(f).get("plant") or {})
    except (OSError, ValueError, TypeError, AttributeError):
        start = {}
    values.update({k: float(v) for k, v in start.items() if k in values})
    return values


class CableLoop(FmiSlave):

    description = ("The lumped-mass cable and its flatness-based sliding-mode controller in one FMU "
                   "(Ochoa et al.): u_n = f(y(t_n)) reaches the plant one step later (input_delay = 1). "
                   "Inputs the disturbance forces d1..dN; step it with the controller's sampling period h.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = MODEL_NAME
        ctrl = self._ctrl = CableController(**kwargs)
        ctrl.log = self.log  # the controller's messages are this FMU's
        n = self.n = ctrl.n
        self._mode, self._time = INSTANTIATED, 0.0
        self._inner = {var.name: var for var in ctrl.vars.values()}
        self._y_vrs = [self._inner[f"y{i + 1}"].value_reference for i in range(n)]
        self._values = {f"d{i + 1}": 0.0 for i in range(n)}
        self._values.update({PLANT + k: v for k, v in read_plant_start(self.resources, n).items()})
        self._x = self._start_state()
        self._values.update({f"y{i + 1}": self._x[i] for i in range(n)})
        self._phi = None
        self._u_held = 0.0
        self._register(n)

    def _register(self, n):
        cont, disc, fixed = Fmi2Variability.continuous, Fmi2Variability.discrete, Fmi2Variability.fixed
        calc, exact = Fmi2Initial.calculated, Fmi2Initial.exact
        inner = self._inner
        for i in range(n):
            self._add(Real, f"d{i + 1}", Fmi2Causality.input, cont, None, f"external disturbance force on mass {i + 1}")
        for i in range(n):
            self._add(Real, f"y{i + 1}", Fmi2Causality.output, cont, calc, f"position of mass {i + 1}")
        for name in CONTROLLER_OUTPUTS + tuple(f"v{i + 1}_hat" for i in range(n)):
            self._add(Real, name, Fmi2Causality.output, disc, calc, inner[name].description)
        for name in plant_names(n):
            self._add(Real, PLANT + name, Fmi2Causality.parameter, fixed, exact, _plant_text(name))
        for name, var in inner.items():
            if var.causality == Fmi2Causality.parameter:
                self._add(type(var), CONTROLLER + name, Fmi2Causality.parameter, fixed, exact, var.description)

    def _add(self, kind, name, causality, variability, initial, description):
        self.register_variable(kind(name, causality=causality, variability=variability, initial=initial,
                                    description=description, getter=lambda: self._value(name), setter=None),
                               nested=False)

    def _value(self, name):
        """The value of variable ``name``: the controller's, or this FMU's own."""
        if name.startswith(CONTROLLER):
            return self._ctrl._values[name[len(CONTROLLER):]]
        if name in self._values:
            return self._values[name]
        return self._ctrl._values[name]

    def _start_state(self):
        v, n = self._values, self.n
        return [v[f"{PLANT}y{i + 1}_start"] for i in range(n)] + [v[f"{PLANT}v{i + 1}_start"] for i in range(n)]

    def fmi_mode(self):
        return self._mode

    def _failed(self, why=None):
        """The error state (after one message, if ``why``); False, a refused step."""
        self._mode = ERROR
        return self._error(why) if why else False

    # -- variables -------------------------------------------------------------------------
    def _get(self, vrs, kind, call, fallback):
        found = self.variables(vrs, call, kind)
        if found is None:
            return [fallback] * len(vrs)
        return [self._value(var.name) for var in found]

    get_real = getter(Real, math.nan)
    get_integer = getter(Integer, 0)
    get_boolean = getter(Boolean, False)
    get_string = getter(String, "")

    def _set(self, vrs, values, kind, call):
        """All the values or none: any refused value leaves every variable as it was."""
        found = self.variables(vrs, call, kind)
        if found is None or not self.all_or_nothing(zip(found, values), self._problem):
            return
        for var, value in zip(found, values):
            if var.name.startswith(CONTROLLER):
                self._ctrl._values[var.name[len(CONTROLLER):]] = value
            else:
                self._values[var.name] = value
        if self._mode in (INSTANTIATED, INITIALIZATION):
            self._x = self._start_state()
            self._values.update({f"y{i + 1}": self._x[i] for i in range(self.n)})

    def _problem(self, var, value):
        """Why ``var = value`` is refused now, or None (a controller parameter: the controller's reason)."""
        name = var.name
        if name.startswith(CONTROLLER):  # the controller's reason, naming the variable as this FMU does
            why = self._ctrl._problem(self._inner[name[len(CONTROLLER):]], value)
            return why and CONTROLLER + why
        if var.causality == Fmi2Causality.output:
            return self.calculated_refusal(var, value)
        if not math.isfinite(value):
            return rejected(name, value, "an input force must be finite" if var.causality == Fmi2Causality.input
                            else "parameters must be finite")
        if var.causality == Fmi2Causality.parameter:
            return self.fixed_refusal(name, value, self._mode)
        return None

    set_real = setter(Real, float)
    set_integer = setter(Integer, int)
    set_boolean = setter(Boolean, bool)
    set_string = setter(String, str)

    # -- state machine: the controller's, then the plant's ---------------------------------------
    @fmi_call("fmi2SetupExperiment", refused=None)
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._ctrl.setup_experiment(start_time, stop_time, tolerance)  # it refuses a non-finite start
        self._time = self._ctrl._time

    @fmi_call("fmi2EnterInitializationMode", refused=None)
    def enter_initialization_mode(self):
        self._ctrl.enter_initialization_mode()
        self._mode = INITIALIZATION

    @fmi_call("fmi2ExitInitializationMode", refused=None)
    def exit_initialization_mode(self):
        v = self._values
        p = CableParams(self.n, *(v[PLANT + k] for k in PLANT_PARAMETERS))
        problems = p.problems()
        if problems:
            return self._failed("fmi2ExitInitializationMode: invalid plant parameters: " + "; ".join(problems))
        self._ctrl.exit_initialization_mode()
        if self._ctrl.fmi_mode() != STEPPING:  # it said why
            return self._failed()
        # the plant's exact step at the controller's sampling period, the only step this FMU takes
        self._phi = propagator(p, float(self._ctrl._values["h"]))
        self._x = self._start_state()
        self._u_held = float(self._ctrl._values["u0"])
        self._mode = STEPPING

    @fmi_call("fmi2DoStep", refused=False)
    def do_step(self, current_time, step_size):
        n, x = self.n, self._x
        # 1. the controller's sample of y(t_n); it refuses a step other than h and leaves everything as it was
        self._ctrl.set_real(self._y_vrs, x[:n])
        if not self._ctrl.do_step(current_time, step_size):
            return self._failed() if self._ctrl.fmi_mode() == ERROR else False
        # 2. the plant holds u_(n-1) and d over [t_n, t_n+1)
        z = x + [self._u_held] + [self._values[f"d{i + 1}"] for i in range(n)] + [1.0]
        out = [0.0] * ROWS(n)
        if not step_into(self._phi, z, out, ROWS(n), WIDTH(n)):
            return self._failed(f"fmi2DoStep: the plant's state at t = {current_time + step_size!r} is not finite "
                                f"(u = {self._u_held!r}): the loop diverged")
        # 3. u_n reaches the plant at the next step
        self._x, self._u_held = out, float(self._ctrl._values["u"])
        self._values.update({f"y{i + 1}": out[i] for i in range(n)})
        self._time = current_time + step_size
        return True

    @fmi_call("fmi2Terminate", refused=None)
    def terminate(self):
        self._ctrl.terminate()
        self._mode = TERMINATED


def _plant_text(name):
    if name in PLANT_PARAMETERS:
        return {"m_c": "the plant: mass of one cable section", "k": "the plant: spring stiffness",
                "g": "the plant: gravitational acceleration", "c": "the plant: damping of each spring"}[name]
    which = "position" if name[0] == "y" else "velocity"
    return f"the plant: {which} of mass {name[1:-6]} at the start"
