"""One way to check a setting: a :class:`Rule` says what a value must be; :func:`problems` collects every miss.

Every setting of :mod:`controller` (the configuration, the stages' gains, the sampling
period) is checked through these rules, and so is every key of a scenario file and of a
sweep spec (:mod:`cosim.scenario.schema` builds on them), so that each message reads the same way::

    controller.W must be finite and > 0, got -5.0
"""
from __future__ import annotations

import math
import numbers
import sys
from dataclasses import dataclass
from typing import Callable, Iterable

__all__ = ["Rule", "above", "at_least", "integer", "one_of", "is_finite", "is_integer", "NUMBER", "NUMBER_OR_INF",
           "POSITIVE", "NON_NEGATIVE", "COUNT", "FLAG", "TEXT", "NAME", "NUMBERS", "plain", "problems", "require",
           "shown", "name_shown"]


def is_finite(value) -> bool:
    """A real number (numpy scalars too, not ``bool``) that is finite as a float."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def _is_inf(value) -> bool:
    """``+inf``, or an integer too large for a float (TOML allows any)."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        return float(value) == math.inf
    except OverflowError:
        return value > 0


def is_integer(value) -> bool:
    """An integer (numpy integers too), not ``bool``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def plain(value):
    """``value`` with numpy scalars as the Python ``int``, ``float``, ``bool`` or ``str`` they hold.

    Lists, tuples and 1-D numpy arrays become lists of plain values, dicts keep their keys.
    What is checked by a :class:`Rule` is converted first, so that a numpy value is checked,
    held and written (JSON, TOML) as Python's own.
    """
    np = sys.modules.get("numpy")  # not imported: no value can be numpy's
    if np is not None and isinstance(value, np.generic):
        return value.item() if isinstance(value, (np.number, np.bool_, np.str_)) else value
    if np is not None and isinstance(value, np.ndarray) and value.ndim == 1:
        return [plain(v) for v in value]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value] if type(value) in (list, tuple) else value
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


SHOWN = 200  # characters of a value a message quotes


def shown(value, limit: int = SHOWN) -> str:
    """``repr(value)``, cut to ``limit`` characters and told how long it was (a TOML key or string may be
    megabytes long; the message must stay one readable line)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters)"


def name_shown(name: str, limit: int = SHOWN) -> str:
    """A key as a message names it: as it is, unless it is longer than ``limit``."""
    return name if len(name) <= limit else shown(name, limit)


@dataclass(frozen=True)
class Rule:
    """What a value must be (``want``, the text after "must be") and the test of it (``ok``)."""

    want: str
    ok: Callable[[object], bool]

    def problem(self, name: str, value) -> str | None:
        """``"<name> must be <want>, got <value>"``, or None if ``value`` passes."""
        return None if self.ok(value) else f"{name} must be {self.want}, got {shown(value)}"


def _unit(unit: str) -> str:
    return f" [{unit}]" if unit else ""


def above(bound: float, unit: str = "", inf_ok: bool = False) -> Rule:
    """A finite number ``> bound`` (``inf_ok``: or ``+inf``); ``unit`` is named in the message."""
    if inf_ok:
        return Rule(f"> {bound:g}{_unit(unit)} or inf",
                    lambda v: (is_finite(v) and v > bound) or _is_inf(v))
    return Rule(f"finite and > {bound:g}{_unit(unit)}", lambda v: is_finite(v) and v > bound)


def at_least(bound: float, unit: str = "") -> Rule:
    """A finite number ``>= bound``; ``unit`` is named in the message."""
    return Rule(f"finite and >= {bound:g}{_unit(unit)}", lambda v: is_finite(v) and v >= bound)


def integer(low: int, high: int | None = None, unit: str = "") -> Rule:
    """An integer ``>= low`` (and ``<= high`` if given); ``unit`` is named in the message."""
    if high is None:
        return Rule(f"an integer >= {low}{_unit(unit)}", lambda v: is_integer(v) and v >= low)
    return Rule(f"an integer >= {low} and <= {high}{_unit(unit)}", lambda v: is_integer(v) and low <= v <= high)


def one_of(options: tuple, want: str | None = None) -> Rule:
    """One of ``options``, of the same type (``want`` replaces the listed options in the message)."""
    return Rule(want or "one of " + ", ".join(map(repr, options)),
                lambda v: any(type(v) is type(o) and v == o for o in options))


NUMBER = Rule("a finite number", is_finite)
NUMBER_OR_INF = Rule("a number or inf", lambda v: is_finite(v) or _is_inf(v))
POSITIVE = above(0.0)
NON_NEGATIVE = at_least(0.0)
COUNT = integer(0)
FLAG = Rule("true or false", lambda v: v is True or v is False)
TEXT = Rule("a string", lambda v: isinstance(v, str))
NAME = Rule("a non-empty string", lambda v: isinstance(v, str) and v != "")
NUMBERS = Rule("a list of finite numbers", lambda v: isinstance(v, (list, tuple)) and all(map(is_finite, v)))


def problems(checks: Iterable[tuple[str, object, Rule]], prefix: str = "") -> list[str]:
    """One message per failed ``(name, value, rule)``, names prefixed by ``prefix``."""
    return [msg for name, value, rule in checks if (msg := rule.problem(prefix + name, value)) is not None]


def require(checks: Iterable[tuple[str, object, Rule]], prefix: str = "") -> None:
    """Raise one ``ValueError`` naming every failed check (nothing if all pass)."""
    found = problems(checks, prefix)
    if found:
        raise ValueError("; ".join(found))
