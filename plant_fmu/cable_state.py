"""The plant FMU's state as the host saves it (fmi2GetFMUstate, fmi2SerializeFMUstate): checks and bytes.

Standard library only (imported flat inside the FMU, beside ``cable_fmu.py``).
"""
import json
import math

from cable_core import ROWS, CableParams
from cable_descriptor import PARAMETERS, _doubles
from fmi_modes import MODE_NAMES, STEPPING, TERMINATED

STATE_FORMAT = "cable-cosim CableFmu state"


def parameter_names(n):
    """The parameters in the descriptor's order: m_c, k, g, c, y1_start.., v1_start.."""
    return list(PARAMETERS) + [f"y{i + 1}_start" for i in range(n)] + [f"v{i + 1}_start" for i in range(n)]


def state_of(s, n, par_names):
    """The FMU state of the staged descriptor ``s``: everything that determines the future, as exact floats."""
    m = ROWS(n)
    z = s.z(s.current)
    return {"format": STATE_FORMAT, "n": n, "mode": MODE_NAMES[s.mode], "time": s.time, "u": z[m],
            "d": list(z[m + 1:m + 1 + n]), "x": list(z[:m]),
            "par": {name: s.d[s.par0 + k] for k, name in enumerate(par_names)}}


def restore(s, state, n, par_names):
    """Write ``state`` (checked by :func:`state_problem`) into the staged descriptor ``s``."""
    m = ROWS(n)
    s.set_mode(MODE_NAMES.index(state["mode"]))
    s.time = float(state["time"])
    for b in (0, 1):
        z = s.z(b)
        z[m] = float(state["u"])
        z[m + 1:m + 1 + n] = _doubles(state["d"])
    s.z(s.current)[:m] = _doubles(state["x"])
    index = {name: k for k, name in enumerate(par_names)}
    for name, value in state["par"].items():
        s.d[s.par0 + index[name]] = float(value)


def state_to_bytes(state):
    """The bytes of ``state``: json writes floats with repr, which round-trips every double exactly."""
    return json.dumps(state, sort_keys=True).encode("utf-8")


def state_from_bytes(data):
    """The state of serialized bytes, or ``{"invalid": why}``."""
    try:
        return json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        return {"invalid": f"serialized state is not readable ({e})"}


def state_problem(state, n):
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
