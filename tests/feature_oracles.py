"""Oracles of the tests: earlier implementations of the feature code, kept here (and only here) so that the
faster ones can be checked against them bit for bit."""

from __future__ import annotations

import numpy as np

from kneecosim.tuner.features import CycleFeatures
from kneecosim.tuner.fsm import NEXT_PHASE, FSMThresholds, leaves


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


def array_refine_phase(phase: np.ndarray, knee_velocity: np.ndarray, load: np.ndarray, thresholds: FSMThresholds,
                       ticks: int) -> np.ndarray:
    """:func:`kneecosim.tuner.fsm.refine_phase` as it was written first: each transition condition evaluated
    over the whole record, each change moved back sample by sample on the arrays."""
    phase = np.asarray(phase).astype(int).copy()
    w = np.asarray(knee_velocity, dtype=float)
    f = np.asarray(load, dtype=float)
    holds = {NEXT_PHASE[ph]: leaves(ph, w, f, thresholds) for ph in range(4)}
    changes = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    for j in changes:
        cond = holds[phase[j]]
        k = j
        while k - 1 >= max(j - ticks, 1) and cond[k - 1] and phase[k - 1] == phase[j - 1]:
            k -= 1
        phase[k:j] = phase[j]
    return phase
