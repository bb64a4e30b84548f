"""The normative comparison of a walk: the intact (left) leg's recorded gait measured against the bands of
:data:`kneecosim.models.normative_gait.BANDS` (hip, knee and ankle curves, stance share, vertical GRF peak and
valley, speed and cadence), and the table that prints it.

One implementation for every caller: ``kneecosim walk`` (:mod:`kneecosim.walk`) and the gait search's cost and
report (:mod:`kneecosim.tools.gait_search`). What is compared and how: ``docs/normative.md``.

Signals are the walker FMU's outputs by their names (``knee_l``, ``grf_l_y``, ...) in SI (rad, N, m); the
measures are in the bands' units (degrees, percent of the gait cycle, body weights, m/s, steps/min).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from kneecosim.models.normative_gait import ANKLE, BANDS, HIP, KNEE, Band
from kneecosim.tuner.gait_events import stance_entries

NORMATIVE_SIGNALS = ("pelvis_tx", "hip_l", "knee_l", "ankle_l", "grf_l_y", "human_phase_l", "human_phase_r",
                     "knee_r")
"""Walker outputs the measures read; ``ankle_l`` only where the walker has an ankle (the 7-segment walker)."""

CURVE_PCT = np.arange(101.0)
"""Where the mean curves are sampled [% of the intact gait cycle, heel strike at 0 and 100]."""

WINDOWS: dict[str, tuple[int, int]] = {
    "knee_stance_peak": (0, 30), "knee_swing_peak": (50, 90), "ankle_pushoff": (45, 80),
    "grf_first_peak": (0, 30), "grf_valley": (20, 45), "grf_second_peak": (35, 60),
}
"""Where in the cycle each peak or valley is looked for: first and last percent of :data:`CURVE_PCT`, both in."""

NO_ANKLE = "not measured (no ankle)"
TOO_FEW_CYCLES = "not measured (too few intact cycles)"

LABELS = {
    "knee_rms": "knee curve, RMS vs normative mean",
    "ankle_rms": "ankle curve, RMS vs normative mean",
    "hip_shape_rms": "hip curve's shape, RMS (means removed)",
    "stance_share": "stance share",
    "knee_stance_peak": "knee stance-flexion peak",
    "knee_stance_peak_at": "  ... at",
    "knee_swing_peak": "knee swing peak",
    "knee_swing_peak_at": "  ... at",
    "ankle_pushoff": "ankle push-off plantarflexion",
    "grf_first_peak": "vertical GRF first peak",
    "grf_valley": "vertical GRF valley",
    "speed": "speed",
    "cadence": "cadence",
}
"""A reader's name for each band of :data:`BANDS`, in the printed table."""


class RecordedWalk(Protocol):
    """What the measures read of a walk: its sample times [s], its walker outputs by name (SI), the body weight
    [N] the forces are divided by, and whether and when [s] it fell."""

    time: np.ndarray
    signals: Mapping[str, np.ndarray]
    body_weight: float
    fallen: bool
    fall_time: float


@dataclass(frozen=True)
class Recording:
    """A :class:`RecordedWalk` made of plain arrays (e.g. a ``kneecosim walk`` time series)."""

    time: np.ndarray
    signals: Mapping[str, np.ndarray]
    body_weight: float
    fallen: bool = False
    fall_time: float = math.nan


@dataclass(frozen=True)
class NormativeMeasures:
    """The intact (left) leg's gait against :data:`kneecosim.models.normative_gait.BANDS`, averaged over
    ``cycles`` intact gait cycles (heel strike to heel strike) after the start-up ones: ``values`` by band
    name (NaN when not measurable), and the mean curves at :data:`CURVE_PCT` (``hip``, ``knee``, ``ankle``
    [deg], ``grf`` [BW]; no ``ankle`` for a walker without one, ``has_ankle`` False)."""

    cycles: int
    fallen: bool
    fall_time: float
    values: dict[str, float]
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    has_ankle: bool = True

    def in_band(self) -> dict[str, bool]:
        """Each band's name: whether its measure is finite and inside it."""
        return {b.name: bool(np.isfinite(self.values.get(b.name, math.nan)) and b.contains(self.values[b.name]))
                for b in BANDS}

    def not_measured(self, band: Band) -> str | None:
        """Why ``band``'s measure has no value (None when it has one)."""
        if math.isfinite(self.values.get(band.name, math.nan)):
            return None
        if band.name.startswith("ankle") and not self.has_ankle:
            return NO_ANKLE
        return TOO_FEW_CYCLES


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2)))


def _window(name: str) -> slice:
    """The samples of :data:`CURVE_PCT` in ``name``'s window (one sample a percent)."""
    lo, hi = WINDOWS[name]
    return slice(lo, hi + 1)


def _cycle_mean(signal: np.ndarray, cuts: np.ndarray, scale: float) -> np.ndarray:
    """``signal`` × ``scale`` over the cycles between consecutive ``cuts``, each resampled to :data:`CURVE_PCT`,
    averaged."""
    return np.mean([np.interp(CURVE_PCT, np.linspace(0.0, 100.0, b - a + 1), signal[a:b + 1] * scale)
                    for a, b in zip(cuts[:-1], cuts[1:], strict=True)], axis=0)


def normative_measures(walk: RecordedWalk, skip: int = 3, count: int = 20, belt_speed: float = 0.0
                       ) -> NormativeMeasures:
    """The measures of the bands (:data:`~kneecosim.models.normative_gait.BANDS`) for the intact leg of
    ``walk`` (its signals :data:`NORMATIVE_SIGNALS`), over intact cycles ``skip`` … ``skip + count − 1``
    (fewer if the walk has fewer): the joint curves resampled to 101 points per cycle and averaged, then
    RMS against the normative means (the hip's with both means removed: its offset follows the trunk's lean),
    peaks and their timing; stance share (the FSM's STF+STE) and vertical GRF of the left foot [BW]; speed of
    the pelvis [m/s] (plus ``belt_speed`` [m/s] on a treadmill) and cadence [steps/min] over those cycles.
    Without ``ankle_l`` (the 5-segment walker) the ankle's measures are NaN."""
    s, t = walk.signals, walk.time
    ph = s["human_phase_l"]
    strikes = stance_entries(ph)
    use = strikes[skip:skip + count + 1]
    values = {b.name: math.nan for b in BANDS}
    has_ankle = "ankle_l" in s
    if len(use) < 2:
        return NormativeMeasures(max(len(strikes) - 1, 0), walk.fallen, walk.fall_time, values, has_ankle=has_ankle)
    deg = 180.0 / math.pi
    joints = [("hip", "hip_l", deg), ("knee", "knee_l", deg), ("ankle", "ankle_l", deg),
              ("grf", "grf_l_y", 1.0 / walk.body_weight)]
    mean = {k: _cycle_mean(s[sig], use, scale) for k, sig, scale in joints if sig in s}
    stance = [100.0 * float(np.mean(ph[a:b] <= 1)) for a, b in zip(use[:-1], use[1:], strict=True)]
    pct = CURVE_PCT
    values["knee_rms"] = _rms(mean["knee"] - KNEE.mean(pct))
    hip_ref = HIP.mean(pct)
    values["hip_shape_rms"] = _rms((mean["hip"] - mean["hip"].mean()) - (hip_ref - hip_ref.mean()))
    values["stance_share"] = float(np.mean(stance))
    early, swing, pushoff, first, valley = (_window(n) for n in (
        "knee_stance_peak", "knee_swing_peak", "ankle_pushoff", "grf_first_peak", "grf_valley"))
    values["knee_stance_peak"] = float(mean["knee"][early].max())
    values["knee_stance_peak_at"] = float(pct[early][mean["knee"][early].argmax()])
    values["knee_swing_peak"] = float(mean["knee"][swing].max())
    values["knee_swing_peak_at"] = float(pct[swing][mean["knee"][swing].argmax()])
    if "ankle" in mean:
        values["ankle_rms"] = _rms(mean["ankle"] - ANKLE.mean(pct))
        values["ankle_pushoff"] = float(-mean["ankle"][pushoff].min())
    values["grf_first_peak"] = float(mean["grf"][first].max())
    values["grf_valley"] = float(mean["grf"][valley].min())
    # The push-off hump (not a band): where the trailing leg still carries the body as the other foot strikes
    second = _window("grf_second_peak")
    values["grf_second_peak"] = float(mean["grf"][second].max())
    values["grf_second_peak_at"] = float(pct[second][mean["grf"][second].argmax()])
    # The prosthesis knee's swing peak over its own cycles (not a band: the gait search keeps it near the
    # intact one's)
    strikes_r = stance_entries(s["human_phase_r"])
    use_r = strikes_r[(strikes_r >= use[0]) & (strikes_r <= use[-1])]
    if len(use_r) >= 2:
        values["prosthesis_knee_swing_peak"] = float(_cycle_mean(s["knee_r"], use_r, deg)[swing].max())
    cycles = len(use) - 1
    t0, t1 = t[use[0]], t[use[-1]]
    values["speed"] = float((s["pelvis_tx"][use[-1]] - s["pelvis_tx"][use[0]]) / (t1 - t0))
    if belt_speed:  # the pelvis stays over the belt: the ground travel is the belt's
        values["speed"] += belt_speed
    values["cadence"] = float(120.0 / ((t1 - t0) / cycles))
    return NormativeMeasures(cycles, walk.fallen, walk.fall_time, values, mean, has_ankle)


# ------------------------------------------------------------------------------------------------ tables


def band_text(band: Band) -> str:
    """``low–high unit``."""
    return f"{band.low:g}–{band.high:g} {band.unit}"


def normative_report(nm: NormativeMeasures) -> str:
    """The measured values against the bands, as a Markdown table (the gait search's report)."""
    ok = nm.in_band()
    rows = ["| measure | band | measured | in band |", "|---|---|---|---|"]
    for b in BANDS:
        rows.append(f"| {b.name} | {band_text(b)} | {nm.values[b.name]:.2f} | {'yes' if ok[b.name] else 'no'} |")
    rows.append(f"\n{sum(ok.values())} of {len(BANDS)} measures in band, over {nm.cycles} intact cycles")
    return "\n".join(rows)


def measured_text(band: Band, value: float) -> str:
    """``value`` in ``band``'s unit to 2 decimals, or more where 2 would put it on an edge of the band it is not on
    (0.998 m/s is not shown as 1.00 against 1.0–1.4 m/s)."""
    for digits in range(2, 7):
        text = f"{value:.{digits}f}"
        if value in (band.low, band.high) or float(text) not in (band.low, band.high):
            break
    return f"{text} {band.unit}"


def normative_lines(nm: NormativeMeasures) -> list[str]:
    """The printed table of a walk: per band its measure, the band, the measured value (or why there is none)
    and whether it is in the band; then how many bands are met and over how many intact cycles."""
    ok = nm.in_band()
    lines = [f"intact (left) leg against the normative gait over {nm.cycles} intact cycles "
             "(models/normative_gait.py):",
             f"  {'measure':40s} {'band':>18s} {'measured':>24s}  in band"]
    for b in BANDS:
        why = nm.not_measured(b)
        measured, met = (why, "-") if why else (measured_text(b, nm.values[b.name]), "yes" if ok[b.name] else "no")
        lines.append(f"  {LABELS[b.name]:40s} {band_text(b):>18s} {measured:>24s}  {met}")
    lines.append(f"  bands met: {bands_met(nm)}")
    return lines


def bands_met(nm: NormativeMeasures) -> str:
    """``N of 13`` bands met, and how many were not measured, if any."""
    unmeasured = sum(nm.not_measured(b) is not None for b in BANDS)
    return f"{sum(nm.in_band().values())} of {len(BANDS)}" + (f" ({unmeasured} not measured)" if unmeasured else "")
