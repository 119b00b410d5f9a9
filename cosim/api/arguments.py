"""What the API's functions, and the commands over them, are given: scenarios, overrides, options.

A scenario or a sweep spec comes as a path, a shipped name, TOML text or a dict (:func:`given_tables`);
``set=`` as a ``{dotted key: value}`` dict (:func:`overrides`). The options of the API
and of the commands (``workers``, ``jobs``, ``timeout``, ``masses``) are checked by the
rules of :mod:`controller.checks`, the ones every scenario key is checked by, so that
each message reads the same way::

    --workers must be an integer >= 1, got 0
"""
from __future__ import annotations

import os
from pathlib import Path

from controller.checks import FLAG, Rule, above, integer, is_finite, plain, problems

from ..errors import ScenarioError
from ..scenario.schema import SCHEMA


def optional(rule: Rule) -> Rule:
    """``rule``, or ``None`` (an option not given)."""
    return Rule(rule.want, lambda v: v is None or rule.ok(v))


def is_dotted(key) -> bool:
    """A dotted key such as ``plant.m_c``: a non-empty string without an empty part."""
    return isinstance(key, str) and key != "" and all(key.split("."))


# the number of masses N of an FMU: the rule of the scenario key plant.n
MASSES = SCHEMA["plant"]["n"].rule
# local worker processes of a sweep, and dynamic checks run at once by cosim validate
WORKERS = JOBS = optional(integer(1))
# seconds each dynamic check of cosim validate may take
TIMEOUT = above(0.0, "s")
DOTTED_KEY = Rule("a dotted key such as plant.m_c", is_dotted)
SET = Rule("a dict of {dotted key: value}, e.g. {'controller.W': 3000.0}", lambda v: v is None or isinstance(v, dict))


def _is_path(value) -> bool:
    """A str or os.PathLike naming a path as text (not bytes), without NUL characters."""
    if isinstance(value, os.PathLike):
        try:
            value = os.fspath(value)
        except TypeError:
            return False
    return isinstance(value, str) and "\x00" not in value


# a file or folder the API is given (out=, Run.save's folder, the FMU to validate); the CLI's are text
PATH = Rule("a path (a str or os.PathLike)", _is_path)
SCHEDULER = Rule("a dask.distributed address such as 'tcp://10.0.0.5:8786'", lambda v: v is None or (isinstance(v, str) and v.strip() != ""))
# the plant FMU's FMI version (cosim build/run --fmi): 2 (CableFmu.fmu) or 3 (CableFmu3.fmu)
FMI_VERSION = Rule("2 or 3 (the plant FMU's FMI version)", lambda v: type(v) is int and v in (2, 3))
# the options that are switches (--force, --open-loop, --no-figures, ...): True or False only
SWITCH = FLAG


def checked(*checks):
    """The values of ``(name, value, rule)`` checks, as plain Python values; one :class:`ScenarioError` for all misses.

    One value gives that value, several a list.
    """
    values = [plain(value) for _, value, _ in checks]
    require([(name, value, rule) for (name, _, rule), value in zip(checks, values)])
    return values[0] if len(values) == 1 else values


def memory_budget(value, name: str = "max_memory") -> int | None:
    """``max_memory=`` as ``--max-memory`` takes it: a size such as ``"4G"`` or a number of bytes; None: the default."""
    from ..scenario.budget import MAX_BUDGET, parse_size

    value = plain(value)
    if value is None:
        return None
    if isinstance(value, str):
        try:
            return parse_size(value)
        except ValueError as e:
            raise ScenarioError(f"{name}: {e}") from None
    if not is_finite(value):
        raise ScenarioError(f"{name}: expected a size such as 512M, 4G or 1T, or a number of bytes, got {value!r}")
    if not 1 <= value <= MAX_BUDGET:
        raise ScenarioError(f"{name}: expected a size from 1 byte to 1P (1 PiB), got {value!r}")
    return int(value)


def out_folder(value, name: str = "out", default=None):
    """An ``out=`` folder as ``--out`` takes it: a path, ``""`` a new folder under ./runs/ (``default``)."""
    value = checked((name, value, PATH))
    if default is not None and os.fspath(value) == "":
        return default()
    return Path(value)


def require(checks) -> None:
    """Raise one :class:`ScenarioError` naming every failed ``(name, value, rule)`` (nothing if all pass)."""
    found = problems(checks)
    if found:
        raise ScenarioError(found)


def pandas_module(what: str):
    """The pandas module, or one clear line saying how to install it."""
    try:
        import pandas
    except ImportError:
        raise ModuleNotFoundError(f"{what} needs pandas, an optional extra: pip install 'cable-cosim[pandas]' "
                                  "(or pip install pandas)", name="pandas") from None
    return pandas


def given_tables(given, what: str, kind: str = "scenario"):
    """``(path, tables, source)`` of a scenario or spec (``kind``) given as a path, a shipped name, TOML text or a dict."""
    from ..scenario.load import Scenario, tomllib
    from ..scenario.named import is_path, resolve

    if given is None:
        return None, None, None
    if isinstance(given, Scenario):  # as `cosim run DIR/scenario.toml` does
        return None, given.to_dict(), given.source
    if isinstance(given, dict):
        return None, given, f"a dict given to cosim.{what}"
    if isinstance(given, os.PathLike):
        return Path(given), None, None
    if isinstance(given, str):
        # TOML text holds a line break or a key = value; anything else names a file
        if "\n" in given or ("=" in given and not Path(given).is_file()):
            try:
                return None, tomllib.loads(given), f"TOML text given to cosim.{what}"
            except (ValueError, RecursionError) as e:  # TOMLDecodeError is a ValueError
                raise ScenarioError(f"{what}: the TOML text is not valid TOML ({e})") from None
        # a path holds a "/" or ends in .toml; any other text is a shipped name (cosim.scenario.named)
        return resolve(given, kind), None, (None if is_path(given) else given)
    raise ScenarioError(f"{what}: expected a path, a TOML string or a dict, got {type(given).__name__} {given!r}")


def overrides(given) -> dict:
    """``set=``: a ``{dotted key: value}`` dict, checked like ``--set key=value``."""
    require([("set", given, SET)])
    if given is None:
        return {}
    require([("set key", key, DOTTED_KEY) for key in given])
    return dict(given)
