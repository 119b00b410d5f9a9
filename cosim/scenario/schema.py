"""The scenario schema: every key of a scenario file, its type and its range, checked one way.

Each key is a :class:`Field`: the :class:`controller.checks.Rule` its value must meet (the
rules the controller checks its own settings with) and the type its section holds. The
defaults are those of the typed sections the keys fill (:mod:`cosim.scenario.sections`,
:class:`plant_fmu.cable_model.CableParams`, :class:`controller.ControllerConfig`). A
failed check is one line naming the key, the value and what is allowed::

    plant.k must be finite and > 0, got -1.0

The sweep spec's tables (:mod:`cosim.study.spec`) are checked by the same :func:`check_table`.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from controller.checks import (COUNT, FLAG, NON_NEGATIVE, NUMBER, NUMBER_OR_INF, NUMBERS, POSITIVE, TEXT, Rule,
                               above, at_least, integer, is_finite, name_shown, one_of, plain, shown)

from ..loop.backends import BACKEND_NAMES

# the largest number of masses N a plant (and its FMU) may have
MAX_MASSES = 40
DISTURBANCE_KINDS = ("step", "sine", "csv")


def as_float(v) -> float:
    """``float(v)``; an integer too large for a float (TOML allows any) is ``inf``."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


@dataclass(frozen=True)
class Field:
    """One key: the rule its value must meet, how the section holds it, and whether it must be given."""

    rule: Rule
    convert: Callable = lambda v: v
    required: bool = False

    def problems(self, name: str, value) -> list[str]:
        """``"<name> must be <allowed>, got <value>"`` if ``value`` breaks the rule (else nothing)."""
        msg = self.rule.problem(name, value)
        return [] if msg is None else [msg]


def number(rule: Rule = NUMBER, required: bool = False) -> Field:
    """A number the section holds as a float."""
    return Field(rule, as_float, required)


def field_of(rule: Rule, required: bool = False) -> Field:
    """A value held as given (an integer, a string, a flag, a list)."""
    return Field(rule, required=required)


def _strings(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, str) for x in v)


@dataclass(frozen=True)
class Names(Field):
    """A non-empty list of distinct names, each meeting ``item``; a bad name is named by its index."""

    item: Rule = NUMBER

    def problems(self, name: str, value) -> list[str]:
        found = super().problems(name, value)
        if found:
            return found
        found = [msg for i, v in enumerate(value) if (msg := self.item.problem(f"{name}[{i}]", v)) is not None]
        if len(set(value)) != len(value):
            found.append(f"{name} must list each name once, got {value!r}")
        return found


def names(options: tuple, what: str) -> Names:
    """A non-empty list of distinct ``what``, each one of ``options``, held as a tuple."""
    return Names(Rule(f"a non-empty list of {what}", _strings), tuple, item=one_of(tuple(options)))


def _segments_ok(value) -> bool:
    """``[t_start, t_end, F_end]`` triples of finite numbers, each move after the last."""
    if not isinstance(value, list):
        return False
    last = -math.inf
    for seg in value:
        if not (isinstance(seg, list) and len(seg) == 3 and all(is_finite(v) for v in seg)):
            return False
        if not (seg[0] < seg[1] and seg[0] >= last):
            return False
        last = seg[1]
    return True


SEGMENTS = Rule("a list of [t_start, t_end, F_end] triples with t_start < t_end, in time order", _segments_ok)
# a file name given in a TOML file: a string the OS can open
PATH = Rule("a path (a string without NUL characters)", lambda v: isinstance(v, str) and "\x00" not in v)


SCHEMA: dict[str, dict[str, Field]] = {
    "plant": {
        "n": field_of(integer(1, MAX_MASSES)),
        "m_c": number(POSITIVE),
        "k": number(POSITIVE),
        "g": number(),
        "c": number(NON_NEGATIVE),
    },
    "initial": {
        "y": field_of(Rule("a list of finite numbers, one position per mass [m]", NUMBERS.ok)),
        "v": field_of(Rule("a list of finite numbers, one velocity per mass [m/s]", NUMBERS.ok)),
        "u": number(),
    },
    "reference": {
        "F0": number(),
        "segments": field_of(SEGMENTS),
    },
    "simulation": {
        "start": number(),
        "stop": number(),   # > start: cosim.scenario.probe.time_grid_problems
        "step": number(POSITIVE),
        "backend": field_of(one_of(BACKEND_NAMES)),
        "open_loop": field_of(FLAG),
        "input_delay": field_of(integer(0, unit="steps")),
    },
    "actuator": {
        "u_max": number(above(0.0, "N", inf_ok=True)),
        "du_max": number(above(0.0, "N/s", inf_ok=True)),
    },
    "noise": {
        "std": number(at_least(0.0, "m")),
        "seed": field_of(COUNT),
    },
}
# the controller's model of the plant ([controller.model]): the plant's values unless given
MODEL_KEYS = {k: SCHEMA["plant"][k] for k in ("m_c", "k", "g")}
DISTURBANCE_SCHEMA = {
    "kind": field_of(one_of(DISTURBANCE_KINDS)),
    "mass": field_of(Rule("an integer >= 1 and <= plant.n", integer(1).ok)),
    "amplitude": number(),
    "start": number(),
    "stop": number(NUMBER_OR_INF),
    "frequency": number(above(0.0, "Hz")),
    "phase": number(),
    "file": field_of(Rule("a path (without NUL characters) of a CSV file with columns time, force", PATH.ok)),
}


def _controller_field(f: dataclasses.Field, hint) -> Field:
    """A :class:`controller.ControllerConfig` field's rule (``metadata["rule"]``), else its type, from its default.

    A rule that only applies with some other setting (``shaped_only``) is left to
    :meth:`ControllerConfig.problems`, as are the rules that tie fields together.
    """
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    rule = f.metadata.get("rule")
    if rule is None or f.metadata.get("shaped_only"):
        if isinstance(default, bool):
            rule = FLAG
        elif isinstance(default, str):
            rule = TEXT
        elif isinstance(default, (tuple, list)):
            rule = NUMBERS
        else:  # a number, or None: an optional number (e.g. mu_r, absent from TOML when unset)
            rule = NUMBER
    # a float setting (float or float | None) is held as a float, also when the file gives an integer
    return number(rule) if float in (typing.get_args(hint) or (hint,)) else field_of(rule)


def controller_fields() -> dict[str, Field]:
    """Every :class:`controller.ControllerConfig` field as a :class:`Field`."""
    from controller import ControllerConfig

    hints = typing.get_type_hints(ControllerConfig)
    return {f.name: _controller_field(f, hints[f.name]) for f in dataclasses.fields(ControllerConfig)}


def check_table(name: str, table, schema: dict, problems: list) -> dict | None:
    """The checked, converted entries of ``table``; each bad or missing one is appended to ``problems``.

    ``None`` (and one problem) if ``table`` is not a table. Values are checked and held as
    plain Python values (:func:`controller.checks.plain`): ``numpy.int64(3)`` as ``3``.
    """
    if not isinstance(table, dict):
        problems.append(f"{name}: expected a table, got {shown(table)}")
        return None
    out = {}
    for key, field in schema.items():
        if isinstance(field, Field) and field.required and key not in table:  # (a sub-table is a dict)
            problems.append(f"{name}.{key} must be {field.rule.want}, got nothing")
    for key, value in table.items():
        if key not in schema:
            problems.append(f"{name}.{name_shown(key)}: unknown key; allowed: {', '.join(schema)}")
            continue
        value = plain(value)
        found = schema[key].problems(f"{name}.{key}", value)
        if found:
            problems += found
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
            problems.append(f"{name_shown(section)}: unknown section; allowed: "
                            + ", ".join([*SCHEMA, "controller", "disturbance"]))
            continue
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table, got {shown(table)}")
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
        if d is not None:
            if "file" in d:
                d["file"] = str((base_dir / d["file"]).resolve())
            data["disturbance"].append(d)
