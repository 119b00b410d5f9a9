"""The scenario schema: every key of a scenario file, its type and its range, checked one way.

The defaults are those of the typed sections the keys fill (:mod:`cosim.sections`,
:class:`plant_fmu.cable_model.CableParams`, :class:`controller.ControllerConfig`). A
failed check is one line naming the key, the value and what is allowed::

    plant.k must be > 0, got -1.0
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from .backends import BACKEND_NAMES

# the largest number of masses N a plant (and its FMU) may have
MAX_MASSES = 40
DISTURBANCE_KINDS = ("step", "sine", "csv")


def is_number(v) -> bool:
    """A number that is not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def as_float(v) -> float:
    """``float(v)``; an integer too large for a float (TOML allows any) is ``inf``."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def is_finite(v) -> bool:
    """A number (not a bool) that is a finite float64."""
    return is_number(v) and math.isfinite(as_float(v))


class Field:
    """One key's type (``kind``) and range (``ok``, described by ``allowed``)."""

    def __init__(self, kind, allowed="", ok=lambda v: True, inf_ok=False):
        self.kind, self.allowed, self.ok, self.inf_ok = kind, allowed, ok, inf_ok

    def check(self, value):
        """What ``value`` must be (the text after "must be"), or None if it passes."""
        if self.kind is float:
            what = "a number or inf" if self.inf_ok else "a number"
            if not is_number(value):
                return f"{what}{self._and()}"
            value = as_float(value)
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
            if not (isinstance(value, list) and all(is_finite(v) for v in value)):
                return f"a list of finite numbers{self._and()}"
        if not self.ok(value):
            return self.allowed
        return None

    def convert(self, value):
        """The checked value as the section holds it (numbers as float)."""
        return as_float(value) if self.kind is float else value

    def _and(self):
        return f", {self.allowed}" if self.allowed else ""


def num(allowed="", ok=lambda v: True, inf_ok=False) -> Field:
    return Field(float, allowed, ok, inf_ok)


def choice(*options) -> Field:
    return Field(str, "one of " + ", ".join(f'"{o}"' for o in options), lambda v: v in options)


class Segments(Field):
    """``reference.segments``: ``[t_start, t_end, F_end]`` triples in time order."""

    def __init__(self):
        super().__init__(object, "a list of [t_start, t_end, F_end] triples with t_start < t_end, in time order")

    def check(self, value):
        if not isinstance(value, list):
            return self.allowed
        last = -math.inf
        for seg in value:
            if not (isinstance(seg, list) and len(seg) == 3 and all(is_finite(v) for v in seg)):
                return self.allowed
            if not (seg[0] < seg[1] and seg[0] >= last):
                return self.allowed
            last = seg[1]
        return None


SCHEMA: dict[str, dict[str, Field]] = {
    "plant": {
        "n": Field(int, f">= 1 and <= {MAX_MASSES}", lambda v: 1 <= v <= MAX_MASSES),
        "m_c": num("> 0", lambda v: v > 0),
        "k": num("> 0", lambda v: v > 0),
        "g": num(),
        "c": num(">= 0", lambda v: v >= 0),
    },
    "initial": {
        "y": Field(list, "one position per mass [m]"),
        "v": Field(list, "one velocity per mass [m/s]"),
        "u": num(),
    },
    "reference": {
        "F0": num(),
        "segments": Segments(),
    },
    "simulation": {
        "start": num(),
        "stop": num("> start", lambda v: True),
        "step": num("> 0", lambda v: v > 0),
        "backend": choice(*BACKEND_NAMES),
        "open_loop": Field(bool),
    },
    "noise": {
        "std": num(">= 0 [m]", lambda v: v >= 0),
        "seed": Field(int, ">= 0", lambda v: v >= 0),
    },
}
# the controller's model of the plant ([controller.model]): the plant's values unless given
MODEL_KEYS = {k: SCHEMA["plant"][k] for k in ("m_c", "k", "g")}
DISTURBANCE_SCHEMA = {
    "kind": choice(*DISTURBANCE_KINDS),
    "mass": Field(int, ">= 1 and <= plant.n", lambda v: v >= 1),
    "amplitude": num(),
    "start": num(),
    "stop": num(inf_ok=True),
    "frequency": num("> 0 [Hz]", lambda v: v > 0),
    "phase": num(),
    "file": Field(str, "a CSV file with columns time, force"),
}


def controller_fields() -> dict[str, Field]:
    """The type of each :class:`controller.ControllerConfig` field, from its default.

    Ranges are the config's own (:meth:`ControllerConfig.problems`).
    """
    from controller import ControllerConfig

    out = {}
    for f in dataclasses.fields(ControllerConfig):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is None:  # optional number, e.g. mu_r (absent from TOML when unset)
            out[f.name] = num()
        elif isinstance(default, bool):
            out[f.name] = Field(bool)
        elif isinstance(default, (int, float)):
            out[f.name] = num()
        elif isinstance(default, str):
            out[f.name] = Field(str)
        elif isinstance(default, (tuple, list)):
            out[f.name] = Field(list)
        else:  # pragma: no cover - a new field type
            out[f.name] = Field(object)
    return out


def check_table(name: str, table, schema: dict, problems: list) -> dict | None:
    """The checked, converted entries of ``table``; each bad one is appended to ``problems``."""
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
        out[key] = schema[key].convert(value)
    return out


def merge(data: dict, given, problems: list, base_dir: Path) -> None:
    """Check the tables ``given`` against the schema and copy them into ``data``."""
    if not isinstance(given, dict):
        problems.append("scenario: expected a table")
        return
    for section, table in given.items():
        if section == "disturbance":
            _merge_disturbances(data, table, problems, base_dir)
            continue
        if section == "controller":
            schema = {**controller_fields(), "model": MODEL_KEYS}
        elif section in SCHEMA:
            schema = SCHEMA[section]
        else:
            problems.append(f"{section}: unknown section; allowed: " + ", ".join([*SCHEMA, "controller", "disturbance"]))
            continue
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table, got {table!r}")
            continue
        # [controller.model] is a table of its own
        if section == "controller" and "model" in table:
            checked = check_table("controller.model", table["model"], MODEL_KEYS, problems)
            data["controller"]["model"].update(checked or {})
            table = {k: v for k, v in table.items() if k != "model"}
        data[section].update(check_table(section, table, schema, problems))


def _merge_disturbances(data, table, problems, base_dir):
    if not isinstance(table, list):
        problems.append("disturbance: expected an array of tables ([[disturbance]])")
        return
    for i, row in enumerate(table):
        d = check_table(f"disturbance[{i}]", row, DISTURBANCE_SCHEMA, problems)
        if d is not None and "\x00" in d.get("file", ""):
            problems.append(f"disturbance[{i}].file must be a path without NUL characters, got {d['file']!r}")
        elif d is not None:
            if "file" in d:
                d["file"] = str((base_dir / d["file"]).resolve())
            data["disturbance"].append(d)
