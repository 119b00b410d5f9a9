"""FMI 2.0 co-simulation wrapper of the lumped cable (pythonfmu slave).

The class below only checks calls, copies values and calls :mod:`cable_core`, the single
definition of the plant; it imports nothing else but the standard library and
pythonfmu, so that it runs in the FMU's own small Python (no numpy, no ctypes).

Three rules shape it:

* **Nothing raises.** pythonfmu turns a Python exception into ``fmi2Fatal`` and drops the
  instance, so every refused call logs one message with ``fmi2Error`` status, naming the
  variable and value, and has no effect. The FMU's launcher binary turns such a logged
  error into the call's return status (see ``plant_fmu/launcher/``).
* **One call-order table.** :data:`ALLOWED` lists, per FMI call, the modes in which it may
  reach the model (FMI 2.0.4, section 4.2.4; the same idea as the Reference FMUs'
  ``MASK_fmi2*`` masks); :func:`fmi_call` checks it, in one place, for every entry point.
* **State in one descriptor, committed last.** Everything that determines the future
  (mode, time, the two buffers ``z = [y, v, u, d, 1]``, the parameters) lives in one
  ``bytearray`` (:class:`Descriptor`), which the launcher's fast path reads and writes in C.
  An entry point changes a staged copy and commits it with one slice assignment at its
  end, so a ``KeyboardInterrupt`` that arrives during the call leaves no trace.

The number of masses is read from ``resources/cable_config.json`` (written by
``cosim build --masses N``), so one source serves every N.
"""
import json
import math
import os
import struct
import sys

from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.default_experiment import DefaultExperiment

from cable_core import CableParams, ROWS, WIDTH, equilibrium, propagator, step_into, step_key
# the call-order table (FMI 2.0.4, section 4.2.4), shared with the controller FMU
from fmi_modes import (ALL_MODES, ALLOWED, ERROR, INITIALIZATION, INPUT_MODES, INSTANTIATED,  # noqa: F401
                       MODE_NAMES, PARAMETER_MODES, STEPPING, TERMINATED, refusal)
from fmi_modes import unsigned as _unsigned

CONFIG_FILE = "cable_config.json"
# a master's t0 + n*h and our t + h may differ by rounding only
TIME_TOLERANCE = 1e-9

# -- the descriptor: one bytearray, laid out as plant_fmu/launcher/launcher.h reads it ---------
MAGIC, VERSION = 0x314C4243, 1  # "CBL1"
# magic size version n n_vr max_keys off_state off_keys off_phi off_vr interrupted (pad)
HEADER = struct.Struct("<12I")
# the state block's head: commits mode flags current time tolerance; z and the parameters follow
STATE_HEAD = struct.Struct("<4I2d")
# the alias table: how many raw step sizes phi is valid for (pad), then that many doubles
KEYS_HEAD = struct.Struct("<2I")
MAX_KEYS = 8
# value-reference table entry: vr, position in a buffer z (INPUT_BIT: an input, set in both)
VR_ENTRY = struct.Struct("<2I")
INPUT_BIT = 1 << 31
# flags the launcher's fast path reads, derived from the table
STEPPING_FLAG, INPUTS_FLAG = 1, 2
PARAMETERS = ("m_c", "k", "g", "c")
STATE_FORMAT = "cable-cosim CableFmu state"


def _doubles(values):
    """``values`` as a buffer of doubles, to assign to a slice of a descriptor view."""
    return memoryview(struct.pack(f"<{len(values)}d", *values)).cast("d")


def flags_of(mode):
    """The fast path's flags in ``mode``: may it step (fmi2DoStep), may it take inputs (fmi2SetReal)."""
    return (STEPPING_FLAG if mode in ALLOWED["fmi2DoStep"] else 0) | (INPUTS_FLAG if mode in INPUT_MODES else 0)


class Staged:
    """A copy of the descriptor's state block, changed freely and then committed at once."""

    def __init__(self, raw, width):
        self.raw = raw
        self.d = memoryview(raw).cast("d")
        self.commits, self.mode, self.flags, self.current, self.time, self.tolerance = STATE_HEAD.unpack_from(raw)
        self.width = width
        self.z0 = STATE_HEAD.size // 8  # where buffer 0 starts, in doubles
        self.par0 = self.z0 + 2 * width  # where the parameters start

    def z(self, b):
        """Buffer ``b`` (0 or 1) as a view of doubles."""
        start = self.z0 + b * self.width
        return self.d[start:start + self.width]

    def set_mode(self, mode):
        self.mode, self.flags = mode, flags_of(mode)


class Descriptor:
    """The model's state and the launcher's view of it, in one ``bytearray``.

    Layout (little-endian, every array 8-byte aligned; ``w = 3n + 2``, ``m = 2n``)::

        header        HEADER: magic, size, version, n, n_vr, max_keys, offsets, interrupted
        state block   STATE_HEAD: commits, mode, flags, current, time, tolerance;
                      z[2][w] (the two buffers z = [y, v, u, d, 1]); parameters
                      [m_c, k, g, c, y1_start.., v1_start..]
        alias table   KEYS_HEAD: n_keys; keys[MAX_KEYS], the raw step sizes phi is for
        phi           [m x w] doubles, row-major: one exact step is x+ = phi z
        vr table      n_vr VR_ENTRY: (valueReference, position in z | INPUT_BIT)

    The state block is replaced only by :meth:`commit`, one slice assignment, which also
    counts the commits (the launcher's guard tells from the count whether an interrupted
    call had its effect). ``phi`` and the alias table are a cache the model fills and the
    launcher reads; ``interrupted`` is written by the launcher's guard.
    """

    def __init__(self, n, vr_entries):
        w, m = WIDTH(n), ROWS(n)
        self.n, self.width, self.rows = n, w, m
        self.n_par = len(PARAMETERS) + 2 * n
        self.off_state = HEADER.size
        self.off_keys = self.off_state + STATE_HEAD.size + 8 * (2 * w + self.n_par)
        self.off_phi = self.off_keys + KEYS_HEAD.size + 8 * MAX_KEYS
        self.off_vr = self.off_phi + 8 * m * w
        size = self.off_vr + VR_ENTRY.size * len(vr_entries)
        self.buf = bytearray(size)
        HEADER.pack_into(self.buf, 0, MAGIC, size, VERSION, n, len(vr_entries), MAX_KEYS, self.off_state,
                         self.off_keys, self.off_phi, self.off_vr, 0, 0)
        for i, (vr, where) in enumerate(vr_entries):
            VR_ENTRY.pack_into(self.buf, self.off_vr + i * VR_ENTRY.size, vr, where)
        self._view = memoryview(self.buf)
        self._state = self._view[self.off_state:self.off_keys]
        self.live = self._state.cast("d")  # read-only use: the committed state, as doubles
        self._phi = self._view[self.off_phi:self.off_vr].cast("d")
        self._keys = self._view[self.off_keys:self.off_phi]

    def head(self):
        """``(commits, mode, flags, current, time, tolerance)`` as committed."""
        return STATE_HEAD.unpack_from(self._state)

    def stage(self):
        return Staged(bytearray(self._state), self.width)

    def commit(self, s):
        """Make ``s`` the state, in one step (the last thing an entry point does)."""
        STATE_HEAD.pack_into(s.raw, 0, (s.commits + 1) & 0xFFFFFFFF, s.mode, s.flags, s.current, s.time,
                             s.tolerance)
        self._state[:] = s.raw

    def forget_phi(self):
        """No step size is valid for ``phi`` any more: the fast path asks the model again."""
        KEYS_HEAD.pack_into(self._keys, 0, 0, 0)

    def show_phi(self, phi, keys):
        """Let the fast path step with ``phi`` for the raw step sizes ``keys`` (at most MAX_KEYS)."""
        self.forget_phi()
        self._phi[:] = _doubles(phi)
        self.alias(keys)

    def alias(self, keys):
        """``phi`` is valid for the raw step sizes ``keys``: one write, so the table is never half-set."""
        keys = list(keys)[-MAX_KEYS:]
        self._keys[:] = struct.pack(f"<2I{MAX_KEYS}d", len(keys), 0, *(keys + [0.0] * (MAX_KEYS - len(keys))))


def fmi_call(name, refused=False):
    """Let the decorated entry point run only in the modes :data:`ALLOWED` lists for ``name``.

    Otherwise it logs one error and returns ``refused``: the one place where the call
    order is checked.
    """
    allowed = ALLOWED[name]

    def wrap(method):
        def checked(self, *args):
            mode = self._desc.head()[1]
            if mode not in allowed:
                self._error(refusal(name, mode))
                return refused
            return method(self, *args)

        checked.__name__ = method.__name__
        checked.__doc__ = method.__doc__
        return checked

    return wrap


def _read_n(resources):
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            return int(json.load(f)["n_masses"])
    except (OSError, ValueError, KeyError, TypeError):
        return 3


def parameter_names(n):
    """The parameters in the descriptor's order: m_c, k, g, c, y1_start.., v1_start.."""
    return list(PARAMETERS) + [f"y{i + 1}_start" for i in range(n)] + [f"v{i + 1}_start" for i in range(n)]


class CableFmu(Fmi2Slave):

    author = "cable-cosim developers"
    description = ("Lumped-mass flexible cable (Ochoa et al., eqs. (1)-(3), generalised to N masses): "
                   "input force u = k*y0 on the first spring, outputs the measured positions y1..yN. "
                   "Exact zero-order-hold step: the input is held over each communication step.")
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    # entry points the launcher guards against interrupts: what each returns if interrupted
    # before its commit (per_item: one such value per requested value reference, as pythonfmu
    # reads a list), and if interrupted after it
    GUARDED = (("setup_experiment", None, False, None), ("enter_initialization_mode", None, False, None),
               ("exit_initialization_mode", None, False, None), ("do_step", False, False, True),
               ("terminate", None, False, None), ("get_real", math.nan, True, None),
               ("get_integer", 0, True, None), ("get_boolean", False, True, None), ("get_string", "", True, None),
               ("set_real", None, False, None), ("set_integer", None, False, None),
               ("set_boolean", None, False, None), ("set_string", None, False, None),
               ("_get_fmu_state", None, False, None), ("_set_fmu_state", None, False, None))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = _read_n(self.resources)
        self.n = n
        self.modelName = "CableFmu"
        m, w = ROWS(n), WIDTH(n)
        # name -> ("z", position in a buffer, is an input) or ("par", index);
        # z = [y (0..n-1), v (n..2n-1), u (2n), d (2n+1..3n), 1]
        self._where = {"u": ("z", m, True)}
        for i in range(n):
            self._where[f"y{i + 1}"] = ("z", i, False)
            self._where[f"v{i + 1}"] = ("z", n + i, False)
            self._where[f"d{i + 1}"] = ("z", m + 1 + i, True)
        self._par_names = parameter_names(n)
        for k, name in enumerate(self._par_names):
            self._where[name] = ("par", k, False)
        self._register_variables(n)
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

    def _register_variables(self, n):
        descr = {"m_c": "mass of one cable section", "k": "spring stiffness",
                 "g": "gravitational acceleration", "c": "viscous damping between neighbouring masses"}
        cont, fixed = Fmi2Variability.continuous, Fmi2Variability.fixed
        self._add("u", Fmi2Causality.input, cont, None, "force u_f = k*y0 through the first spring")
        for i in range(n):
            self._add(f"y{i + 1}", Fmi2Causality.output, cont, Fmi2Initial.calculated,
                      f"position of mass {i + 1} (measured)")
        for i in range(n):
            self._add(f"v{i + 1}", Fmi2Causality.local, cont, Fmi2Initial.calculated,
                      f"velocity of mass {i + 1} (for plotting; not a measurement)")
        for name in PARAMETERS:
            self._add(name, Fmi2Causality.parameter, fixed, Fmi2Initial.exact, descr[name])
        for i in range(n):
            self._add(f"y{i + 1}_start", Fmi2Causality.parameter, fixed, Fmi2Initial.exact,
                      f"initial position of mass {i + 1}")
        for i in range(n):
            self._add(f"v{i + 1}_start", Fmi2Causality.parameter, fixed, Fmi2Initial.exact,
                      f"initial velocity of mass {i + 1}")
        for i in range(n):
            self._add(f"d{i + 1}", Fmi2Causality.input, cont, None,
                      f"external disturbance force on mass {i + 1} (eta)")

    def _add(self, name, causality, variability, initial, description):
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
    def _error(self, msg):
        self.log(msg, Fmi2Status.error)
        return False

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

    def _variable(self, vr, kind):
        var = self.vars.get(vr)
        if var is None or not isinstance(var, Real):
            return None, f"{kind}: valueReference {vr} is not a Real variable of this FMU"
        return var, None

    # -- variables -------------------------------------------------------------------------
    @fmi_call("fmi2GetReal", refused=None)
    def get_real(self, vrs):
        # a master reads the same variables at every step: the positions are worked out once
        key = tuple(vrs)
        plan_key, plan = self._get_plan
        if key != plan_key:
            plan, problems = [], []
            for vr in map(_unsigned, vrs):
                var, problem = self._variable(vr, "fmi2GetReal")
                if problem:
                    problems.append(problem)
                    plan.append(None)
                else:
                    plan.append(self._where[var.name])
            if problems:
                for p in problems:
                    self._error(p)
                return [math.nan if w is None else self._read_at(w) for w in plan]
            self._get_plan = (key, plan)
        return [self._read_at(w) for w in plan]

    @fmi_call("fmi2SetReal")
    def set_real(self, vrs, values):
        """All the values or none: any refused value leaves every variable as it was."""
        s = self._desc.stage()
        problems = [p for p in (self._set_one(s, _unsigned(vr), float(v)) for vr, v in zip(vrs, values)) if p]
        if problems:
            for p in problems:
                self._error(p)
            return
        self._desc.commit(s)

    def _set_one(self, s, vr, value):
        """Write one value into ``s``; the reason it is refused, or None."""
        var, problem = self._variable(vr, "fmi2SetReal")
        if problem:
            return problem
        kind, pos, is_input = self._where[var.name]
        name = var.name
        if kind == "z" and not is_input:
            return f"{name} = {value!r} rejected: {name} is a calculated {var.causality.name} and cannot be set"
        if kind == "z":
            if not math.isfinite(value):
                return f"{name} = {value!r} rejected: an input force must be finite"
            s.z(0)[pos] = s.z(1)[pos] = value
            return None
        if s.mode not in PARAMETER_MODES:
            return f"{name} = {value!r} rejected: a fixed parameter cannot be set in {MODE_NAMES[s.mode]}"
        if not math.isfinite(value):
            return f"{name} = {value!r} rejected: parameters must be finite"
        s.d[s.par0 + pos] = value
        self._apply_start_values(s)
        return None

    def _no_such(self, kind, vrs):
        if len(vrs):
            self._error(f"{kind}: this FMU has no variables of that type "
                        f"(valueReferences {[_unsigned(vr) for vr in vrs]})")

    @fmi_call("fmi2GetInteger", refused=None)
    def get_integer(self, vrs):
        self._no_such("fmi2GetInteger", vrs)
        return [0] * len(vrs)

    @fmi_call("fmi2GetBoolean", refused=None)
    def get_boolean(self, vrs):
        self._no_such("fmi2GetBoolean", vrs)
        return [False] * len(vrs)

    @fmi_call("fmi2GetString", refused=None)
    def get_string(self, vrs):
        self._no_such("fmi2GetString", vrs)
        return [""] * len(vrs)

    @fmi_call("fmi2SetInteger")
    def set_integer(self, vrs, values):
        self._no_such("fmi2SetInteger", vrs)

    @fmi_call("fmi2SetBoolean")
    def set_boolean(self, vrs, values):
        self._no_such("fmi2SetBoolean", vrs)

    @fmi_call("fmi2SetString")
    def set_string(self, vrs, values):
        self._no_such("fmi2SetString", vrs)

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
        s = self._desc.stage()
        n, m = self.n, ROWS(self.n)
        z = s.z(s.current)
        return {"format": STATE_FORMAT, "n": n, "mode": MODE_NAMES[s.mode], "time": s.time, "u": z[m],
                "d": list(z[m + 1:m + 1 + n]), "x": list(z[:m]),
                "par": {name: s.d[s.par0 + self._where[name][1]] for name in self._par_names}}

    @fmi_call("fmi2SetFMUstate")
    def _set_fmu_state(self, state):
        problem = _state_problem(state, self.n)
        if problem:
            return self._error(f"fmi2SetFMUstate: {problem}")
        s = self._desc.stage()
        n, m = self.n, ROWS(self.n)
        s.set_mode(MODE_NAMES.index(state["mode"]))
        s.time = float(state["time"])
        for b in (0, 1):
            z = s.z(b)
            z[m] = float(state["u"])
            z[m + 1:m + 1 + n] = _doubles(state["d"])
        s.z(s.current)[:m] = _doubles(state["x"])
        for name, value in state["par"].items():
            s.d[s.par0 + self._where[name][1]] = float(value)
        self._forget_phi()
        self._desc.commit(s)

    def _load_state(self, data):
        """``(problem, state)`` of serialized bytes: the launcher's check in fmi2DeSerializeFMUstate."""
        state = self._fmu_state_from_bytes(data)
        problem = _state_problem(state, self.n)
        return (problem, None) if problem else (None, state)

    def _dump_state(self, state):
        """The bytes of ``state``: the launcher's fmi2SerializeFMUstate."""
        return self._fmu_state_to_bytes(state)

    @staticmethod
    def _fmu_state_to_bytes(state):
        # json writes floats with repr, which round-trips every double exactly
        return json.dumps(state, sort_keys=True).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            return {"invalid": f"serialized state is not readable ({e})"}


def _state_problem(state, n):
    """Why ``state`` is not a state of this FMU (None if it is).

    A state of a model that passed initialization (step mode, terminated) goes through
    the same parameter checks as fmi2ExitInitializationMode; every value must be finite,
    as fmi2SetReal requires.
    """
    if not isinstance(state, dict):
        return "not an FMU state of this FMU"
    if "invalid" in state:
        return str(state["invalid"])
    if state.get("format") != STATE_FORMAT:
        return f"not a state of this FMU (format {state.get('format')!r}, expected {STATE_FORMAT!r})"
    try:
        if state["n"] != n:
            return f"state is for {state['n']!r} masses, this FMU has {n}"
        if state["mode"] not in MODE_NAMES:
            return f"unknown mode {state['mode']!r}"
        par = state["par"]
        expected = parameter_names(n)
        if not isinstance(par, dict) or sorted(par) != sorted(expected):
            missing = sorted(set(expected) - set(par)) if isinstance(par, dict) else expected
            return f"state's parameter table is incomplete (missing {', '.join(missing) or 'nothing'}; " \
                   f"unknown {', '.join(sorted(set(par) - set(expected))) or 'nothing'})"
        if len(state["x"]) != 2 * n or len(state["d"]) != n:
            return f"state holds {len(state['x'])} states and {len(state['d'])} forces, expected {2 * n} and {n}"
        values = [state["time"], state["u"], *state["d"], *state["x"], *par.values()]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            return "state holds missing or non-finite values"
    except (KeyError, TypeError, AttributeError) as e:
        return f"state is incomplete ({e!r} missing or of the wrong type)"
    if MODE_NAMES.index(state["mode"]) in (STEPPING, TERMINATED):
        problems = CableParams(n, *(float(par[k]) for k in PARAMETERS)).problems()
        if problems:
            return "invalid parameters: " + "; ".join(problems)
    return None
