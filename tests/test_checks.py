"""The one check of a configuration value (kneecosim/checks.py): what it takes, and errors that name the setting,
its value and what is allowed, in the same words wherever a setting is checked."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from kneecosim.checks import check_choice, check_int, check_number, check_numbers, setting


def test_a_number_within_its_range_is_taken_as_a_float():
    assert check_number("x", 1, 0.0, 1.0) == 1.0 and type(check_number("x", 1, 0.0, 1.0)) is float
    assert check_number("x", np.float32(0.5), 0.0, 1.0, high_open=True) == 0.5
    assert check_number("x", -1e300) == -1e300  # no range: any finite number


@pytest.mark.parametrize("value, low, high, options, allowed", [
    (1.0, 0.0, 1.0, {"high_open": True}, "a number in [0, 1)"),
    (0.0, 0.0, 1.0, {"low_open": True}, "a number in (0, 1]"),
    (math.nan, 0.0, 1.0, {}, "a finite number in [0, 1]"),  # not a number at all: said so
    (-1.0, 0.0, math.inf, {"unit": "N"}, "a finite number >= 0 N"),
    (0.0, 0.0, math.inf, {"low_open": True}, "a positive number"),
    (3.0, -math.inf, 2.5, {"high_open": True}, "a finite number < 2.5"),
    (math.inf, -math.inf, math.inf, {}, "a finite number"),
    (True, -math.inf, math.inf, {}, "a finite number"),  # a bool is not a number here
    ("1", 0.0, 2.0, {}, "a finite number in [0, 2]"),
    (2.0, 0.0, 1.0, {"what": "a probability", "hint": "0: never"}, "a probability in [0, 1] (0: never)"),
    (math.nan, 0.0, 1.0, {"what": "a probability"}, "a finite number in [0, 1]"),  # what it is not, first
    (2.0, 0.0, 1.0, {"what": ""}, "in [0, 1]"),
    (math.nan, 0.0, math.inf, {"low_open": True}, "a finite positive number"),
])
def test_a_bad_number_is_an_error_naming_the_setting_its_value_and_the_range(value, low, high, options, allowed):
    with pytest.raises(ValueError) as e:
        check_number("owner x", value, low, high, **options)
    assert str(e.value) == f"owner x = {value!r} must be {allowed}"


def test_a_few_numbers_are_named_whole_with_the_item_that_is_not_one():
    assert check_numbers("Rx", [1, 2.5], 2, 0.0) == (1.0, 2.5)
    with pytest.raises(ValueError, match=r"^Rx = \(1.0, nan\) must be 2 finite numbers >= 0 \(item 1 = nan is not\)$"):
        check_numbers("Rx", (1.0, math.nan), 2, 0.0)
    for bad in ("ab", (1.0,), 3.0):
        with pytest.raises(ValueError, match=rf"^Rx = {re.escape(repr(bad))} must be 2 finite numbers >= 0$"):
            check_numbers("Rx", bad, 2, 0.0)


def test_integers_and_options():
    assert check_int("n", np.int64(3), 1, 10) == 3 and type(check_int("n", np.int64(3), 1)) is int
    with pytest.raises(ValueError, match=r"^n = 0 must be a positive integer$"):
        check_int("n", 0, 1)
    for bad in (0, 11, 2.0, True):
        with pytest.raises(ValueError, match=rf"^n = {bad!r} must be an integer in \[1, 10\]$"):
            check_int("n", bad, 1, 10)
    # an option is named as typed, without "="
    with pytest.raises(ValueError, match=r"^--port 70000 must be an integer in \[0, 65535\] \(0: any free port\)$"):
        check_int("--port", 70000, 0, 65535, hint="0: any free port")
    assert setting("--trials", 0) == "--trials 0" and setting("batch config trials", 0) == "batch config trials = 0"


def test_choices():
    assert check_choice("mode", "human", ("simulation", "human")) == "human"
    with pytest.raises(ValueError, match=r"^mode = 'x' must be one of simulation, human$"):
        check_choice("mode", "x", ("simulation", "human"))
    assert check_choice("visits", 1, (1, 2, 3, 4)) == 1
    with pytest.raises(ValueError, match=r"^visits = True must be one of 1, 2, 3, 4$"):  # True == 1, but not a count
        check_choice("visits", True, (1, 2, 3, 4))
