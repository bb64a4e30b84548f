"""Gait events and symmetry indices: synthetic force profiles with known events, hand-computed indices,
and a walk whose two legs run the same knee law (the walker's mirror case)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneecosim.trial import TrialResult
from kneecosim.tuner.gait_events import MEASURES, BilateralStride, LegStride, bilateral_strides, leg_events, stride_near
from kneecosim.tuner.symmetry import (
    INDEX_COLUMNS,
    SYMMETRY_COLUMNS,
    deviation,
    mean_symmetry,
    normalized_difference,
    robinson_si,
    symmetry_ratio,
    symmetry_row,
)

DT = 1e-3


def contact_profile(n: int, spells: list[tuple[int, int]], peak: float = 700.0) -> np.ndarray:
    """A vertical force [N] of ``n`` samples, loaded on each ``[start, end)``: 30 N plus a half-sine of
    ``peak``, so the force is above 20 N from the spell's first sample to its last, and 0 elsewhere."""
    f = np.zeros(n)
    for a, b in spells:
        f[a:b] = 30.0 + peak * np.sin(np.linspace(0.0, np.pi, b - a + 2)[1:-1])
    return f


# ------------------------------------------------------------------------------------------- events

def test_events_are_found_to_the_sample():
    n = 3000
    t = np.arange(n) * DT
    f = contact_profile(n, [(100, 750), (1300, 1950), (2500, n)])
    ev = leg_events(t, f, threshold_n=20.0, min_spell_s=0.0)
    first_above = [i for i in range(1, n) if f[i] > 20.0 and f[i - 1] <= 20.0]
    first_below = [i for i in range(1, n) if f[i] <= 20.0 and f[i - 1] > 20.0]
    np.testing.assert_array_equal(ev.heel_strike_s, t[first_above])
    np.testing.assert_array_equal(ev.toe_off_s, t[first_below])
    assert len(ev.heel_strike_s) == 3 and len(ev.toe_off_s) == 2  # the last spell runs off the record


def test_a_record_starting_in_stance_has_no_heel_strike_there():
    t = np.arange(1000) * DT
    f = np.where(t < 0.3, 500.0, 0.0)
    f[700:] = 500.0
    ev = leg_events(t, f)
    np.testing.assert_array_equal(ev.toe_off_s, [t[300]])
    np.testing.assert_array_equal(ev.heel_strike_s, [t[700]])


def test_chatter_shorter_than_the_minimum_spell_is_merged():
    n = 2000
    t = np.arange(n) * DT
    f = contact_profile(n, [(200, 800), (1400, n)])
    f[203:215] = 0.0  # an impact bounce: 12 ms off the ground just after heel strike
    f[1000:1004] = 40.0  # a 4 ms brush of the floor in swing
    clean = leg_events(t, f, min_spell_s=0.05)
    assert len(clean.heel_strike_s) == 2 and len(clean.toe_off_s) == 1
    assert clean.heel_strike_s[0] == pytest.approx(t[200]) and clean.toe_off_s[0] == pytest.approx(t[800])
    raw = leg_events(t, f, min_spell_s=0.0)
    assert len(raw.heel_strike_s) == 4  # the bounce's return and the brush count when nothing is merged


@pytest.mark.parametrize("kwargs, match", [
    ({"threshold_n": -1.0}, "threshold_n = -1.0"),
    ({"threshold_n": math.nan}, "threshold_n = nan"),
    ({"min_spell_s": -0.1}, "min_spell_s = -0.1"),
])
def test_bad_event_settings_are_named(kwargs, match):
    t = np.arange(10) * DT
    with pytest.raises(ValueError, match=match):
        leg_events(t, np.zeros(10), **kwargs)


def test_bad_signals_are_refused():
    with pytest.raises(ValueError, match="one length"):
        leg_events(np.arange(10.0), np.zeros(9))
    with pytest.raises(ValueError, match="strictly increasing"):
        leg_events(np.array([0.0, 0.1, 0.1]), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        leg_events(np.arange(3.0), np.array([0.0, np.nan, 0.0]))


def test_bilateral_strides_of_a_known_gait():
    """Two legs with hand-placed events and feet moving at known speeds: every measure by hand."""
    n = 5000
    t = np.arange(n) * DT
    # prosthesis: heel strikes at samples 1000, 2200, 3400; toe-offs 1700, 2900 (stance 0.7 s, swing 0.5 s)
    fp = contact_profile(n, [(0, 500), (1000, 1700), (2200, 2900), (3400, 4100)])
    # intact: heel strikes at 400, 1620, 2840; toe-offs 1060, 2280, 3500 (stance 0.66 s, swing 0.56 s)
    fi = contact_profile(n, [(400, 1060), (1620, 2280), (2840, 3500), (4060, 4720)])
    fp[0:500] = 700.0  # the record starts in stance
    xp = 0.3 * np.sin(2 * np.pi * t / 1.2)  # feet swinging about the pelvis, in antiphase
    xi = -0.25 * np.sin(2 * np.pi * t / 1.2)
    strides = bilateral_strides(t, fp, fi, xp, xi, threshold_n=20.0, min_spell_s=0.0)
    p_hs = leg_events(t, fp, 20.0, 0.0).heel_strike_s
    i_hs = leg_events(t, fi, 20.0, 0.0).heel_strike_s
    p_to = leg_events(t, fp, 20.0, 0.0).toe_off_s
    i_to = leg_events(t, fi, 20.0, 0.0).toe_off_s
    assert [s.start_s for s in strides] == pytest.approx(p_hs[:2])
    for s, (h0, h1) in zip(strides, zip(p_hs[:-1], p_hs[1:], strict=False), strict=True):
        to = p_to[(p_to > h0) & (p_to < h1)][0]
        hi = i_hs[(i_hs > h0) & (i_hs < h1)][0]
        hi0 = i_hs[i_hs < h0][-1]
        toi = i_to[(i_to > hi0) & (i_to < hi)][0]
        j, m = int(round(h0 / DT)), int(round(hi / DT))
        assert s.prosthesis == LegStride(to - h0, h1 - to, h0 - hi0, xp[j] - xi[j])
        assert s.intact == LegStride(toi - hi0, hi - toi, hi - h0, xi[m] - xp[m])
    assert strides[0].prosthesis.stance_time == pytest.approx(0.7)
    assert strides[0].intact.swing_time == pytest.approx(0.56)
    assert stride_near(strides, strides[1].start_s + 0.004) is strides[1]
    assert stride_near(strides, 10.0) is None


# ------------------------------------------------------------------------------------------ indices

def test_indices_match_hand_computed_values():
    # p = 1.1, i = 0.9: SI = 0.2 / 1.0 · 100 = 20 %, ratio = 11/9, (i − p)/(i + p) = −0.2 / 2 = −0.1
    assert robinson_si(1.1, 0.9) == pytest.approx(20.0)
    assert symmetry_ratio(1.1, 0.9) == pytest.approx(11 / 9)
    assert normalized_difference(1.1, 0.9) == pytest.approx(-0.1)
    assert robinson_si(0.5, 0.5) == 0.0 and symmetry_ratio(0.5, 0.5) == 1.0 and normalized_difference(0.5, 0.5) == 0.0
    rng = np.random.default_rng(3)
    for p, i in rng.uniform(0.2, 2.0, (50, 2)):
        assert normalized_difference(p, i) == pytest.approx(-robinson_si(p, i) / 200.0)
    assert math.isnan(robinson_si(0.0, 0.0)) and math.isnan(symmetry_ratio(1.0, 0.0))
    assert math.isnan(normalized_difference(math.nan, 1.0))


def test_symmetry_row_and_its_mean():
    a = BilateralStride(0.0, 1.2, LegStride(0.70, 0.50, 0.60, 0.60), LegStride(0.66, 0.54, 0.60, 0.50))
    b = BilateralStride(1.2, 1.2, LegStride(0.80, 0.48, 0.62, 0.62), LegStride(0.60, 0.56, 0.58, 0.52))
    ra, rb = symmetry_row(a), symmetry_row(b)
    assert tuple(ra) == SYMMETRY_COLUMNS
    assert ra["stance_time_prosthesis_s"] == 0.70 and ra["step_length_intact_m"] == 0.50
    assert ra["sym_si_stance_time"] == pytest.approx(100 * 0.04 / 0.68)
    assert ra["sym_ratio_step_length"] == pytest.approx(1.2)
    assert ra["sym_nd_swing_time"] == pytest.approx(0.04 / 1.04)
    m = mean_symmetry([ra, rb])
    # the index of the means, not the mean of the indices
    assert m["sym_si_stance_time"] == pytest.approx(robinson_si(0.75, 0.63))
    assert m["sym_si_stance_time"] != pytest.approx(0.5 * (ra["sym_si_stance_time"] + rb["sym_si_stance_time"]))
    blank = symmetry_row(None)
    assert all(math.isnan(v) for v in blank.values())
    assert mean_symmetry([ra, blank])["sym_si_stance_time"] == pytest.approx(ra["sym_si_stance_time"])
    np.testing.assert_allclose(deviation("ratio", [0.9, 1.2]), [0.1, 0.2])
    assert {c.split("_", 2)[2] for c in INDEX_COLUMNS} == set(MEASURES)


# --------------------------------------------------------------------------------------- the walker

def mirror_walk(fmu_dir: Path, controller_step: float):
    """The nominal subject with the prosthesis running the intact knee's own law: the nominal impedance
    (the intact knee's table), the command straight on the knee (no actuator, so no compensation), the
    intact knee's torque limit, at ``controller_step``."""
    from kneecosim.walk import walk

    return walk(fmu_dir, 20, actuator=None, torque_limit=150.0, compensation=False, controller_step=controller_step)


def test_a_mirror_walk_is_symmetric_within_its_cycle_to_cycle_noise(fmu_dir):
    """At the walker's 1 kHz the prosthesis runs the intact knee's impedance like the human does: every
    index is within three cycle-to-cycle SDs of perfect symmetry. At the prosthesis's 100 Hz it is not
    (the sampling alone makes the legs differ), which shows the test can fail."""
    fast = mirror_walk(fmu_dir, 1e-3).gait.iloc[3:]  # after the start-up transient
    assert len(fast) >= 15
    for c in INDEX_COLUMNS:
        x = fast[c].to_numpy()
        index = c.split("_")[1]
        assert np.all(np.isfinite(x)), c
        assert deviation(index, x.mean()) <= 3 * x.std(ddof=1) + 1e-9, (c, x.mean(), x.std(ddof=1))
    si = fast[[c for c in INDEX_COLUMNS if c.startswith("sym_si_")]]
    assert float(si.abs().mean().max()) < 0.5  # [%]
    slow = mirror_walk(fmu_dir, 1e-2).gait.iloc[3:]
    outside = [c for c in INDEX_COLUMNS
               if deviation(c.split("_")[1], slow[c].mean()) > 3 * slow[c].std(ddof=1)]
    assert outside, "the 100 Hz prosthesis should break the mirror"


# ---------------------------------------------------------------------------------- trials, reports

def synthetic_trial(values: list[float], column: str = "sym_si_step_length") -> TrialResult:
    """A trial whose updates carry ``values`` of one index (one per update, in the four phase rows)."""
    rows = [{"k": k, "phase": ph, column: v} for k, v in enumerate(values) for ph in ("STF", "STE", "SWF", "SWE")]
    return TrialResult(updates=pd.DataFrame(rows), summary={})


def test_report_statistics_pool_the_first_and_last_updates_and_test_their_distances():
    from scipy import stats

    from kneecosim.first_last import per_update_means
    from kneecosim.symmetry_report import pooled_symmetry, symmetry_markdown, symmetry_stats

    a = synthetic_trial([10.0, -8.0, 6.0, 5.0, 4.0, 3.0, 2.0, 2.0, 1.0, 1.0, 0.5, -0.5, 0.2, 0.1])
    b = synthetic_trial([12.0, 9.0, math.nan, 7.0])  # short: first and last overlap; a NaN update is left out
    pooled = pooled_symmetry([a, b])
    first, last = pooled["sym_si_step_length"]
    np.testing.assert_array_equal(first, [10.0, -8.0, 6.0, 5.0, 4.0, 3.0, 2.0, 2.0, 1.0, 1.0, 12.0, 9.0, 7.0])
    np.testing.assert_array_equal(last, [4.0, 3.0, 2.0, 2.0, 1.0, 1.0, 0.5, -0.5, 0.2, 0.1, 12.0, 9.0, 7.0])
    row = symmetry_stats(pooled).set_index(["measure", "symmetry_index"]).loc[("step_length", "si")]
    assert row["mean_first"] == pytest.approx(first.mean()) and row["sd_last"] == pytest.approx(last.std(ddof=1))
    assert row["deviation_first"] == pytest.approx(np.abs(first).mean())
    assert row["p"] == pytest.approx(stats.f_oneway(np.abs(first), np.abs(last)).pvalue)
    stance = symmetry_stats(pooled).set_index(["measure", "symmetry_index"]).loc[("stance_time", "si")]
    assert stance["n_first"] == 0 and math.isnan(stance["mean_first"]) and math.isnan(stance["p"])
    assert "| step length | Robinson SI [%] |" in symmetry_markdown(symmetry_stats(pooled))
    assert per_update_means(a.updates, "sym_si_step_length")[1] == pytest.approx(np.mean(last[:10]))


def test_a_real_trial_records_symmetry_at_every_update(fmu_dir, policy_file):
    """One tuning trial in the full co-simulation: every update has both legs' measures and indices, the
    same in its four phase rows, consistent with each other, and the summary holds their first/last means."""
    from kneecosim.trial import run_trial
    from kneecosim.tuner.tuning import Policy, TuningConfig

    result = run_trial(fmu_dir, 3, policy=Policy.load(policy_file), config=TuningConfig(max_updates=14))
    u = result.updates
    assert set(SYMMETRY_COLUMNS) <= set(u.columns)
    per_k = u.groupby("k")[list(SYMMETRY_COLUMNS)].nunique(dropna=False)
    assert (per_k == 1).all().all()  # one value per update
    one = u.drop_duplicates("k")
    assert one[list(SYMMETRY_COLUMNS)].notna().all(axis=1).mean() >= 0.9
    np.testing.assert_allclose(one["sym_si_stance_time"],
                               [robinson_si(p, i) for p, i in zip(one["stance_time_prosthesis_s"],
                                                                  one["stance_time_intact_s"], strict=True)])
    # a prosthesis stride's stance and swing add up to its gait cycle (events at 20 N, the FSM's at 60 N)
    cycle = u[u["phase"] == "STF"].drop_duplicates("k")
    total = one["stance_time_prosthesis_s"] + one["swing_time_prosthesis_s"]
    assert total.between(0.9, 1.5).all()
    assert np.isfinite(cycle["duration_prosthesis_s"]).all()
    s = result.summary
    v = one["sym_si_step_length"].to_numpy()
    assert s["sym_si_step_length_initial"] == pytest.approx(np.nanmean(v[:10]))
    assert s["sym_si_step_length_final"] == pytest.approx(np.nanmean(v[-10:]))


def test_walk_writes_and_prints_the_symmetry_and_checks_its_threshold(fmu_dir, tmp_path, capsys):
    from kneecosim.cli import main

    assert main(["walk", "--cycles", "6", "--fmus", str(fmu_dir), "--out", str(tmp_path / "w")]) == 0
    gait = pd.read_parquet(tmp_path / "w" / "gait.parquet")
    assert set(SYMMETRY_COLUMNS) <= set(gait.columns)
    assert gait["sym_si_step_length"].notna().sum() >= 4
    out = capsys.readouterr().out
    assert "gait symmetry over" in out and "step_length" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("stance_time") and "[s]" in x)
    assert f"{gait['stance_time_prosthesis_s'].mean():.3f}" in line
    assert main(["walk", "--cycles", "2", "--fmus", str(fmu_dir), "--grf-threshold", "-5",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "--grf-threshold -5.0 must be a finite force >= 0 N" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()  # refused before anything is written
