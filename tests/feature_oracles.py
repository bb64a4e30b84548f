"""Oracles of the tests: earlier implementations of the feature code, kept here (and only here) so that the
faster ones can be checked against them bit for bit."""

from __future__ import annotations

import numpy as np

from kneecosim.tuner.features import CycleFeatures


def masked_prosthesis_features(time: np.ndarray, knee_angle_rad: np.ndarray, phase: np.ndarray) -> list[CycleFeatures]:
    """:func:`kneecosim.tuner.features.prosthesis_features` without smoothing as it was written first: every
    cycle's phases by a mask each (no input checks: the inputs are valid)."""
    t = np.asarray(time, dtype=float)
    p = np.asarray(phase).astype(int)
    deg = np.rad2deg(np.asarray(knee_angle_rad, dtype=float))
    strikes = np.flatnonzero((p[1:] == 0) & (p[:-1] != 0)) + 1
    dt = np.diff(t)
    cycles = []
    for s, e in zip(strikes[:-1], strikes[1:], strict=True):
        ph, ang, w = p[s:e], deg[s:e], dt[s:e]
        peaks, durations = [], []
        for k in range(4):
            mask = ph == k
            if not mask.any():
                break
            peaks.append(float(ang[mask].max() if k in (0, 2) else ang[mask].min()))
            durations.append(float(w[mask].sum()))
        else:
            cycles.append(CycleFeatures(float(t[s]), float(t[e] - t[s]), tuple(peaks), tuple(durations)))
    return cycles
