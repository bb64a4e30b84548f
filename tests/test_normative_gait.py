"""The normative gait table (models/normative_gait.py) and the 7-segment walker's normative measures and cost
(kneecosim.tools.gait_search): a synthetic walk made of the normative curves themselves must read as the
normative gait, and a walk that differs from it must be measured as differing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.models.gait_reference import knee_trajectory
from kneecosim.models.normative_gait import ANKLE, BANDS, HIP, KNEE
from kneecosim.tools.gait_search import Trial, normative_cost, normative_measures

CYCLE = 1.1  # [s]
BW = 700.0  # [N]


def _walk(knee_offset_deg: float = 0.0, stance: float = 0.61, cycles: int = 26) -> Trial:
    """``cycles`` gait cycles at 1 ms of a left leg following the normative curves (the knee shifted by
    ``knee_offset_deg``), with the FSM in stance for ``stance`` of each cycle and a double-hump vertical
    force; the pelvis moves at 1.2 m/s."""
    t = np.arange(round(cycles * CYCLE / 1e-3)) * 1e-3
    pct = 100.0 * np.mod(t / CYCLE, 1.0)
    rad = math.pi / 180.0
    phase = np.select([pct < 12.0, pct < 100.0 * stance, pct < 73.0], [0.0, 1.0, 2.0], 3.0)
    # two humps of 1.15 BW at 15 % and 48 %, a 0.75 BW valley between, zero in swing
    s = pct / (100.0 * stance)
    grf = BW * np.interp(s, [0.0, 0.1, 0.25, 0.5, 0.79, 0.92, 1.0], [0.0, 0.8, 1.15, 0.75, 1.15, 0.6, 0.0],
                         right=0.0)
    signals = {
        "hip_l": HIP.mean(pct) * rad,
        "knee_l": (KNEE.mean(pct) + knee_offset_deg) * rad,
        "ankle_l": ANKLE.mean(pct) * rad,
        "grf_l_y": grf,
        "human_phase_l": phase,
        "human_phase_r": np.roll(phase, round(CYCLE / 2e-3)),  # half a cycle apart
        "knee_r": np.roll(KNEE.mean(pct) * rad, round(CYCLE / 2e-3)),
        "pelvis_tx": 1.2 * t,
    }
    return Trial(t, signals, fallen=False, fall_time=math.nan, cycles=cycles, body_weight=BW)


def test_the_tables_are_periodic_and_their_peaks_are_where_the_sources_put_them():
    pct = np.arange(0.0, 100.0, 0.5)
    for joint in (HIP, KNEE, ANKLE):
        assert joint.mean(np.array([0.0]))[0] == pytest.approx(joint.mean(np.array([100.0]))[0])
        assert np.all((joint.sd(pct) > 2.0) & (joint.sd(pct) < 8.0))
    knee = KNEE.mean(pct)
    # the knee table is the one the actuator's reference trajectory uses (one implementation)
    np.testing.assert_allclose(knee, np.degrees(knee_trajectory(pct / 100.0, cycle_duration=1.0).angle))
    assert 60.0 <= knee.max() <= 63.0 and 70.0 <= pct[knee.argmax()] <= 75.0
    ankle = ANKLE.mean(pct)
    assert -20.0 <= ankle.min() <= -15.0 and 60.0 <= pct[ankle.argmin()] <= 68.0
    hip = HIP.mean(pct)
    assert hip.max() - hip.min() == pytest.approx(35.0, abs=3.0)
    assert {b.name for b in BANDS} >= {"knee_rms", "ankle_rms", "stance_share", "grf_valley", "cadence"}


def test_a_walk_on_the_normative_curves_meets_every_band():
    nm = normative_measures(_walk(), skip=3, count=20)
    v = nm.values
    assert nm.cycles == 20
    assert v["knee_rms"] < 0.5 and v["ankle_rms"] < 0.5 and v["hip_shape_rms"] < 0.5
    assert v["stance_share"] == pytest.approx(61.0, abs=0.5)
    assert v["knee_stance_peak"] == pytest.approx(19.0, abs=0.5)
    assert v["knee_stance_peak_at"] == pytest.approx(15, abs=1)
    assert v["knee_swing_peak"] == pytest.approx(62.0, abs=0.5) and 72 <= v["knee_swing_peak_at"] <= 74
    assert v["ankle_pushoff"] == pytest.approx(18.0, abs=0.5)
    assert v["grf_first_peak"] == pytest.approx(1.15, abs=0.01) and v["grf_valley"] == pytest.approx(0.75, abs=0.02)
    assert v["grf_second_peak"] == pytest.approx(1.15, abs=0.01) and v["grf_second_peak_at"] == pytest.approx(48, abs=1)
    assert v["speed"] == pytest.approx(1.2, abs=1e-3)
    assert v["cadence"] == pytest.approx(120.0 / CYCLE, rel=1e-3)
    assert all(nm.in_band().values()), nm.values
    assert v["prosthesis_knee_swing_peak"] == pytest.approx(v["knee_swing_peak"], abs=0.5)
    cost, _ = normative_cost(_walk(), t_end=30.0)
    assert cost == pytest.approx(0.0, abs=1e-9)


def test_a_walk_off_the_normative_curves_is_measured_and_costs():
    off = normative_measures(_walk(knee_offset_deg=10.0, stance=0.68), skip=3, count=20)
    assert off.values["knee_rms"] == pytest.approx(10.0, abs=0.2)
    assert off.values["stance_share"] == pytest.approx(68.0, abs=0.5)
    assert not off.in_band()["knee_rms"] and not off.in_band()["stance_share"]
    cost, _ = normative_cost(_walk(knee_offset_deg=10.0, stance=0.68), t_end=30.0)
    assert cost > 4.0 * math.log1p(1.0)
    # a prosthesis leg that strikes twice per intact stride (bouncing through its FSM) costs
    limp = _walk()
    limp.signals["human_phase_r"] = np.where(np.mod(limp.time / (CYCLE / 2), 1.0) < 0.6, 0.0, 2.0)
    assert normative_cost(limp, t_end=30.0)[0] > 4.0
    # a prosthesis knee flinging far beyond the intact one's swing peak costs
    fling = _walk()
    fling.signals["knee_r"] = fling.signals["knee_r"] * 1.8
    assert normative_cost(fling, t_end=30.0)[0] > 4.0
    # a walk too short to measure costs as if every measure were far outside its band
    short, nm = normative_cost(_walk(cycles=2), t_end=30.0)
    assert not np.isfinite(nm.values["knee_rms"]) and short > cost


def test_the_pushoff_term_charges_an_early_or_small_second_peak_only():
    """``gait_search --pushoff``: nothing for a person's hump (1.15 BW at 48 %), more the earlier or smaller it is,
    and an unmeasured one as a bad one."""
    from kneecosim.tools.gait_search import pushoff_cost

    person = normative_measures(_walk(), skip=3, count=20).values
    assert pushoff_cost(person) == 0.0
    early = person | {"grf_second_peak_at": 37.0}
    earlier = person | {"grf_second_peak_at": 33.0}
    small = person | {"grf_second_peak": 0.9}
    assert 0.0 < pushoff_cost(early) < pushoff_cost(earlier)
    assert pushoff_cost(small) == pytest.approx(4.0 * math.log1p(1.0))
    assert pushoff_cost({}) > pushoff_cost(earlier)
