"""The actuator on its own: the actuator FMU driven over the normative knee trajectory.

A 1 kHz trajectory player (a Python component) feeds the actuator FMU the knee angle and speed of
able-bodied walking and, as the torque command, the knee moment a healthy knee produces
(:mod:`kneecosim.models.gait_reference`). The summary says how well the actuator delivers it: torque tracking
error, peak current, voltage and motor speed, and the fraction of time a limit binds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim import signals as S
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.models.gait_reference import knee_trajectory
from kneecosim.prosthesis_system import BASE_STEP

_GAIT = "gait"
"""The normative gait player driving the actuator (a component of this run's own system only)."""
_GAIT_OUTPUTS = (S.KNEE_ANGLE, S.KNEE_ANGULAR_VELOCITY, "torque")
"""The player's outputs: the normative knee angle [rad] and velocity [rad/s], the scaled knee moment [N·m]."""
_GAIT_TORQUE = S.signal(_GAIT, _GAIT_OUTPUTS[2])


@dataclass(frozen=True)
class ActuatorRunSummary:
    """Figures of one run. Torques [N·m], current [A], voltage [V], speed [rad/s], fractions in [0, 1]."""

    cycles: int
    duration_s: float
    torque_rms_error: float
    torque_peak_command: float
    torque_peak_delivered: float
    current_peak: float
    voltage_peak: float
    motor_speed_peak: float
    saturated_fraction: float
    timeseries: Path

    def as_text(self) -> str:
        return "\n".join(
            [
                f"actuator over {self.cycles} normative gait cycles ({self.duration_s:.1f} s at 1 kHz)",
                f"  torque command peak     {self.torque_peak_command:8.2f} N·m",
                f"  torque delivered peak   {self.torque_peak_delivered:8.2f} N·m",
                f"  torque tracking RMS err {self.torque_rms_error:8.3f} N·m",
                f"  motor current peak      {self.current_peak:8.2f} A",
                f"  motor voltage peak      {self.voltage_peak:8.2f} V",
                f"  motor speed peak        {self.motor_speed_peak:8.1f} rad/s",
                f"  time saturated          {100 * self.saturated_fraction:8.2f} %",
                f"  time series             {self.timeseries}",
            ]
        )


TorqueScale = float | Callable[[float], float]
"""A factor on the torque command: a number, or a function of the sample time [s] giving the factor."""


def _scale_function(torque_scale: TorqueScale) -> Callable[[float], float]:
    if callable(torque_scale):
        def checked(t: float) -> float:
            x = torque_scale(t)
            try:
                x = float(x)
            except (TypeError, ValueError):
                raise ValueError(f"torque_scale({t!r}) = {x!r} is not a number") from None
            if not math.isfinite(x):
                raise ValueError(f"torque_scale({t!r}) = {x!r} is not finite")
            return x
        return checked
    if isinstance(torque_scale, bool) or not isinstance(torque_scale, int | float) or not math.isfinite(torque_scale):
        raise ValueError(f"torque_scale = {torque_scale!r} must be a finite number or a function of time")
    factor = float(torque_scale)
    return lambda t: factor


def run_actuator_trajectory(
    fmu_dir: Path, out_dir: Path, cycles: int = 10, cycle_duration: float = 1.1, body_mass: float = 72.0,
    *, torque_scale: TorqueScale = 1.0,
) -> ActuatorRunSummary:
    """Drive ``actuator.fmu`` from ``fmu_dir`` over ``cycles`` normative gait cycles of
    ``cycle_duration`` [s] (a ``body_mass`` [kg] subject) and write ``out_dir/timeseries.parquet``;
    returns the summary.

    ``torque_scale``: the torque command is the normative knee moment times this factor, a number or
    a function ``f(t)`` of the sample time ``t`` [s] (e.g. a stiffer stance: a factor in stance only,
    ``notebooks/actuator_saturation.ipynb``). The knee's angle and speed are the normative ones
    whatever the factor; the summary's tracking error is against the scaled command."""
    if cycles < 1:
        raise ValueError(f"cycles = {cycles} must be at least 1")
    fmu = Path(fmu_dir) / "actuator.fmu"
    knee_trajectory(np.zeros(1), cycle_duration, body_mass)  # validates the arguments before any work
    scale = _scale_function(torque_scale)

    def player(t: float, h: float, u: np.ndarray) -> np.ndarray:
        # Sample at the end of the step, where the actuator's inputs are consumed under Gauss-Seidel.
        k = knee_trajectory(np.array([t + h]), cycle_duration, body_mass)
        return np.array([k.angle[0], k.velocity[0], k.torque[0] * scale(t + h)])

    system = System(BASE_STEP)
    system.add(FunctionComponent(_GAIT, player, inputs=(), outputs=_GAIT_OUTPUTS))
    system.add(FMUComponent(fmu, S.ACTUATOR))
    system.connect(
        S.connection(S.signal(_GAIT, S.KNEE_ANGLE), S.ACTUATOR_KNEE_ANGLE),
        S.connection(S.signal(_GAIT, S.KNEE_ANGULAR_VELOCITY), S.ACTUATOR_KNEE_VELOCITY),
        S.connection(_GAIT_TORQUE, S.ACTUATOR_TORQUE_COMMAND),
    )
    duration = cycles * cycle_duration
    recorder = Recorder(capacity=int(duration / BASE_STEP) + 2)
    with system:
        execution = Execution(system)
        execution.add_observer(recorder)
        execution.initialize()
        execution.run_until(duration)
    df = recorder.to_dataframe()
    out = recorder.write_parquet(Path(out_dir) / "timeseries.parquet")
    # Skip the first cycle: the current loop and the acceleration filter start from rest.
    steady = df[df["time"] >= cycle_duration]
    cmd, got = steady[_GAIT_TORQUE].to_numpy(), steady[S.ACTUATOR_KNEE_TORQUE].to_numpy()
    return ActuatorRunSummary(
        cycles=cycles,
        duration_s=duration,
        torque_rms_error=float(np.sqrt(np.mean((got - cmd) ** 2))),
        torque_peak_command=float(np.max(np.abs(cmd))),
        torque_peak_delivered=float(np.max(np.abs(got))),
        current_peak=float(np.max(np.abs(steady[S.ACTUATOR_MOTOR_CURRENT]))),
        voltage_peak=float(np.max(np.abs(steady[S.ACTUATOR_MOTOR_VOLTAGE]))),
        motor_speed_peak=float(np.max(np.abs(steady[S.ACTUATOR_MOTOR_SPEED]))),
        saturated_fraction=float(np.mean(steady[S.ACTUATOR_SATURATED] > 0.5)),
        timeseries=out,
    )


def input_tapes(cycles: int = 10, cycle_duration: float = 1.1, body_mass: float = 72.0, seed: int = 0,
                ) -> dict[str, np.ndarray]:
    """Input sequences for ``actuator.fmu``, one row per 1 ms step (held over it): ``torque_command`` [N·m],
    ``knee_angle`` [rad], ``knee_velocity`` [rad/s], in the FMU's input order; ``cycles`` gait cycles long.

    - ``normative gait``: what :func:`run_actuator_trajectory` feeds (``kneecosim run``): the normative knee
      of a ``body_mass`` [kg] subject at the end of each step;
    - ``saturating gait``: the same with 4 times the torque and twice the knee speed, so that the current
      limit binds in stance and the voltage rail in the fast swing (some 20 % of the steps saturated);
    - ``random``: independent uniform draws every step (``seed``) over ±150 N·m, -0.3 to 2.5 rad and
      ±12 rad/s: every step a jump, and the rail often.

    The tapes of the composed step's agreement and cost (``tests/test_actuator_fmu.py``,
    ``benchmarks/actuator_cost.py``).
    """
    n = round(cycles * cycle_duration / BASE_STEP)
    k = knee_trajectory((np.arange(n) + 1) * BASE_STEP, cycle_duration, body_mass)
    gait = np.column_stack([k.torque, k.angle, k.velocity])
    rng = np.random.default_rng(seed)
    random = np.column_stack([rng.uniform(-150.0, 150.0, n), rng.uniform(-0.3, 2.5, n), rng.uniform(-12.0, 12.0, n)])
    return {"normative gait": gait, "saturating gait": gait * np.array([4.0, 1.0, 2.0]), "random": random}
