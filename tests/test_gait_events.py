"""The one heel-strike rule (:func:`kneecosim.tuner.gait_events.contact_events`) and the one cycle-pairing rule
(:func:`kneecosim.tuner.gait_events.half_cycle_partner`) give, on recorded walks, what each former finder and
pairing gave; the former implementations are kept here verbatim as oracles (``docs/gait-events.md``)."""

from __future__ import annotations

import numpy as np
import pytest

from kneecosim import signals as S
from kneecosim.trial import BASE_STEP, CONTROLLER_STEP, knee_cycles, record_strides
from kneecosim.tuner.features import heel_strike_times, pair_cycles, toe_off_times
from kneecosim.tuner.fsm import FSMThresholds, refine_phase
from kneecosim.tuner.gait_events import (
    DEFAULT_THRESHOLD_N,
    contact_events,
    leg_events,
    stance_entries,
)
from kneecosim.walk import walk

TH = FSMThresholds()
TICKS = round(CONTROLLER_STEP / BASE_STEP)


@pytest.fixture(scope="module", params=["walker", "walker_feet"])
def recorded(request, fmu_dir) -> dict[str, np.ndarray]:
    ts = walk(fmu_dir, 10, walker=request.param).timeseries
    return {c: ts[c].to_numpy() for c in ts.columns}


# ------------------------------------------------------------------------------------ the former finders


def former_heel_strike_times(t, f, threshold, min_interval_s=0.3):
    """features.heel_strike_times before the one rule: interpolated rises, 0.3 s apart at least."""
    i = np.flatnonzero((f[:-1] < threshold) & (f[1:] >= threshold))
    times = t[i] + (threshold - f[i]) / (f[i + 1] - f[i]) * (t[i + 1] - t[i])
    kept: list[float] = []
    for tt in times:
        if not kept or tt - kept[-1] >= min_interval_s:
            kept.append(float(tt))
    return np.array(kept)


def former_toe_off_times(t, f, threshold, min_interval_s=0.3):
    return former_heel_strike_times(t, -f, -threshold, min_interval_s)


def former_stance_entries(phase):
    """normative.stance_entries and the inline finder of features.prosthesis_features."""
    return np.flatnonzero((phase[1:] == 0) & (phase[:-1] != 0)) + 1


def former_pair_cycles(prosthesis, intact, tolerance=0.25):
    if not intact:
        return []
    starts = np.array([c.start_s for c in intact])
    pairs = []
    for c in prosthesis:
        wanted = c.start_s - 0.5 * c.duration_s
        k = int(np.argmin(np.abs(starts - wanted)))
        if abs(starts[k] - wanted) <= tolerance * c.duration_s:
            pairs.append((c, intact[k]))
    return pairs


def former_bilateral_pairs(p_hs, i_hs):
    """bilateral_strides' former pairing: the intact stride in progress at the prosthesis heel strike, ending
    inside the prosthesis stride."""
    out = []
    for s0, s1 in zip(p_hs[:-1], p_hs[1:], strict=True):
        inside = i_hs[(i_hs > s0) & (i_hs < s1)]
        prev = i_hs[i_hs < s0]
        if inside.size and prev.size:
            out.append((float(s0), float(prev[-1]), float(inside[0])))
    return out


# ------------------------------------------------------------------------------------ heel strikes


@pytest.mark.parametrize("side", ["r", "l"])
@pytest.mark.parametrize("every", [1, 10])  # the record's 1 kHz, and the human mode's 100 Hz
def test_the_one_rule_gives_the_former_force_threshold_strikes_and_toe_offs(recorded, side, every):
    t, f = recorded["time"][::every], recorded[S.leg(S.GRF_Y, side)][::every]
    hs = heel_strike_times(t, f, TH.grf_on)
    assert hs.size >= 9
    np.testing.assert_array_equal(hs, former_heel_strike_times(t, f, TH.grf_on))
    np.testing.assert_array_equal(toe_off_times(t, f, TH.load_swing), former_toe_off_times(t, f, TH.load_swing))


@pytest.mark.parametrize("fsm, side", [(S.CONTROLLER, "r"), (S.INTACT_PHASE, "l")])
def test_the_fsms_heel_strikes_are_the_one_rule_at_its_threshold(recorded, fsm, side):
    """The FSM calls a heel strike online (``leaves``, at the 100 Hz tick); dated back (``refine_phase``) its
    strikes are the samples the one rule finds at ``grf_on`` with ``t_min_phase`` as the shortest spell."""
    t, f = recorded["time"], recorded[S.leg(S.GRF_Y, side)]
    phase = recorded[S.phase(fsm)]
    np.testing.assert_array_equal(stance_entries(phase), former_stance_entries(phase))
    refined = stance_entries(refine_phase(phase, recorded[S.leg(S.KNEE_VELOCITY, side)], f, TH, TICKS))
    strikes, _ = contact_events(t, f, TH.grf_on, TH.t_min_phase)
    # The FSM's first STF entry may be its start-up (a walk that starts with the foot loaded enters STF once
    # SWE has lasted t_min_phase): the record's first spell has no event, so compare from its first strike on.
    refined = refined[refined >= strikes[0]]
    assert refined.size >= 9
    np.testing.assert_array_equal(refined, strikes[:refined.size])
    raw = stance_entries(phase)
    raw = raw[raw >= strikes[0]]
    lag = raw - strikes[:raw.size]
    assert np.all((lag >= 0) & (lag <= TICKS))  # online, the FSM calls it at its next tick


def test_the_gait_events_are_the_one_rule_at_20_n(recorded):
    t, f = recorded["time"], recorded[S.GRF_R_Y]
    ev = leg_events(t, f)
    strikes, offs = contact_events(t, f, DEFAULT_THRESHOLD_N)
    np.testing.assert_array_equal(ev.heel_strike_s, t[strikes])
    np.testing.assert_array_equal(ev.toe_off_s, t[offs])
    # at 20 N the strikes come at most a few samples before the FSM's 60 N ones, never after
    at60, _ = contact_events(t, f, TH.grf_on, TH.t_min_phase)
    lead = at60 - strikes[:at60.size]
    assert np.all((lead >= 0) & (lead <= 20))


def test_a_brush_of_the_floor_in_swing_no_longer_takes_the_heel_strikes_place():
    """Where the one rule and the former interpolated finder part: the former kept the first rise and dropped
    any within 0.3 s after it, so a 20 ms brush in late swing hid the heel strike 0.1 s later."""
    t = np.arange(0.0, 3.0, 0.001)
    f = np.where((t % 1.0) < 0.6, 500.0, 0.0)  # stance 0.6 s, swing 0.4 s
    f[(t > 1.88) & (t < 1.90)] = 100.0  # a brush 0.12 s before the heel strike at 2.0 s
    assert np.allclose(heel_strike_times(t, f, TH.grf_on), [1.0, 2.0], atol=1e-3)
    assert np.allclose(former_heel_strike_times(t, f, TH.grf_on), [1.0, 1.88], atol=1e-3)


# ------------------------------------------------------------------------------------ pairing


def test_the_one_pairing_rule_gives_the_former_pairs_of_the_knees_and_of_the_strides(recorded):
    pros, intact = knee_cycles(recorded, TH, TICKS)
    assert len(pros) >= 8
    new, old = pair_cycles(pros, intact), former_pair_cycles(pros, intact)
    assert [(p.start_s, i.start_s) for p, i in new] == [(p.start_s, i.start_s) for p, i in old]
    t = recorded["time"]
    p_ev, i_ev = leg_events(t, recorded[S.GRF_R_Y]), leg_events(t, recorded[S.GRF_L_Y])
    p_hs = p_ev.heel_strike_s
    ends = dict(zip(p_hs[:-1], p_hs[1:], strict=True))

    def has_off(offs, a, b):
        return bool(((offs > a) & (offs < b)).any())

    former = {s0: (h0, h1) for s0, h0, h1 in former_bilateral_pairs(p_hs, i_ev.heel_strike_s)
              if has_off(p_ev.toe_off_s, s0, ends[s0]) and has_off(i_ev.toe_off_s, h0, h1)}
    strides = record_strides(recorded)
    assert len(strides) >= 8
    assert [s.start_s for s in strides] == sorted(former)
    for s in strides:
        h0, h1 = former[s.start_s]
        assert s.prosthesis.step_time == s.start_s - h0 and s.intact.step_time == h1 - s.start_s
