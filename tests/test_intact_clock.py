"""The intact leg's tracking clock (models/human_controller.py, _intact_clock): with ``track_wait`` = 1 it is the
time since the intact heel strike over the period; below 1 it waits there for the prosthesis heel strike, then
runs on from it, continuously."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from kneecosim.models.human_controller import _intact_clock

PERIOD = 1.2


def clock(ts_l: float, ts_r: float, wait: float) -> float:
    p = {"track_period": ca.DM(PERIOD), "track_wait": ca.DM(wait)}
    return float(ca.DM(_intact_clock(ca.DM(ts_l), ca.DM(ts_r), p)))


@pytest.mark.parametrize("ts_r", [0.1, 0.5, 5.0])
def test_without_waiting_the_clock_is_the_time_since_the_intact_strike(ts_r):
    for ts_l in (0.0, 0.3, 0.9, 1.1, 2.0):
        assert clock(ts_l, ts_r, 1.0) == pytest.approx(min(ts_l / PERIOD, 1.0))


def test_the_clock_waits_for_the_other_strike_and_runs_on_from_it_continuously():
    wait, h = 0.5, 1e-3
    # the prosthesis foot last struck before the intact one (ts_r > ts_l): the clock holds at the wait
    assert clock(0.7, 1.3, wait) == pytest.approx(wait)
    assert clock(0.3, 0.9, wait) == pytest.approx(0.3 / PERIOD)  # before the wait it runs as its own
    # a late prosthesis strike at ts_l = 0.8 s: the clock goes on from the wait, not from 0.8/period
    t_strike = 0.8
    phis = [clock(t_strike + k * h, k * h if k >= 0 else 9.9, wait) for k in range(-3, 400)]
    assert np.max(np.abs(np.diff(phis))) <= h / PERIOD + 1e-12
    assert phis[3] == pytest.approx(wait) and phis[-1] == pytest.approx(wait + 399 * h / PERIOD)
    # an early prosthesis strike (before the wait): the intact clock is its own
    assert clock(0.4, 0.1, wait) == pytest.approx(0.4 / PERIOD)


def anchored(ts_l: float, ts_r: float, anchor: float, target: float = 0.5) -> tuple[float, float]:
    from kneecosim.models.human_controller import _anchored_clock

    p = {"track_period": ca.DM(PERIOD), "track_wait": ca.DM(1.0), "track_anchor": ca.DM(anchor),
         "timing_target": ca.DM(target)}
    phi, period = _anchored_clock(ca.DM(ts_l), ca.DM(ts_r), p, ca.DM(PERIOD))
    return float(ca.DM(phi)), float(ca.DM(period))


def test_unanchored_clock_is_the_intact_clock_and_its_period():
    for ts_l, ts_r in ((0.3, 0.9), (0.8, 0.1), (1.5, 0.7)):
        assert anchored(ts_l, ts_r, 0.0) == (clock(ts_l, ts_r, 1.0), PERIOD)


def test_anchored_clock_runs_from_the_prosthesis_strike_to_the_end_over_the_other_half():
    """Fully anchored: from the prosthesis strike at ts_l = 0.72 s (φ = 0.6) the clock runs linearly to 1 over
    (1 − 0.5)·1.2 s, continuously at the strike, at the rate 0.4 / 0.6 s (a period of 1.5 s)."""
    t_strike = 0.72
    assert anchored(t_strike, 0.0, 1.0)[0] == pytest.approx(0.6)
    assert anchored(t_strike + 0.3, 0.3, 1.0) == pytest.approx((0.8, 1.5))
    assert anchored(t_strike + 0.6, 0.6, 1.0)[0] == pytest.approx(1.0)
    assert anchored(t_strike + 2.0, 2.0, 1.0)[0] == pytest.approx(1.0)
    # before the prosthesis strikes (it last struck before the intact leg) the clock is the intact leg's own
    assert anchored(0.3, 0.9, 1.0) == pytest.approx((0.3 / PERIOD, PERIOD))
    # half anchored: the mean of the two clocks
    own = clock(t_strike + 0.3, 0.3, 1.0)
    assert anchored(t_strike + 0.3, 0.3, 0.5)[0] == pytest.approx(0.5 * (own + 0.8))


# ------------------------------------------------------------------------------- the thigh's phase (track_thigh)
THIGH_P = {"thigh_phase_scale": 1.0, "thigh_phase_centre": 0.0, "thigh_phase_rate_min": 0.5,
           "thigh_phase_rate_max": 2.0}


def normative_thigh(phi: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The normative thigh angle [rad] and its rate [rad/s] over a stride of ``period`` s (the curve the controller
    plays, :func:`~kneecosim.models.human_controller.normative_expr`)."""
    from kneecosim.models.human_controller import normative_expr

    theta, dtheta = normative_expr("hip", ca.DM(phi))
    return np.asarray(theta).ravel(), np.asarray(dtheta).ravel() / period


def walk_thigh_phase(theta: np.ndarray, omega: np.ndarray, h: float, period: float, start: float = 0.0,
                     **params: float) -> np.ndarray:
    from kneecosim.models.human_controller import _thigh_phase

    x = ca.SX.sym("x", 4)
    step = ca.Function("step", [x], [_thigh_phase(x[0], x[1], x[2], x[3], THIGH_P | params, h, period)])
    phase, out = start, []
    for k in range(len(theta)):
        phase = float(step([phase, k * h, theta[k], omega[k]]))
        out.append(phase)
    return np.array(out)


def test_the_normative_thighs_own_motion_gives_its_cycle_phase():
    """A known answer: on the normative thigh trajectory the phase from its portrait is the cycle fraction, within
    0.07 (the least turning stretch, from the thigh's peak to early stance, moves on time at half the clock's rate),
    advances monotonically and ends a stride between 0.85 and 1."""
    period, n = 1.2, 1200
    phi = np.arange(n) / n
    theta, omega = normative_thigh(phi, period)
    out = walk_thigh_phase(theta, omega, period / n, period)
    assert np.all(np.diff(out) >= 0)
    assert np.max(np.abs(out - phi)) < 0.07 and np.sqrt(np.mean((out - phi) ** 2)) < 0.04
    assert 0.85 < out[-1] <= 1.0
    # a thigh that strides 1.5 times as fast as the clock, with the portrait's rate axis scaled to it
    # (thigh_phase_scale), is at each posture at that posture's phase: the phase follows the thigh, not the time
    # (within the clock-rate limits, where the portrait turns)
    quick = np.arange(n * 2 // 3) / (n * 2 // 3)
    fast = walk_thigh_phase(*normative_thigh(quick, period / 1.5), period / n, period, thigh_phase_scale=1 / 1.5)
    mid = (quick > 0.2) & (quick < 0.8)
    assert np.max(np.abs(fast[mid] - quick[mid])) < 0.07
    assert np.max(np.abs(fast[mid] - quick[mid] / 1.5)) > 0.1  # and not at the clock's


def test_the_thigh_phase_restarts_at_heel_strike_never_runs_back_and_never_leaps():
    from kneecosim.models.human_controller import _thigh_phase

    x = ca.SX.sym("x", 4)
    period, h = 1.2, 1e-3
    step = ca.Function("s", [x], [_thigh_phase(x[0], x[1], x[2], x[3], THIGH_P, h, period)])
    theta, omega = normative_thigh(np.array([0.3, 0.85]), period)
    # mid-stance, latched at 0.4: a thigh that swings back to an earlier posture does not move the phase back
    assert float(step([0.4, 0.5, theta[0], omega[0]])) == pytest.approx(0.4 + 0.5 * h / period)
    # a heel strike (time since it 0) restarts it, and a portrait still at the stride's end is not the new stride
    assert float(step([0.97, 0.0, theta[1], omega[1]])) == pytest.approx(0.5 * h / period)
    # at most twice the clock's rate, however far ahead the portrait is
    assert float(step([0.25, 0.3, theta[0], omega[0]])) == pytest.approx(0.25 + 2 * h / period)
