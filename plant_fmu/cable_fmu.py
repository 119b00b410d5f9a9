"""FMI 2.0 co-simulation wrapper of the lumped cable (pythonfmu slave).

The class below only checks calls, copies values and calls ``cable_model``; all
numerics live there. pythonfmu turns a Python exception into ``fmi2Fatal`` and
drops the instance, so nothing here raises: every refused call logs one message
with ``fmi2Error`` status, naming the variable and value, and has no effect. The
FMU's launcher binary turns such a logged error into the call's return status
(see ``plant_fmu/launcher/``).

The number of masses is read from ``resources/cable_config.json`` (written by
``cosim build --masses N``), so one source serves every N.
"""
import json
import math
import os
from operator import itemgetter

import numpy as np
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.default_experiment import DefaultExperiment

from cable_model import CableModel, CableParams, equilibrium

CONFIG_FILE = "cable_config.json"
# state-machine modes (FMI 2.0 co-simulation, section 4.2.4)
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED, ERROR = (
    "instantiated", "initialization mode", "step mode", "terminated", "error")
# a master's t0 + n*h and our t + h may differ by rounding only
TIME_TOLERANCE = 1e-9


def _read_n(resources):
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            return int(json.load(f)["n_masses"])
    except (OSError, ValueError, KeyError, TypeError):
        return 3


class CableFmu(Fmi2Slave):

    author = "cable-cosim developers"
    description = ("Lumped-mass flexible cable (Ochoa et al., eqs. (1)-(3), generalised to N masses): "
                   "input force u = k*y0 on the first spring, outputs the measured positions y1..yN. "
                   "Exact zero-order-hold step: the input is held over each communication step.")
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = _read_n(self.resources)
        self.n = n
        self.modelName = "CableFmu"
        defaults = CableParams(n=n)
        y_eq, _ = equilibrium(defaults, 6.0)
        # parameters as plain floats, applied to the model at exitInitializationMode
        self.par = {"m_c": defaults.m_c, "k": defaults.k, "g": defaults.g, "c": defaults.c}
        for i in range(n):
            self.par[f"y{i + 1}_start"] = float(y_eq[i])
            self.par[f"v{i + 1}_start"] = 0.0
        # the state and u live in the model's two buffers z = [x, u, d, 1], which the
        # FMU's launcher may read and write (see _share); _flags = [accepting inputs, current]
        self._m = m = 2 * n
        self._bufs = np.zeros((2, 3 * n + 2))  # laid out by CableModel once it exists
        self._flags = np.zeros(2, dtype=np.intc)
        self._ones = np.ones(m)
        self.u = 0.0
        self.d = [0.0] * n
        self._disturbed = False
        self._last_get = None
        self._get_plan = None
        self._state_vr = {}  # valueReference -> index into self.x
        self.mode = INSTANTIATED
        self.time = 0.0
        self.model = None
        self.x = [float(v) for v in y_eq] + [0.0] * n

        descr = {"m_c": "mass of one cable section", "k": "spring stiffness",
                 "g": "gravitational acceleration", "c": "viscous damping between neighbouring masses"}
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    description="force u_f = k*y0 through the first spring",
                                    getter=lambda: self.u, setter=lambda v: self._set_input("u", v)))
        for i in range(n):
            self._register_state(f"y{i + 1}", i, Fmi2Causality.output,
                                 f"position of mass {i + 1} (measured)")
        for i in range(n):
            self._register_state(f"v{i + 1}", n + i, Fmi2Causality.local,
                                 f"velocity of mass {i + 1} (for plotting; not a measurement)")
        for name in ("m_c", "k", "g", "c"):
            self._register_parameter(name, descr[name])
        for i in range(n):
            self._register_parameter(f"y{i + 1}_start", f"initial position of mass {i + 1}")
        for i in range(n):
            self._register_parameter(f"v{i + 1}_start", f"initial velocity of mass {i + 1}")
        for i in range(n):
            self.register_variable(Real(f"d{i + 1}", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous,
                                        description=f"external disturbance force on mass {i + 1} (eta)",
                                        getter=lambda i=i: self.d[i],
                                        setter=lambda v, i=i: self._set_input(f"d{i + 1}", v, i)))
        self.shared = self._share()

    # -- u, the state and the mode live in shared memory -------------------------------
    @property
    def u(self):
        return float(self._bufs[0, self._m])

    @u.setter
    def u(self, value):
        self._bufs[:, self._m] = value  # both buffers: whichever is current holds it

    @property
    def x(self):
        return self._bufs[self._flags[1], :self._m]

    @x.setter
    def x(self, values):
        self._bufs[self._flags[1], :self._m] = values

    @property
    def mode(self):
        return self._mode

    @mode.setter
    def mode(self, value):
        self._mode = value
        self._flags[0] = value not in (TERMINATED, ERROR)

    def _share(self):
        """Let the FMU's launcher answer the plain case of the stepping calls itself.

        pythonfmu costs about a microsecond per call before this code runs. The launcher
        (plant_fmu/launcher) serves fmi2SetReal(u) and fmi2GetReal(y, v) from ``_bufs`` and
        calls :meth:`_step` directly for fmi2DoStep; whatever that plain case does not
        cover (non-finite values, other variables, refused modes, a refused step) goes
        through pythonfmu to this class as before. Without the launcher (plain pythonfmu
        binary, or at build time) nothing is shared.
        """
        path = os.path.join(self.resources or "", os.pardir, "binaries", "linux64", f"{self.modelName}.so")
        if not os.path.isfile(path):
            return False
        try:
            import ctypes

            share = ctypes.CDLL(path).cable_launcher_share
        except (OSError, AttributeError):
            return False
        share.restype = ctypes.c_int
        share.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                          ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.py_object]
        n, m = self.n, self._m
        names = ["u"] + [f"y{i + 1}" for i in range(n)] + [f"v{i + 1}" for i in range(n)]
        offsets = [m] + list(range(m))  # where each lives in a buffer z = [y, v, u, d, 1]
        by_name = {v.name: v.value_reference for v in self.vars.values()}
        vrs = (ctypes.c_uint * len(names))(*[by_name[k] for k in names])
        offs = (ctypes.c_int * len(names))(*offsets)
        flags = self._flags.ctypes.data
        # the launcher borrows the bound method: keep it alive as long as this instance
        self._step_ref = self._step
        return bool(share(self._bufs.ctypes.data, self._bufs.shape[1], flags + self._flags.itemsize, len(names),
                          ctypes.addressof(vrs), ctypes.addressof(offs), 1, flags, self._step_ref))

    # -- variables -----------------------------------------------------------------
    def _register_state(self, name, index, causality, description):
        self.register_variable(Real(name, causality=causality, variability=Fmi2Variability.continuous,
                                    initial=Fmi2Initial.calculated, description=description,
                                    getter=lambda: self.x[index], setter=None))
        self._state_vr[self.vars[len(self.vars) - 1].value_reference] = index

    def _register_parameter(self, name, description):
        self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    initial=Fmi2Initial.exact, description=description,
                                    getter=lambda: self.par[name],
                                    setter=lambda v: self._set_parameter(name, v)))

    def _error(self, msg):
        self.log(msg, Fmi2Status.error)
        return False

    def _set_input(self, name, value, index=None):
        if not math.isfinite(value):
            return self._error(f"{name} = {value!r} rejected: an input force must be finite")
        if self.mode in (TERMINATED, ERROR):
            return self._error(f"{name} = {value!r} rejected: inputs cannot be set in {self.mode}")
        if index is None:
            self.u = float(value)
        else:
            self.d[index] = float(value)
        self._disturbed = any(self.d)
        return True

    def _set_parameter(self, name, value):
        if self.mode not in (INSTANTIATED, INITIALIZATION):
            return self._error(f"{name} = {value!r} rejected: a fixed parameter cannot be set in {self.mode}")
        if not math.isfinite(value):
            return self._error(f"{name} = {value!r} rejected: parameters must be finite")
        self.par[name] = float(value)
        self._apply_start_values()
        return True

    def _apply_start_values(self):
        n = self.n
        self.x = ([self.par[f"y{i + 1}_start"] for i in range(n)]
                  + [self.par[f"v{i + 1}_start"] for i in range(n)])

    def _variable(self, vr, kind):
        var = self.vars.get(vr)
        if var is None or not isinstance(var, Real):
            self._error(f"{kind}: valueReference {vr} is not a Real variable of this FMU")
            return None
        return var

    def get_real(self, vrs):
        # fast path: a master reads the same state variables at every step
        if vrs != self._last_get:
            index = self._state_vr
            if not vrs or any(vr not in index for vr in vrs):
                return self._get_real_checked(vrs)
            self._last_get = list(vrs)
            self._get_plan = itemgetter(*[index[vr] for vr in vrs])
        picked = self._get_plan(self.x)
        return list(picked) if len(vrs) > 1 else [picked]

    def _get_real_checked(self, vrs):
        out = []
        for vr in vrs:
            var = self._variable(vr, "fmi2GetReal")
            out.append(float(var.getter()) if var is not None else float("nan"))
        return out

    def set_real(self, vrs, values):
        for vr, value in zip(vrs, values):
            var = self._variable(vr, "fmi2SetReal")
            if var is None:
                continue
            if var.setter is None:
                self._error(f"{var.name} = {value!r} rejected: {var.name} is a calculated "
                            f"{var.causality.name} and cannot be set")
                continue
            var.setter(float(value))

    def _no_such(self, kind, vrs):
        if len(vrs):
            self._error(f"{kind}: this FMU has no variables of that type (valueReferences {list(vrs)})")

    def get_integer(self, vrs):
        self._no_such("fmi2GetInteger", vrs)
        return [0] * len(vrs)

    def get_boolean(self, vrs):
        self._no_such("fmi2GetBoolean", vrs)
        return [False] * len(vrs)

    def get_string(self, vrs):
        self._no_such("fmi2GetString", vrs)
        return [""] * len(vrs)

    def set_integer(self, vrs, values):
        self._no_such("fmi2SetInteger", vrs)

    def set_boolean(self, vrs, values):
        self._no_such("fmi2SetBoolean", vrs)

    def set_string(self, vrs, values):
        self._no_such("fmi2SetString", vrs)

    # -- state machine ---------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self.mode != INSTANTIATED:
            return self._error(f"fmi2SetupExperiment is only allowed after fmi2Instantiate, not in {self.mode}")
        if not math.isfinite(start_time):
            return self._error(f"fmi2SetupExperiment: startTime = {start_time!r} must be finite")
        self.time = float(start_time)

    def enter_initialization_mode(self):
        if self.mode != INSTANTIATED:
            return self._error(f"fmi2EnterInitializationMode is not allowed in {self.mode}")
        self.mode = INITIALIZATION
        self._apply_start_values()

    def exit_initialization_mode(self):
        if self.mode != INITIALIZATION:
            return self._error(f"fmi2ExitInitializationMode is not allowed in {self.mode}")
        p = CableParams(n=self.n, m_c=self.par["m_c"], k=self.par["k"], g=self.par["g"], c=self.par["c"])
        problems = p.problems()
        if problems:
            self.mode = ERROR
            return self._error("invalid parameters: " + "; ".join(problems))
        self._apply_start_values()
        self._start_model(p)
        self.mode = STEPPING

    def do_step(self, current_time, step_size):
        return self._step(current_time, step_size) or self._refuse_step(current_time, step_size)

    def _start_model(self, p):
        x = self.x.copy()
        self.model = CableModel(p, x[:self.n], x[self.n:], buffers=self._bufs)  # keeps u in place
        self._flags[1] = self.model.current

    def _step(self, current_time, step_size):
        """The step itself; ``False``, with no effect and no message, when it cannot be taken.

        The launcher may call this directly (see :meth:`_share`); :meth:`do_step` adds the
        message that says why a step was refused.
        """
        t = self.time
        slack = current_time - t
        scale = t if t > 1.0 else (-t if t < -1.0 else 1.0)
        if not (self._mode == STEPPING and 0.0 < step_size < math.inf
                and -TIME_TOLERANCE * scale <= slack <= TIME_TOLERANCE * scale):
            return False
        model = self.model
        x = model.step(None, step_size, self.d if self._disturbed else None)
        if not math.isfinite(x.dot(self._ones)):  # NaN or overflow anywhere in the state
            model.undo()
            return False
        self._flags[1] = model.current
        self.time = current_time + step_size
        return True

    def _refuse_step(self, current_time, step_size):
        if self.mode != STEPPING:
            return self._error(f"fmi2DoStep is not allowed in {self.mode}")
        if not (math.isfinite(step_size) and step_size > 0):
            return self._error(f"fmi2DoStep: communicationStepSize = {step_size!r} must be finite and > 0")
        if not abs(current_time - self.time) <= TIME_TOLERANCE * max(1.0, abs(self.time)):
            return self._error(f"fmi2DoStep: currentCommunicationPoint = {current_time!r} does not match "
                               f"the end of the previous step, {self.time!r}")
        return self._error(f"fmi2DoStep: communicationStepSize = {step_size!r} with u = {self.u!r} "
                           f"would leave a non-finite state; the step is refused")

    def terminate(self):
        if self.mode not in (INITIALIZATION, STEPPING, ERROR):
            return self._error(f"fmi2Terminate is not allowed in {self.mode}")
        self.mode = TERMINATED

    # -- FMU state: everything that determines the future, as exact floats ------------
    def _get_fmu_state(self):
        return {"n": self.n, "mode": self.mode, "time": self.time, "u": self.u, "d": list(self.d),
                "x": self.x.tolist(), "par": dict(self.par)}

    def _set_fmu_state(self, state):
        problem = _state_problem(state, self.n)
        if problem:
            return self._error(f"fmi2SetFMUstate: {problem}")
        self.mode = state["mode"]
        self.time = float(state["time"])
        self.u = float(state["u"])
        self.d = [float(v) for v in state["d"]]
        self._disturbed = any(self.d)
        self.x = [float(v) for v in state["x"]]
        self.par = {k: float(v) for k, v in state["par"].items()}
        self.model = None
        if self.mode == STEPPING:
            p = CableParams(n=self.n, m_c=self.par["m_c"], k=self.par["k"], g=self.par["g"], c=self.par["c"])
            self._start_model(p)

    @staticmethod
    def _fmu_state_to_bytes(state):
        # json writes floats with repr, which round-trips every double exactly
        return json.dumps(state, sort_keys=True).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            return json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            return {"invalid": f"serialized state is not readable ({e})"}


def _state_problem(state, n):
    if not isinstance(state, dict):
        return "not an FMU state of this FMU"
    if "invalid" in state:
        return state["invalid"]
    try:
        if state["n"] != n:
            return f"state is for {state['n']} masses, this FMU has {n}"
        if state["mode"] not in (INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED, ERROR):
            return f"unknown mode {state['mode']!r}"
        values = [state["time"], state["u"], *state["d"], *state["x"], *state["par"].values()]
        if len(state["x"]) != 2 * n or len(state["d"]) != n or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            return "state holds missing or non-finite values"
    except (KeyError, TypeError, AttributeError):
        return "state is incomplete"
    return None
