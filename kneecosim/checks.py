"""The one check of a configuration value: a number (or a few) in a range, an integer in a range, one of some choices.

Every setting is checked once, where it comes in (a dataclass's ``__post_init__``, a constructor, a command's
option), and a bad one is a :class:`ValueError` that names the setting, its value and what is allowed, always in
the same words: ``goniometer sample_rate_hz = 0 must be a number in (0, 10000] Hz``. ``name`` is the setting as
its user writes it, with its owner (``tuning config gamma``, ``HILEmulator drop_rate``), or a command-line option
(``--trials``, shown as typed: ``--trials 0 must be an integer in [1, 10000]``).

The foundation layer: nothing of the project is imported here, so that every layer checks with it.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")


def _interval(low: float, high: float, low_open: bool, high_open: bool) -> str:
    """The allowed range in words: ``in [0, 1)``, ``>= 0``, ``< 5``, or ``""`` for the whole real line."""
    if low > -math.inf and high < math.inf:
        return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if low > -math.inf:
        return f"{'>' if low_open else '>='} {low:g}"
    if high < math.inf:
        return f"{'<' if high_open else '<='} {high:g}"
    return ""


def setting(name: str, value: Any) -> str:
    """A setting with its value as the messages name them: ``name = value``, or ``--option value``."""
    return f"{name} {value!r}" if name.startswith("-") else f"{name} = {value!r}"


def _message(name: str, value: Any, allowed: str, hint: str) -> str:
    return f"{setting(name, value)} must be {allowed}" + (f" ({hint})" if hint else "")


def _is_finite(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value)


def _within(value: Any, low: float, high: float, low_open: bool, high_open: bool) -> bool:
    return _is_finite(value) and (value > low if low_open else value >= low) and \
        (value < high if high_open else value <= high)


def _allowed(low: float, high: float, low_open: bool, high_open: bool, unit: str, what: str | None,
             finite: bool) -> str:
    """What a number must be, in words (see :func:`check_number`); ``finite``: whether the value is a finite number
    (only then is ``what`` said: a value that is not a number is told that it must be a finite one)."""
    positive = low == 0 and low_open and high == math.inf
    interval = "" if positive else _interval(low, high, low_open, high_open)
    if not finite:
        noun = "a finite positive number" if positive else "a finite number"
    elif what is not None:
        noun = what
    else:
        noun = "a positive number" if positive else "a number" if interval.startswith("in ") else "a finite number"
    return " ".join(p for p in (noun, interval, unit) if p)


def check_number(name: str, value: Any, low: float = -math.inf, high: float = math.inf, *, low_open: bool = False,
                 high_open: bool = False, unit: str = "", what: str | None = None, hint: str = "") -> float:
    """``value`` as a ``float`` if it is a finite real number (not a bool) within ``low`` .. ``high`` (each end
    closed unless ``low_open``/``high_open``); else a :class:`ValueError` naming ``name``, the value and the range.

    ``unit`` (e.g. ``"s"``, ``"N"``) follows the range; ``what`` names the kind of number a finite value out of the
    range is told to be (default ``a positive number`` above an open 0, ``a number`` between two bounds, else ``a
    finite number``; ``""``: none, ``must be in (0, 1]``), a value that is not a finite number is told ``a finite
    number``; ``hint`` is added in parentheses (what a special value means, e.g. ``0: overground``)."""
    if not _within(value, low, high, low_open, high_open):
        raise ValueError(_message(name, value, _allowed(low, high, low_open, high_open, unit, what, _is_finite(value)),
                                  hint))
    return float(value)


def check_numbers(name: str, values: Any, count: int, low: float = -math.inf, high: float = math.inf, *,
                  low_open: bool = False, high_open: bool = False, unit: str = "") -> tuple[float, ...]:
    """``values`` as a tuple of ``count`` floats if it is a sequence (not a string) of that many numbers each as
    :func:`check_number` takes them; else a :class:`ValueError` naming ``name``, the whole value, what each must
    be and the first item that is not."""
    each = _allowed(low, high, low_open, high_open, unit, None, False).removeprefix("a ")
    allowed = f"{count} {each.replace('number', 'numbers', 1)}"
    if isinstance(values, str) or not hasattr(values, "__len__") or len(values) != count:
        raise ValueError(_message(name, values, allowed, ""))
    for i, x in enumerate(values):
        if not _within(x, low, high, low_open, high_open):
            raise ValueError(_message(name, values, allowed, f"item {i} = {x!r} is not"))
    return tuple(float(x) for x in values)


def check_int(name: str, value: Any, low: int, high: int | float = math.inf, *, hint: str = "") -> int:
    """``value`` as an ``int`` if it is an integer (not a bool) in ``[low, high]``; else a :class:`ValueError`
    naming ``name`` (an option such as ``--trials``, or a file's key), the value and the range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        allowed = ("a positive integer" if low == 1 else f"an integer >= {low}") if high == math.inf else \
            f"an integer in [{low}, {high}]"
        raise ValueError(_message(name, value, allowed, hint))
    return int(value)


def check_choice(name: str, value: T, choices: Iterable[T], *, hint: str = "") -> T:
    """``value`` if it is one of ``choices``; else a :class:`ValueError` naming ``name``, the value and the
    choices (a bool is not taken for the integer choices 0 and 1)."""
    choices = tuple(choices)
    if isinstance(value, bool) and not any(isinstance(c, bool) for c in choices) or value not in choices:
        raise ValueError(_message(name, value, f"one of {', '.join(map(str, choices))}", hint))
    return value
