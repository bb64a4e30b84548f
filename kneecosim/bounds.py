"""The bounds of every count and seed the project takes, and the one check of an integer setting against them.

A count without an upper bound is a memory error later (``--trials 999999999999`` builds the whole trial list),
a seed beyond numpy's range an overflow in the summary after the work is done: both are refused where they
come in, by name. The foundation layer: nothing of the project is imported here.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

MAX_SEED = 2**32 - 1
"""numpy's seed range is [0, 2³² − 1] (``numpy.random.seed``; ``default_rng`` takes more, the legacy
generators and other tools do not): trial ``i``'s seed ``seed + i`` must stay in it."""
MAX_TRIALS = 10_000
"""Trials of one batch (trial files are named with four digits, ``trial_0000.parquet``)."""
MAX_WORKERS = 256
"""Local worker processes (each one a Python process with the FMUs loaded)."""
MAX_CYCLES = 1_000
"""Gait cycles of one walk (its record is preallocated, about 0.4 MB per cycle)."""
MAX_ROUNDS = 100
"""Policy-iteration rounds of a training session."""
MAX_UPDATES = 10_000
"""Tuning updates of one trial."""


def check_int(name: str, value: Any, low: int, high: int | float = math.inf) -> int:
    """``value`` as an ``int`` if it is an integer (not a bool) in ``[low, high]``; else a :class:`ValueError`
    naming ``name`` (an option such as ``--trials``, or a file's key), the value and the range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        allowed = f"an integer >= {low}" if high == math.inf else f"an integer in [{low}, {high}]"
        raise ValueError(f"{name} {value!r} must be {allowed}")
    return int(value)


def check_seed(name: str, seed: Any, count: int = 1, count_name: str = "trials =") -> int:
    """``seed`` if it and the ``count`` seeds from it (trial ``i`` has ``seed + i``) lie in [0, :data:`MAX_SEED`];
    else a :class:`ValueError` naming ``name`` (``count_name``: what ``count`` counts, for the message)."""
    seed = check_int(name, seed, 0, MAX_SEED)
    if seed + count - 1 > MAX_SEED:
        raise ValueError(f"{name} {seed} with {count_name} {count}: the last trial's seed {seed + count - 1} is above "
                         f"numpy's seed range [0, {MAX_SEED}]: the first seed must be at most {MAX_SEED - count + 1}")
    return seed
