"""``kneecosim walk``: the walker with the prosthesis at a fixed impedance for N gait cycles.

Writes ``timeseries.parquet`` (column ``time`` [s], one column per signal ``component.variable``),
``gait.parquet`` (one row per prosthesis gait cycle) and ``knee_profiles.png`` (both knees over the
normalised gait cycle), and returns the gait table.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kneecosim.cosim.master import Execution
from kneecosim.cosim.recorder import Recorder
from kneecosim.files import save_figure, write_json_atomic, write_parquet_atomic
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import BASE_STEP, build_prosthesis_system
from kneecosim.trial import knee_cycles
from kneecosim.tuner.features import pair_cycles
from kneecosim.tuner.fsm import FSMThresholds, ProsthesisController
from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance

GRAVITY = 9.81
RECORDED = (
    "walker.pelvis_tx", "walker.pelvis_ty", "walker.pelvis_tx_u", "walker.hip_r", "walker.hip_l",
    "walker.knee_r", "walker.knee_l", "walker.knee_r_u", "walker.knee_l_u",
    "walker.grf_r_x", "walker.grf_r_y", "walker.grf_l_x", "walker.grf_l_y", "walker.fallen",
    "controller.phase", "intact_phase.phase", "controller.torque_command", "actuator.knee_torque",
    "actuator.motor_current",
    "actuator.motor_voltage", "actuator.saturated", "walker.stance_peak_l", "walker.adapt_theta_e",
)


@dataclass(frozen=True)
class WalkResult:
    """A walk: the recorded signals, the per-cycle gait table, and whether and when it fell [s]."""

    timeseries: pd.DataFrame
    gait: pd.DataFrame
    fallen_at: float | None
    hardware: dict | None = None
    """With a hardware actuator: the adapter's packet counters, its fault (if any) and the real-time
    pacer's overrun statistics."""


def gait_table(ts: pd.DataFrame, body_mass: float, thresholds: FSMThresholds | None = None,
               belt_speed: float = 0.0) -> pd.DataFrame:
    """One row per complete prosthesis gait cycle: timing, speed, cadence, stride length, both knees'
    feature angles [deg] and phase durations [s] (segmented as the tuner segments them:
    :func:`kneecosim.trial.knee_cycles`), and the peak vertical foot force [body weights]. Speed and stride
    are over the ground surface: on a treadmill the belt's travel (``belt_speed`` [m/s]) is added."""
    t = ts["time"].to_numpy()
    pros, intact = knee_cycles({c: ts[c].to_numpy() for c in ts.columns}, thresholds or FSMThresholds())
    partner = {p.start_s: i for p, i in pair_cycles(pros, intact)} if intact else {}
    x = ts["walker.pelvis_tx"].to_numpy()
    fy = np.maximum(ts["walker.grf_r_y"].to_numpy(), ts["walker.grf_l_y"].to_numpy())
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
        rows.append(row)
    return pd.DataFrame(rows)


def walk(
    fmu_dir: Path, cycles: int, impedance: ImpedanceTable | None = None, *, max_time: float | None = None,
    actuator: str = "actuator.fmu", walker_parameters: dict[str, float] | None = None,
    actuator_options: dict[str, object] | None = None,
) -> WalkResult:
    """Run until ``cycles`` prosthesis gait cycles are complete, the walker falls, or ``max_time`` [s]."""
    if cycles < 1:
        raise ValueError(f"cycles = {cycles} must be at least 1")
    controller = ProsthesisController("controller", impedance=impedance or nominal_impedance())
    max_time = max_time if max_time is not None else 2.0 * cycles + 5.0
    system = build_prosthesis_system(fmu_dir, controller, actuator=actuator, walker_parameters=walker_parameters,
                                     actuator_options=actuator_options)
    recorder = Recorder(RECORDED, capacity=int(max_time / BASE_STEP) + 2)
    hardware = actuator.startswith("udp://")
    with system:
        # Hardware keeps its own clock: the master paces its steps to the wall clock.
        execution = Execution(system, real_time_factor=1.0 if hardware else None)
        execution.add_observer(recorder)
        execution.initialize()
        execution.run_until(max_time, stop=HeelStrikeStop(execution, controller, cycles, hardware=hardware))
        fallen = execution.value("walker.fallen") > 0.5
        t_end = execution.time
        hw = None
        if hardware:
            from kneecosim.cosim.hil import hardware_record

            hw = hardware_record(system.component("actuator"), execution.pacer)
    ts = recorder.to_dataframe()
    params = walker_parameters or {}
    gait = gait_table(ts, walker_mass(params), controller.thresholds, params.get("treadmill_speed", 0.0))
    return WalkResult(timeseries=ts, gait=gait,
                      fallen_at=t_end if fallen else None,
                      hardware=hw)


class HeelStrikeStop:
    """The stop condition of :func:`walk`: true after ``cycles`` complete prosthesis gait cycles (the
    first heel strike, SWE → STF of ``controller.phase``, ends the start-up swing; cycles count between
    strikes), once the walker has fallen, or (``hardware``) once the actuator adapter has faulted.

    Signal names are resolved once, here; each call reads two or three entries of the live value vector."""

    def __init__(self, execution: Execution, controller: ProsthesisController, cycles: int, *,
                 hardware: bool = False) -> None:
        self.controller = controller
        self.cycles = cycles
        self.strikes = 0
        """Prosthesis heel strikes seen so far."""
        self._last_phase = int(controller.phase)
        self._values = execution.values
        self._fallen = execution.index("walker.fallen")
        self._faulted = execution.index("actuator.hil_faulted") if hardware else None

    def __call__(self, _execution: Execution) -> bool:
        ph = self.controller.phase
        if ph == 0 and self._last_phase == 3:
            self.strikes += 1
        self._last_phase = ph
        v = self._values
        faulted = self._faulted is not None and v[self._faulted] > 0.5
        return bool(self.strikes > self.cycles or v[self._fallen] > 0.5 or faulted)


def walker_mass(walker_parameters: dict[str, float] | None = None) -> float:
    """Total body mass [kg]: the committed walker's (its ``.osim``), with any body mass a subject's
    walker parameters set (``<body>_mass``) in place of the file's."""
    from kneecosim.models.multibody import WALKER_OSIM
    from kneecosim.models.osim import read_osim

    params = walker_parameters or {}
    return float(sum(params.get(f"{b.name}_mass", b.mass) for b in read_osim(WALKER_OSIM).bodies))


def plot_knee_profiles(ts: pd.DataFrame, gait: pd.DataFrame, path: Path) -> Path:
    """Both knees over the prosthesis gait cycle (0–100 %), one light line per cycle and the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ts["time"].to_numpy()
    grid = np.linspace(0, 100, 201)
    fig, ax = plt.subplots(figsize=(7, 4))
    for col, color, label in (("walker.knee_r", "tab:red", "prosthesis (right)"),
                              ("walker.knee_l", "tab:blue", "intact (left)")):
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
    try:
        return save_figure(fig, Path(path))
    finally:
        plt.close(fig)


def write_walk(result: WalkResult, out_dir: Path) -> dict[str, Path]:
    """Write the three files of a walk into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    paths = {
        "timeseries": write_parquet_atomic(out_dir / "timeseries.parquet", result.timeseries),
        "gait": write_parquet_atomic(out_dir / "gait.parquet", result.gait),
        "knee_profiles": plot_knee_profiles(result.timeseries, result.gait, out_dir / "knee_profiles.png"),
    }
    if result.hardware is not None:
        paths["hardware"] = write_json_atomic(out_dir / "hardware.json", result.hardware)
    return paths
