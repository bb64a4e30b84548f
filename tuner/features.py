"""Gait features of the two knees per gait cycle: per phase the feature angle [deg] and the duration [s]; the
pairing of each prosthesis cycle with its intact target, the paper's target filter, and the errors.

How the phases of the prosthesis knee (its FSM's) and of the intact knee (its profile's extrema) are found,
and the target and error definitions: ``docs/features.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from kneecosim.checks import check_number
from kneecosim.tuner.gait_events import (
    DEFAULT_MIN_SPELL_S,
    PAIR_TOLERANCE,
    contact_events,
    half_cycle_partner,
    stance_entries,
)

_IS_PEAK = (True, False, True, False)  # max for the flexion phases, min for the extension ones
_PHASE_EDGES = np.arange(5)  # where phases 0..3 start in a sorted cycle, and its end
_MIN_CYCLE_SAMPLES = 8
_MAX, _MIN, _SUM = np.maximum.reduce, np.minimum.reduce, np.add.reduce


@dataclass(frozen=True)
class CycleFeatures:
    """Features of one gait cycle.

    ``start_s`` heel-strike time [s], ``duration_s`` cycle duration [s]; per phase (STF, STE, SWF, SWE)
    ``peak_deg`` the feature angle [deg] (max for STF/SWF, min for STE/SWE) and ``phase_duration_s`` [s].
    """

    start_s: float
    duration_s: float
    peak_deg: tuple[float, float, float, float]
    phase_duration_s: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("peak_deg", "phase_duration_s"):
            val = getattr(self, name)
            if len(val) != 4 or not all(math.isfinite(v) for v in val):
                raise ValueError(f"CycleFeatures.{name} = {val} must be 4 finite values (STF, STE, SWF, SWE)")
        if not (math.isfinite(self.start_s) and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(
                f"CycleFeatures start_s = {self.start_s}, duration_s = {self.duration_s}: "
                "need finite values and duration_s > 0"
            )

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


# ---------------------------------------------------------------------------------------------------
# input checks and signal helpers


def _check_signals(
    time: ArrayLike, signal: ArrayLike, name: str = "knee_angle_rad"
) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(time, dtype=float)
    a = np.asarray(signal, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time has shape {t.shape}, expected a 1-D array of at least 2 samples")
    if a.shape != t.shape:
        raise ValueError(f"{name} has shape {a.shape}, expected the shape of time {t.shape}")
    # (the arrays' methods: np.all's and np.any's dispatch costs more than these tests on a gait cycle)
    if not np.isfinite(a).all():
        if not np.isfinite(t).all():
            raise ValueError("time contains non-finite values (NaN or inf)")
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    # time strictly increasing between finite ends is finite throughout (NaN compares false): one comparison
    # instead of a test for finite values and a difference, the same errors when it fails
    if not ((t[1:] > t[:-1]).all() and math.isfinite(t[0]) and math.isfinite(t[-1])):
        if not np.isfinite(t).all():
            raise ValueError("time contains non-finite values (NaN or inf)")
        i = int(np.argmax(t[1:] <= t[:-1]))
        raise ValueError(
            f"time must be strictly increasing; time[{i}] = {t[i]} >= time[{i + 1}] = {t[i + 1]}"
        )
    return t, a


def _smooth(t: np.ndarray, a: np.ndarray, smoothing_s: float) -> np.ndarray:
    """Centred moving average over ``smoothing_s`` [s] (odd number of samples, shortened at the ends)."""
    smoothing_s = check_number("smoothing_s", float(smoothing_s), 0.0, unit="s")
    if smoothing_s == 0:  # no window (half = 0 below): skip the median, a sort of the whole record
        return a
    half = int(round(0.5 * smoothing_s / float(np.median(np.diff(t)))))
    if half < 1:
        return a
    kernel = np.ones(2 * half + 1)
    # Dividing by the number of samples actually under the window keeps the ends unbiased.
    return np.convolve(a, kernel, mode="same") / np.convolve(np.ones_like(a), kernel, mode="same")


def _check_phase(phase: ArrayLike, shape: tuple[int, ...]) -> np.ndarray:
    p = np.asarray(phase)
    if p.shape != shape:
        raise ValueError(f"phase has shape {p.shape}, expected the shape of time {shape}")
    if p.dtype.kind in "iu":  # integers (the refined FSM phase) are finite and whole: only the range to check
        bad = (p < 0) | (p > 3)
        if not np.any(bad):
            return p.astype(int, copy=False)
    pf = p.astype(float)
    bad = ~np.isfinite(pf) | (pf != np.round(pf)) | (pf < 0) | (pf > 3)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"phase[{i}] = {p[i]!r}; phase values must be the integers 0..3 (STF, STE, SWF, SWE)"
        )
    return pf.astype(int)


# ---------------------------------------------------------------------------------------------------
# per-knee features


def prosthesis_features(
    time: ArrayLike, knee_angle_rad: ArrayLike, phase: ArrayLike, *, smoothing_s: float = 0.0
) -> list[CycleFeatures]:
    """Features of every complete prosthesis cycle, phases taken from the FSM's ``phase`` index (0..3).

    ``time`` [s] strictly increasing, ``knee_angle_rad`` [rad] flexion positive, ``phase`` ints 0..3, all
    the same length. A cycle starts at a transition into phase 0 and ends at the next one; cycles not
    visiting all four phases, and the partial cycles before the first / after the last heel strike, are
    dropped.
    """
    t, a = _check_signals(time, knee_angle_rad)
    p = _check_phase(phase, t.shape)
    deg = np.rad2deg(_smooth(t, a, smoothing_s))
    strikes = stance_entries(p)
    dt = np.diff(t)
    cycles = []
    for s, e in zip(strikes[:-1], strikes[1:], strict=True):
        ph, ang, w = p[s:e], deg[s:e], dt[s:e]
        if (ph[1:] >= ph[:-1]).all():
            # An FSM's cycle (the usual case) runs through the phases in order, each one run of samples:
            # phase k is the slice from the first sample >= k to the first >= k + 1, the samples (in their
            # order) that its mask would select, found by a binary search instead of four masks.
            b = np.searchsorted(ph, _PHASE_EDGES).tolist()
            parts = [slice(b[k], b[k + 1]) for k in range(4) if b[k] < b[k + 1]]
        else:
            parts = []
            for k in range(4):
                mask = ph == k
                if not mask.any():
                    break
                parts.append(mask)
        if len(parts) < 4:
            continue  # a phase is missing
        # the reductions ndarray.max, .min and .sum make, called directly (their Python-level wrappers cost more
        # than the reduction of a phase's samples)
        peaks = tuple(float((_MAX if _IS_PEAK[k] else _MIN)(ang[q])) for k, q in enumerate(parts))
        durations = tuple(float(_SUM(w[q])) for q in parts)
        cycles.append(CycleFeatures(float(t[s]), float(t[e] - t[s]), peaks, durations))
    return cycles


def _largest_drop(a: np.ndarray) -> tuple[int, int, float]:
    """Indices ``i <= j`` maximising ``a[i] − a[j]`` and that drop (0 when ``a`` never decreases)."""
    drops = np.maximum.accumulate(a) - a
    j = int(np.argmax(drops))
    return int(np.argmax(a[: j + 1])), j, float(drops[j])


def _stance_peak_and_trough(a: np.ndarray, prominence: float) -> tuple[int, int, float]:
    """``(t1, t2, drop)`` in ``a`` (a cycle's angles [deg] up to its swing peak): the first maximum that the
    angle then falls ``prominence`` below, and the lowest angle after it (module docstring)."""
    falls = np.flatnonzero(np.maximum.accumulate(a) - a >= prominence)
    if falls.size == 0:
        return _largest_drop(a)
    j1 = int(np.argmax(a[: falls[0] + 1]))
    j2 = j1 + int(np.argmin(a[j1:]))
    return j1, j2, float(a[j1] - a[j2])


def intact_features(
    time: ArrayLike, knee_angle_rad: ArrayLike, heel_strike_times: ArrayLike, *, smoothing_s: float = 0.0,
    toe_off_times: ArrayLike | None = None, prominence_deg: float = 3.0,
) -> list[CycleFeatures]:
    """Features of every complete intact-knee cycle between consecutive ``heel_strike_times`` [s].

    Phase boundaries from the profile's extrema as defined in the module docstring. With
    ``toe_off_times`` [s] (when the intact foot's load is measured, as in simulation), the STE→SWF
    boundary is that leg's toe-off instead of the stance trough, which is where the prosthesis FSM
    switches too (its load cell unloading); the STE feature is still the stance trough. Cycles whose
    two heel strikes are not both inside ``[time[0], time[-1]]``, with fewer than 8 samples, without
    the two peaks and two troughs, or (with toe-offs) without a toe-off between the trough and the swing
    peak are dropped.
    """
    t, a = _check_signals(time, knee_angle_rad)
    hs = np.asarray(heel_strike_times, dtype=float)
    if hs.ndim != 1:
        raise ValueError(f"heel_strike_times has shape {hs.shape}, expected a 1-D array")
    if not np.all(np.isfinite(hs)):
        raise ValueError("heel_strike_times contains non-finite values (NaN or inf)")
    if np.any(np.diff(hs) <= 0):
        raise ValueError(f"heel_strike_times must be strictly increasing, got {hs}")
    check_number("prominence_deg", prominence_deg, 0.0, low_open=True, unit="deg")
    deg = np.rad2deg(_smooth(t, a, smoothing_s))
    toe = None if toe_off_times is None else np.asarray(toe_off_times, dtype=float)
    cycles = []
    for h0, h1 in zip(hs[:-1], hs[1:], strict=True):
        if h0 < t[0] or h1 > t[-1]:
            continue
        idx = np.flatnonzero((t >= h0) & (t < h1))
        if idx.size < _MIN_CYCLE_SAMPLES:
            continue
        tc, ac = t[idx], deg[idx]
        j3 = int(np.argmax(ac))
        j1, j2, drop = _stance_peak_and_trough(ac[: j3 + 1], prominence_deg)
        if drop <= 0 or not (0 < j1 < j2 < j3 < idx.size - 1):
            continue  # no stance-flexion peak / stance trough / swing extension in this cycle
        bounds = np.array([h0, tc[j1], tc[j2], tc[j3], h1])
        if toe is not None:
            inside = toe[(toe > tc[j2]) & (toe < tc[j3])]
            if inside.size == 0:
                continue
            bounds[2] = inside[0]
        peaks = (float(ac[j1]), float(ac[j2]), float(ac[j3]), float(ac[j3:].min()))
        durations = tuple(float(d) for d in np.diff(bounds))
        cycles.append(CycleFeatures(float(h0), float(h1 - h0), peaks, durations))
    return cycles


def toe_off_times(time: ArrayLike, vertical_force: ArrayLike, threshold: float, *,
                  min_spell_s: float = DEFAULT_MIN_SPELL_S) -> np.ndarray:
    """Times [s] at which ``vertical_force`` [N] falls through ``threshold`` [N] (linear interpolation between
    the two samples around it): the toe-offs of :func:`kneecosim.tuner.gait_events.contact_events`, the
    project's one contact rule (spells shorter than ``min_spell_s`` [s] are chatter)."""
    t, f = _check_signals(time, vertical_force, "vertical_force")
    return _crossing_times(t, f, threshold, min_spell_s)[1]


def heel_strike_times(
    time: ArrayLike, vertical_force: ArrayLike, threshold: float, *, min_spell_s: float = DEFAULT_MIN_SPELL_S
) -> np.ndarray:
    """Times [s] at which ``vertical_force`` [N] rises through ``threshold`` [N] (linear interpolation between
    the two samples around it): the heel strikes of :func:`kneecosim.tuner.gait_events.contact_events`, the
    project's one heel-strike rule (spells shorter than ``min_spell_s`` [s] are contact chatter)."""
    t, f = _check_signals(time, vertical_force, "vertical_force")
    return _crossing_times(t, f, threshold, min_spell_s)[0]


def _crossing_times(t: np.ndarray, f: np.ndarray, threshold: float, min_spell_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    threshold = check_number("threshold", float(threshold), unit="N")
    strikes, offs = contact_events(t, f, threshold, min_spell_s)

    def crossing(j: np.ndarray) -> np.ndarray:  # between the sample before each event and the event's
        i = j - 1
        return t[i] + (threshold - f[i]) / (f[j] - f[i]) * (t[j] - t[i])

    return crossing(strikes), crossing(offs)


# ---------------------------------------------------------------------------------------------------
# target pairing, filtering and errors


def pair_cycles(
    prosthesis: Sequence[CycleFeatures], intact: Sequence[CycleFeatures], tolerance: float = PAIR_TOLERANCE
) -> list[tuple[CycleFeatures, CycleFeatures]]:
    """Pair each prosthesis cycle with the intact cycle that started about half a cycle before it
    (:func:`kneecosim.tuner.gait_events.half_cycle_partner`, the project's one pairing rule): the intact
    cycle whose start is nearest to ``start − duration / 2`` of the prosthesis cycle, if within
    ``tolerance`` × the prosthesis cycle duration; prosthesis cycles without such a partner are left out.
    """
    tolerance = check_number("tolerance", float(tolerance), 0.0, 0.5, low_open=True, hint="fraction of a gait cycle")
    starts = np.array([c.start_s for c in intact])
    pairs = []
    for c in prosthesis:
        k = half_cycle_partner(starts, c.start_s, c.duration_s, tolerance)
        if k is not None:
            pairs.append((c, intact[k]))
    return pairs


def _four(name: str, value: ArrayLike) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"{name} has shape {arr.shape}, expected (4,) (STF, STE, SWF, SWE)")
    if not np.isfinite(arr).all():  # (the method: np.all's dispatch costs more than the test on 4 values)
        raise ValueError(f"{name} contains non-finite values: {arr}")
    return arr


class TargetFilter:
    """Targets of the four phases: moving average of the last ``window`` samples, moved past a threshold.

    A target value changes only when its moving average differs from it by more than
    ``peak_threshold_deg`` [deg] (angles) or ``duration_threshold`` × the averaged cycle duration
    (durations; the cycle is the sum of the four averaged phase durations); it then jumps to the
    average. The first sample sets the targets.
    """

    def __init__(self, window: int = 10, peak_threshold_deg: float = 1.5, duration_threshold: float = 0.01):
        if isinstance(window, bool) or int(window) != window or window < 1:
            raise ValueError(f"window = {window} must be a positive integer")
        check_number("peak_threshold_deg", peak_threshold_deg, 0.0, unit="deg")
        check_number("duration_threshold", duration_threshold, 0.0, 1.0, high_open=True, hint="a fraction of the cycle")
        self.window = int(window)
        self.peak_threshold_deg = float(peak_threshold_deg)
        self.duration_threshold = float(duration_threshold)
        # the last ``window`` samples, oldest first, as the rows of one array each: the mean over axis 0
        # of these rows is the mean of the samples in the same order, without stacking them every update
        self._peaks = np.empty((self.window, 4))
        self._durations = np.empty((self.window, 4))
        self._n = 0
        self._target_peak: np.ndarray | None = None
        self._target_duration: np.ndarray | None = None

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Current ``(peak_deg, duration_s)`` targets (arrays of 4), or None before the first sample."""
        if self._target_peak is None or self._target_duration is None:
            return None
        return self._target_peak.copy(), self._target_duration.copy()

    def update(self, peak_deg: ArrayLike, duration_s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Add one intact-knee sample (4 feature angles [deg], 4 phase durations [s]); return the targets."""
        peak = _four("peak_deg", peak_deg)
        duration = _four("duration_s", duration_s)
        if np.any(duration <= 0):
            raise ValueError(f"duration_s = {duration} must be positive")
        n = self._n
        if n == self.window:  # drop the oldest sample (numpy copies overlapping rows correctly)
            n -= 1
            self._peaks[:n] = self._peaks[1:]
            self._durations[:n] = self._durations[1:]
        self._peaks[n] = peak
        self._durations[n] = duration
        self._n = n = n + 1
        # the means over axis 0 as ndarray.mean computes them (the sum, then a division by the count), without
        # its Python-level dispatch
        avg_peak = np.add.reduce(self._peaks[:n], axis=0) / n
        avg_duration = np.add.reduce(self._durations[:n], axis=0) / n
        if self._target_peak is None or self._target_duration is None:
            self._target_peak, self._target_duration = avg_peak, avg_duration
        else:
            move = np.abs(avg_peak - self._target_peak) > self.peak_threshold_deg
            self._target_peak = np.where(move, avg_peak, self._target_peak)
            limit = self.duration_threshold * avg_duration.sum()
            move = np.abs(avg_duration - self._target_duration) > limit
            self._target_duration = np.where(move, avg_duration, self._target_duration)
        return self._target_peak.copy(), self._target_duration.copy()


def feature_errors(
    prosthesis: CycleFeatures, target: CycleFeatures | tuple[ArrayLike, ArrayLike]
) -> tuple[np.ndarray, np.ndarray]:
    """``(ΔP [deg], ΔD [% of the prosthesis cycle])`` per phase, prosthesis minus target.

    ``target`` is an intact :class:`CycleFeatures` or a ``(peak_deg, duration_s)`` pair such as
    :meth:`TargetFilter.update` returns.
    """
    if isinstance(target, CycleFeatures):
        t_peak, t_duration = np.array(target.peak_deg), np.array(target.phase_duration_s)
    else:
        try:
            t_peak, t_duration = target
        except (TypeError, ValueError):
            raise ValueError(
                f"target must be CycleFeatures or a (peak_deg, duration_s) pair, got {type(target).__name__}"
            ) from None
        t_peak, t_duration = _four("target peak_deg", t_peak), _four("target duration_s", t_duration)
    d_peak = np.array(prosthesis.peak_deg) - t_peak
    d_duration = (np.array(prosthesis.phase_duration_s) - t_duration) / prosthesis.duration_s * 100.0
    return d_peak, d_duration
