"""The FMI 2.0 glue of both FMUs, written once: a pythonfmu slave that checks calls and looks values up.

Each FMU's slave (``plant_fmu/cable_fmu.py``, ``controller_fmu/slave.py``) derives from
:class:`FmiSlave` and supplies its variable table and its step; this class holds what the
two share (the same idea as the Reference FMUs' ``fmi2Functions.c``):

* **the call-order check**, :func:`fmi_call`: an entry point runs only in the modes
  :data:`fmi_modes.ALLOWED` lists for its FMI call; otherwise it logs one error and returns
  its refused value. The slave says its mode through :meth:`FmiSlave.fmi_mode` (the plant's
  lives in the descriptor it shares with the launcher's C fast path);
* **the value-reference lookup** (:meth:`FmiSlave.lookup`, :meth:`FmiSlave.variables`);
* **the all-or-nothing set** (:meth:`FmiSlave.all_or_nothing`): any refused value leaves
  every variable as it was;
* **the fixed-parameter rule** (:meth:`FmiSlave.fixed_refusal`) and the messages;
* **the typed get/set entry points** (:func:`getter`, :func:`setter`) of a slave that keeps its
  values behind ``_get``/``_set`` (the controller's and the loop's).

Nothing raises: pythonfmu turns a Python exception into ``fmi2Fatal`` and drops the instance,
so every refusal logs one message with ``fmi2Error`` status (the FMU's launcher turns it into
the call's return status). Standard library and pythonfmu only: it is shipped inside the FMUs,
flat in the plant's ``resources/`` and as ``resources/fmu_kit/`` in the controller's.
"""
from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

if __package__:  # fmu_kit.fmi_slave, in the package and in the controller FMU
    from .fmi_modes import ALLOWED, MODE_NAMES, PARAMETER_MODES, refusal, unsigned
else:  # flat in the plant FMU's resources/
    from fmi_modes import ALLOWED, MODE_NAMES, PARAMETER_MODES, refusal, unsigned


def fmi_call(name, refused=False):
    """Let the decorated entry point run only in the modes :data:`ALLOWED` lists for ``name``.

    Otherwise it logs one error and returns ``refused``: the one place where the call
    order is checked.
    """
    allowed = ALLOWED[name]

    def wrap(method):
        def checked(self, *args):
            mode = self.fmi_mode()
            if mode not in allowed:
                self._error(refusal(name, mode))
                return refused
            return method(self, *args)

        checked.__name__ = method.__name__
        checked.__doc__ = method.__doc__
        return checked

    return wrap


def getter(kind, fallback):
    """``fmi2Get<kind>`` of a slave with ``_get(vrs, kind, call, fallback)``: ``fallback`` each after a refusal."""
    call = f"fmi2Get{kind.__name__}"

    @fmi_call(call, refused=None)
    def get(self, vrs):
        return self._get(vrs, kind, call, fallback)

    return get


def setter(kind, convert=None):
    """``fmi2Set<kind>`` of a slave with ``_set(vrs, values, kind, call)``: all the values (each
    ``convert``-ed, if given) or none."""
    call = f"fmi2Set{kind.__name__}"

    @fmi_call(call, refused=None)
    def set_(self, vrs, values):
        self._set(vrs, values if convert is None else [convert(v) for v in values], kind, call)

    return set_


def rejected(name, value, why):
    """The message of a refused ``name = value``."""
    return f"{name} = {value!r} rejected: {why}"


class FmiSlave(Fmi2Slave):
    """A pythonfmu slave with the call-order check, the lookups and the refusals of both FMUs."""

    # the modelDescription's author, license and default experiment, the same for the project's FMUs
    author = "cable-cosim developers"
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def fmi_mode(self):
        """The FMI mode (:mod:`fmi_modes`) the next call is checked against."""
        raise NotImplementedError

    def _error(self, msg):
        self.log(msg, Fmi2Status.error)
        return False

    def lookup(self, vr, call, kind):
        """``(variable, None)`` of value reference ``vr`` if it is of ``kind``, else ``(None, why)``."""
        var = self.vars.get(vr)
        if var is None or not isinstance(var, kind):
            return None, f"{call}: valueReference {vr} is not a {kind.__name__} variable of this FMU"
        return var, None

    def variables(self, vrs, call, kind):
        """The variables of ``vrs`` if all are of ``kind``; else None, after one error each."""
        found, problems = [], []
        for vr in map(unsigned, vrs):
            var, problem = self.lookup(vr, call, kind)
            if problem:
                problems.append(problem)
            else:
                found.append(var)
        self.log_all(problems)
        return None if problems else found

    def log_all(self, problems):
        """Log each of ``problems``; whether there were none."""
        for p in problems:
            self._error(p)
        return not problems

    def all_or_nothing(self, items, check):
        """``check(*item)`` of every item (the reason it is refused, or None): whether none was refused.

        Every refusal is logged; the caller commits its changes only if none was.
        """
        return self.log_all([p for p in (check(*item) for item in items) if p])

    def no_such(self, call, vrs):
        """The refusal of a call for a type this FMU has no variables of."""
        if len(vrs):
            self._error(f"{call}: this FMU has no variables of that type "
                        f"(valueReferences {[unsigned(vr) for vr in vrs]})")

    def calculated_refusal(self, var, value):
        """The refusal of setting a calculated variable (an output, a local)."""
        return rejected(var.name, value, f"{var.name} is a calculated {var.causality.name} and cannot be set")

    def fixed_refusal(self, name, value, mode):
        """The refusal of setting a fixed parameter in ``mode`` (FMI 2.0.4, section 2.2.7), or None."""
        if mode in PARAMETER_MODES:
            return None
        return rejected(name, value, f"a fixed parameter cannot be set in {MODE_NAMES[mode]}")
