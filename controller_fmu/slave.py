"""The flatness-based sliding-mode controller as an FMI 2.0 co-simulation slave (pythonfmu).

The class below only checks calls, holds values and calls the :mod:`controller` library:
at ``fmi2ExitInitializationMode`` it builds :class:`controller.FlatnessController` (the
reference from :mod:`controller.reference`) and :class:`controller.actuator.Actuator` from
its parameters, and each ``fmi2DoStep`` is one sample of that controller. No equation of
the controller is written here.

Sampling semantics (CONTRACTS C3). After initialization ``u = u0``. ``fmi2DoStep(t, H)``
with ``H = h`` takes the sample ``n = round((t - t0) / h)``: it reads the inputs ``y1..yN``
(the positions at ``t``), on the first step resets the controller at rest there
(``reset(y, u0)``), computes ``u_cmd[n], sigma_n = step(n, y)``, passes the command through
the actuator (``u[n] = apply(u_cmd[n])``, then ``applied(u[n])``) and sets the outputs, which
a fixed-step master moves to the plant for the next step ``[t_n+1, t_n+2)``: inside such a
(Jacobi) master the input reaches the plant one step late (``simulation.input_delay = 1``).
The parameter ``input_delay`` (0 by default, as in the paper's loop) tells the estimators so;
``cosim export`` sets it to 1.

As the plant FMU (``plant_fmu/cable_fmu.py``), it derives from :class:`fmu_kit.fmi_slave.FmiSlave`,
the FMI glue of both (the call-order check, the value-reference lookup, the all-or-nothing set,
the refusals), and supplies its variable table and its step: nothing raises (pythonfmu would turn
an exception into ``fmi2Fatal``); a refused call logs one error naming the variable and value
and has no effect, and the FMU's launcher turns the logged error into ``fmi2Error``. The
number of masses and the parameters' start values come from ``resources/controller_config.json``
(written by :func:`controller_fmu.build.build_controller_fmu`); the parameters themselves, their
types, units and what their values mean, are the table of :mod:`controller_fmu.parameters`.
"""
import math
import sys

# the library the class calls, imported now, from the FMU's own copy while pythonfmu has put
# the FMU's resources first on sys.path (see CableController._resources_last)
import controller  # noqa: F401
import plant_fmu.cable_model  # noqa: F401
from pythonfmu import Boolean, Fmi2Causality, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial

# the FMI glue and the call-order table (FMI 2.0.4, section 4.2.4), shared with the plant FMU
from fmu_kit.fmi_modes import ERROR, INITIALIZATION, INSTANTIATED, STEPPING, TERMINATED
from fmu_kit.fmi_slave import FmiSlave, fmi_call, getter, rejected, setter

# the parameter table and what the values mean
from .parameters import PARAMETERS, config_of, parse_segments, read_config, reference_rows

MODEL_NAME = "CableController"
# a master's t0 + n h and our t + h may differ by rounding only
TIME_TOLERANCE = 1e-9


# at most this many reference values are precomputed (8 bytes each)
MAX_REFERENCE_VALUES = 50_000_000


class CableController(FmiSlave):

    description = ("Flatness-based sliding-mode controller of the lumped-mass cable (Ochoa et al.): "
                   "inputs the sampled positions y1..yN, output the force u held over the next step. "
                   "Step it with communication step h; u_n = f(y(t_n)).")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._resources_last()
        self.modelName = MODEL_NAME
        n, values = read_config(self.resources)
        self.n = n
        self._values = values
        self._mode = INSTANTIATED
        self._time = 0.0
        self._stop = None
        self._ctrl = None
        # the inputs' and the estimated velocities' names, which every step reads and writes
        self._y_names = [f"y{i + 1}" for i in range(n)]
        self._v_names = [f"v{i + 1}_hat" for i in range(n)]
        # the inputs' start values: the rest positions of F0 in the controller's model
        self._rest_inputs()
        self._values.update(u=float(values["u0"]), sigma=0.0, F_ref=float(values["F0"]))
        self._values.update(dict.fromkeys(self._v_names, 0.0))
        self._register(n)

    def _resources_last(self):
        """Move the FMU's resources folder, which pythonfmu puts first on ``sys.path``, to the end.

        It holds the FMU's copies of ``controller``, ``plant_fmu`` and ``fmu_kit`` (subsets) and
        ``controller_fmu``, imported already (above). First on a Python host's path they would
        shadow the host's own packages for every later import, and in every process the host
        spawns, which inherits its ``sys.path`` (a dask worker then found no ``plant_fmu.build``).
        Last, they are still found where they are the only copy (a host without them, the
        FMU's bundled Python).
        """
        folder = str(self.resources)
        if folder in sys.path:
            sys.path[:] = [p for p in sys.path if p != folder] + [folder]

    def _rest_inputs(self):
        from plant_fmu.cable_model import CableParams, equilibrium

        v = self._values
        try:
            y = equilibrium(CableParams(self.n, v["m_c"], v["k"], v["g"]), float(v["F0"]))[0]
        except (ArithmeticError, TypeError, ValueError):
            y = [0.0] * self.n
        for i in range(self.n):
            v[f"y{i + 1}"] = float(y[i])

    def _register(self, n):
        cont, fixed = Fmi2Variability.continuous, Fmi2Variability.fixed
        calc, exact = Fmi2Initial.calculated, Fmi2Initial.exact
        self._kind, self._causality = {}, {}
        for i in range(n):
            self._add(Real, f"y{i + 1}", Fmi2Causality.input, cont, None, f"measured position of mass {i + 1} at t_n")
        self._add(Real, "u", Fmi2Causality.output, Fmi2Variability.discrete, calc,
                  "force u_f = k*y0 to hold over the next step (after the actuator)")
        self._add(Real, "sigma", Fmi2Causality.output, Fmi2Variability.discrete, calc, "sliding variable, eq. (24)")
        self._add(Real, "F_ref", Fmi2Causality.output, Fmi2Variability.discrete, calc, "reference F*(t_n)")
        for i in range(n):
            self._add(Real, f"v{i + 1}_hat", Fmi2Causality.output, Fmi2Variability.discrete, calc,
                      f"estimated velocity of mass {i + 1} at t_n")
        for name, par in PARAMETERS.items():
            self._add(par.kind, name, Fmi2Causality.parameter, fixed, exact, par.description)

    def _add(self, kind, name, causality, variability, initial, description):
        self._kind[name], self._causality[name] = kind, causality
        self.register_variable(kind(name, causality=causality, variability=variability, initial=initial,
                                    description=description, getter=lambda: self._values[name], setter=None))

    # -- helpers ---------------------------------------------------------------------------
    def fmi_mode(self):
        return self._mode

    # -- variables -------------------------------------------------------------------------
    def _get(self, vrs, kind, call, fallback):
        found = self.variables(vrs, call, kind)
        if found is None:
            return [fallback] * len(vrs)
        return [self._values[var.name] for var in found]

    get_real = getter(Real, math.nan)
    get_boolean = getter(Boolean, False)
    get_string = getter(String, "")
    get_integer = getter(Integer, 0)

    def _set(self, vrs, values, kind, call):
        """All the values or none: any refused value leaves every variable as it was."""
        found = self.variables(vrs, call, kind)
        if found is None:
            return
        names = [var.name for var in found]
        if self.all_or_nothing(zip(found, values), self._problem):
            for name, value in zip(names, values):
                self._values[name] = value if kind is not Real else float(value)

    def _problem(self, var, value):
        """Why ``var = value`` is refused now, or None."""
        name, causality = var.name, self._causality[var.name]
        if causality == Fmi2Causality.output:
            return self.calculated_refusal(var, value)
        if causality == Fmi2Causality.input:
            if not math.isfinite(value):
                return rejected(name, value, "a measured position must be finite")
            return None
        fixed = self.fixed_refusal(name, value, self._mode)
        if fixed:
            return fixed
        inf_ok = PARAMETERS[name].inf_ok
        if self._kind[name] is Real and not (math.isfinite(value) or (inf_ok and value == math.inf)):
            return rejected(name, value, "parameters must be finite" + (" (or inf)" if inf_ok else ""))
        return None

    set_real = setter(Real)  # _set floats the values
    set_boolean = setter(Boolean, bool)
    set_string = setter(String, str)
    set_integer = setter(Integer)

    # -- state machine ---------------------------------------------------------------------
    @fmi_call("fmi2SetupExperiment", refused=None)
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if not math.isfinite(start_time):
            return self._error(f"fmi2SetupExperiment: startTime = {start_time!r} must be finite")
        self._time = float(start_time)
        self._stop = float(stop_time) if stop_time is not None and math.isfinite(stop_time) else None

    @fmi_call("fmi2EnterInitializationMode", refused=None)
    def enter_initialization_mode(self):
        self._mode = INITIALIZATION

    @fmi_call("fmi2ExitInitializationMode", refused=None)
    def exit_initialization_mode(self):
        try:
            built = self._build()
        except Exception as e:  # the library's refusals (ValueError) and anything else: never fmi2Fatal
            built = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
        if isinstance(built, str):
            self._mode = ERROR
            return self._error(f"fmi2ExitInitializationMode: invalid parameters: {built}")
        self._ctrl, self._actuator, self._reference = built
        self._started = False
        v = self._values
        v["u"], v["sigma"], v["F_ref"] = float(v["u0"]), 0.0, float(self._reference[0, 0])
        self._mode = STEPPING

    def _build(self):
        """``(controller, actuator, reference)`` from the parameters; a str says why not."""
        from controller import FlatnessController
        from controller.actuator import Actuator
        from plant_fmu.cable_model import CableParams

        v = self._values
        config = config_of(v)
        model = CableParams(self.n, v["m_c"], v["k"], v["g"], 0.0)
        problems = config.problems() + model.problems()
        if not v["h"] > 0.0:
            problems.append(f"h must be finite and > 0, got {v['h']!r}")
        segments = parse_segments(v["segments"])
        if problems:
            return "; ".join(problems)
        h, t0 = float(v["h"]), float(v["t0"])
        # the rows up to the first sample at or after the last move's end (F* holds from there),
        # or up to stopTime if that comes first
        last = 0
        if segments:
            last = max(0, math.ceil((segments[-1][1] - t0) / h))
            while t0 + last * h < segments[-1][1]:
                last += 1
        self._holds = True
        if self._stop is not None and (self._stop - t0) / h + 1 < last:
            last, self._holds = max(0, math.ceil((self._stop - t0) / h) + 1), False
        if (last + 1) * (2 * self.n + 1) > MAX_REFERENCE_VALUES:
            return (f"the reference needs {last + 1} samples from t0 = {t0!r} with h = {h!r}, more than the FMU "
                    f"precomputes ({MAX_REFERENCE_VALUES // (2 * self.n + 1)}); set a stopTime or shorten segments")
        schedule, reference = reference_rows(self.n, float(v["F0"]), segments, t0, h, last)
        actuator = Actuator(v["u_max"], v["du_max"], h)
        # the robust variant plans within the actuator's bounds (issue 25), on the whole schedule (not cut at
        # the last move or stopTime, so the plan is the master's); the other laws ignore both
        ctrl = FlatnessController(config, model, h, reference, (actuator.u_max, actuator.du_max), t0, schedule)
        return ctrl, actuator, reference

    @fmi_call("fmi2DoStep", refused=False)
    def do_step(self, current_time, step_size):
        v = self._values
        h, t0 = float(v["h"]), float(v["t0"])
        if not abs(step_size - h) <= TIME_TOLERANCE * h:
            return self._error(f"fmi2DoStep: communicationStepSize = {step_size!r} must be the controller's "
                               f"sampling period h = {h!r}")
        if not abs(current_time - self._time) <= TIME_TOLERANCE * max(1.0, abs(self._time)):
            return self._error(f"fmi2DoStep: currentCommunicationPoint = {current_time!r} does not match "
                               f"the end of the previous step, {self._time!r}")
        n = round((current_time - t0) / h)
        if n < 0:
            return self._error(f"fmi2DoStep: currentCommunicationPoint = {current_time!r} is before t0 = {t0!r}")
        rows = len(self._reference)
        if n >= rows and not self._holds:
            return self._error(f"fmi2DoStep: currentCommunicationPoint = {current_time!r} is past the stopTime "
                               f"given to fmi2SetupExperiment")
        row = min(n, self._ctrl.rows - 1)  # after the last row F* holds: every later row is this one
        y = [float(v[name]) for name in self._y_names]
        try:
            if not self._started:
                self._ctrl.reset(y, float(v["u0"]))
                self._actuator.reset(float(v["u0"]))
                self._started = True
            u_cmd, sigma = self._ctrl.step(row, y)
            u = self._actuator.apply(float(u_cmd))
            self._ctrl.applied(u)
            vel = self._ctrl.v_hat  # the velocities the law used at this sample (controller.interface)
        except Exception as e:  # never fmi2Fatal: the instance stays, in its error state
            self._mode = ERROR
            return self._error(f"fmi2DoStep: the controller failed at t = {current_time!r}: {type(e).__name__}: {e}")
        if not (math.isfinite(u) and math.isfinite(sigma)):
            self._mode = ERROR
            return self._error(f"fmi2DoStep: the controller's output u = {float(u)!r} at t = {current_time!r} is "
                               f"not finite: the loop diverged")
        # the reference the controller tracks: the robust variant's planned one (issue 25)
        planned = self._ctrl.planned_value(row)
        v["u"], v["sigma"] = float(u), float(sigma)
        v["F_ref"] = float(self._reference[row, 0]) if planned is None else planned
        for i, name in enumerate(self._v_names):
            v[name] = float(vel[i])
        self._time = current_time + step_size
        return True

    @fmi_call("fmi2Terminate", refused=None)
    def terminate(self):
        self._mode = TERMINATED
