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


# -- field checkers: each returns an error text or None -----------------------------------
class _Field:
    def __init__(self, kind, allowed="", ok=lambda v: True):
        self.kind, self.allowed, self.ok = kind, allowed, ok

    def check(self, value):
        if self.kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"a number{self._and()}"
            value = float(value)
            if not math.isfinite(value) and not self.allowed.startswith("inf"):
                return f"a finite number{self._and()}"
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
            if not (isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                    and math.isfinite(v) for v in value)):
                return f"a list of finite numbers{self._and()}"
        if not self.ok(value):
            return self.allowed
        return None

    def _and(self):
        return f", {self.allowed}" if self.allowed else ""


def _num(allowed="", ok=lambda v: True):
    return _Field(float, allowed, ok)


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
    "stop": _num("a number (inf allowed)"),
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
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def read_toml(path: Path, what: str) -> dict:
    """The tables of a TOML file; one clear :class:`ScenarioError` if it cannot be read or parsed."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ScenarioError(f"{what} {path}: cannot be read ({e.strerror or e})")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{what} {path}: not valid TOML ({e})")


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
                if d is not None:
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
            data[section][key] = float(value) if schema[key] is not None and schema[key].kind is float else value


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
        out[key] = float(value) if schema[key].kind is float else value
    return out


def _check_segments(value):
    what = "a list of [t_start, t_end, F_end] triples with t_start < t_end, in time order"
    if not isinstance(value, list):
        return what
    last = -math.inf
    for seg in value:
        if not (isinstance(seg, list) and len(seg) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in seg)):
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
    if not sim["stop"] > sim["start"]:
        problems.append(f"simulation.stop must be > simulation.start = {sim['start']}, got {sim['stop']}")
    elif sim["step"] > sim["stop"] - sim["start"]:
        problems.append(f"simulation.step must be <= stop - start = {sim['stop'] - sim['start']}, got {sim['step']}")
    model = {"m_c": plant["m_c"], "k": plant["k"], "g": plant["g"]}
    model.update(data["controller"].pop("model"))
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
    if problems:
        raise ScenarioError(problems)

    # initial state: the paper's perturbed start for its closed loop, else the rest of F0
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
    ctrl = data["controller"]
    scenario = Scenario(plant=plant, model=model, initial=init, reference=data["reference"], controller=ctrl,
                        simulation=sim, noise=data["noise"],
                        disturbance=tuple(Disturbance(**d) for d in data["disturbance"]), source=source)
    # the controller's own checks (Hurwitz gains, W > 0, mu >= 0, ...)
    if not sim["open_loop"]:
        try:
            _probe_controller(scenario)
        except (ValueError, TypeError) as e:
            msg = str(e)
            raise ScenarioError(msg if msg.startswith("controller") else f"controller: {msg}")
    return scenario


def _probe_controller(scenario: Scenario) -> None:
    import numpy as np
    from controller import FlatnessController

    ref = np.zeros((2, 2 * scenario.n + 1))
    FlatnessController(scenario.controller_config(), scenario.model_params(), scenario.simulation["step"], ref)
