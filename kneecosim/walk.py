"""``kneecosim walk``: the walker with the prosthesis at a fixed impedance for N gait cycles.

Writes ``timeseries.parquet`` (column ``time`` [s], one column per signal ``component.variable``),
``gait.parquet`` (one row per prosthesis gait cycle), ``knee_profiles.png`` (both knees over the
normalised gait cycle, over the normative knee's band) and ``joint_profiles.png`` (the intact leg's hip, knee,
ankle and vertical force against the normative bands), and returns the gait table and the intact leg's
normative measures (:mod:`kneecosim.normative`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from kneecosim import signals as S
from kneecosim.checks import check_number
from kneecosim.cosim.hardware import LinkThresholds, hardware_record, is_hardware
from kneecosim.cosim.master import Execution
from kneecosim.cosim.recorder import Recorder
from kneecosim.files import save_figure, write_json_atomic, write_parquet_atomic
from kneecosim.models.normative_gait import KNEE
from kneecosim.models.phases import PHASES
from kneecosim.normative import NORMATIVE_SIGNALS, NormativeMeasures, Recording, normative_measures
from kneecosim.normative_figure import FIGURE_FILE as JOINT_FIGURE
from kneecosim.normative_figure import draw_joint_band, plot_joint_profiles
from kneecosim.prosthesis_system import (
    BASE_STEP,
    CONTROLLER_STEP,
    DEFAULT_WALKER,
    build_prosthesis_system,
    walker_model,
)
from kneecosim.trial import HeelStrikeStop, knee_cycles, record_strides
from kneecosim.tuner.features import pair_cycles
from kneecosim.tuner.fsm import FSMThresholds, ProsthesisController
from kneecosim.tuner.gait_events import DEFAULT_THRESHOLD_N, MEASURES, UNITS, stride_near
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.symmetry import index_column, measure_column, symmetry_row

if TYPE_CHECKING:
    from matplotlib.figure import Figure


GRAVITY = 9.81
RECORDED = (
    S.PELVIS_TX, S.PELVIS_TY, S.PELVIS_TX_U, S.HIP_R, S.HIP_L, S.KNEE_R, S.KNEE_L, S.KNEE_R_U, S.KNEE_L_U,
    S.GRF_R_X, S.GRF_R_Y, S.GRF_L_X, S.GRF_L_Y, S.FOOT_R_X, S.FOOT_L_X, S.FALLEN,
    S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE, S.CONTROLLER_TORQUE_COMMAND, S.ACTUATOR_KNEE_TORQUE,
    S.ACTUATOR_MOTOR_CURRENT, S.ACTUATOR_MOTOR_VOLTAGE, S.ACTUATOR_SATURATED, S.STANCE_PEAK_L, S.ADAPT_THETA_E,
)
"""Signals every walk records (both walkers have them)."""

NORMATIVE_SKIP = 3
"""Intact gait cycles of start-up left out of the normative measures, as the gait search leaves them out."""


@dataclass(frozen=True)
class WalkResult:
    """A walk: the recorded signals, the per-cycle gait table, and whether and when it fell [s]."""

    timeseries: pd.DataFrame
    gait: pd.DataFrame
    fallen_at: float | None
    hardware: dict | None = None
    """With a hardware actuator: the adapter's packet counters, its fault (if any), the real-time
    pacer's overrun statistics, whether the link was degraded and whether the walk was interrupted."""
    normative: NormativeMeasures | None = None
    """The intact leg's gait against the normative bands (None when nothing was walked)."""
    interrupted: KeyboardInterrupt | None = None
    """The Ctrl-C or SIGTERM (:class:`kneecosim.stopping.Terminated`) that ended the walk early: the result holds
    what was walked until then, for the caller to keep and then re-raise."""


def gait_table(ts: pd.DataFrame, body_mass: float, thresholds: FSMThresholds | None = None,
               belt_speed: float = 0.0, *, ticks: int = round(CONTROLLER_STEP / BASE_STEP),
               grf_threshold: float = DEFAULT_THRESHOLD_N) -> pd.DataFrame:
    """One row per complete prosthesis gait cycle: timing, speed, cadence, stride length, both knees'
    feature angles [deg] and phase durations [s] (segmented as the tuner segments them:
    :func:`kneecosim.trial.knee_cycles`, with the controller's sampling period of ``ticks`` base steps),
    the peak vertical foot force [body weights], and both legs' stance, swing and step times [s], step
    lengths [m] and their symmetry indices (:mod:`kneecosim.tuner.symmetry`; gait events where a foot's
    vertical force crosses ``grf_threshold`` [N]; NaN where the cycle has no complete bilateral stride).
    Speed and stride are over the ground surface: on a treadmill the belt's travel (``belt_speed``
    [m/s]) is added."""
    t = ts["time"].to_numpy()
    signals = {c: ts[c].to_numpy() for c in ts.columns}
    pros, intact = knee_cycles(signals, thresholds or FSMThresholds(), ticks)
    partner = {p.start_s: i for p, i in pair_cycles(pros, intact)} if intact else {}
    strides = record_strides(signals, grf_threshold)
    x = ts[S.PELVIS_TX].to_numpy()
    fy = np.maximum(ts[S.GRF_R_Y].to_numpy(), ts[S.GRF_L_Y].to_numpy())
    rows = []
    for k, c in enumerate(pros):
        t0, t1 = c.start_s, c.start_s + c.duration_s
        stride = float(np.interp(t1, t, x) - np.interp(t0, t, x)) + belt_speed * c.duration_s
        inside = (t >= t0) & (t < t1)
        row = {
            "cycle": k, "start_s": t0, "duration_s": c.duration_s, "speed_mps": stride / c.duration_s,
            "cadence_steps_per_min": 120.0 / c.duration_s, "stride_length_m": stride,
            "peak_grf_bw": float(fy[inside].max() / (body_mass * GRAVITY)),
        }
        match = partner.get(c.start_s)
        for i, ph in enumerate(PHASES):
            row[f"prosthesis_peak_{ph}_deg"] = c.peak_deg[i]
            row[f"prosthesis_duration_{ph}_s"] = c.phase_duration_s[i]
            row[f"intact_peak_{ph}_deg"] = match.peak_deg[i] if match is not None else np.nan
            row[f"intact_duration_{ph}_s"] = match.phase_duration_s[i] if match is not None else np.nan
        row |= symmetry_row(stride_near(strides, t0))
        rows.append(row)
    return pd.DataFrame(rows)


def walk(
    fmu_dir: Path, cycles: int, impedance: ImpedanceTable | None = None, *, max_time: float | None = None,
    actuator: str | None = "actuator.fmu", walker_parameters: dict[str, float] | None = None,
    actuator_options: dict[str, object] | None = None, torque_limit: float | None = None,
    compensation: bool = True, controller_step: float = CONTROLLER_STEP,
    grf_threshold: float = DEFAULT_THRESHOLD_N, link_thresholds: LinkThresholds | None = None,
    walker: str = DEFAULT_WALKER,
) -> WalkResult:
    """Run until ``cycles`` prosthesis gait cycles are complete, the walker falls, or ``max_time`` [s].

    ``actuator``: an FMU file in ``fmu_dir``, ``udp://host:port`` or another hardware setting
    (:func:`kneecosim.cosim.hardware.is_hardware`), or None (the controller's command straight on the knee,
    clipped to ± ``torque_limit`` [N·m] when given); ``compensation``: the controller's feed-forward of the
    actuator's friction and inertia (pointless without an actuator);
    ``controller_step``: the controller's sampling period [s] (a multiple of the 1 ms base step);
    ``grf_threshold``: the vertical foot force [N] that dates the gait events of the symmetry columns;
    ``link_thresholds``: below them a hardware walk is told degraded (``hardware["degraded"]``);
    ``walker``: the walker FMU (``<walker>.fmu`` in ``fmu_dir``, one of
    :func:`~kneecosim.prosthesis_system.walkers`); without ``impedance``, the prosthesis's table is the walker's
    nominal one (its human's intact knee's, :class:`WalkerModel`), and its controller starts where the walker's
    model says.

    Ctrl-C or SIGTERM ends the walk where it is: the result keeps what was walked, with ``interrupted`` set."""
    if cycles < 1:
        raise ValueError(f"cycles = {cycles} must be at least 1")
    check_number("grf_threshold", grf_threshold, 0.0, what="a finite force", unit="N")
    model = walker_model(walker)
    controller = ProsthesisController(S.CONTROLLER, impedance=impedance or model.nominal,
                                      compensation=compensation, initial_phase=model.initial_phase)
    max_time = max_time if max_time is not None else 2.0 * cycles + 5.0
    system = build_prosthesis_system(fmu_dir, controller, actuator=actuator, walker=f"{walker}.fmu",
                                     walker_parameters=walker_parameters, actuator_options=actuator_options,
                                     torque_limit=torque_limit, controller_step=controller_step)
    ideal = tuple(r for r in RECORDED if not r.startswith(S.signal(S.ACTUATOR, "")))  # no actuator's signals
    recorded = RECORDED if actuator is not None else ideal
    # the normative measures' signals that this walker has (the 5-segment walker has no ankle)
    outputs = set(system.component(S.WALKER).outputs)
    recorded += tuple(S.walker(s) for s in NORMATIVE_SIGNALS if s in outputs and S.walker(s) not in recorded)
    recorder = Recorder(recorded, capacity=int(max_time / BASE_STEP) + 2)
    hardware = system.component(S.ACTUATOR) if is_hardware(actuator) else None
    interrupted = None
    with system:
        # Hardware keeps its own clock: the master paces its steps to the wall clock.
        execution = Execution(system, real_time_factor=1.0 if hardware is not None and hardware.paced else None)
        execution.add_observer(recorder)
        try:
            execution.initialize()  # opens the hardware session
            execution.run_until(max_time, stop=HeelStrikeStop(execution, controller, cycles, hardware=hardware))
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: what was walked is kept, as after a lost device
            interrupted = exc
        fallen = execution.value(S.FALLEN) > 0.5
        t_end = execution.time
    hw = None
    if hardware is not None:  # after the close: the adapter's counters include what its close sent
        hw = hardware_record(hardware, execution.pacer, link_thresholds or LinkThresholds())
        hw["interrupted"] = interrupted is not None
    ts = recorder.to_dataframe()
    params = walker_parameters or {}
    mass, belt = walker_mass(params, walker), params.get("treadmill_speed", 0.0)
    fallen_at = t_end if fallen else None
    # a walk interrupted at its start has no gait to segment
    walked = len(ts) >= 2
    gait = gait_table(ts, mass, controller.thresholds, belt, ticks=round(controller_step / BASE_STEP),
                      grf_threshold=grf_threshold) if walked else pd.DataFrame()
    normative = walk_normative(ts, mass * GRAVITY, fallen_at, belt) if walked else None
    return WalkResult(timeseries=ts, gait=gait, fallen_at=fallen_at, hardware=hw, normative=normative,
                      interrupted=interrupted)


def walk_normative(ts: pd.DataFrame, body_weight: float, fallen_at: float | None = None,
                   belt_speed: float = 0.0) -> NormativeMeasures:
    """The intact leg's normative measures (:func:`kneecosim.normative.normative_measures`) of a walk's time
    series ``ts`` (columns ``time`` [s] and ``walker.<output>``): every intact cycle after the
    :data:`NORMATIVE_SKIP` start-up ones, the forces over ``body_weight`` [N]; ``fallen_at`` [s] when it fell,
    ``belt_speed`` [m/s] on a treadmill."""
    prefix = S.walker("")
    signals = {c.removeprefix(prefix): ts[c].to_numpy() for c in ts.columns if c.startswith(prefix)}
    recording = Recording(ts["time"].to_numpy(), signals, body_weight, fallen_at is not None,
                          math.nan if fallen_at is None else fallen_at)
    # a cycle is more than one sample: the series' length bounds the cycles
    return normative_measures(recording, skip=NORMATIVE_SKIP, count=len(ts), belt_speed=belt_speed)


def symmetry_lines(gait: pd.DataFrame) -> list[str]:
    """The printed summary of a walk's gait symmetry: per measure both sides' means and the mean indices."""
    lines = [f"gait symmetry over {int(gait['sym_si_stance_time'].notna().sum())} bilateral strides "
             "(p: prosthesis, i: intact; mean (SD)):",
             f"  {'measure':12s} {'p':>8s} {'i':>8s} {'SI [%]':>15s} {'p/i':>17s} {'(i-p)/(i+p)':>17s}"]
    for m in MEASURES:
        p, i = (gait[measure_column(m, side)].mean() for side in ("prosthesis", "intact"))
        cells = []
        for x, digits in (("si", 2), ("ratio", 4), ("nd", 4)):
            v = gait[index_column(x, m)]
            cells.append(f"{v.mean():.{digits}f} ({v.std(ddof=1):.{digits}f})")
        lines.append(f"  {m:12s} {p:8.3f} {i:8.3f} {cells[0]:>15s} {cells[1]:>17s} {cells[2]:>17s}"
                     f"   [{UNITS[m]}]")
    return lines


@functools.cache  # one entry a walker
def _body_masses(walker: str) -> tuple[tuple[str, float], ...]:
    """The committed ``walker``'s bodies and masses [kg], read from its ``.osim`` once (12 ms a read: a search
    that weighs every walk would read it hundreds of times)."""
    from kneecosim.models.osim import read_osim

    return tuple((b.name, b.mass) for b in read_osim(walker_model(walker).osim).bodies)


def walker_mass(walker_parameters: dict[str, float] | None = None, walker: str = DEFAULT_WALKER) -> float:
    """Total body mass [kg]: the committed ``walker``'s (its ``.osim``), with any body mass a subject's
    walker parameters set (``<body>_mass``) in place of the file's."""
    params = walker_parameters or {}
    return float(sum(params.get(f"{name}_mass", mass) for name, mass in _body_masses(walker)))


def knee_profiles_figure(ts: pd.DataFrame, gait: pd.DataFrame) -> Figure:
    """Both knees over the prosthesis gait cycle (0–100 %), one light line per cycle and the mean, over the
    normative knee's mean ± 1 SD (grey, heel strike at 0 %: the prosthesis's cycle; the intact leg's own,
    against the same band, is :func:`kneecosim.normative_figure.joint_profiles_figure`'s)."""
    from matplotlib.figure import Figure

    t = ts["time"].to_numpy()
    grid = np.linspace(0, 100, 201)
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    draw_joint_band(ax, KNEE, grid, label="normative knee, mean ± 1 SD (heel strike at 0 %)")
    for col, color, label in ((S.KNEE_R, "tab:red", "prosthesis (right)"),
                              (S.KNEE_L, "tab:blue", "intact (left)")):
        curves = []
        for _, row in gait.iterrows():
            s = row["start_s"]
            tt = s + grid / 100 * row["duration_s"]
            curves.append(np.rad2deg(np.interp(tt, t, ts[col].to_numpy())))
        for c in curves:
            ax.plot(grid, c, color=color, alpha=0.15, lw=0.8)
        if curves:
            ax.plot(grid, np.mean(curves, axis=0), color=color, lw=2, label=label)
    ax.set_xlabel("gait cycle [%] (from prosthesis heel strike)")
    ax.set_ylabel("knee flexion [deg]")
    if len(gait):
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no complete gait cycle", ha="center", va="center", transform=ax.transAxes)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_knee_profiles(ts: pd.DataFrame, gait: pd.DataFrame, path: Path) -> Path:
    """``knee_profiles.png``: :func:`knee_profiles_figure` written to ``path``."""
    return save_figure(knee_profiles_figure(ts, gait), Path(path))


def write_walk(result: WalkResult, out_dir: Path) -> dict[str, Path]:
    """Write the files of a walk into ``out_dir``; returns their paths. An interrupted walk gets its data
    but not the figures: it is stopping, and drawing (matplotlib's import first) could take seconds."""
    out_dir = Path(out_dir)
    paths = {
        "timeseries": write_parquet_atomic(out_dir / "timeseries.parquet", result.timeseries),
        "gait": write_parquet_atomic(out_dir / "gait.parquet", result.gait),
    }
    figures = {"knee_profiles": out_dir / "knee_profiles.png", "joint_profiles": out_dir / JOINT_FIGURE}
    if result.interrupted is None:
        paths["knee_profiles"] = plot_knee_profiles(result.timeseries, result.gait, figures["knee_profiles"])
    if result.interrupted is None and result.normative is not None:
        paths["joint_profiles"] = plot_joint_profiles(result.normative, figures["joint_profiles"])
    for name, path in figures.items():
        if name not in paths:  # an earlier walk's figure in this folder is not this walk's
            path.unlink(missing_ok=True)
    if result.hardware is not None:
        paths["hardware"] = write_json_atomic(out_dir / "hardware.json", result.hardware)
    else:  # an earlier hardware walk's record in this folder is not this walk's
        (out_dir / "hardware.json").unlink(missing_ok=True)
    return paths
