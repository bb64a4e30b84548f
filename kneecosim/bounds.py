"""The bounds of every count and seed the project takes, and the check of a seed with the trials' seeds after it
(an integer setting is checked against its bounds by :func:`kneecosim.checks.check_int`).

A count without an upper bound is a memory error later (``--trials 999999999999`` builds the whole trial list),
a seed beyond numpy's range an overflow in the summary after the work is done: both are refused where they
come in, by name. The foundation layer: of the project it imports only the foundation's checks.
"""

from __future__ import annotations

from typing import Any

from kneecosim.checks import check_int, setting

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


def check_seed(name: str, seed: Any, count: int = 1, count_name: str = "trials") -> int:
    """``seed`` if it and the ``count`` seeds from it (trial ``i`` has ``seed + i``) lie in [0, :data:`MAX_SEED`];
    else a :class:`ValueError` naming ``name`` (``count_name``: what ``count`` counts, for the message; both named
    as :func:`kneecosim.checks.setting` names a setting)."""
    seed = check_int(name, seed, 0, MAX_SEED)
    if seed + count - 1 > MAX_SEED:
        raise ValueError(f"{setting(name, seed)} with {setting(count_name, count)}: the last trial's seed "
                         f"{seed + count - 1} is above numpy's seed range [0, {MAX_SEED}]: the first seed must be at "
                         f"most {MAX_SEED - count + 1}")
    return seed
