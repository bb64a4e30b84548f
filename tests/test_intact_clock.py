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
