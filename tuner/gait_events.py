"""Per-leg gait events and spatio-temporal measures from each foot's vertical ground reaction force.

A foot is *loaded* while its vertical force exceeds a threshold (:data:`DEFAULT_THRESHOLD_N`); a heel
strike is the first sample of a loaded spell, a toe-off the first sample of an unloaded one. Spells
shorter than ``min_spell_s`` (a bounce at impact, a brush of the floor in swing) are merged into their
neighbours first. From the events of both legs, :func:`bilateral_strides` makes one
:class:`BilateralStride` per complete prosthesis stride, with the intact stride that ends inside it
(half a cycle earlier, as the tuner pairs the knees). Definitions and references: ``docs/symmetry.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from kneecosim.checks import check_number

DEFAULT_THRESHOLD_N = 20.0
"""Vertical force [N] above which a foot counts as on the ground (a force plate's usual 10–20 N; about
3 % of the nominal walker's weight)."""
DEFAULT_MIN_SPELL_S = 0.05
"""Loaded or unloaded spells shorter than this [s] are chatter, not gait events."""
MEASURES = ("stance_time", "swing_time", "step_time", "step_length")
"""The per-leg measures, in the order used in every table."""
UNITS = {"stance_time": "s", "swing_time": "s", "step_time": "s", "step_length": "m"}
STRIDE_TOLERANCE_S = 0.1
"""How far [s] a stride's heel strike may lie from the time it is looked up at (:func:`stride_near`)."""


@dataclass(frozen=True)
class LegEvents:
    """One leg's heel strikes and toe-offs [s], each ascending."""

    heel_strike_s: np.ndarray
    toe_off_s: np.ndarray


@dataclass(frozen=True)
class LegStride:
    """One leg's measures over a stride: stance and swing time [s] (heel strike → toe-off → next heel
    strike), step time [s] (the other leg's heel strike → this leg's) and step length [m] (this foot
    ahead of the other at this leg's heel strike)."""

    stance_time: float
    swing_time: float
    step_time: float
    step_length: float

    def value(self, measure: str) -> float:
        if measure not in MEASURES:
            raise ValueError(f"gait measure {measure!r} is not one of {', '.join(MEASURES)}")
        return float(getattr(self, measure))


@dataclass(frozen=True)
class BilateralStride:
    """A prosthesis stride (heel strike ``start_s`` to the next, ``duration_s`` [s]) with the measures of
    both legs: the prosthesis's over this stride, the intact leg's over its stride that ends inside it."""

    start_s: float
    duration_s: float
    prosthesis: LegStride
    intact: LegStride


def contact_events(time: ArrayLike, force: ArrayLike, threshold_n: float = DEFAULT_THRESHOLD_N,
                   min_spell_s: float = DEFAULT_MIN_SPELL_S) -> tuple[np.ndarray, np.ndarray]:
    """The project's one heel-strike rule: the sample indices where a load signal ``force`` [N] at ``time``
    [s] rises above ``threshold_n`` [N] (heel strikes) and falls back to it or below (toe-offs), ascending.

    A sample is *loaded* while ``force > threshold_n``; an event is the first sample of a loaded (heel strike)
    or an unloaded (toe-off) spell. The record's first spell has no event (its onset is not in the record).
    Interior spells shorter than ``min_spell_s`` [s] are merged into their neighbours: first the unloaded
    ones (an impact bounce keeps its first contact as the heel strike), then the loaded ones (a brush of
    the floor in swing is no step). Who applies it with which threshold: ``docs/gait-events.md``."""
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.ndim != 1 or f.shape != t.shape:
        raise ValueError(f"leg_events: time {t.shape} and grf_y {f.shape} must be 1-D arrays of one length")
    if t.size >= 2 and not (t[1:] > t[:-1]).all():  # (np.diff(t) > 0, without the differences)
        raise ValueError("leg_events: time must be strictly increasing")
    if not np.isfinite(f).all():
        raise ValueError("leg_events: grf_y must be finite")
    check_number("gait event threshold_n", threshold_n, 0.0, what="a finite force", unit="N")
    check_number("gait event min_spell_s", min_spell_s, 0.0, what="a finite time", unit="s")
    if t.size < 2:
        return np.array([], dtype=int), np.array([], dtype=int)
    loaded = f > threshold_n
    first = np.flatnonzero(loaded[1:] != loaded[:-1]) + 1  # first sample of each spell but the first
    bounds = [0, *first.tolist(), t.size]
    values = [bool(loaded[b]) for b in bounds[:-1]]
    starts = t[bounds[:-1]].tolist()  # each spell's start [s], as Python floats (the same doubles)
    # First close the short gaps in contact (an impact bounce: the foot has not swung), then drop the short
    # contacts that remain (a brush of the floor in swing). Only interior spells: the record's ends cut the
    # first and last.
    for short_value in (False, True):
        k = 1
        while k < len(values) - 1:
            if values[k] == short_value and starts[k + 1] - starts[k] < min_spell_s:
                del bounds[k:k + 2]  # spell k and its successor merge into spell k − 1
                del values[k:k + 2]
                del starts[k:k + 2]
            else:
                k += 1
    strikes = [bounds[k] for k in range(1, len(values)) if values[k]]
    offs = [bounds[k] for k in range(1, len(values)) if not values[k]]
    return np.array(strikes, dtype=int), np.array(offs, dtype=int)


def leg_events(time: ArrayLike, grf_y: ArrayLike, threshold_n: float = DEFAULT_THRESHOLD_N,
               min_spell_s: float = DEFAULT_MIN_SPELL_S) -> LegEvents:
    """Heel strikes and toe-offs [s] of one leg from its vertical foot force ``grf_y`` [N] at ``time`` [s]:
    the times of the samples :func:`contact_events` finds."""
    strikes, offs = contact_events(time, grf_y, threshold_n, min_spell_s)
    t = np.asarray(time, dtype=float)
    return LegEvents(t[strikes], t[offs])


def phase_entries(phase: ArrayLike, k: int) -> np.ndarray:
    """Sample indices where a recorded FSM phase signal enters phase ``k`` (0 STF … 3 SWE) from another phase."""
    p = np.asarray(phase)
    return np.flatnonzero((p[1:] == k) & (p[:-1] != k)) + 1


def stance_entries(phase: ArrayLike) -> np.ndarray:
    """Sample indices where a recorded FSM phase signal enters STF (phase 0) from another phase: the heel
    strikes the FSM called (online, with :func:`kneecosim.tuner.fsm.leaves`), read back from its record."""
    return phase_entries(phase, 0)


PAIR_TOLERANCE = 0.25
"""How far from half a cycle before a prosthesis cycle its intact partner may start, as a fraction of the
prosthesis cycle (:func:`half_cycle_partner`)."""


def half_cycle_partner(intact_starts: np.ndarray, start_s: float, duration_s: float,
                       tolerance: float = PAIR_TOLERANCE) -> int | None:
    """The project's one cycle-pairing rule: the index in ``intact_starts`` [s] of the intact cycle that
    started about half a cycle before the prosthesis cycle starting at ``start_s`` [s] and lasting
    ``duration_s`` [s] — the start nearest ``start_s − duration_s / 2``, if within ``tolerance`` ×
    ``duration_s`` of it; else None (also for no starts)."""
    if len(intact_starts) == 0:
        return None
    wanted = start_s - 0.5 * duration_s
    k = int(np.argmin(np.abs(intact_starts - wanted)))
    return k if abs(intact_starts[k] - wanted) <= tolerance * duration_s else None


def bilateral_strides(time: ArrayLike, grf_prosthesis: ArrayLike, grf_intact: ArrayLike,
                      foot_prosthesis_x: ArrayLike, foot_intact_x: ArrayLike, *,
                      threshold_n: float = DEFAULT_THRESHOLD_N,
                      min_spell_s: float = DEFAULT_MIN_SPELL_S, near_s: float | None = None,
                      tolerance_s: float = STRIDE_TOLERANCE_S) -> list[BilateralStride]:
    """Every complete prosthesis stride of a record with both legs' measures (see :class:`BilateralStride`).

    Forces [N], foot positions [m] (horizontal, forward positive), ``time`` [s]. A stride needs: its two
    prosthesis heel strikes and the toe-off between them, one intact heel strike between them, and the
    intact leg's previous heel strike and toe-off before it; strides without them are left out. With
    ``near_s`` [s], only the strides that :func:`stride_near` may take for it (heel strike within
    ``tolerance_s`` [s]): the same stride comes out of it, without the work of the others."""
    t = np.asarray(time, dtype=float)
    xp = np.asarray(foot_prosthesis_x, dtype=float)
    xi = np.asarray(foot_intact_x, dtype=float)
    if xp.shape != t.shape or xi.shape != t.shape:
        raise ValueError(f"bilateral_strides: foot positions {xp.shape}, {xi.shape} must match time {t.shape}")
    p = leg_events(t, grf_prosthesis, threshold_n, min_spell_s)
    i = leg_events(t, grf_intact, threshold_n, min_spell_s)
    out: list[BilateralStride] = []
    for s0, s1 in zip(p.heel_strike_s[:-1], p.heel_strike_s[1:], strict=True):
        if near_s is not None and not _near(s0, near_s, tolerance_s):
            continue
        off_p = _between(p.toe_off_s, s0, s1)
        k = half_cycle_partner(i.heel_strike_s[:-1], s0, s1 - s0)
        if off_p is None or k is None:
            continue
        h0, hs_i = i.heel_strike_s[k], i.heel_strike_s[k + 1]
        if not h0 < s0 < hs_i < s1:  # a bilateral stride: the intact stride ends inside the prosthesis's
            continue
        off_i = _between(i.toe_off_s, h0, hs_i)
        if off_i is None:
            continue
        prosthesis = LegStride(stance_time=off_p - s0, swing_time=s1 - off_p, step_time=s0 - h0,
                               step_length=_at(t, xp, s0) - _at(t, xi, s0))
        intact = LegStride(stance_time=off_i - h0, swing_time=hs_i - off_i, step_time=hs_i - s0,
                           step_length=_at(t, xi, hs_i) - _at(t, xp, hs_i))
        out.append(BilateralStride(float(s0), float(s1 - s0), prosthesis, intact))
    return out


def stride_near(strides: list[BilateralStride], start_s: float,
                tolerance_s: float = STRIDE_TOLERANCE_S) -> BilateralStride | None:
    """The stride whose heel strike is nearest ``start_s`` [s], if within ``tolerance_s`` [s] (the FSM's
    heel strike, at its own loading threshold, is a few milliseconds from the force threshold's)."""
    if not strides:
        return None
    best = min(strides, key=lambda s: abs(s.start_s - start_s))
    return best if _near(best.start_s, start_s, tolerance_s) else None


def _near(t: float, start_s: float, tolerance_s: float) -> bool:
    # one test for stride_near and bilateral_strides(near_s=...), so that both keep the same strides
    return abs(t - start_s) <= tolerance_s


def _between(events: np.ndarray, t0: float, t1: float) -> float | None:
    inside = events[(events > t0) & (events < t1)]
    return float(inside[0]) if inside.size else None


def _at(t: np.ndarray, x: np.ndarray, when: float) -> float:
    # events are dated at samples, so this is a lookup, not an interpolation
    return float(x[int(np.searchsorted(t, when))])
