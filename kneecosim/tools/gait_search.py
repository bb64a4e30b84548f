"""Evaluate and tune the human controller's gait: walks of the walker FMU with the prosthesis on its right knee
(the prosthesis system on the master, FMU instances reused across walks), their gait metrics, and a CMA-ES
search of the human-controller parameters scored on perturbed prosthesis impedances.

``python -m kneecosim.tools.gait_search --help``; how the defaults were found: ``docs/gait-search.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import time as _time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kneecosim import signals as S
from kneecosim.checks import check_number
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.recorder import Recorder
from kneecosim.files import write_json_atomic
from kneecosim.fmu_models import build_fmus
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import SWE
from kneecosim.normative import (
    NORMATIVE_SIGNALS,
    NormativeMeasures,
    normative_measures,
    normative_report,
)
from kneecosim.prosthesis_system import BASE_STEP, TORQUE_LIMIT, build_prosthesis_system
from kneecosim.tools.cma import cma_search
from kneecosim.tools.controllability import halving_trial_lengths
from kneecosim.tools.parameters import add_param_option, nominal_from_params, parameters_of
from kneecosim.trial import knee_cycles, perturbed_impedance
from kneecosim.tuner.fsm import FSMThresholds, ProsthesisController
from kneecosim.tuner.gait_events import stance_entries
from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance

if TYPE_CHECKING:
    from kneecosim.tools.mirror_errors import MirrorErrors

BODY_WEIGHT = 73.0 * 9.81
"""Body weight [N] of the walker in ``walker.osim`` (73 kg)."""


@dataclass
class Trial:
    """One walk's time series (1 ms samples) and how it ended."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    fallen: bool
    fall_time: float
    cycles: int  # complete prosthesis gait cycles before the end or the fall
    strike_outputs: list[np.ndarray] = field(default_factory=list)  # walker outputs at each prosthesis heel strike
    body_weight: float = BODY_WEIGHT  # [N] of the walker that walked


@dataclass
class Metrics:
    """Gait metrics of one walk. Angles in degrees, speed m/s, cadence steps/min, forces in body weights."""

    cycles: int
    fallen: bool
    fall_time: float
    speed: float = math.nan
    cadence: float = math.nan
    stride_length: float = math.nan
    peaks_r: list[list[float]] = field(default_factory=list)  # per cycle (STF, STE, SWF, SWE) [deg]
    peaks_l: list[list[float]] = field(default_factory=list)
    peak_grf_bw: float = math.nan
    features_ok: bool = False
    steps: int = 0  # heel strikes of both legs (human FSM) before the end or the fall
    distance: float = 0.0  # pelvis travel [m]

    def summary(self) -> dict:
        d = asdict(self)
        for side in ("r", "l"):
            p = np.array(d.pop(f"peaks_{side}"))
            if p.size:
                d[f"knee_{side}_mean"] = [round(float(x), 1) for x in p.mean(axis=0)]
                d[f"knee_{side}_min"] = [round(float(x), 1) for x in p.min(axis=0)]
                d[f"knee_{side}_max"] = [round(float(x), 1) for x in p.max(axis=0)]
        return d


class GaitRunner:
    """Walker (+ optional actuator) FMUs reused across walks: each walk is an
    :class:`~kneecosim.cosim.master.Execution` of the prosthesis system
    (:func:`~kneecosim.prosthesis_system.build_prosthesis_system`) made of these FMU instances, whose
    set-up resets them, and of a new prosthesis controller. Without the actuator the controller's torque
    goes straight to the walker's knee. The command is clipped to the walker's input range
    (:data:`~kneecosim.prosthesis_system.TORQUE_LIMIT`): beyond it the walker has fallen."""

    def __init__(self, fmu_dir: Path = DEFAULT_FMU_DIR, actuator: bool = False, build: bool = True,
                 walker: str = "walker") -> None:
        names = (walker, "actuator")
        paths = build_fmus(fmu_dir, names) if build else {n: Path(fmu_dir) / f"{n}.fmu" for n in names}
        self.walker = FMUComponent(paths[walker], S.WALKER)
        self.feet = walker == "walker_feet"
        """The 7-segment walker: its human's defaults are ``FEET_PARAMETERS``."""
        self.actuator = FMUComponent(paths["actuator"], S.ACTUATOR) if actuator else None
        self.out = {n: i for i, n in enumerate(self.walker.outputs)}
        self.defaults = {n: v.start for n, v in self.walker.variables.items() if v.causality == "parameter"}
        masses = [v for n, v in self.defaults.items() if n.endswith("_mass")]
        self.body_weight = BODY_WEIGHT if walker == "walker" else 9.81 * sum(masses)
        """[N] at the FMU's default body (parameters that change a mass are not accounted for)."""

    def run(
        self,
        params: dict[str, float] | None = None,
        impedance: ImpedanceTable | None = None,
        cycles: int = 100,
        t_max: float | None = None,
        thresholds: FSMThresholds | None = None,
        schedule: Callable[[int], ImpedanceTable | None] | None = None,
        record: tuple[str, ...] = ("pelvis_tx", "pelvis_ty", "pelvis_tx_u", "knee_r", "knee_l", "hip_r", "hip_l",
                                   "grf_r_y", "grf_l_y", "human_phase_r", "human_phase_l"),
    ) -> Trial:
        """Walk until ``cycles`` complete prosthesis cycles, ``t_max`` [s], or a fall.

        ``schedule(k)``, if given, is asked at the k-th prosthesis heel strike (k = 1, 2, ...) for a new
        impedance table (``None``: keep the current one), as the tuner changes it between cycles.
        ``record``: walker outputs kept in :attr:`Trial.signals` (those :func:`metrics` needs,
        :data:`METRIC_SIGNALS`, always are), besides ``prosthesis_phase`` and ``intact_phase``."""
        params = dict(params or {})
        record = tuple(dict.fromkeys((*record, *METRIC_SIGNALS)))
        t_max = t_max if t_max is not None else 1.6 * cycles + 2.0
        phase0 = int(round(params.get("human_phase_r_0", self.defaults["human_phase_r_0"])))
        ctrl = ProsthesisController(impedance=impedance or nominal_impedance(), thresholds=thresholds,
                                    initial_phase=phase0 if 0 <= phase0 <= 3 else SWE)
        system = build_prosthesis_system(Path("."), ctrl, actuator=self.actuator, walker=self.walker,
                                         walker_parameters=params, torque_limit=TORQUE_LIMIT)
        execution = Execution(system)
        n = int(round(t_max / BASE_STEP))
        walker_signals = [S.walker(o) for o in self.walker.outputs]
        rec = Recorder([*walker_signals, S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE], capacity=n + 2)
        execution.add_observer(rec)
        execution.initialize()
        walk = _Walk(execution, ctrl, cycles, schedule)
        fallen, fall_time = walk.fell(), math.nan
        if fallen:
            fall_time = 0.0
        else:
            try:
                execution.run_until(n * BASE_STEP, stop=walk)
            except Exception:  # the walker refused a step (e.g. a non-finite state): it has fallen
                walk.failed = True
            fallen = walk.failed or walk.fallen
            if fallen:
                fall_time = execution.time
        m = len(rec) - 1 if walk.ended else len(rec)  # a walk ended by its cycles stops before the walker's step
        sig = {s: rec.column(S.walker(s))[:m] for s in record}
        sig["prosthesis_phase"] = rec.column(S.CONTROLLER_PHASE)[:m]
        sig["intact_phase"] = rec.column(S.INTACT_PHASE_PHASE)[:m]
        columns = [rec.column(s) for s in walker_signals] if walk.strike_rows else []
        strike_y = [np.array([c[r] for c in columns]) for r in walk.strike_rows]
        return Trial(np.arange(m) * BASE_STEP, sig, fallen, fall_time, max(walk.strikes - 1, 0), strike_y,
                     self.body_weight)

    def start_from_outputs(self, y: np.ndarray) -> dict[str, float]:
        """Start parameters (``<coordinate>_0``, ``_u_0``, ``human_phase_*_0``) reproducing the walker's state
        whose outputs are ``y``; the prosthesis heel strike puts the right leg in STF."""
        o = self.out
        coords = [n[:-4] for n in self.defaults if n.endswith("_u_0")]
        start = {f"{c}_0": float(y[o[c]]) for c in coords} | {f"{c}_u_0": float(y[o[f"{c}_u"]]) for c in coords}
        start["pelvis_tx_0"] = 0.0
        start["human_phase_r_0"] = 0.0
        start["human_phase_l_0"] = float(round(y[o["human_phase_l"]]))
        return start

    def close(self) -> None:
        self.walker.close()
        if self.actuator is not None:
            self.actuator.close()


class _Walk:
    """The stop condition of a walk: a fall (``walker.fallen`` or a non-finite knee angle), or the heel strike
    that ends ``cycles`` complete cycles; at each prosthesis heel strike it asks ``schedule`` for a new table."""

    def __init__(self, execution: Execution, controller: ProsthesisController, cycles: int,
                 schedule: Callable[[int], ImpedanceTable | None] | None) -> None:
        self.values = execution.values
        self.i_fallen, self.i_knee = execution.index(S.FALLEN), execution.index(S.KNEE_R)
        self.controller, self.cycles, self.schedule = controller, cycles, schedule
        self.last_phase = controller.phase
        self.strikes = 0
        self.strike_rows: list[int] = []  # samples the controller saw at each heel strike
        self.samples = 1
        self.fallen = self.ended = self.failed = False

    def fell(self) -> bool:
        v = self.values
        self.fallen = bool(v[self.i_fallen] > 0.5 or not np.isfinite(v[self.i_knee]))
        return self.fallen

    def __call__(self, _execution: Execution) -> bool:
        self.samples += 1
        phase = self.controller.phase
        if phase == 0 and self.last_phase != 0:
            self.strikes += 1
            self.strike_rows.append(self.samples - 2)  # the controller stepped on the previous sample
            new = self.schedule(self.strikes) if self.schedule is not None else None
            if new is not None:
                self.controller.set_impedance(new)
            if self.strikes > self.cycles:
                self.ended = True
                return True
        self.last_phase = phase
        return self.fell()


METRIC_SIGNALS = ("pelvis_tx", "knee_r", "knee_l", "knee_r_u", "knee_l_u", "grf_r_y", "grf_l_y",
                  "human_phase_r", "human_phase_l")
"""Walker outputs :func:`metrics` reads (always recorded by :meth:`GaitRunner.run`)."""


def knee_signals(trial: Trial) -> dict[str, np.ndarray]:
    """The trial's signals under the names of :data:`kneecosim.trial.SIGNALS` (``walker.knee_r``, ...,
    ``controller.phase``, ``intact_phase.phase``) and ``time``: what :func:`kneecosim.trial.knee_cycles` reads."""
    s = trial.signals
    out = {S.walker(n): s[n] for n in METRIC_SIGNALS}
    return out | {S.CONTROLLER_PHASE: s["prosthesis_phase"], S.INTACT_PHASE_PHASE: s["intact_phase"],
                  "time": trial.time}


def metrics(trial: Trial, skip: int = 3, thresholds: FSMThresholds | None = None) -> Metrics:
    """Gait metrics of ``trial``; the first ``skip`` cycles (the start transient) are left out of the
    averages and the feature checks, but count towards ``cycles``. Both knees' cycles are those of
    :func:`kneecosim.trial.knee_cycles` (``thresholds``: the FSM's, default :class:`FSMThresholds`)."""
    t, s = trial.time, trial.signals
    m = Metrics(cycles=trial.cycles, fallen=trial.fallen, fall_time=trial.fall_time)
    if t.size < 100:
        return m
    for side in ("r", "l"):
        ph = s[f"human_phase_{side}"]
        m.steps += stance_entries(ph).size
    m.distance = float(s["pelvis_tx"][-1] - s["pelvis_tx"][0])
    cyc_r, cyc_l = knee_cycles(knee_signals(trial), thresholds or FSMThresholds())
    cyc_r, cyc_l = cyc_r[skip:], cyc_l[skip:]
    m.peaks_r = [list(c.peak_deg) for c in cyc_r]
    m.peaks_l = [list(c.peak_deg) for c in cyc_l]
    if len(cyc_r) >= 2:
        t0, t1 = cyc_r[0].start_s, cyc_r[-1].end_s
        x = s["pelvis_tx"]
        i0, i1 = int(round(t0 / BASE_STEP)), int(round(t1 / BASE_STEP))
        m.speed = float((x[i1] - x[i0]) / (t1 - t0))
        cycle_t = (t1 - t0) / len(cyc_r)
        m.cadence = 120.0 / cycle_t
        m.stride_length = m.speed * cycle_t
        after = t >= t0
        m.peak_grf_bw = float(max(s["grf_r_y"][after].max(), s["grf_l_y"][after].max()) / trial.body_weight)
        ok = len(cyc_r) >= 2 and len(cyc_l) >= 2
        for p in m.peaks_r + m.peaks_l:
            ok = ok and 5.0 <= p[0] <= 25.0 and 40.0 <= p[2] <= 70.0 and p[1] < p[0] and p[3] < p[2]
        m.features_ok = bool(ok)
    return m


def start_state(hip_r: float, knee_r: float, hip_l: float, knee_l: float, speed: float,
                stance: str = "l", swing_hip_u: float = 0.0, swing_knee_u: float = 0.0,
                penetration: float = 0.002, osim: Path | None = None, trunk: float = 0.0) -> dict[str, float]:
    """Walker start parameters from joint angles [rad], the forward speed [m/s] and the swing leg's joint
    speeds [rad/s]: the pelvis height puts the stance foot ``penetration`` [m] into the floor and the
    stance hip speed keeps that foot still (knee speeds of the stance leg zero). Phases: the stance leg
    in STE, the swing leg in SWF. ``osim``: the body (default the 5-segment walker); with feet, the trunk
    pitch is ``trunk`` [rad], the stance foot is flat and the swing ankle at 0."""
    from kneecosim.models.multibody import load_walker

    eq = load_walker() if osim is None else load_walker(osim)
    b = eq.body
    n = b.n_q
    q = np.zeros(n)
    q[b.index("pelvis_ty")] = 1.0
    for name, v in (("hip_r", hip_r), ("knee_r", knee_r), ("hip_l", hip_l), ("knee_l", knee_l)):
        q[b.index(name)] = v
    feet = "pelvis_tilt" in b.coordinate_names and f"ankle_{stance}" in b.coordinate_names
    if feet:
        q[b.index("pelvis_tilt")] = trunk
        q[b.index(f"ankle_{stance}")] = -(trunk + q[b.index(f"hip_{stance}")] - q[b.index(f"knee_{stance}")])
    sides = b.sphere_sides
    js = [i for i, sd in enumerate(sides) if sd == stance]
    centre = np.array(eq.spheres(q, np.zeros(n))[0])
    radii = np.array(b.sphere_radii)
    q[b.index("pelvis_ty")] = 1.0 - (centre[js, 1] - radii[js]).min() - penetration
    qd = np.zeros(n)
    qd[b.index("pelvis_tx")] = speed
    sw = "r" if stance == "l" else "l"
    qd[b.index(f"hip_{sw}")] = swing_hip_u
    qd[b.index(f"knee_{sw}")] = swing_knee_u
    # stance hip speed that zeroes the stance foot's horizontal velocity (the velocity is linear in it);
    # with feet the stance ankle turns the other way so the flat foot stays flat
    ih = b.index(f"hip_{stance}")
    ia = b.index(f"ankle_{stance}") if feet else None

    def foot_vx(hip_u: float) -> float:
        qd1 = qd.copy()
        qd1[ih] = hip_u
        if ia is not None:
            qd1[ia] = -hip_u
        return float(np.array(eq.spheres(q, qd1)[1])[js[0], 0])

    v0, v1 = foot_vx(0.0), foot_vx(1.0)
    qd[ih] = -v0 / (v1 - v0)
    if ia is not None:
        qd[ia] = -qd[ih]
    out = {f"{c}_0": float(q[i]) for i, c in enumerate(b.coordinate_names)}
    out |= {f"{c}_u_0": float(qd[i]) for i, c in enumerate(b.coordinate_names)}
    out["human_phase_r_0"], out["human_phase_l_0"] = (2.0, 1.0) if stance == "l" else (1.0, 2.0)
    return out


# ------------------------------------------------------------------------------------------- search

SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "hip_stance_K": (0.0, 300.0),
    "hip_stance_B": (0.0, 150.0),
    "hip_stance_theta_e": (-1.5, 0.2),
    "k_speed": (0.0, 300.0),
    "hip_preswing_K": (0.0, 200.0),
    "hip_preswing_B": (0.0, 40.0),
    "hip_preswing_theta": (-0.5, 0.8),
    "hip_swing_K": (30.0, 400.0),
    "hip_swing_B": (5.0, 60.0),
    "hip_swing_theta_d0": (-0.2, 0.7),
    "hip_swf_offset": (-0.3, 0.7),
    "c_d": (0.0, 1.5),
    "c_v": (0.0, 1.0),
    "v_target": (0.9, 1.3),
    # The intact knee's rows are also the prosthesis's nominal table: their ranges keep every ±20 % draw
    # inside kneecosim.tuner.impedance.DEFAULT_BOUNDS (K and θe bounds divided by 0.8 / 1.2).
    "knee_l_K_STF": (250.0, 900.0),
    "knee_l_B_STF": (0.0, 20.0),
    "knee_l_theta_e_STF": (0.0, 0.43),
    "knee_l_K_STE": (125.0, 700.0),
    "knee_l_B_STE": (0.0, 20.0),
    "knee_l_theta_e_STE": (0.0, 0.218),
    "knee_l_K_SWF": (12.5, 100.0),
    "knee_l_B_SWF": (0.0, 10.0),
    "knee_l_theta_e_SWF": (0.66, 1.16),
    "knee_l_K_SWE": (12.5, 150.0),
    "knee_l_B_SWE": (0.0, 15.0),
    "knee_l_theta_e_SWE": (-0.07, 0.218),
}
"""Human-controller parameters the search varies, with their search ranges (units of PARAMETERS)."""


@dataclass(frozen=True)
class GaitTargets:
    """Bands of a human gait for :func:`human_cost` (angles deg, speed m/s, cadence steps/min,
    stride m, force body weights): ``(low, high)`` each."""

    stance_peak: tuple[float, float] = (8.0, 22.0)
    swing_peak: tuple[float, float] = (45.0, 65.0)
    stance_trough: tuple[float, float] = (-90.0, 90.0)
    heel_strike_knee: tuple[float, float] = (-3.0, 10.0)
    speed: tuple[float, float] = (0.8, 1.25)
    cadence: tuple[float, float] = (95.0, 125.0)
    stride: tuple[float, float] = (1.0, 1.5)
    grf: tuple[float, float] = (0.0, 2.2)


REFINED_TARGETS = GaitTargets(stance_peak=(12.0, 18.0), swing_peak=(55.0, 65.0), stance_trough=(1.0, 8.0),
                              heel_strike_knee=(3.0, 9.0), speed=(1.0, 1.25), stride=(1.1, 1.5))
"""Narrower bands, nearer the normative gait (15°/60° knee peaks, 1.1–1.2 m/s), for a refining search."""


def human_cost(m: Metrics, targets: GaitTargets = GaitTargets()) -> float:
    """How far a walk is from a human gait: zero inside the target bands, quadratic outside."""
    if not m.peaks_r or not m.peaks_l or not math.isfinite(m.speed):
        return 100.0
    pr, pl = np.array(m.peaks_r), np.array(m.peaks_l)
    g = targets

    def band(x: np.ndarray, lohi: tuple[float, float], scale: float) -> float:
        # worst cycle and mean both count
        e = np.maximum(lohi[0] - x, 0) + np.maximum(x - lohi[1], 0)
        return float((e.max() / scale) ** 2 + (e.mean() / scale) ** 2)

    c = 0.0
    for p in (pr, pl):
        c += band(p[:, 0], g.stance_peak, 5.0) + band(p[:, 2], g.swing_peak, 8.0)
        # the troughs must be real: below the peaks before them
        c += band(p[:, 0] - p[:, 1], (3.0, 90.0), 3.0) + band(p[:, 2] - p[:, 3], (20.0, 90.0), 10.0)
        c += band(p[:, 1], g.stance_trough, 3.0)
        # the knee nearly straight at heel strike (human: ≈ 5°)
        c += band(p[:, 3], g.heel_strike_knee, 5.0)
    c += 2.0 * band(np.array([m.speed]), g.speed, 0.1)
    c += 2.0 * band(np.array([m.cadence]), g.cadence, 10.0)
    c += 2.0 * band(np.array([m.stride_length]), g.stride, 0.1)
    c += band(np.array([m.peak_grf_bw]), g.grf, 0.2)
    return c


def trial_cost(m: Metrics, t_end: float, targets: GaitTargets = GaitTargets()) -> float:
    """Cost of one walk (lower is better): a fall costs 30 to 50 (less the longer it walked), plus the
    distance from a human gait, squashed logarithmically (so that only an absurd gait costs as much
    as a fall)."""
    cost = 0.0
    if m.fallen:
        alive = m.fall_time / t_end
        # progress in steps, not just time: a walker that stalls in double support and topples slowly
        # must not look better than one that takes steps
        progress = min(1.0, m.steps / (t_end / 0.6))
        cost = 30.0 + 10.0 * (1.0 - alive) + 10.0 * (1.0 - progress)
    return cost + 4.0 * math.log1p(human_cost(m, targets))


@dataclass
class Evaluation:
    cost: float
    metrics: list[Metrics]


def evaluate(runner: GaitRunner, params: dict[str, float], seeds: tuple[int | None, ...] = (None, 0, 1, 2),
             t_end: float = 15.0, spread: float = 0.2, targets: GaitTargets = GaitTargets(),
             score: Callable[[Trial, float], tuple[float, object]] | None = None) -> Evaluation:
    """Mean cost over walks with the nominal prosthesis (seed ``None``) and perturbed ones (±``spread``).
    ``score(trial, t_end) -> (cost, measures)`` replaces the knee-feature cost (:func:`trial_cost` of
    :func:`metrics`), e.g. :func:`normative_cost`."""
    nominal = nominal_from_params(params, feet=runner.feet)
    ms, costs = [], []
    for sd in seeds:
        imp = nominal if sd is None else perturbed_impedance(sd, spread, nominal)
        tr = runner.run(params, imp, cycles=10_000, t_max=t_end,
                        record=FEET_RECORD if score is not None else METRIC_SIGNALS)
        if score is not None:
            c, m = score(tr, t_end)
            ms.append(m)
            costs.append(c)
            continue
        m = metrics(tr)
        ms.append(m)
        costs.append(trial_cost(m, t_end, targets))
    c = np.array(costs)
    # mean plus the worst case: robustness is about the bad draws
    return Evaluation(float(c.mean() + 0.5 * c.max()), ms)


# ------------------------------------------------------------------------ the 7-segment walker's normative gait

FEET_RECORD = tuple(dict.fromkeys((*METRIC_SIGNALS, *NORMATIVE_SIGNALS, "hip_r", "ankle_r", "pelvis_tilt",
                                   "pelvis_ty")))
"""Walker outputs the 7-segment walker's walks keep: the normative measures' (:mod:`kneecosim.normative`) and more."""


NORMATIVE_SCALES = {"knee_rms": 5.0, "ankle_rms": 5.0, "hip_shape_rms": 6.0, "stance_share": 3.0,
                    "knee_stance_peak": 5.0, "knee_stance_peak_at": 4.0, "knee_swing_peak": 5.0,
                    "knee_swing_peak_at": 4.0, "ankle_pushoff": 5.0, "grf_first_peak": 0.15,
                    "grf_valley": 0.15, "speed": 0.15, "cadence": 10.0}
"""How far outside its band a measure must be to cost 1 (squared), in the band's unit."""


def normative_cost(trial: Trial, t_end: float, skip: int = 3) -> tuple[float, NormativeMeasures]:
    """Cost of one 7-segment walk against the normative bands: a fall costs 30 to 50 as in
    :func:`trial_cost` (less the longer and further it walked), plus ``4·log(1 + Σ v²)`` with ``v`` each
    measure's distance outside its band over :data:`NORMATIVE_SCALES` (an unmeasurable measure: v = 5) and
    the difference of the two legs' heel-strike counts (beyond one) over 5 % of the intact count, and the
    prosthesis knee's swing peak's distance from the intact one's beyond 10° over 10°."""
    nm = normative_measures(trial, skip=skip, count=10_000)
    cost = 0.0
    if trial.fallen:
        alive = trial.fall_time / t_end
        ph = trial.signals["human_phase_l"]
        steps = 2 * stance_entries(ph).size
        progress = min(1.0, steps / (t_end / 0.6))
        cost = 30.0 + 10.0 * (1.0 - alive) + 10.0 * (1.0 - progress)
    from kneecosim.models.normative_gait import BANDS

    dev = 0.0
    for b in BANDS:
        x = nm.values[b.name]
        v = 5.0 if not math.isfinite(x) else max(b.low - x, 0.0, x - b.high) / NORMATIVE_SCALES[b.name]
        dev += v * v
    # The prosthesis knee's swing peak within 10 deg of the intact one's (a light prosthetic shank on the
    # intact knee's nominal table can fling to 110 deg; the tuner compares the two knees).
    pk, ik = nm.values.get("prosthesis_knee_swing_peak", math.nan), nm.values["knee_swing_peak"]
    dev += 25.0 if not (math.isfinite(pk) and math.isfinite(ik)) else (max(abs(pk - ik) - 10.0, 0.0) / 10.0) ** 2
    # The prosthesis leg must step once per intact step: extra heel strikes on one side (a foot bouncing
    # through its FSM, a shuffling limp) are not a gait even if the intact leg's curves look right.
    phases = [trial.signals[f"human_phase_{side}"] for side in ("r", "l")]
    n_r, n_l = (stance_entries(ph).size for ph in phases)
    # (one strike apart is any window of alternating steps)
    dev += (max(abs(n_r - n_l) - 1, 0) / max(1.0, 0.05 * n_l)) ** 2
    return cost + 4.0 * math.log1p(dev), nm


FEET_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "trunk_K": (200.0, 2000.0),
    "trunk_B": (10.0, 300.0),
    "trunk_lean": (-0.25, 0.05),
    "hip_preswing_K": (0.0, 300.0),
    "hip_preswing_B": (0.0, 40.0),
    "hip_preswing_theta": (-0.3, 0.8),
    "hip_swing_K": (100.0, 1200.0),
    "hip_swing_B": (5.0, 80.0),
    "hip_swing_theta_d0": (0.0, 0.8),
    "hip_swf_offset": (-0.3, 0.7),
    "c_d": (0.0, 1.5),
    "c_v": (0.0, 1.0),
    "v_target": (0.9, 1.5),
    "knee_l_preswing_K_scale": (0.0, 1.0),
    "ankle_stance_K0": (0.0, 600.0),
    # quasi-stiffness of a human ankle in controlled dorsiflexion: a few N·m/deg (700 N·m/rad = 12 N·m/deg)
    "ankle_stance_K1": (100.0, 700.0),
    "ankle_stance_t_rise": (0.05, 0.6),
    "ankle_stance_B": (0.0, 20.0),
    "ankle_stance_theta_e": (-0.2, 0.2),
    "ankle_pushoff_K": (0.0, 1500.0),
    "ankle_pushoff_theta_e": (-0.6, 0.0),
    # the ankle rocker's added stiffness beyond a dorsiflexion break, the single-stance push-off trigger and
    # the knee's pre-swing flexion (docs/human-controller.md)
    "ankle_df_K": (0.0, 1500.0),
    "ankle_df_theta": (0.0, 0.3),
    "ankle_pushoff_t_on": (0.2, 0.8),
    "ankle_pushoff_t_ramp": (0.01, 0.2),
    "knee_l_preswing_theta_shift": (0.0, 0.7),
    "ankle_swing_K": (5.0, 200.0),
    "ankle_swing_theta_e": (-0.1, 0.25),
    **{k: v for k, v in SEARCH_SPACE.items() if k.startswith("knee_l_")},
}
"""The 7-segment human's searched parameters (units of ``FEET_PARAMETERS``); the knee rows' ranges are
the 5-segment search's (they are the prosthesis's nominal table)."""

TRACK_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    **FEET_SEARCH_SPACE,
    "track_period": (0.9, 1.4),
    "track_t_strike_0": (0.3, 1.2),
    "knee_l_track": (0.0, 1.0),
    "knee_track_K_stance": (0.0, 1500.0),
    "knee_track_K_swing": (0.0, 300.0),
    "knee_track_B": (0.0, 30.0),
    "knee_track_ff": (0.0, 100.0),
    "ankle_l_track": (0.0, 1.0),
    "hip_l_track": (0.0, 1.0),
    "ankle_track_K_stance": (0.0, 1500.0),
    "ankle_track_K_swing": (0.0, 300.0),
    "ankle_track_B": (0.0, 30.0),
    "ankle_track_ff": (0.0, 100.0),
}
"""``FEET_SEARCH_SPACE`` with the intact knee's and ankle's normative tracking law (its clock, weights,
gains and feedforward)."""

ROBUST_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    **{k: v for k, v in TRACK_SEARCH_SPACE.items() if k.startswith(("knee_l_K_", "knee_l_B_", "knee_l_theta_e_"))},
    **{k: TRACK_SEARCH_SPACE[k] for k in ("hip_swing_K", "hip_swing_B", "hip_swing_theta_d0", "hip_swf_offset", "c_d",
                                          "c_v", "trunk_lean", "hip_preswing_K", "hip_preswing_B",
                                          "hip_preswing_theta")},
    "track_wait": (0.5, 1.0),
}
"""What ``--mirror`` searches: the intact knee's rows (the prosthesis's nominal table), the hips' placement and
pre-swing, the trunk's lean and the intact clock's wait (``docs/walker-feet-study.md``)."""


LANDING_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    **ROBUST_SEARCH_SPACE,
    "hip_r_swing_offset": (-0.2, 0.2),
    "hip_r_swe_offset": (-0.2, 0.2),
    "prosthesis_ankle_K": (150.0, 800.0),
    "prosthesis_ankle_B": (0.0, 10.0),
    "prosthesis_heel_K": (0.0, 1500.0),
}
"""What ``--mirror --landing`` searches: ``ROBUST_SEARCH_SPACE`` and the prosthesis side's own levers on its
landing, the residual hip's swing target and late-swing retraction and the prosthetic foot's stiffness, damping
and heel (``docs/walker-feet-study.md``)."""

KEEL_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "prosthesis_keel_K": (0.0, 1000.0),
    "prosthesis_keel_theta": (0.0, 0.3),
}
"""The prosthetic foot's progressive keel, added to the space by ``--keel``: stiffer roll-over past a dorsiflexion,
which holds the body longer over the prosthesis in late stance (``docs/walker-feet-study.md``, "The keel")."""

LENGTH_SEARCH_SPACE: dict[str, tuple[float, float]] = {"ankle_r_parent_y": (-0.4405, -0.4205)}
"""The prosthesis's length, added to the space by ``--length``: the prosthetic shank within ±1 cm of the intact one
(the pylon's length, which the prosthetist sets). A longer prosthesis lands sooner from its swing, which moves the
step timing (``docs/walker-feet-study.md``, "The prosthesis's length")."""

PUSHOFF_AT_PCT = 45.0
"""``--pushoff``: the earliest the intact vertical force's second peak may come [% of the cycle] uncharged (a
person's is at about 48 %, ``docs/normative.md``)."""
PUSHOFF_PEAK_BW = 1.0
"""``--pushoff``: the smallest second peak [body weights] uncharged (a person's is about 1.1 BW)."""


def pushoff_cost(values: dict[str, float]) -> float:
    """``--pushoff``'s term of one walk's normative measures ``values``: ``4·log(1 + d)``, ``d`` the squared distances
    of the second peak's timing before :data:`PUSHOFF_AT_PCT` (per 4 %) and of its size below :data:`PUSHOFF_PEAK_BW`
    (per 0.1 BW); an unmeasured peak costs as 5 of each."""
    at, peak = values.get("grf_second_peak_at", math.nan), values.get("grf_second_peak", math.nan)
    if not (math.isfinite(at) and math.isfinite(peak)):
        return 4.0 * math.log1p(50.0)
    d = (max(PUSHOFF_AT_PCT - at, 0.0) / 4.0) ** 2 + (max(PUSHOFF_PEAK_BW - peak, 0.0) / 0.1) ** 2
    return 4.0 * math.log1p(d)


LANDING_PEAK_BW = 1.5
"""Prosthesis-foot vertical force [body weights] above which ``--landing`` charges the landing."""
DURATION_WEIGHT = 4.0
"""``--landing``'s weight of the squared duration errors beyond :data:`DURATION_SLACK_PCT` [per %²]: the tuner cannot
repair them, so they count more than the peaks, which it can (the first candidate, ``docs/gait-search-landing.json``,
was searched with 1)."""
PEAK_WEIGHT = 0.1
"""``--landing``'s weight of the squared peak errors beyond the tuner's 1.5° tolerance [per deg²]: the tuner corrects a
peak, but on this walker correcting the swing peak moves the swing's durations (``docs/walker-feet-study.md``), so
the nominal must start near it too (the first two candidates were searched with 0)."""
DURATION_SLACK_PCT = 1.0
"""Nominal-table duration error [% of the cycle] beyond which ``--landing`` charges a phase's duration: the tuner
can move the peaks but barely the durations (``docs/walker-feet-study.md``), so they must start near the target."""


THIGH_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "thigh_phase_centre": (-0.2, 0.2),
    "thigh_phase_scale": (0.5, 2.0),
    "thigh_phase_rate_min": (0.2, 1.0),
}
"""The thigh's phase variable (``docs/human-controller.md``, "The thigh's phase"), added to the space by ``--thigh``;
its weight ``track_thigh`` is given in ``--params`` (a continuation holds it fixed while the gait is re-found)."""


LANDING_FALL = 30.0
"""``--landing``'s cost of a fall, which every walking candidate's stays below (:func:`landing_cost`)."""


def landing_cost(e: MirrorErrors) -> float:
    """``--landing``'s terms on the prosthesis's nominal walk ``e`` (:func:`nominal_mirror_errors`): ``r`` = 3 per body
    weight of prosthesis landing force above :data:`LANDING_PEAK_BW`, :data:`DURATION_WEIGHT` per %² of the
    squared duration errors beyond :data:`DURATION_SLACK_PCT`, and :data:`PEAK_WEIGHT` per deg² of the peak errors
    beyond 1.5°; :data:`LANDING_FALL` for a fall. A walk costs ``r·F/(r + F)``, F = :data:`LANDING_FALL`: ``r`` where
    it is small, below a fall's however large. (It was ``min(r, F)``, which gave every walk with one duration more than
    3.7 % out (less with several) the same 30, and so no direction towards better durations: the landing searches of
    ``docs/gait-search-landing*.json`` were run with it, from starts under the cap.)"""
    if e.mean is None or e.cycles < 3:
        return LANDING_FALL
    excess = np.maximum(np.abs(e.mean[:, 1]) - DURATION_SLACK_PCT, 0.0)
    from kneecosim.tuner.tuning import TuningConfig

    peaks = np.maximum(np.abs(e.mean[:, 0]) - TuningConfig().tol_peak_deg, 0.0)
    raw = (3.0 * max(e.peak_grf_bw[0] - LANDING_PEAK_BW, 0.0) + DURATION_WEIGHT * float(np.sum(excess ** 2))
           + PEAK_WEIGHT * float(np.sum(peaks ** 2)))
    return raw * LANDING_FALL / (raw + LANDING_FALL)


def tuning_walk_falls(runner: GaitRunner, params: dict[str, float], nominal: ImpedanceTable,
                      seeds: tuple[int, ...] = (0, 1), t_end: float = 30.0, spread: float = 0.2) -> float:
    """How much of ``t_end`` [s] the walker fails to walk, summed over ``seeds``, when the prosthesis's table
    moves as a tuner's does: drawn within ±``spread`` of ``nominal``, then at every prosthesis heel strike a
    random-walk step of 4 % of each K and B and 0.7° of each θe, within ±35 % and ±6° of the draw, clipped to
    the FSM's safe bounds (0: every walk lasted)."""
    from kneecosim.tuner.impedance import DEFAULT_BOUNDS

    lost = 0.0
    for sd in seeds:
        base = perturbed_impedance(sd, spread, nominal)
        rng = np.random.default_rng(100 + sd)
        state = {"f": np.ones((4, 2)), "d": np.zeros(4)}

        def schedule(_k: int, base: ImpedanceTable = base, rng: np.random.Generator = rng,
                     state: dict = state) -> ImpedanceTable:
            state["f"] = np.clip(state["f"] * (1 + rng.normal(0, 0.04, (4, 2))), 0.65, 1.35)
            state["d"] = np.clip(state["d"] + rng.normal(0, 0.7, 4), -6.0, 6.0)
            v = base.values.copy()
            v[:, :2] *= state["f"]
            v[:, 2] += np.radians(state["d"])
            return ImpedanceTable(np.clip(v, DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper))

        t = runner.run(params, base, cycles=10_000, t_max=t_end, schedule=schedule)
        lost += (1.0 - t.fall_time / t_end) if t.fallen else 0.0
    return lost


def nominal_mirror_errors(fmu_dir: Path, params: dict[str, float]) -> MirrorErrors:
    """The prosthesis's mirror errors on its nominal table for ``params``, over 4 cycles."""
    from kneecosim.tools.mirror_errors import mirror_errors

    return mirror_errors(fmu_dir, nominal_from_params(params, feet=True), "walker_feet", cycles=4,
                         walker_parameters=params)


def mirror_cost(e: MirrorErrors) -> float:
    """The mirror score of a nominal walk ``e`` (:func:`kneecosim.tools.mirror_errors.score` in tolerance units,
    capped at 30: a fall)."""
    from kneecosim.tools.mirror_errors import score
    from kneecosim.tuner.tuning import TuningConfig

    cfg = TuningConfig()
    return min(score(e, np.array([cfg.tol_peak_deg, cfg.tol_duration_pct])), 30.0)


FEET_SEARCH_START = (-0.05, 0.6, 0.1, 0.05, 1.1, "l", 2.5, 0.0)
"""Start of the 7-segment search walks (``start_state`` arguments before ``osim``): left stance, right leg
in early swing; the trunk at ``trunk_lean``."""


def to_params(x: np.ndarray, space: dict[str, tuple[float, float]] = SEARCH_SPACE) -> dict[str, float]:
    """Unit-box vector → parameter dict."""
    return {k: float(lo + xi * (hi - lo)) for xi, (k, (lo, hi)) in zip(x, space.items(), strict=True)}


def to_unit(params: dict[str, float], space: dict[str, tuple[float, float]] = SEARCH_SPACE,
            feet: bool = False) -> np.ndarray:
    """Parameter dict (defaults for missing names; ``feet``: the 7-segment human's) → unit-box vector."""
    from kneecosim.models.human_controller import FEET_PARAMETERS, PARAMETERS

    by = {p.name: p.default for p in (FEET_PARAMETERS if feet else PARAMETERS)} | params
    return np.array([np.clip((by[k] - lo) / (hi - lo), 0, 1) for k, (lo, hi) in space.items()])


def robustness(runner: GaitRunner, params: dict[str, float], seeds: range = range(30), cycles: int = 100,
               spread: float = 0.2, log=None) -> tuple[int, list[Metrics]]:
    """How many perturbed prostheses (±``spread`` on each of the 12 values, one draw per seed) let the walker
    walk ``cycles`` gait cycles without falling; and each walk's metrics."""
    nominal = nominal_from_params(params, feet=runner.feet)
    ok, ms = 0, []
    for sd in seeds:
        m = metrics(runner.run(params, perturbed_impedance(sd, spread, nominal), cycles=cycles))
        ms.append(m)
        ok += int(not m.fallen and m.cycles >= cycles)
        if log is not None:
            log(f"seed {sd}: cycles {m.cycles} fallen {m.fallen} speed {m.speed:.2f}")
    return ok, ms


def limit_cycle_start(runner: GaitRunner, params: dict[str, float], settle: int = 30) -> dict[str, float]:
    """The state at the prosthesis heel strike after ``settle`` nominal cycles, as start parameters."""
    tr = runner.run(params, nominal_from_params(params, feet=runner.feet), cycles=settle + 1)
    if tr.fallen or len(tr.strike_outputs) < settle + 1:
        raise RuntimeError(f"the walk fell after {tr.cycles} cycles; no limit cycle to start from")
    start = runner.start_from_outputs(tr.strike_outputs[settle])
    if runner.feet:
        # The intact leg's clock (time since its heel strike) at that prosthesis heel strike.
        row = stance_entries(tr.signals["prosthesis_phase"])[settle]
        left = stance_entries(tr.signals["human_phase_l"])
        before = left[left <= row]
        if before.size:
            start["track_t_strike_0"] = float(tr.time[row] - tr.time[before[-1]])
    return start


SEARCH_START = (-0.1, 0.7, 0.0, 0.08, 1.0, "l", 2.0, 0.0)
"""Start of the search walks (``start_state`` arguments): left mid-stance, right leg in early swing."""


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("walk", "robust", "limit-cycle", "search", "normative"),
                    help="walk: one walk's metrics; robust: the ±20 %% robustness count over --n-seeds; "
                         "limit-cycle: print a _DEFAULT_START for the parameters; search: CMA-ES; "
                         "normative: the 7-segment walker's gait table against the normative bands "
                         "(--cycles nominal cycles, measured over 20 after 3, then --n-seeds perturbed "
                         "prostheses for 50 cycles)")
    ap.add_argument("--walker", choices=("walker", "walker_feet"), default="walker",
                    help="walker_feet: the 7-segment walker, searched against the normative gait")
    ap.add_argument("--n-seeds", type=int, default=30, help="perturbed prostheses for robust")
    ap.add_argument("--params", default="{}", help="JSON dict (or @file) of walker FMU parameters")
    ap.add_argument("--cycles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=None, help="perturbed prosthesis impedance seed (walk)")
    ap.add_argument("--seeds", type=int, default=3, help="perturbed seeds per evaluation (search)")
    ap.add_argument("--t-end", type=float, default=15.0, help="seconds per search walk")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--sigma", type=float, default=0.15)
    ap.add_argument("--popsize", type=int, default=None)
    ap.add_argument("--out", default="gait_search_best.json")
    ap.add_argument("--fmu-dir", default=str(DEFAULT_FMU_DIR))
    ap.add_argument("--from-start", action="store_true", help="start from SEARCH_START, not the FMU default")
    ap.add_argument("--actuator", action="store_true")
    ap.add_argument("--spread", type=float, default=0.2, help="prosthesis perturbation (search)")
    ap.add_argument("--refine", action="store_true", help="search with REFINED_TARGETS")
    ap.add_argument("--fix", type=lambda t: [n for n in t.split(",") if n], default=[],
                    help="comma-separated parameters to keep at their --params values (out of the search)")
    ap.add_argument("--mirror", action="store_true",
                    help="walker_feet: search ROBUST_SEARCH_SPACE, adding the prosthesis's mirror score (4·log(1 + s)) "
                         "and the walks lost while its table moves as a tuner's (20 per whole walk) to the cost")
    ap.add_argument("--landing", action="store_true",
                    help="with --mirror: search LANDING_SEARCH_SPACE and add the prosthesis's landing force and its "
                         "nominal duration errors (landing_cost)")
    ap.add_argument("--thigh", action="store_true",
                    help="walker_feet: search the thigh's phase variable too (THIGH_SEARCH_SPACE); fix track_thigh in "
                         "--params")
    ap.add_argument("--normative-weight", type=float, default=1.0,
                    help="with --mirror: the weight of the walks' own cost (the normative bands and the falls) against "
                         "the mirror, landing and controllability terms (default: %(default)s)")
    ap.add_argument("--keel", action="store_true",
                    help="walker_feet: search the prosthetic foot's progressive keel too (KEEL_SEARCH_SPACE)")
    ap.add_argument("--length", action="store_true",
                    help="walker_feet: search the prosthesis's length too (LENGTH_SEARCH_SPACE)")
    ap.add_argument("--track", action="store_true",
                    help="walker_feet: search the normative tracking law too (TRACK_SEARCH_SPACE; with --mirror, its "
                         "clock, weights, gains and feedforward added to --mirror's space)")
    ap.add_argument("--nominal", type=Path,
                    help="normative, walk: an impedance table file (kneecosim's JSON) the prosthesis walks and the "
                         "perturbed prostheses are drawn about, instead of the intact knee's rows")
    ap.add_argument("--pushoff", type=float, default=0.0,
                    help="walker_feet: add this weight times the intact push-off hump's cost on the nominal walk "
                         "(pushoff_cost: its second force peak before 45 %% of the cycle or below 1 BW) (default: 0)")
    ap.add_argument("--controllability", type=float, default=0.0,
                    help="with --mirror: add this weight times the slowest controllable error mode's halving time "
                         "[trial lengths] about the candidate's nominal table (the training session's 24 walks, "
                         "kneecosim.tools.controllability.halving_trial_lengths) (default: 0, not measured)")
    add_param_option(ap)
    args = ap.parse_args(argv)
    if args.controllability and not args.mirror:
        raise SystemExit("--controllability goes with --mirror")
    if args.normative_weight != 1.0 and not args.mirror:
        raise SystemExit("--normative-weight goes with --mirror (without it the walks' cost is the whole score)")
    check_number("--controllability", args.controllability, 0.0)
    check_number("--pushoff", args.pushoff, 0.0)
    if args.pushoff and args.walker != "walker_feet":
        raise SystemExit("--pushoff is for --walker walker_feet (the normative force of the intact foot)")
    check_number("--normative-weight", args.normative_weight, 0.0, low_open=True)
    params = parameters_of(args)
    r = GaitRunner(Path(args.fmu_dir), actuator=args.actuator, walker=args.walker)
    feet = args.walker == "walker_feet"
    if feet:
        from kneecosim.models.human_controller import FEET_PARAMETERS
        from kneecosim.models.walker import FEET_OSIM

        lean = params.get("trunk_lean", next(p.default for p in FEET_PARAMETERS if p.name == "trunk_lean"))
        start = start_state(*FEET_SEARCH_START, osim=FEET_OSIM, trunk=lean) if args.from_start else {}
    else:
        start = start_state(*SEARCH_START) if args.from_start else {}
    table = ImpedanceTable.load(args.nominal) if args.nominal else None
    if table is not None and args.mode not in ("normative", "walk"):
        raise SystemExit(f"--nominal is for the normative and walk modes, not {args.mode}")
    if args.mode == "normative":
        nominal = table or nominal_from_params(params, feet=feet)
        t0 = _time.perf_counter()
        tr = r.run(start | params, nominal, cycles=args.cycles, record=FEET_RECORD)
        nm = normative_measures(tr, skip=3, count=20)
        fell = f"fell after {nm.cycles} intact cycles" if tr.fallen else f"walked {tr.cycles} cycles"
        print(f"nominal prosthesis: {fell} ({_time.perf_counter() - t0:.1f} s)")
        print(normative_report(nm))
        print(f"vertical GRF second peak (not a band): {nm.values.get('grf_second_peak', math.nan):.2f} BW at "
              f"{nm.values.get('grf_second_peak_at', math.nan):.0f} % of the cycle (a person's: about 1.1 BW at about "
              "48 %, docs/normative.md)")
        ok = 0
        for sd in range(args.n_seeds):
            m = r.run(start | params, perturbed_impedance(sd, args.spread, nominal), cycles=50)
            ok += int(not m.fallen and m.cycles >= 50)
            how = f"fell at {m.fall_time:.1f} s" if m.fallen else "walked"
            print(f"perturbed prosthesis seed {sd}: {how} ({m.cycles} cycles)")
        print(f"{ok} of {args.n_seeds} perturbed (±{100 * args.spread:g} %) prostheses walked 50 cycles")
        return
    if args.mode == "walk":
        nominal = table or nominal_from_params(params, feet=feet)
        imp = perturbed_impedance(args.seed, base=nominal) if args.seed is not None else nominal
        t0 = _time.perf_counter()
        tr = r.run(start | params, imp, cycles=args.cycles)
        print(json.dumps(metrics(tr).summary()), f"{_time.perf_counter() - t0:.2f} s")
        return
    if args.mode == "robust":
        ok, ms = robustness(r, start | params, range(args.n_seeds), args.cycles, log=print)
        print(f"{ok} of {args.n_seeds} perturbed prostheses walked {args.cycles} cycles; "
              f"{sum(m.features_ok for m in ms)} with every cycle's knee features in the bands")
        return
    if args.mode == "limit-cycle":
        print(json.dumps(limit_cycle_start(r, start | params), indent=1))
        return
    seeds = (None, *range(args.seeds))
    targets = REFINED_TARGETS if args.refine else GaitTargets()
    if args.mirror and not feet:
        raise SystemExit("--mirror is for --walker walker_feet")
    if args.landing and not args.mirror:
        raise SystemExit("--landing goes with --mirror")
    mirror_space = LANDING_SEARCH_SPACE if args.landing else ROBUST_SEARCH_SPACE
    if args.mirror and args.track:  # the tracking law's clock, weights, gains and feedforward searched too
        mirror_space = mirror_space | {k: v for k, v in TRACK_SEARCH_SPACE.items() if k not in FEET_SEARCH_SPACE}
    space = ((mirror_space if args.mirror else TRACK_SEARCH_SPACE if args.track else FEET_SEARCH_SPACE)
             if feet else SEARCH_SPACE)
    if args.thigh:
        if not feet:
            raise SystemExit("--thigh is for --walker walker_feet")
        space = space | THIGH_SEARCH_SPACE
    if args.keel:
        if not feet:
            raise SystemExit("--keel is for --walker walker_feet")
        space = space | KEEL_SEARCH_SPACE
    if args.length:
        if not feet:
            raise SystemExit("--length is for --walker walker_feet")
        space = space | LENGTH_SEARCH_SPACE
    unknown = [k for k in args.fix if k not in space]
    if unknown:
        raise SystemExit(f"--fix {','.join(unknown)}: not in the search space; it holds {sorted(space)}")
    space = {k: v for k, v in space.items() if k not in args.fix}
    fixed = {k: v for k, v in params.items() if k not in space}
    score = normative_cost if feet else None

    def f(x: np.ndarray) -> float:
        p = fixed | to_params(x, space)
        st = start
        if feet and args.from_start:  # the start's trunk pitch is the searched lean
            st = start_state(*FEET_SEARCH_START, osim=FEET_OSIM, trunk=p["trunk_lean"])
        ev = evaluate(r, st | p, seeds, args.t_end, args.spread, targets, score=score)
        cost = args.normative_weight * ev.cost
        if args.pushoff:  # the nominal walk's measures (seeds start with None, the nominal prosthesis)
            cost += args.pushoff * pushoff_cost(ev.metrics[0].values)
        if args.mirror:
            nominal = nominal_from_params(p, feet=True)
            e = nominal_mirror_errors(Path(args.fmu_dir), st | p)
            cost += 4.0 * math.log1p(mirror_cost(e)) + 20.0 * tuning_walk_falls(r, st | p, nominal)
            if args.landing:
                cost += landing_cost(e)
            if args.controllability:
                cost += args.controllability * halving_trial_lengths(Path(args.fmu_dir), nominal, "walker_feet",
                                                                     st | p, workers=1)
        return cost

    # (the body's parameters searched, e.g. --length's, start at the FMU's own values)
    x0 = to_unit({k: v for k, v in r.defaults.items() if k in space} | params, space, feet=feet)

    def save(x: np.ndarray, fx: float) -> None:
        write_json_atomic(args.out, fixed | to_params(x, space) | {"_cost": fx}, indent=1)

    best_x, best_f = cma_search(f, x0, args.sigma, args.iterations, popsize=args.popsize,
                                log=lambda s: print(_time.strftime("%H:%M:%S"), s, flush=True), on_best=save)
    best = fixed | to_params(best_x, space)
    write_json_atomic(args.out, best, indent=1)
    print(best_f, json.dumps(best))


if __name__ == "__main__":
    main()
