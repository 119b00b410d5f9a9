"""Scenario files: TOML parsed into frozen dataclasses, validated all at once.

Values come from the paper's defaults, then the file, then CLI flags and
``--set key=value`` overrides. :func:`load_scenario` collects every problem it
finds (unknown key, wrong type, out-of-range value) and raises one
:class:`~cosim.errors.ScenarioError` holding them all, each naming the key, the
value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from .errors import ScenarioError

BACKENDS = ("fmpy", "libcosim", "inprocess")
DISTURBANCE_KINDS = ("step", "sine", "csv")
# the paper's closed-loop initial positions (section 4), y1..y3
PAPER_INITIAL_Y = (2.95, 4.95, 6.05)
# the largest position [m] a run may reach in its first steps: the metrics square the error
MAGNITUDE = 1e150


# -- field checkers: each returns an error text or None -----------------------------------
class _Field:
    def __init__(self, kind, allowed="", ok=lambda v: True, inf_ok=False):
        self.kind, self.allowed, self.ok, self.inf_ok = kind, allowed, ok, inf_ok

    def check(self, value):
        if self.kind is float:
            what = "a number or inf" if self.inf_ok else "a number"
            if not _is_number(value):
                return f"{what}{self._and()}"
            value = _as_float(value)
            if math.isnan(value) or (math.isinf(value) and not (self.inf_ok and value > 0)):
                return f"{what if self.inf_ok else 'a finite number'}{self._and()}"
        elif self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return f"an integer{self._and()}"
        elif self.kind is bool:
            if not isinstance(value, bool):
                return "true or false"
        elif self.kind is str:
            if not isinstance(value, str):
                return f"a string{self._and()}"
        elif self.kind is list:
            if not (isinstance(value, list) and all(_is_finite(v) for v in value)):
                return f"a list of finite numbers{self._and()}"
        if not self.ok(value):
            return self.allowed
        return None

    def _and(self):
        return f", {self.allowed}" if self.allowed else ""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _as_float(v) -> float:
    """``float(v)``; an integer too large for a float (TOML allows any) is ``inf``."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def _is_finite(v) -> bool:
    """A number (not a bool) that is a finite float64."""
    return _is_number(v) and math.isfinite(_as_float(v))


def _num(allowed="", ok=lambda v: True, inf_ok=False):
    return _Field(float, allowed, ok, inf_ok)


def _choice(*options):
    return _Field(str, "one of " + ", ".join(f'"{o}"' for o in options), lambda v: v in options)


SCHEMA: dict[str, dict[str, _Field]] = {
    "plant": {
        "n": _Field(int, ">= 1 and <= 40", lambda v: 1 <= v <= 40),
        "m_c": _num("> 0", lambda v: v > 0),
        "k": _num("> 0", lambda v: v > 0),
        "g": _num(),
        "c": _num(">= 0", lambda v: v >= 0),
    },
    "initial": {
        "y": _Field(list, "one position per mass [m]"),
        "v": _Field(list, "one velocity per mass [m/s]"),
        "u": _num(),
    },
    "reference": {
        "F0": _num(),
        "segments": _Field(object),  # checked in _check_segments
    },
    "simulation": {
        "start": _num(),
        "stop": _num("> start", lambda v: True),
        "step": _num("> 0", lambda v: v > 0),
        "backend": _choice(*BACKENDS),
        "open_loop": _Field(bool),
    },
    "noise": {
        "std": _num(">= 0 [m]", lambda v: v >= 0),
        "seed": _Field(int, ">= 0", lambda v: v >= 0),
    },
}
MODEL_KEYS = {"m_c": SCHEMA["plant"]["m_c"], "k": SCHEMA["plant"]["k"], "g": SCHEMA["plant"]["g"]}
DISTURBANCE_SCHEMA = {
    "kind": _choice(*DISTURBANCE_KINDS),
    "mass": _Field(int, ">= 1 and <= plant.n", lambda v: v >= 1),
    "amplitude": _num(),
    "start": _num(),
    "stop": _num(inf_ok=True),
    "frequency": _num("> 0 [Hz]", lambda v: v > 0),
    "phase": _num(),
    "file": _Field(str, "a CSV file with columns time, force"),
}


def _controller_fields():
    from controller import ControllerConfig

    out = {}
    for f in dataclasses.fields(ControllerConfig):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is None:  # optional number, e.g. mu_r (absent from TOML when unset)
            out[f.name] = _num()
        elif isinstance(default, bool):
            out[f.name] = _Field(bool)
        elif isinstance(default, (int, float)):
            out[f.name] = _num()
        elif isinstance(default, str):
            out[f.name] = _Field(str)
        elif isinstance(default, (tuple, list)):
            out[f.name] = _Field(list)
        else:  # pragma: no cover - a new field type
            out[f.name] = _Field(object)
    return out


# -- the resolved scenario -------------------------------------------------------------
@dataclass(frozen=True)
class Disturbance:
    """An external force eta(t) [N] on one mass (1-based), held over each step."""

    kind: str = "step"
    mass: int = 1
    amplitude: float = 0.0
    start: float = 0.0
    stop: float = math.inf
    frequency: float = 1.0
    phase: float = 0.0
    file: str = ""


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop (or open-loop) run needs."""

    plant: dict = field(default_factory=dict)       # n, m_c, k, g, c
    model: dict = field(default_factory=dict)       # the controller's belief: m_c, k, g
    initial: dict = field(default_factory=dict)     # y, v (lists), u
    reference: dict = field(default_factory=dict)   # F0, segments [[t0, t1, F1], ...]
    controller: dict = field(default_factory=dict)  # ControllerConfig fields
    simulation: dict = field(default_factory=dict)  # start, stop, step, backend, open_loop
    noise: dict = field(default_factory=dict)       # std, seed
    disturbance: tuple = ()                         # Disturbance, ...
    source: str = "paper defaults"

    @property
    def n(self) -> int:
        return self.plant["n"]

    @property
    def steps(self) -> int:
        s = self.simulation
        return int(round((s["stop"] - s["start"]) / s["step"]))

    def plant_params(self):
        from plant_fmu.cable_model import CableParams

        return CableParams(**self.plant)

    def model_params(self):
        from plant_fmu.cable_model import CableParams

        return CableParams(n=self.n, c=0.0, **self.model)

    def controller_config(self):
        from controller import ControllerConfig

        cfg = {k: (tuple(v) if isinstance(v, list) else v) for k, v in self.controller.items()}
        return ControllerConfig(**cfg)

    def to_dict(self) -> dict:
        """The resolved scenario as TOML-ready tables (written beside each run)."""
        ctrl = {k: v for k, v in self.controller.items() if v is not None}
        ctrl["model"] = dict(self.model)
        out = {"plant": dict(self.plant), "initial": dict(self.initial), "reference": dict(self.reference),
               "controller": ctrl, "simulation": dict(self.simulation), "noise": dict(self.noise)}
        dist = []
        for d in self.disturbance:
            row = {k: v for k, v in dataclasses.asdict(d).items() if not (k == "file" and not v)}
            if math.isinf(row["stop"]):
                row.pop("stop")
            dist.append(row)
        if dist:
            out["disturbance"] = dist
        return out


def paper_defaults() -> dict:
    """The paper's closed loop (section 4) as nested tables."""
    from controller import ControllerConfig

    ctrl = {}
    for f in dataclasses.fields(ControllerConfig):
        v = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        ctrl[f.name] = list(v) if isinstance(v, tuple) else v
    ctrl["model"] = {}
    return {
        "plant": {"n": 3, "m_c": 0.1, "k": 1.0, "g": 9.81, "c": 0.0},
        "initial": {},
        "reference": {"F0": 6.0, "segments": [[1.0, 4.0, 2.0], [5.0, 8.0, 6.0]]},
        "controller": ctrl,
        "simulation": {"start": 0.0, "stop": 10.0, "step": 1e-3, "backend": "fmpy", "open_loop": False},
        "noise": {"std": 0.0, "seed": 0},
        "disturbance": [],
    }


def parse_override(text: str) -> tuple[list[str], Any]:
    """``controller.W=3000`` -> (["controller", "W"], 3000). Values are TOML; bare words are strings."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value, e.g. controller.W=3000")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ScenarioError(f"--set {text!r}: expected a dotted key such as plant.m_c")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except (ValueError, RecursionError):  # not TOML (TOMLDecodeError is a ValueError): a bare word
        value = raw.strip()
    return key.split("."), value


def read_toml(path: Path, what: str) -> dict:
    """The tables of a TOML file; one clear :class:`ScenarioError` if it cannot be read or parsed."""
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise ScenarioError(f"{what} {path}: cannot be read ({e.strerror or e})")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{what} {path}: not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start}); "
                            "TOML files are UTF-8")
    if "\x00" in text:
        raise ScenarioError(f"{what} {path}: holds a NUL character (at offset {text.index(chr(0))}); "
                            "expected a TOML text file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{what} {path}: not valid TOML ({e})")
    except (RecursionError, ValueError) as e:  # arrays nested too deeply; an integer of > 4300 digits
        raise ScenarioError(f"{what} {path}: not valid TOML ({type(e).__name__}: {e})")


def load_scenario(path: str | Path | None = None, overrides: list[str] = (), **flags) -> Scenario:
    """Resolve a scenario: paper defaults, then the file at ``path``, then ``flags`` and ``overrides``.

    ``flags`` are the CLI's named options: ``step``, ``stop``, ``backend``, ``open_loop``
    (``None`` means not given).
    """
    data = paper_defaults()
    problems: list[str] = []
    source = "paper defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        _merge(data, read_toml(path, "scenario file"), "", problems, base_dir=path.parent)
    for item in overrides:
        keys, value = parse_override(item)
        node = {}
        cur = node
        for k in keys[:-1]:
            cur = cur.setdefault(k, {})
        cur[keys[-1]] = value
        if keys[0] == "disturbance":
            problems.append(f"--set {item}: disturbances are set in the scenario file, not with --set")
            continue
        _merge(data, node, "", problems, base_dir=Path.cwd())
    for name, key in (("step", "step"), ("stop", "stop"), ("backend", "backend"), ("open_loop", "open_loop")):
        if flags.get(name) is not None:
            _merge(data, {"simulation": {key: flags[name]}}, "", problems, base_dir=Path.cwd())
    if problems:
        raise ScenarioError(problems)
    return _resolve(data, source)


def _merge(data, given, prefix, problems, base_dir):
    """Check ``given`` against the schema and copy it into ``data``."""
    if not isinstance(given, dict):
        problems.append(f"{prefix or 'scenario'}: expected a table")
        return
    for section, table in given.items():
        if section == "disturbance":
            if not isinstance(table, list):
                problems.append("disturbance: expected an array of tables ([[disturbance]])")
                continue
            for i, row in enumerate(table):
                d = _check_table(f"disturbance[{i}]", row, DISTURBANCE_SCHEMA, problems)
                if d is not None and "\x00" in d.get("file", ""):
                    problems.append(f"disturbance[{i}].file must be a path without NUL characters, got {d['file']!r}")
                elif d is not None:
                    if "file" in d:
                        d["file"] = str((base_dir / d["file"]).resolve())
                    data["disturbance"].append(d)
            continue
        if section == "controller":
            schema = dict(_controller_fields())
            schema["model"] = None
        elif section in SCHEMA:
            schema = SCHEMA[section]
        else:
            problems.append(f"{section}: unknown section; allowed: "
                            + ", ".join([*SCHEMA, "controller", "disturbance"]))
            continue
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table, got {table!r}")
            continue
        for key, value in table.items():
            if section == "controller" and key == "model":
                checked = _check_table("controller.model", value, MODEL_KEYS, problems)
                if checked is not None:
                    data["controller"]["model"].update(checked)
                continue
            if key not in schema:
                problems.append(f"{section}.{key}: unknown key; allowed: {', '.join(schema)}")
                continue
            if section == "reference" and key == "segments":
                err = _check_segments(value)
            else:
                err = schema[key].check(value)
            if err:
                problems.append(f"{section}.{key} must be {err}, got {value!r}")
                continue
            data[section][key] = _as_float(value) if schema[key] is not None and schema[key].kind is float else value


def _check_table(name, table, schema, problems):
    if not isinstance(table, dict):
        problems.append(f"{name}: expected a table, got {table!r}")
        return None
    out = {}
    for key, value in table.items():
        if key not in schema:
            problems.append(f"{name}.{key}: unknown key; allowed: {', '.join(schema)}")
            continue
        err = schema[key].check(value)
        if err:
            problems.append(f"{name}.{key} must be {err}, got {value!r}")
            continue
        out[key] = _as_float(value) if schema[key].kind is float else value
    return out


def _check_segments(value):
    what = "a list of [t_start, t_end, F_end] triples with t_start < t_end, in time order"
    if not isinstance(value, list):
        return what
    last = -math.inf
    for seg in value:
        if not (isinstance(seg, list) and len(seg) == 3 and all(_is_finite(v) for v in seg)):
            return what
        if not (seg[0] < seg[1] and seg[0] >= last):
            return what
        last = seg[1]
    return None


def _resolve(data: dict, source: str) -> Scenario:
    """Cross-field checks and defaults that depend on other values."""
    from plant_fmu.cable_model import CableParams, equilibrium

    problems = []
    plant, sim, init = data["plant"], data["simulation"], data["initial"]
    n = plant["n"]
    problems += _time_grid_problems(sim)
    model_given = data["controller"].pop("model")
    model = {"m_c": plant["m_c"], "k": plant["k"], "g": plant["g"], **model_given}
    # where each of the controller's model values was set, to name it in a message
    model_keys = {k: (f"controller.model.{k}" if k in model_given else f"plant.{k}") for k in model}
    for key in ("y", "v"):
        if key in init and len(init[key]) != n:
            problems.append(f"initial.{key} must hold plant.n = {n} values, got {init[key]!r}")
    for i, d in enumerate(data["disturbance"]):
        if d.get("mass", 1) > n:
            problems.append(f"disturbance[{i}].mass must be >= 1 and <= plant.n = {n}, got {d['mass']}")
        if d.get("kind") == "csv" and not d.get("file"):
            problems.append(f"disturbance[{i}].file is required for kind = \"csv\"")
        elif d.get("kind") == "csv" and not Path(d["file"]).is_file():
            problems.append(f"disturbance[{i}].file must be an existing CSV file, got {d['file']!r}")
    if sim["backend"] == "libcosim":
        from .backends import libcosim_problems

        problems += libcosim_problems(sim)
    if problems:
        raise ScenarioError(problems)

    # initial state: the paper's perturbed start for its closed loop, else the rest of F0
    given = set(init)
    p = CableParams(**plant)
    if "y" not in init:
        if n == 3 and not sim["open_loop"]:
            init["y"] = list(PAPER_INITIAL_Y)
        else:
            init["y"] = [float(v) for v in equilibrium(p, data["reference"]["F0"])[0]]
    init.setdefault("v", [0.0] * n)
    if "u" not in init:
        init["u"] = equilibrium(p, data["reference"]["F0"])[1] if sim["open_loop"] else 0.0
    init["y"] = [float(v) for v in init["y"]]
    init["v"] = [float(v) for v in init["v"]]
    rest = [*([] if "y" in given else init["y"]), *([] if "u" in given else [init["u"]])]
    if not all(abs(v) <= MAGNITUDE for v in rest):
        inputs = {f"plant.{k}": plant[k] for k in ("m_c", "k", "g")}
        raise ScenarioError(_out_of_range("the cable's rest state at reference.F0",
                                          {**inputs, "reference.F0": data["reference"]["F0"]}))
    ctrl = data["controller"]
    scenario = Scenario(plant=plant, model=model, initial=init, reference=data["reference"], controller=ctrl,
                        simulation=sim, noise=data["noise"],
                        disturbance=tuple(Disturbance(**d) for d in data["disturbance"]), source=source)
    problems = _check_numbers(scenario, model_keys)
    if problems:
        raise ScenarioError(problems)
    return scenario


def _time_grid_problems(sim: dict) -> list[str]:
    """``t_n = start + n h`` for ``n = 0..steps`` must be a finite step count of increasing float64 times."""
    start, stop, h = sim["start"], sim["stop"], sim["step"]
    span = stop - start
    if not stop > start:
        return [f"simulation.stop must be > simulation.start = {start}, got {stop}"]
    if not math.isfinite(span):
        return [f"simulation.stop - simulation.start = {stop!r} - {start!r} overflows float64, so the step "
                "count is infinite; expected a span below 1.7e308 s"]
    if not math.isfinite(span / h):
        return [f"simulation.step = {h!r} gives (stop - start) / step = {span!r} / {h!r}, which overflows "
                "float64: the step count is infinite; expected a larger step"]
    if h > span:
        return [f"simulation.step must be <= stop - start = {span}, got {h}"]
    # t_n + h must round to a larger float64 than t_n all along the grid; a step count that could
    # not fit in the largest memory budget is left to cosim.budget, which names its size
    from .budget import MAX_BUDGET, WORD

    ulp = math.ulp(max(abs(start), abs(stop)))
    if h <= 4 * ulp and span / h < MAX_BUDGET / WORD:
        return [f"simulation.step = {h!r} is below the float64 resolution of the time t near "
                f"{max(abs(start), abs(stop)):g} s ({ulp:.3g} s): the times t_n = start + n h would not increase"]
    return []


def _out_of_range(what: str, inputs: dict) -> str:
    """One problem line: ``what`` would overflow float64; the input farthest from unit scale is named first."""
    def scale(v):
        return abs(math.log10(abs(v))) if v else 0.0

    (key, value), *rest = sorted(inputs.items(), key=lambda kv: -scale(kv[1]))
    others = ", ".join(f"{k} = {v:g}" for k, v in rest[:3])
    return (f"{key} = {value!r} is out of range: {what} would overflow float64"
            + (f" (next largest: {others})" if others else "") + "; expected values of physical scale")


def _check_numbers(scenario: Scenario, model_keys: dict) -> list[str]:
    """What a run derives before and in its first steps must be finite float64 numbers.

    Huge or tiny inputs (``plant.g = 1e308``, ``plant.m_c = 1e-300``, a move of
    ``reference.segments`` over 1e-100 s) overflow in the reference's derivatives, the
    plant's step or the controller's precomputed terms: numpy would warn, and the run
    would end in NaN. This computes them once, and two steps of the loop on the
    reference's bounds (not its whole grid), with floating-point errors raised; a failure
    is one line naming the input farthest from unit scale. The controller's own checks
    (Hurwitz gains, W > 0, ...) come back as their messages.
    """
    import warnings

    import numpy as np

    from .signals import disturbance_bounds, reference_bounds

    sim, init = scenario.simulation, scenario.initial
    plant_in = {f"plant.{k}": scenario.plant[k] for k in ("m_c", "k", "g", "c")}
    state_in = {"simulation.step": sim["step"], "initial.y": max(map(abs, init["y"])),
                "initial.v": max(map(abs, init["v"]))}
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:  # each names the segment or file at fault itself
            F_bound = reference_bounds(scenario)
            d_bound = disturbance_bounds(scenario)
        except ScenarioError as e:
            return e.problems
        forces = {f"disturbance[{i}].amplitude": d.amplitude for i, d in enumerate(scenario.disturbance)
                  if d.kind != "csv"}
        model_in = {model_keys[k]: v for k, v in scenario.model.items()}
        ref_in = {"reference.F0": scenario.reference["F0"],
                  "reference.segments (largest |F*^(i)|)": float(np.max(F_bound[1:], initial=0.0))}
        ctrl_in = {f"controller.{k}": (max(map(abs, v), default=0.0) if isinstance(v, list) else v)
                   for k, v in scenario.controller.items() if v is not None and not isinstance(v, (bool, str))}
        noise_in = {"noise.std": scenario.noise["std"]} if scenario.noise["std"] else {}
        u0 = 0.0  # the closed loop's first input is the controller's
        stage = "the open-loop input k F* - N(N+1)/2 m_c g"
        try:
            if sim["open_loop"]:
                from .master import open_loop_input

                u0 = float(open_loop_input(scenario, F_bound[:1])[0])
                if not abs(u0) <= MAGNITUDE:
                    raise FloatingPointError("the open-loop input is out of range")
            stage = "the plant's first step"
            plant = _probe_plant(scenario, d_bound, u0)
            ok = True
            if not sim["open_loop"]:
                stage = "the controller's precomputed terms or first inputs"
                ok = _probe_controller(scenario, F_bound, plant)
        except (ArithmeticError, RuntimeWarning, np.linalg.LinAlgError):
            ok = False
        except (ValueError, TypeError) as e:  # the controller's own checks (Hurwitz gains, W > 0, ...)
            msg = " ".join(str(e).split())  # one line, also for a message holding an array
            if not stage.startswith("the controller"):
                return [f"{stage}: {msg}"]
            return [msg if msg.startswith("controller") else f"controller: {msg}"]
    if ok:
        return []
    if stage.startswith("the plant"):
        return [_out_of_range(stage, {**plant_in, **state_in, **forces})]
    if stage.startswith("the open-loop"):
        return [_out_of_range(stage, {**model_in, **ref_in})]
    return [_out_of_range(stage, {**model_in, **ctrl_in, **ref_in, **plant_in, **state_in, **noise_in, **forces,
                                  "initial.u": init["u"]})]


def _probe_plant(scenario: Scenario, d_bound, u: float):
    """One step ``(x, u) -> x+`` of the plant (its own exact step), checked once from the initial state.

    The step holds ``u`` and the largest forces ``d_bound``; it raises ``FloatingPointError``
    if the state leaves ``MAGNITUDE``.
    """
    import numpy as np
    from plant_fmu.cable_model import ZohStepper

    stepper, h = ZohStepper(scenario.plant_params()), scenario.simulation["step"]

    def step(x, u):
        out = stepper.step(x, u, h, d_bound)
        if not np.all(np.abs(out) <= MAGNITUDE):
            raise FloatingPointError("the plant's state is out of range")
        return out

    step(np.concatenate([scenario.initial["y"], scenario.initial["v"]]), u)
    return step


def _probe_controller(scenario: Scenario, F_bound, plant_step) -> bool:
    """Two steps of the loop on a two-row reference (F0 at rest, then the bounds): are they finite?"""
    import numpy as np
    from controller import FlatnessController

    n, h = scenario.n, scenario.simulation["step"]
    ref = np.zeros((2, 2 * n + 1))
    ref[0, 0] = scenario.reference["F0"]
    ref[1] = F_bound
    ctrl = FlatnessController(scenario.controller_config(), scenario.model_params(), h, ref)
    # measurements with a 5-sigma noise sample on every position
    noise = 5.0 * scenario.noise["std"]
    y = np.asarray(scenario.initial["y"]) + noise
    ctrl.reset(y, float(scenario.initial["u"]))
    x = np.concatenate([scenario.initial["y"], scenario.initial["v"]])
    for k in range(2):
        u, sigma = ctrl.step(k, y)
        if not (math.isfinite(u) and math.isfinite(sigma)):
            return False
        x = plant_step(x, u)
        y = x[:n] + noise
    return True
