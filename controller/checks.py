"""One way to check a setting: a :class:`Rule` says what a value must be; :func:`problems` collects every miss.

Every setting of :mod:`controller` (the configuration, the stages' gains, the sampling
period) is checked through these rules, so that each message reads the same way::

    controller.W must be finite and > 0, got -5.0
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Callable, Iterable

__all__ = ["Rule", "above", "at_least", "one_of", "POSITIVE", "NON_NEGATIVE", "COUNT", "FLAG", "problems",
           "require"]


def _finite(value) -> bool:
    """A real number (numpy scalars too, not ``bool``) that is finite as a float."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


@dataclass(frozen=True)
class Rule:
    """What a value must be (``want``, the text after "must be") and the test of it (``ok``)."""

    want: str
    ok: Callable[[object], bool]

    def problem(self, name: str, value) -> str | None:
        """``"<name> must be <want>, got <value>"``, or None if ``value`` passes."""
        return None if self.ok(value) else f"{name} must be {self.want}, got {value!r}"


def above(bound: float) -> Rule:
    """A finite number ``> bound``."""
    return Rule(f"finite and > {bound:g}", lambda v: _finite(v) and v > bound)


def at_least(bound: float) -> Rule:
    """A finite number ``>= bound``."""
    return Rule(f"finite and >= {bound:g}", lambda v: _finite(v) and v >= bound)


def one_of(options: tuple, want: str | None = None) -> Rule:
    """One of ``options`` (compared with ``==``; ``want`` replaces the listed options in the message)."""
    return Rule(want or f"one of {options}", lambda v: any(type(v) is type(o) and v == o for o in options))


POSITIVE = above(0.0)
NON_NEGATIVE = at_least(0.0)
COUNT = Rule("an integer >= 0", lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 0)
FLAG = Rule("true or false", lambda v: v is True or v is False)


def problems(checks: Iterable[tuple[str, object, Rule]], prefix: str = "") -> list[str]:
    """One message per failed ``(name, value, rule)``, names prefixed by ``prefix``."""
    return [msg for name, value, rule in checks if (msg := rule.problem(prefix + name, value)) is not None]


def require(checks: Iterable[tuple[str, object, Rule]], prefix: str = "") -> None:
    """Raise one ``ValueError`` naming every failed check (nothing if all pass)."""
    found = problems(checks, prefix)
    if found:
        raise ValueError("; ".join(found))
