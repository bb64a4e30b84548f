"""What a fixed FSM-IC table does on a walker: the prosthesis's feature errors against its intact partner, where in
the intact stride it strikes, its landing force, the two double supports and the STF durations
(:func:`mirror_errors`), and their mirror score in tolerance units (:func:`score`). The searches that use them are
:mod:`kneecosim.tools.mirror_bound` (tables, feet) and :mod:`kneecosim.tools.gait_search` (gaits)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim import signals as S
from kneecosim.cosim.component import ComponentError
from kneecosim.models.phases import STE, SWF
from kneecosim.trial import GaitCycles, WalkerFell
from kneecosim.tuner.gait_events import contact_events, phase_entries, stance_entries
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.walk import GRAVITY, walker_mass


@dataclass(frozen=True)
class MirrorErrors:
    """Mean feature errors of a fixed table over its walked cycles: (4, 2), [deg, %], rows STF..SWE; None: fell."""

    mean: np.ndarray | None
    cycles: int
    peak_grf_bw: tuple[float, float] = (math.nan, math.nan)
    """The largest vertical force on the prosthesis and the intact foot over the walk after warm-up [body weights]."""
    strike_phase: float = math.nan
    """Where in the intact leg's stride the prosthesis heel strikes, mean over the walk [fraction of the stride, 0.5:
    symmetric step timing]."""
    double_support_s: tuple[float, float] = (math.nan, math.nan)
    """The two double supports as the FSMs see them, mean over the walk [s]: from the prosthesis heel strike to the
    intact leg's toe-off, and from the intact heel strike to the prosthesis's toe-off (:func:`double_supports`)."""
    stance_flexion_s: tuple[float, float] = (math.nan, math.nan)
    """The prosthesis's and the intact knee's STF durations, mean over the paired cycles [s]."""


def mirror_errors(fmu_dir: Path, table: ImpedanceTable, walker: str, cycles: int = 4,
                  walker_parameters: dict[str, float] | None = None,
                  bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> MirrorErrors:
    """Walk ``table`` fixed on ``walker`` (actuator FMU in the loop; the tuner's two warm-up strikes first;
    ``walker_parameters``: FMU parameters, SI; ``bounds``: the controller's envelope) and average the feature errors
    of ``cycles`` paired cycles; ``mean`` None when the walker fell or the co-simulation refused a step."""
    gc = GaitCycles(fmu_dir, table, walker=walker, walker_parameters=walker_parameters, bounds=bounds)
    try:
        gc.warm_up()
        t0 = gc.execution.time
        errors, stf = [], []
        for _ in range(cycles):
            pair = gc.next_cycle()
            if pair is None:
                continue
            p, i = pair.prosthesis, pair.intact
            dp = np.subtract(p.peak_deg, i.peak_deg)
            dd = np.subtract(p.phase_duration_s, i.phase_duration_s) / i.duration_s * 100.0
            errors.append(np.column_stack([dp, dd]))
            stf.append((p.phase_duration_s[0], i.phase_duration_s[0]))
        record = gc.recorder.since(t0)
        weight = walker_mass(walker_parameters, walker) * GRAVITY
        peaks = (float(record[S.GRF_R_Y].max() / weight), float(record[S.GRF_L_Y].max() / weight))
        mean_stf = tuple(float(x) for x in np.mean(stf, axis=0)) if stf else (math.nan, math.nan)
        return MirrorErrors(np.mean(errors, axis=0) if errors else None, len(errors), peaks, strike_phase(record),
                            double_supports(record), mean_stf)
    except (WalkerFell, ComponentError):
        return MirrorErrors(None, 0)
    finally:
        gc.close()


def strike_phase(record: dict[str, np.ndarray]) -> float:
    """Mean fraction of the intact leg's stride (heel strike to heel strike, by :func:`contact_events` on its load)
    at which the prosthesis heel strikes, over a walk's record; NaN without a whole intact stride around one."""
    t = record["time"]
    right = t[contact_events(t, record[S.GRF_R_Y])[0]]
    left = t[contact_events(t, record[S.GRF_L_Y])[0]]
    phases = []
    for s in right:
        k = np.searchsorted(left, s)
        if 0 < k < len(left):
            phases.append((s - left[k - 1]) / (left[k] - left[k - 1]))
    return float(np.mean(phases)) if phases else math.nan


def double_supports(record: dict[str, np.ndarray]) -> tuple[float, float]:
    """Mean time [s] from each prosthesis heel strike to the intact leg's toe-off, and from each intact heel strike to
    the prosthesis's toe-off, as the two FSMs see them (the prosthesis controller's and the intact observer's phases:
    entering STF, entering SWF), over the strikes at which the other leg is in stance; NaN where there is none. A
    knee's FSM leaves STF at the first extension after its strike, and on these walkers that comes with the other
    leg's toe-off (``docs/walker-feet-study.md``)."""
    t = record["time"]
    phases = {k: record[k] for k in (S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE)}

    def mean_gap(leg: str, other: str) -> float:
        toe_offs = phase_entries(phases[other], SWF)
        gaps = [t[toe_offs[k]] - t[s] for s in stance_entries(phases[leg])
                if phases[other][s] <= STE and (k := np.searchsorted(toe_offs, s)) < len(toe_offs)]
        return float(np.mean(gaps)) if gaps else math.nan

    return mean_gap(S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE), mean_gap(S.INTACT_PHASE_PHASE, S.CONTROLLER_PHASE)


def score(errors: MirrorErrors, tolerance: np.ndarray, min_cycles: int = 3) -> float:
    """Mean squared error in units of ``tolerance`` (deg, %); 1e3 for a fall or fewer than ``min_cycles``."""
    if errors.mean is None or errors.cycles < min_cycles:
        return 1e3
    return float(np.mean((errors.mean / tolerance) ** 2))
