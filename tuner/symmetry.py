"""Symmetry indices of the prosthesis side ``p`` against the intact side ``i``, and their table columns.

- Robinson's symmetry index ``SI = (p − i) / (0.5 (p + i)) · 100`` [%]: 0 is symmetric;
- the symmetry ratio ``p / i``: 1 is symmetric;
- the normalised difference ``(i − p) / (i + p)``: 0 is symmetric (the form of the group's public
  simulation code; it equals ``−SI / 200``).

References and how the report compares them: ``docs/symmetry.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from kneecosim.tuner.gait_events import MEASURES, UNITS, BilateralStride

INDICES = ("si", "ratio", "nd")
"""Index names, in table order: Robinson's SI [%], the ratio, the normalised difference."""
INDEX_LABELS = {"si": "Robinson SI [%]", "ratio": "ratio p/i", "nd": "(i − p)/(i + p)"}
PERFECT = {"si": 0.0, "ratio": 1.0, "nd": 0.0}
"""Each index's value for a perfectly symmetric gait."""


def robinson_si(p: float, i: float) -> float:
    """Robinson's symmetry index [%]; NaN when ``p + i`` is 0 or a value is missing."""
    s = p + i
    return 100.0 * (p - i) / (0.5 * s) if s != 0 and math.isfinite(s) else math.nan


def symmetry_ratio(p: float, i: float) -> float:
    """The symmetry ratio ``p / i``; NaN when ``i`` is 0 or a value is missing."""
    return p / i if i != 0 and math.isfinite(p) and math.isfinite(i) else math.nan


def normalized_difference(p: float, i: float) -> float:
    """``(i − p) / (i + p)``; NaN when ``p + i`` is 0 or a value is missing."""
    s = p + i
    return (i - p) / s if s != 0 and math.isfinite(s) else math.nan


INDEX_FUNCTIONS = {"si": robinson_si, "ratio": symmetry_ratio, "nd": normalized_difference}


def measure_column(measure: str, side: str) -> str:
    """Column of one measure and side (``prosthesis`` or ``intact``), e.g. ``stance_time_prosthesis_s``."""
    return f"{measure}_{side}_{UNITS[measure]}"


def index_column(index: str, measure: str) -> str:
    """Column of one index of one measure, e.g. ``sym_si_stance_time`` (SI in %, the others unitless)."""
    return f"sym_{index}_{measure}"


MEASURE_COLUMNS = tuple(measure_column(m, s) for m in MEASURES for s in ("prosthesis", "intact"))
INDEX_COLUMNS = tuple(index_column(x, m) for x in INDICES for m in MEASURES)
SYMMETRY_COLUMNS = MEASURE_COLUMNS + INDEX_COLUMNS
"""The columns :func:`symmetry_row` fills, in order."""


def symmetry_row(stride: BilateralStride | None) -> dict[str, float]:
    """Both legs' measures and every index of a stride, keyed by :data:`SYMMETRY_COLUMNS`; all NaN for
    ``None`` (no complete stride)."""
    if stride is None:
        return dict.fromkeys(SYMMETRY_COLUMNS, math.nan)
    p = {m: stride.prosthesis.value(m) for m in MEASURES}
    i = {m: stride.intact.value(m) for m in MEASURES}
    return symmetry_from_measures(p, i)


def symmetry_from_measures(p: dict[str, float], i: dict[str, float]) -> dict[str, float]:
    """:func:`symmetry_row` from per-measure values of each side (e.g. means over several strides)."""
    row = {}
    for m in MEASURES:
        row[measure_column(m, "prosthesis")] = float(p[m])
        row[measure_column(m, "intact")] = float(i[m])
    for x in INDICES:
        for m in MEASURES:
            row[index_column(x, m)] = INDEX_FUNCTIONS[x](float(p[m]), float(i[m]))
    return row


def mean_symmetry(rows: list[dict[str, float]]) -> dict[str, float]:
    """The symmetry of several strides as one: each side's measures averaged (NaN-aware), then the indices
    of the means (Robinson's convention: the index of the mean values)."""
    if not rows:
        return symmetry_row(None)
    mean = {c: finite_mean([r[c] for r in rows]) for c in MEASURE_COLUMNS}
    p = {m: mean[measure_column(m, "prosthesis")] for m in MEASURES}
    i = {m: mean[measure_column(m, "intact")] for m in MEASURES}
    return symmetry_from_measures(p, i)


def deviation(index: str, value: np.ndarray | float) -> np.ndarray:
    """How far an index is from perfect symmetry: ``|value − perfect|`` (what the report's ANOVA compares)."""
    return np.abs(np.asarray(value, dtype=float) - PERFECT[index])


def finite_mean(values: ArrayLike) -> float:
    """The mean of the finite values; NaN when there are none."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan
