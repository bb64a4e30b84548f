"""Gait features against synthetic knee profiles whose extrema, phase durations and heel strikes are known.

The profile of one cycle is a chain of half-cosine segments between the knots
(heel strike, θ_hs) → (t1, STF peak) → (t2, STE trough) → (t3, SWF peak) → (t4, SWE trough) → (next
heel strike, θ_hs): monotone between knots with zero slope at each, so the knots are exactly the
extrema. The prosthesis FSM is taken to switch at t1, t2, t3 and the heel strikes, so the true phase
durations are t1 − hs, t2 − t1, t3 − t2 and the next hs − t3 on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.signal import argrelextrema

from kneecosim.tuner.features import (
    CycleFeatures,
    TargetFilter,
    feature_errors,
    heel_strike_times,
    intact_features,
    pair_cycles,
    prosthesis_features,
    toe_off_times,
)

THETA_HS = 4.0  # knee flexion at heel strike [deg]


@dataclass(frozen=True)
class Cycle:
    period: float  # [s]
    extrema: tuple[float, float, float, float]  # STF peak, STE trough, SWF peak, SWE trough [deg]
    fractions: tuple[float, float, float, float]  # times of those extrema as fractions of the cycle


@dataclass(frozen=True)
class Gait:
    time: np.ndarray
    angle_deg: np.ndarray
    phase: np.ndarray
    heel_strikes: np.ndarray
    cycles: tuple[Cycle, ...]

    def true_peaks(self) -> np.ndarray:
        return np.array([c.extrema for c in self.cycles])

    def true_durations(self) -> np.ndarray:
        """(cycles, 4) phase durations [s]: hs → t1 → t2 → t3 → next hs."""
        out = []
        for c in self.cycles:
            f1, f2, f3, _ = c.fractions
            out.append(np.diff([0.0, f1, f2, f3, 1.0]) * c.period)
        return np.array(out)


def random_cycles(rng: np.random.Generator, count: int) -> list[Cycle]:
    return [
        Cycle(
            period=rng.uniform(1.0, 1.25),
            extrema=(rng.uniform(14, 22), rng.uniform(3, 8), rng.uniform(55, 65), rng.uniform(0, 2)),
            fractions=(rng.uniform(0.12, 0.17), rng.uniform(0.36, 0.44), rng.uniform(0.68, 0.75),
                       rng.uniform(0.93, 0.98)),
        )
        for _ in range(count)
    ]


def synth_gait(cycles: list[Cycle], fs: float, t0: float = 0.0, pre: float = 0.3, post: float = 0.3) -> Gait:
    """Profile sampled at ``fs`` [Hz], with ``pre``/``post`` [s] of partial cycle around the heel strikes."""
    hs = t0 + np.concatenate([[0.0], np.cumsum([c.period for c in cycles])])
    t = np.arange(t0 - pre, hs[-1] + post, 1.0 / fs)
    angle = np.full(t.shape, THETA_HS)
    phase = np.full(t.shape, 3)  # before the first heel strike: end of a swing
    phase[t >= hs[-1]] = 0  # after the last one: the start of a stance that never completes
    for c, h in zip(cycles, hs[:-1], strict=True):
        knot_t = [h, *(h + f * c.period for f in c.fractions), h + c.period]
        knot_v = [THETA_HS, *c.extrema, THETA_HS]
        for k in range(5):
            m = (t >= knot_t[k]) & (t < knot_t[k + 1])
            s = (t[m] - knot_t[k]) / (knot_t[k + 1] - knot_t[k])
            angle[m] = knot_v[k] + (knot_v[k + 1] - knot_v[k]) * (1 - np.cos(np.pi * s)) / 2
            phase[m] = min(k, 3)  # the FSM stays in SWE from the swing peak to the heel strike
    return Gait(t, angle, phase, hs, tuple(cycles))


def peaks(cs: list[CycleFeatures]) -> np.ndarray:
    return np.array([c.peak_deg for c in cs])


def durations(cs: list[CycleFeatures]) -> np.ndarray:
    return np.array([c.phase_duration_s for c in cs])


# ---------------------------------------------------------------------------------------------------
# recovery of known features


@pytest.mark.parametrize("fs, angle_tol", [(100.0, 0.2), (1000.0, 0.01)])
def test_noise_free_features_recovered_on_both_sides(fs: float, angle_tol: float) -> None:
    """Extrema within the sampling error (≤ ½·curvature·dt²); prosthesis durations within one sample
    (each FSM boundary is the first sample after a knot), intact ones within two (each boundary is
    one of the two samples around a knot)."""
    g = synth_gait(random_cycles(np.random.default_rng(1), 12), fs)
    rad = np.deg2rad(g.angle_deg)
    dt = 1.0 / fs
    pro = prosthesis_features(g.time, rad, g.phase)
    intact = intact_features(g.time, rad, g.heel_strikes)
    assert len(pro) == len(intact) == 12
    for cs, dur_tol in ((pro, dt), (intact, 2 * dt)):
        np.testing.assert_allclose(peaks(cs), g.true_peaks(), atol=angle_tol)
        np.testing.assert_allclose(durations(cs), g.true_durations(), atol=dur_tol + 1e-9)
        np.testing.assert_allclose([c.start_s for c in cs], g.heel_strikes[:-1], atol=dt + 1e-9)
        np.testing.assert_allclose([c.duration_s for c in cs], [c.period for c in g.cycles], atol=dt + 1e-9)
        # The four phases tile the cycle.
        np.testing.assert_allclose(durations(cs).sum(axis=1), [c.duration_s for c in cs], atol=1e-9)
    # Symmetric gait: both sides agree on the durations, sample for sample.
    np.testing.assert_allclose(durations(pro), durations(intact), atol=3 * dt + 1e-9)


@pytest.mark.parametrize(
    "fs, noise_deg, smoothing_s, angle_tol, dur_max_pct, dur_mean_pct",
    [
        (1000.0, 0.1, 0.0, 0.5, 3.5, 0.8),
        (100.0, 0.1, 0.0, 0.5, 4.0, 1.0),
        (1000.0, 0.3, 0.03, 0.6, 3.5, 1.0),
    ],
)
def test_noisy_features_within_stated_tolerances(
    fs: float, noise_deg: float, smoothing_s: float, angle_tol: float, dur_max_pct: float, dur_mean_pct: float
) -> None:
    """White noise on the angle: extrema within ``angle_tol`` [deg]; intact durations (from the extremum
    times, which noise makes jitter on the flat stance trough) within the stated % of the cycle, worst
    case and mean over 20 cycles. Prosthesis durations come from the FSM and stay exact to a sample."""
    rng = np.random.default_rng(7)
    g = synth_gait(random_cycles(rng, 20), fs)
    noisy = np.deg2rad(g.angle_deg + noise_deg * rng.standard_normal(g.time.shape))
    pro = prosthesis_features(g.time, noisy, g.phase, smoothing_s=smoothing_s)
    intact = intact_features(g.time, noisy, g.heel_strikes, smoothing_s=smoothing_s)
    assert len(pro) == len(intact) == 20
    period = np.array([[c.period] for c in g.cycles])
    np.testing.assert_allclose(peaks(pro), g.true_peaks(), atol=angle_tol)
    np.testing.assert_allclose(peaks(intact), g.true_peaks(), atol=angle_tol)
    np.testing.assert_allclose(durations(pro), g.true_durations(), atol=1.0 / fs + 1e-9)
    err_pct = np.abs(durations(intact) - g.true_durations()) / period * 100
    assert err_pct.max() <= dur_max_pct
    assert err_pct.mean() <= dur_mean_pct


def test_smoothing_reduces_noise_bias_of_peaks() -> None:
    """A noisy maximum is biased upward; a 30 ms average at 1 kHz removes most of that bias."""
    rng = np.random.default_rng(3)
    g = synth_gait(random_cycles(rng, 15), 1000.0)
    noisy = np.deg2rad(g.angle_deg + 0.5 * rng.standard_normal(g.time.shape))
    raw = peaks(intact_features(g.time, noisy, g.heel_strikes)) - g.true_peaks()
    smooth = peaks(intact_features(g.time, noisy, g.heel_strikes, smoothing_s=0.03)) - g.true_peaks()
    # Peaks (STF, SWF) biased up, troughs (STE, SWE) down, by about 2-3 σ raw.
    assert raw[:, [0, 2]].mean() > 0.7 and raw[:, [1, 3]].mean() < -0.7
    assert np.abs(smooth).mean() < 0.4 * np.abs(raw).mean()


def test_realistic_profile_matches_dense_extrema() -> None:
    """Winter-shaped normative knee curve (periodic spline, SWE trough 1 % before heel strike): the
    intact features equal the extrema of the same curve found by scipy on a 100 kHz grid."""
    from kneecosim.models.gait_reference import knee_trajectory

    period = 1.1
    t = np.arange(-0.2, 5 * period + 0.2, 0.001)
    angle = knee_trajectory(t, cycle_duration=period).angle
    hs = np.arange(5) * period
    cs = intact_features(t, angle, hs)
    assert len(cs) == 4

    fine = np.arange(0.0, period, 1e-5)
    deg = np.rad2deg(knee_trajectory(fine, cycle_duration=period).angle)
    i_max = argrelextrema(deg, np.greater)[0]
    i_min = argrelextrema(deg, np.less)[0]
    assert len(i_max) == 2 and len(i_min) == 2
    t1, t3 = fine[i_max]
    t2 = fine[i_min[0]]
    d_true = np.diff([0.0, t1, t2, t3, period])
    p_true = [deg[i_max[0]], deg[i_min[0]], deg[i_max[1]], deg[i_min[1]]]
    for c in cs:
        np.testing.assert_allclose(c.phase_duration_s, d_true, atol=1.5e-3)
        np.testing.assert_allclose(c.peak_deg, p_true, atol=0.05)


# ---------------------------------------------------------------------------------------------------
# cycle splitting


def test_cycles_split_at_heel_strikes_and_incomplete_cycles_dropped() -> None:
    cycles = random_cycles(np.random.default_rng(2), 5)
    g = synth_gait(cycles, 500.0, t0=2.0, pre=0.5, post=0.8)
    rad = np.deg2rad(g.angle_deg)
    pro = prosthesis_features(g.time, rad, g.phase)
    # The record opens mid-swing and ends in the stance of a sixth cycle: 5 complete ones.
    assert [round(c.start_s, 6) for c in pro] == pytest.approx(g.heel_strikes[:-1], abs=2e-3)
    # A record starting in phase 0 does not count its first sample as a heel strike.
    from_stance = g.time >= g.heel_strikes[0]
    pro2 = prosthesis_features(g.time[from_stance], rad[from_stance], g.phase[from_stance])
    assert len(pro2) == 4 and pro2[0].start_s == pytest.approx(g.heel_strikes[1], abs=2e-3)

    intact = intact_features(g.time, rad, g.heel_strikes)
    assert len(intact) == 5
    # Heel strikes beyond the record's ends bound incomplete cycles: dropped.
    extra = np.concatenate([[g.time[0] - 1.0], g.heel_strikes, [g.time[-1] + 0.5]])
    assert [c.start_s for c in intact_features(g.time, rad, extra)] == [c.start_s for c in intact]
    # Trimming the record inside the last cycle drops it.
    cut = g.time < g.heel_strikes[-1] - 0.2
    assert len(intact_features(g.time[cut], rad[cut], g.heel_strikes)) == 4
    assert len(prosthesis_features(g.time[cut], rad[cut], g.phase[cut])) == 4


def test_cycle_missing_a_phase_is_dropped() -> None:
    g = synth_gait(random_cycles(np.random.default_rng(4), 4), 200.0)
    phase = g.phase.copy()
    # The FSM jumped straight from STF to SWF in the second cycle (STE never entered).
    in_second = (g.time >= g.heel_strikes[1]) & (g.time < g.heel_strikes[2])
    phase[in_second & (phase == 1)] = 0
    pro = prosthesis_features(g.time, np.deg2rad(g.angle_deg), phase)
    assert [c.start_s for c in pro] == pytest.approx(g.heel_strikes[[0, 2, 3]], abs=6e-3)


def test_intact_cycle_without_stance_flexion_is_dropped() -> None:
    g = synth_gait(random_cycles(np.random.default_rng(5), 4), 200.0)
    angle = g.angle_deg.copy()
    # Third cycle: the knee stays straight through stance, then swings (no STF peak, no STE trough).
    c = g.cycles[2]
    h = g.heel_strikes[2]
    stance = (g.time >= h) & (g.time < h + c.fractions[1] * c.period)
    angle[stance] = THETA_HS
    intact = intact_features(g.time, np.deg2rad(angle), g.heel_strikes)
    assert [x.start_s for x in intact] == pytest.approx(g.heel_strikes[[0, 1, 3]])


def test_heel_strike_times_from_force_threshold() -> None:
    """Piecewise-linear force with known threshold crossings (and contact chatter)."""
    t = np.arange(0.0, 3.0, 0.001)
    true = np.array([0.4123, 1.5377, 2.6001])
    force = np.zeros_like(t)
    for ts in true:
        # 50 N at the crossing, rising 20 kN/s, on for 0.5 s
        on = (t >= ts - 0.0025) & (t < ts + 0.5)
        force[on] = np.minimum(50.0 + 20000.0 * (t[on] - ts), 700.0)
    # Contact chatter: the force drops back below threshold for 3 ms just after the second heel strike.
    force[(t > true[1] + 0.005) & (t < true[1] + 0.008)] = 10.0
    found = heel_strike_times(t, force, threshold=50.0)
    np.testing.assert_allclose(found, true, atol=1e-9)


def test_toe_off_times_and_the_intact_boundary_at_toe_off() -> None:
    """With measured toe-offs, STE ends at the toe-off (where the prosthesis FSM's load cell unloads),
    the STE feature is still the stance trough, and the other boundaries stay at the extrema."""
    rng = np.random.default_rng(11)
    cycles = random_cycles(rng, 4)
    g = synth_gait(cycles, 1000.0)
    # Toe-off halfway between the stance trough and the swing peak of each cycle.
    toe = np.array([h + 0.5 * (c.fractions[1] + c.fractions[2]) * c.period
                    for c, h in zip(cycles, g.heel_strikes[:-1], strict=True)])
    force = np.zeros_like(g.time)
    for h, to in zip(g.heel_strikes[:-1], toe, strict=True):
        on = (g.time >= h) & (g.time < to)
        force[on] = 700.0
        ramp = (g.time >= to - 0.01) & (g.time < to)
        force[ramp] = 700.0 * (to - g.time[ramp]) / 0.01 + 25.0 * (1 - (to - g.time[ramp]) / 0.01)
    found = toe_off_times(g.time, force, 25.0)
    np.testing.assert_allclose(found, toe, atol=2e-3)
    plain = intact_features(g.time, np.deg2rad(g.angle_deg), g.heel_strikes)
    with_toe = intact_features(g.time, np.deg2rad(g.angle_deg), g.heel_strikes, toe_off_times=found)
    assert len(with_toe) == len(plain) == 4
    for a, b, c, h in zip(plain, with_toe, cycles, g.heel_strikes[:-1], strict=True):
        assert b.peak_deg == a.peak_deg
        ste_end = h + sum(b.phase_duration_s[:2])
        assert ste_end == pytest.approx(h + 0.5 * (c.fractions[1] + c.fractions[2]) * c.period, abs=2e-3)
        assert b.phase_duration_s[0] == a.phase_duration_s[0] and b.phase_duration_s[3] == a.phase_duration_s[3]
        assert sum(b.phase_duration_s) == pytest.approx(c.period, abs=2e-3)
    # A cycle without a toe-off between its trough and its swing peak is dropped.
    assert len(intact_features(g.time, np.deg2rad(g.angle_deg), g.heel_strikes, toe_off_times=found[:2])) == 2


# ---------------------------------------------------------------------------------------------------
# pairing, filtering, errors


def _cf(start: float, period: float, peak: float = 10.0, dur: float | None = None) -> CycleFeatures:
    d = period / 4 if dur is None else dur
    return CycleFeatures(start, period, (peak, 5.0, 60.0, 1.0), (d, period / 4, period / 4, period / 2 - d))


def test_pair_cycles_takes_intact_cycle_half_a_cycle_earlier() -> None:
    period = 1.1
    pro = [_cf(1.0 + k * period, period) for k in range(6)]
    # Intact heel strikes half a cycle before each prosthesis one, with ±50 ms jitter; one missing.
    jitter = [0.03, -0.05, 0.0, 0.04, -0.02]
    intact = [_cf(1.0 + k * period - period / 2 + j, period, peak=20 + k) for k, j in enumerate(jitter)]
    del intact[2]
    pairs = pair_cycles(pro, intact)
    assert [(p.start_s, i.peak_deg[0]) for p, i in pairs] == [
        (pro[0].start_s, 20), (pro[1].start_s, 21), (pro[3].start_s, 23), (pro[4].start_s, 24)
    ]
    # An intact cycle starting together with the prosthesis one is not its target.
    assert pair_cycles(pro[:1], [_cf(1.0, period)]) == []
    assert pair_cycles(pro, []) == []


def test_target_filter_constant_and_small_drift_never_move() -> None:
    peaks0 = np.array([18.0, 5.0, 60.0, 1.0])
    dur0 = np.array([0.16, 0.29, 0.35, 0.30])  # cycle 1.1 s: duration threshold 11 ms
    f = TargetFilter()
    tp, td = f.update(peaks0, dur0)
    np.testing.assert_array_equal(tp, peaks0)
    for k in range(1, 60):  # a 1° drift (ramped over 30 samples, then held), 8 ms on the durations
        frac = min(k / 30, 1.0)
        tp, td = f.update(peaks0 + 1.0 * frac, dur0 + 0.008 * frac)
        np.testing.assert_array_equal(tp, peaks0)
        np.testing.assert_array_equal(td, dur0)


def test_target_filter_step_moves_once_average_catches_up() -> None:
    """A 2° step: the 10-sample average exceeds the target by 0.2·j after j samples, > 1.5° first at
    j = 8, when the target jumps to the average (+1.6°) and then holds (the rest, 0.4°, is below 1.5°)."""
    peaks0 = np.array([18.0, 5.0, 60.0, 1.0])
    dur0 = np.array([0.16, 0.29, 0.35, 0.30])
    f = TargetFilter()
    for _ in range(10):
        f.update(peaks0, dur0)
    step = np.array([2.0, 0.0, -2.0, 1.4])  # STF up, SWF down, SWE below threshold
    history = [f.update(peaks0 + step, dur0)[0] for _ in range(20)]
    moved = np.array([h - peaks0 for h in history])
    np.testing.assert_array_equal(moved[:7], 0.0)
    np.testing.assert_allclose(moved[7], [1.6, 0.0, -1.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(moved[8:], np.tile([1.6, 0.0, -1.6, 0.0], (12, 1)), atol=1e-12)


def test_target_filter_average_is_over_last_ten_samples() -> None:
    """One outlier of +15° moves the average by exactly 1.5° (not more): no update; +16° does, and
    the target then returns once the outlier has left the 10-sample window (average back to 0)."""
    dur = np.array([0.25, 0.25, 0.25, 0.25])
    f = TargetFilter()
    for _ in range(10):
        f.update(np.zeros(4), dur)
    assert f.update(np.array([15.0, 0, 0, 0]), dur)[0][0] == 0.0
    for _ in range(9):
        f.update(np.zeros(4), dur)
    tp = f.update(np.array([16.0, 0, 0, 0]), dur)[0]
    assert tp[0] == pytest.approx(1.6)
    for _ in range(9):
        assert f.update(np.zeros(4), dur)[0][0] == pytest.approx(1.6)  # outlier still in the window
    # The outlier leaves the window with the next sample: average 0, 1.6° from the target: update.
    assert f.update(np.zeros(4), dur)[0][0] == pytest.approx(0.0)


@pytest.mark.parametrize("ordered", [True, False])
def test_cycle_features_are_those_of_a_mask_per_phase_bit_for_bit(ordered: bool) -> None:
    """Phases in order (an FSM's cycles: each phase a slice) or in any order (a mask each): the features are
    those of the first implementation, a mask per phase, exactly; uneven sample times make the sums real."""
    from feature_oracles import masked_prosthesis_features

    rng = np.random.default_rng(2 if ordered else 3)
    n = 6000
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    angle = np.cumsum(rng.normal(0.0, 0.01, n))
    if ordered:  # runs of 0, 1, 2, 3 of random lengths, some phase skipped now and then
        runs = [(k, int(rng.integers(1, 200))) for _ in range(40) for k in range(4) if rng.random() > 0.05]
        phase = np.concatenate([np.full(m, k) for k, m in runs])[:n]
        phase = np.concatenate([phase, np.zeros(n - phase.size, dtype=int)])
    else:  # runs in any order
        phase = np.repeat(rng.integers(0, 4, n // 20), 20)
    got = prosthesis_features(t, angle, phase)
    assert len(got) > 10 and got == masked_prosthesis_features(t, angle, phase)


def test_target_filter_averages_are_the_means_of_the_last_samples_bit_for_bit() -> None:
    """The filter keeps its window as array rows; its averages are ``np.mean`` of the last ``window``
    samples in their order, exactly, and the targets follow the rule from them (a plain oracle)."""
    rng = np.random.default_rng(11)
    f = TargetFilter(window=10)
    kept: list[tuple[np.ndarray, np.ndarray]] = []
    target = None
    moved = 0
    for _ in range(40):
        peak = rng.normal(0.0, 2.0, 4) + np.array([18.0, 5.0, 60.0, 2.0])
        duration = rng.uniform(0.2, 0.35, 4)
        kept = (kept + [(peak, duration)])[-10:]
        avg_p = np.mean([k[0] for k in kept], axis=0)
        avg_d = np.mean([k[1] for k in kept], axis=0)
        if target is None:
            target = (avg_p, avg_d)
        else:
            tp = np.where(np.abs(avg_p - target[0]) > 1.5, avg_p, target[0])
            td = np.where(np.abs(avg_d - target[1]) > 0.01 * avg_d.sum(), avg_d, target[1])
            moved += int(not (np.array_equal(tp, target[0]) and np.array_equal(td, target[1])))
            target = (tp, td)
        got = f.update(peak, duration)
        assert got[0].tobytes() == target[0].tobytes() and got[1].tobytes() == target[1].tobytes()
    assert moved > 5  # the rule was exercised, not only the first sample


def test_target_filter_duration_threshold_is_one_percent_of_cycle() -> None:
    dur0 = np.array([0.25, 0.375, 0.375, 0.25])  # cycle 1.25 s → 12.5 ms threshold (not 10 ms)
    f = TargetFilter()
    for _ in range(10):
        f.update(np.zeros(4), dur0)
    for _ in range(10):  # 11 ms on STF: more than 1 % of a second, less than 1 % of this cycle
        td = f.update(np.zeros(4), dur0 + np.array([0.011, 0.0, 0.0, 0.0]))[1]
    np.testing.assert_allclose(td, dur0)
    # 20 ms step on SWF: after j samples its average is 2j ms off, the threshold 1 % of the averaged
    # cycle (1.25 s + 1.1 (10 − j) ms + 2j ms): first exceeded at j = 7, to the average 0.389 s.
    for j in range(1, 11):
        td = f.update(np.zeros(4), dur0 + np.array([0.0, 0.0, 0.02, 0.0]))[1]
        expected = dur0[2] if j < 7 else 0.389
        assert td[2] == pytest.approx(expected, abs=1e-12), j
    np.testing.assert_allclose(td[[0, 1, 3]], dur0[[0, 1, 3]])


def test_feature_errors_closed_form() -> None:
    pro = CycleFeatures(0.0, 1.2, (17.0, 6.0, 58.0, 2.0), (0.18, 0.30, 0.36, 0.36))
    tgt = CycleFeatures(-0.6, 1.0, (15.5, 4.0, 61.0, 1.0), (0.15, 0.30, 0.30, 0.25))
    dp, dd = feature_errors(pro, tgt)
    np.testing.assert_allclose(dp, [1.5, 2.0, -3.0, 1.0])
    np.testing.assert_allclose(dd, [2.5, 0.0, 5.0, 55 / 6])  # (D_p − D_t) / 1.2 s × 100
    dp2, dd2 = feature_errors(pro, (np.array(tgt.peak_deg), np.array(tgt.phase_duration_s)))
    np.testing.assert_allclose(dp2, dp)
    np.testing.assert_allclose(dd2, dd)


# ---------------------------------------------------------------------------------------------------
# bad input


def test_bad_input_errors_are_clear() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    a = np.zeros_like(t)
    p = np.zeros(t.shape, dtype=int)
    with pytest.raises(ValueError, match=r"knee_angle_rad has shape \(99,\)"):
        prosthesis_features(t, a[:-1], p)
    with pytest.raises(ValueError, match=r"phase has shape \(50,\)"):
        prosthesis_features(t, a, p[:50])
    bad_t = t.copy()
    bad_t[40] = bad_t[38]
    with pytest.raises(ValueError, match=r"strictly increasing; time\[39\]"):
        intact_features(bad_t, a, [0.1, 0.9])
    for bad in (4, -1, 1.5):
        pb = p.astype(float)
        pb[10] = bad
        with pytest.raises(ValueError, match=r"phase\[10\] = .*integers 0\.\.3"):
            prosthesis_features(t, a, pb)
    a_nan = a.copy()
    a_nan[5] = np.nan
    with pytest.raises(ValueError, match="knee_angle_rad contains non-finite"):
        intact_features(t, a_nan, [0.1, 0.9])
    with pytest.raises(ValueError, match="heel_strike_times must be strictly increasing"):
        intact_features(t, a, [0.5, 0.2])
    with pytest.raises(ValueError, match="smoothing_s"):
        intact_features(t, a, [0.1, 0.9], smoothing_s=-1.0)
    f = TargetFilter()
    with pytest.raises(ValueError, match=r"peak_deg has shape \(3,\)"):
        f.update([1.0, 2.0, 3.0], [0.2] * 4)
    with pytest.raises(ValueError, match="duration_s .* must be positive"):
        f.update([1.0] * 4, [0.2, 0.2, 0.0, 0.2])
    with pytest.raises(ValueError, match="CycleFeatures.peak_deg"):
        CycleFeatures(0.0, 1.0, (1.0, 2.0, 3.0), (0.25,) * 4)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="window"):
        TargetFilter(window=0)


def test_stance_flexion_is_the_first_prominent_peak_not_a_pre_swing_bump() -> None:
    """A gait that flexes the knee in late stance (a bump larger than the stance-flexion peak) and dips at
    toe-off before swinging: the STF peak is the early one (where the prosthesis FSM ends STF), the STE
    trough the mid-stance minimum; the largest drawdown alone would have taken the bump and the dip."""
    pct = np.array([0, 7, 17, 50, 55, 65, 88, 100])
    deg = np.array([7.0, 12.5, 7.8, 21.5, 15.0, 57.0, 3.0, 7.0])
    period, fs = 1.1, 1000.0
    t = np.arange(0.0, 3 * period, 1.0 / fs)
    angle = np.interp((t % period) / period * 100.0, pct, deg)
    hs = np.arange(4) * period
    cycles = intact_features(t, np.radians(angle), hs[hs <= t[-1]])
    assert len(cycles) == 2
    for c in cycles:
        np.testing.assert_allclose(c.peak_deg, (12.5, 7.8, 57.0, 3.0), atol=0.2)
        np.testing.assert_allclose(np.cumsum(c.phase_duration_s)[:3] / period, (0.07, 0.17, 0.65), atol=0.002)
    # Without a prominent first peak (a prominence above every drop) it is the largest drawdown: the bump.
    fallback = intact_features(t, np.radians(angle), hs[hs <= t[-1]], prominence_deg=50.0)
    np.testing.assert_allclose(fallback[0].peak_deg[:2], (21.5, 15.0), atol=0.2)
    with pytest.raises(ValueError, match="prominence_deg"):
        intact_features(t, np.radians(angle), hs[:3], prominence_deg=0.0)
