"""The first against the last updates of a trial: which rows, and the statistics the reports compare them with.

Every report compares a trial's first :data:`WINDOW` updates with its last :data:`WINDOW` (ordered by ``k``;
the two overlap when a trial has fewer than 20): the RMSE of the errors, their one-way ANOVA, and the
same for the gait-symmetry indices.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from kneecosim.models.phases import PHASES
from kneecosim.tuner.symmetry import finite_mean

WINDOW = 10
"""Updates at the start and at the end of each trial that the RMSEs and the ANOVA compare."""


def first_last(updates: pd.DataFrame, column: str, window: int = WINDOW) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per phase, ``column`` at the first and at the last ``window`` updates of one trial (by ``k``)."""
    out = {}
    for ph in PHASES:
        e = updates.loc[updates["phase"] == ph].sort_values("k", kind="stable")[column].to_numpy(dtype=float)
        out[ph] = (e[:window], e[-window:] if e.size else e)
    return out


def per_update(updates: pd.DataFrame, column: str, window: int = WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """A per-update ``column`` (the same in the four phase rows of an update, e.g. a symmetry index) at the
    first and at the last ``window`` updates of one trial (by ``k``)."""
    if not len(updates) or column not in updates.columns:
        return np.array([]), np.array([])
    v = updates.sort_values("k", kind="stable").drop_duplicates("k")[column].to_numpy(dtype=float)
    return v[:window], v[-window:]


def per_update_means(updates: pd.DataFrame, column: str, window: int = WINDOW) -> tuple[float, float]:
    """The means of a per-update ``column``'s finite values at the first and at the last ``window``
    updates of one trial (:func:`per_update`; NaN where there are none)."""
    first, last = per_update(updates, column, window)
    return finite_mean(first), finite_mean(last)


def rms(x: np.ndarray) -> float:
    """Root mean square (NaN for no samples)."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def anova_p(a: np.ndarray, b: np.ndarray) -> float:
    """p-value of ``scipy.stats.f_oneway(a, b)``; NaN when a group has fewer than 2 samples or the
    test is undefined (no variance at all)."""
    # Imported here: scipy.stats costs about a second to import, and every batch worker and command loads this
    # module through kneecosim.trial while only the reports test anything.
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a constant input: scipy warns and returns NaN, which we show
        return float(stats.f_oneway(a, b).pvalue)


