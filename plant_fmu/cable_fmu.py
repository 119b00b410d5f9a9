"""FMI 2.0 co-simulation wrapper of the lumped cable (pythonfmu slave).

The class below only checks calls, copies values and calls :mod:`cable_core`, the single
definition of the plant; it imports nothing else but the standard library and
pythonfmu, so that it runs in the FMU's own small Python (no numpy, no ctypes).

Three rules shape it:

* **Nothing raises.** pythonfmu turns a Python exception into ``fmi2Fatal`` and drops the
  instance, so every refused call logs one message with ``fmi2Error`` status, naming the
  variable and value, and has no effect. The FMU's launcher binary turns such a logged
  error into the call's return status (see ``fmu_kit/launcher/``).
* **One call-order table.** ``fmi_modes.ALLOWED`` lists, per FMI call, the modes in which it
  may reach the model (FMI 2.0.4, section 4.2.4; the same idea as the Reference FMUs'
  ``MASK_fmi2*`` masks); ``fmi_slave.fmi_call`` checks it, in one place, for every entry point.
  The glue shared with the controller FMU (the check, the value-reference lookup, the
  all-or-nothing set, the refusals) is ``fmu_kit/fmi_slave.py``'s :class:`FmiSlave`; this
  class supplies the variable table and the step.
* **State in one descriptor, committed last.** Everything that determines the future
  (mode, time, the two buffers ``z = [y, v, u, d, 1]``, the parameters) lives in one
  ``bytearray`` (``cable_descriptor.Descriptor``), which the launcher's fast path reads and
  writes in C; the mode is read from it (:meth:`CableFmu.fmi_mode`).
  An entry point changes a staged copy and commits it with one slice assignment at its
  end, so a ``KeyboardInterrupt`` that arrives during the call leaves no trace.

The number of masses is read from ``resources/cable_config.json`` (written by
``cosim build --masses N``), so one source serves every N.
"""
import json
import math
import os
import sys

from pythonfmu import Real
from pythonfmu.enums import Fmi2Status

from cable_core import CableParams, ROWS, WIDTH, equilibrium, propagator, step_into, step_key
from cable_descriptor import GUARDED, INPUT_BIT, MAX_KEYS, PARAMETERS, STATE_HEAD, Descriptor, _doubles
from cable_state import parameter_names, restore, state_from_bytes, state_of, state_problem, state_to_bytes
from cable_variables import positions, variable_table
# the FMI glue and the call-order table (FMI 2.0.4, section 4.2.4), shared with the controller FMU
from fmi_modes import ERROR, INITIALIZATION, INSTANTIATED, STEPPING, TERMINATED
from fmi_modes import unsigned as _unsigned
from fmi_slave import FmiSlave, fmi_call, rejected

CONFIG_FILE = "cable_config.json"
# a master's t0 + n*h and our t + h may differ by rounding only
TIME_TOLERANCE = 1e-9


def _read_n(resources):
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            return int(json.load(f)["n_masses"])
    except (OSError, ValueError, KeyError, TypeError):
        return 3


class CableFmu(FmiSlave):

    description = ("Lumped-mass flexible cable (Ochoa et al., eqs. (1)-(3), generalised to N masses): "
                   "input force u = k*y0 on the first spring, outputs the measured positions y1..yN. "
                   "Exact zero-order-hold step: the input is held over each communication step.")

    GUARDED = GUARDED  # the entry points the launcher guards against interrupts

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = _read_n(self.resources)
        self.n = n
        self.modelName = "CableFmu"
        m, w = ROWS(n), WIDTH(n)
        self._where = positions(n)
        self._par_names = parameter_names(n)
        for name, causality, variability, initial, description in variable_table(n):
            self._add(name, causality, variability, initial, description)
        vr = {v.name: v.value_reference for v in self.vars.values()}
        entries = [(vr[name], pos | (INPUT_BIT if is_input else 0))
                   for name, (kind, pos, is_input) in self._where.items() if kind == "z"]
        self._desc = Descriptor(n, entries)
        self._phis = {}  # (m_c, k, g, c, step_key(h)) -> phi, computed in plain Python
        self._shown = None  # the key whose phi the descriptor holds for the fast path
        self._get_plan = (None, None)

        # the initial state, written once: defaults and the equilibrium of F = 6 m, at rest
        defaults = CableParams(n=n)
        y_eq, _ = equilibrium(defaults, 6.0)
        s = self._desc.stage()
        s.set_mode(INSTANTIATED)
        s.time, s.tolerance = 0.0, TIME_TOLERANCE
        for b in (0, 1):
            s.z(b)[w - 1] = 1.0
        par = [defaults.m_c, defaults.k, defaults.g, defaults.c] + [float(v) for v in y_eq] + [0.0] * n
        s.d[s.par0:s.par0 + len(par)] = _doubles(par)
        self._apply_start_values(s)
        self._desc.commit(s)
        self._attach_launcher()

    def _add(self, name, causality, variability, initial, description):
        """Register Real ``name``."""
        # the getter serves pythonfmu's generic code; set_real below does the setting
        self.register_variable(Real(name, causality=causality, variability=variability, initial=initial,
                                    description=description, getter=lambda: self._read(name), setter=None))

    def _attach_launcher(self):
        """Share the descriptor with the FMU's launcher, if it runs this model.

        The launcher puts a function at ``sys._cable_launcher`` while pythonfmu creates
        the model (fmi2Instantiate, fmi2Reset). It pins the descriptor, answers the plain
        case of fmi2SetReal / fmi2DoStep / fmi2GetReal from it in C, checks and reads
        serialized states with :meth:`_load_state` and :meth:`_dump_state`, and returns a
        guard that wraps each entry point: a ``KeyboardInterrupt`` (any ``BaseException``
        that is not an ``Exception``) during the call is caught there, the call returns
        fmi2Error "interrupted" and the interrupt is raised again in the host's Python.
        Without the launcher (plain pythonfmu binary, build time, win64) nothing is
        shared and every call runs here, with the same results.
        """
        share = getattr(sys, "_cable_launcher", None)
        if share is None:
            return
        try:
            guard = share(self._desc.buf, self._load_state, self._dump_state)
        except Exception as e:  # a launcher of another version: run without it
            self.log(f"the FMU's launcher did not take the model's descriptor ({e}); every call runs in Python",
                     Fmi2Status.warning)
            return
        for name, fallback, per_item, committed in self.GUARDED:
            setattr(self, name, guard(getattr(self, name), fallback, per_item, committed))

    # -- helpers ---------------------------------------------------------------------------
    def fmi_mode(self):
        """The committed mode, which the descriptor holds for the fast path as well."""
        return self._desc.head()[1]

    def _read(self, name):
        """The committed value of variable ``name``."""
        return self._read_at(self._where[name])

    def _read_at(self, where):
        kind, pos, _ = where
        d, w = self._desc.live, self._desc.width
        z0 = STATE_HEAD.size // 8
        if kind == "z":
            return d[z0 + self._desc.head()[3] * w + pos]
        return d[z0 + 2 * w + pos]

    def _params(self, s):
        return CableParams(self.n, *s.d[s.par0:s.par0 + len(PARAMETERS)])

    def _apply_start_values(self, s):
        """x := the start values (y_start, v_start) in the current buffer of ``s``."""
        m, p0 = ROWS(self.n), s.par0 + len(PARAMETERS)
        s.z(s.current)[:m] = s.d[p0:p0 + m]

    # -- variables -------------------------------------------------------------------------
    @fmi_call("fmi2GetReal", refused=None)
    def get_real(self, vrs):
        # a master reads the same variables at every step: the positions are worked out once
        key = tuple(vrs)
        plan_key, plan = self._get_plan
        if key != plan_key:
            plan, problems = [], []
            for vr in map(_unsigned, vrs):
                var, problem = self.lookup(vr, "fmi2GetReal", Real)
                if problem:
                    problems.append(problem)
                    plan.append(None)
                else:
                    plan.append(self._where[var.name])
            if not self.log_all(problems):
                return [math.nan if w is None else self._read_at(w) for w in plan]
            self._get_plan = (key, plan)
        return [self._read_at(w) for w in plan]

    @fmi_call("fmi2SetReal")
    def set_real(self, vrs, values):
        """All the values or none: any refused value leaves every variable as it was."""
        s = self._desc.stage()
        if self.all_or_nothing(((s, _unsigned(vr), float(v)) for vr, v in zip(vrs, values)), self._set_one):
            self._desc.commit(s)

    def _set_one(self, s, vr, value):
        """Write one value into ``s``; the reason it is refused, or None."""
        var, problem = self.lookup(vr, "fmi2SetReal", Real)
        if problem:
            return problem
        kind, pos, is_input = self._where[var.name]
        name = var.name
        if kind == "z" and not is_input:
            return self.calculated_refusal(var, value)
        if kind == "z":
            if not math.isfinite(value):
                return rejected(name, value, "an input force must be finite")
            s.z(0)[pos] = s.z(1)[pos] = value
            return None
        fixed = self.fixed_refusal(name, value, s.mode)
        if fixed:
            return fixed
        if not math.isfinite(value):
            return rejected(name, value, "parameters must be finite")
        s.d[s.par0 + pos] = value
        self._apply_start_values(s)
        return None

    @fmi_call("fmi2GetInteger", refused=None)
    def get_integer(self, vrs):
        self.no_such("fmi2GetInteger", vrs)
        return [0] * len(vrs)

    @fmi_call("fmi2GetBoolean", refused=None)
    def get_boolean(self, vrs):
        self.no_such("fmi2GetBoolean", vrs)
        return [False] * len(vrs)

    @fmi_call("fmi2GetString", refused=None)
    def get_string(self, vrs):
        self.no_such("fmi2GetString", vrs)
        return [""] * len(vrs)

    @fmi_call("fmi2SetInteger")
    def set_integer(self, vrs, values):
        self.no_such("fmi2SetInteger", vrs)

    @fmi_call("fmi2SetBoolean")
    def set_boolean(self, vrs, values):
        self.no_such("fmi2SetBoolean", vrs)

    @fmi_call("fmi2SetString")
    def set_string(self, vrs, values):
        self.no_such("fmi2SetString", vrs)

    # -- state machine ---------------------------------------------------------------------
    @fmi_call("fmi2SetupExperiment")
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if not math.isfinite(start_time):
            return self._error(f"fmi2SetupExperiment: startTime = {start_time!r} must be finite")
        s = self._desc.stage()
        s.time = float(start_time)
        self._desc.commit(s)

    @fmi_call("fmi2EnterInitializationMode")
    def enter_initialization_mode(self):
        s = self._desc.stage()
        s.set_mode(INITIALIZATION)
        self._apply_start_values(s)
        self._desc.commit(s)

    @fmi_call("fmi2ExitInitializationMode")
    def exit_initialization_mode(self):
        s = self._desc.stage()
        problems = self._params(s).problems()
        if problems:
            # the message first: the commit is the call's last act
            self._error("invalid parameters: " + "; ".join(problems))
            s.set_mode(ERROR)
        else:
            self._apply_start_values(s)
            s.set_mode(STEPPING)
        self._forget_phi()
        self._desc.commit(s)

    @fmi_call("fmi2DoStep")
    def do_step(self, current_time, step_size):
        """One exact step ``x+ = phi z``; the launcher's C step applies the same rule and loop.

        The step is taken only while stepping, for ``0 < h < inf``, from the end of the
        previous step (within the time tolerance), and when it leaves a finite state.
        """
        s = self._desc.stage()
        h = step_size
        if not (0.0 < h < math.inf):
            return self._error(f"fmi2DoStep: communicationStepSize = {h!r} must be finite and > 0")
        if not abs(current_time - s.time) <= s.tolerance * max(1.0, abs(s.time)):
            return self._error(f"fmi2DoStep: currentCommunicationPoint = {current_time!r} does not match "
                               f"the end of the previous step, {s.time!r}")
        phi = self._phi(s, h)
        cur = s.current
        if not step_into(phi, s.z(cur), s.z(1 - cur), self._desc.rows, self._desc.width):
            return self._error(f"fmi2DoStep: communicationStepSize = {h!r} with u = {s.z(cur)[2 * self.n]!r} "
                               f"would leave a non-finite state; the step is refused")
        s.current, s.time = 1 - cur, current_time + h
        self._desc.commit(s)
        return True

    def _phi(self, s, h):
        """``phi`` for step ``h`` (computed once per step size), offered to the fast path as well."""
        p = self._params(s)
        key = (p.m_c, p.k, p.g, p.c, step_key(h))
        phi = self._phis.get(key)
        if phi is None:
            if len(self._phis) >= 64:  # bounded: a master with ever new step sizes cannot grow it
                self._phis.clear()
            phi = self._phis[key] = propagator(p, h)
        # the descriptor holds one phi, for every raw h seen that rounds to its key
        if self._shown is not None and self._shown[0] == key:
            if h not in self._shown[1]:
                keys = (self._shown[1] + [h])[-MAX_KEYS:]
                self._desc.alias(keys)
                self._shown = (key, keys)
        else:
            self._shown = None
            self._desc.show_phi(phi, [h])
            self._shown = (key, [h])
        return phi

    def _forget_phi(self):
        self._shown = None
        self._desc.forget_phi()

    @fmi_call("fmi2Terminate")
    def terminate(self):
        s = self._desc.stage()
        s.set_mode(TERMINATED)
        self._desc.commit(s)

    # -- FMU state: everything that determines the future, as exact floats ---------------------
    @fmi_call("fmi2GetFMUstate", refused=None)
    def _get_fmu_state(self):
        return state_of(self._desc.stage(), self.n, self._par_names)

    @fmi_call("fmi2SetFMUstate")
    def _set_fmu_state(self, state):
        problem = state_problem(state, self.n)
        if problem:
            return self._error(f"fmi2SetFMUstate: {problem}")
        s = self._desc.stage()
        restore(s, state, self.n, self._par_names)
        self._forget_phi()
        self._desc.commit(s)

    def _load_state(self, data):
        """``(problem, state)`` of serialized bytes: the launcher's check in fmi2DeSerializeFMUstate."""
        state = self._fmu_state_from_bytes(data)
        problem = state_problem(state, self.n)
        return (problem, None) if problem else (None, state)

    def _dump_state(self, state):
        """The bytes of ``state``: the launcher's fmi2SerializeFMUstate."""
        return self._fmu_state_to_bytes(state)

    # pythonfmu's serialization hooks (fmi2SerializeFMUstate, fmi2DeSerializeFMUstate)
    _fmu_state_to_bytes = staticmethod(state_to_bytes)
    _fmu_state_from_bytes = staticmethod(state_from_bytes)
