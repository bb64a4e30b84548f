"""A test double of an actuator's physics behind the SDK's ``ActuatorBase``: what the bench drives in the tests and
in a dry run (``python -m kneecosim_osl.bench --actuator simulated``), where a Dephy actuator would be.

It keeps the SDK's own machinery (control modes and the methods each mode allows, ``MOTOR_CONSTANTS``, the
thermal limits' constants) and replaces only the hardware: a motor whose current follows the command with a
first-order lag, driving through a gear an output joint of inertia, viscous damping and a soft spring to 0 rad
(a free knee on a bench). Units are the Dephy driver's, which the bench assumes: current mA, voltage mV,
positions rad, velocities rad/s, torques N·m. Each :meth:`update` advances the model by ``1 / frequency`` s, so a
run is deterministic whatever the wall clock does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from opensourceleg.actuators.base import (
    CONTROL_MODE_CONFIGS,
    CONTROL_MODES,
    MOTOR_CONSTANTS,
    ActuatorBase,
    ControlModeConfig,
)

# A Dephy ActPack's motor constants (as the SDK's DEPHY_ACTUATOR_CONSTANTS), so that torque and current convert as
# on the hardware the bench is written for.
SIMULATED_CONSTANTS = MOTOR_CONSTANTS(MOTOR_COUNT_PER_REV=16384, NM_PER_AMP=0.1133, MAX_CASE_TEMPERATURE=80,
                                      MAX_WINDING_TEMPERATURE=110)


def _noop(_actuator: Any) -> None:
    """Mode entry and exit: nothing to tell a model (a Dephy stops its motor here)."""


_CONFIGS = CONTROL_MODE_CONFIGS(
    IDLE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    CURRENT=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    VOLTAGE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    TORQUE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
)


class SimulatedActuator(ActuatorBase):
    """An ``ActuatorBase`` whose hardware is a model (see the module doc).

    ``gear_ratio``: motor turns per output turn; ``frequency`` [Hz]: the update rate (one model step each);
    ``inertia`` [kg·m²], ``damping`` [N·m·s/rad], ``stiffness`` [N·m/rad]: the output joint's;
    ``current_time_constant`` [s]: the current loop's lag; ``max_current_ma`` [mA]: the driver's limit.
    """

    def __init__(self, tag: str = "knee", gear_ratio: float = 41.5, frequency: int = 1000, *, inertia: float = 0.05,
                 damping: float = 0.5, stiffness: float = 5.0, current_time_constant: float = 0.002,
                 max_current_ma: float = 30_000.0) -> None:
        for name, value in (("gear_ratio", gear_ratio), ("frequency", frequency), ("inertia", inertia),
                            ("current_time_constant", current_time_constant), ("max_current_ma", max_current_ma)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SimulatedActuator {name} = {value!r} must be a positive finite number")
        for name, value in (("damping", damping), ("stiffness", stiffness)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SimulatedActuator {name} = {value!r} must be a non-negative finite number")
        super().__init__(tag=tag, gear_ratio=gear_ratio, motor_constants=SIMULATED_CONSTANTS, frequency=frequency)
        self._inertia, self._damping, self._stiffness = float(inertia), float(damping), float(stiffness)
        self._tau_i = float(current_time_constant)
        self._max_current_ma = float(max_current_ma)
        self._command_ma = 0.0
        self._current_ma = 0.0
        self._voltage_mv = 0.0
        self._theta = 0.0
        self._omega = 0.0
        self.updates = 0
        """Model steps taken (one per :meth:`update`)."""

    @property
    def output_inertia(self) -> float:
        """The output joint's inertia [kg·m²], which the bench declares in its INFO."""
        return self._inertia

    @property
    def _CONTROL_MODE_CONFIGS(self) -> CONTROL_MODE_CONFIGS:  # noqa: N802 - the SDK's name
        return _CONFIGS

    # -- life cycle: a model has no port to open ---------------------------------------------------

    def start(self) -> None:
        self._is_open = self._is_streaming = True
        self.set_control_mode(CONTROL_MODES.VOLTAGE)  # as a Dephy starts: no current commanded

    def stop(self) -> None:
        self._command_ma = 0.0
        self.set_control_mode(CONTROL_MODES.IDLE)
        self._is_open = self._is_streaming = False

    def update(self) -> None:
        """One model step of ``1 / frequency`` s (exact for the current lag, semi-implicit Euler for the joint)."""
        dt = 1.0 / self.frequency
        if self.mode not in (CONTROL_MODES.CURRENT, CONTROL_MODES.TORQUE):
            self._command_ma = 0.0  # a driver out of current control delivers none here (voltage is not modelled)
        target = max(-self._max_current_ma, min(self._max_current_ma, self._command_ma))
        self._current_ma = target + (self._current_ma - target) * math.exp(-dt / self._tau_i)
        torque = self.output_torque
        accel = (torque - self._damping * self._omega - self._stiffness * self._theta) / self._inertia
        self._omega += accel * dt
        self._theta += self._omega * dt
        # the back-EMF and resistive drop of the SDK's reference winding (REFERENCE_RESISTANCE at 65 °C)
        kt = self.MOTOR_CONSTANTS.NM_PER_AMP
        self._voltage_mv = 1e3 * (self._current_ma * 1e-3 * self.MOTOR_CONSTANTS.REFERENCE_RESISTANCE
                                  + kt * self.motor_velocity)
        self.updates += 1

    def home(self, homing_voltage: int = 2000, homing_frequency: int | None = None, homing_direction: int = -1,
             output_position_offset: float = 0.0, current_threshold: int = 5000, velocity_threshold: float = 0.001,
             callback: Callable[[], None] | None = None) -> None:
        """The model's zero is its spring's rest: homed where it stands."""
        self.set_motor_zero_position(self._theta * self.gear_ratio + output_position_offset * self.gear_ratio)
        self._is_homed = True
        if callback is not None:
            callback()

    # -- commands ----------------------------------------------------------------------------------

    def set_motor_current(self, value: float) -> None:
        """Motor current command [mA]."""
        self._command_ma = float(value)

    def set_motor_torque(self, value: float) -> None:
        """Motor torque command [N·m] (at the rotor)."""
        self.set_motor_current(value / self.MOTOR_CONSTANTS.NM_PER_MILLIAMP)

    def set_output_torque(self, value: float) -> None:
        """Joint torque command [N·m]."""
        self.set_motor_torque(value / self.gear_ratio)

    def set_motor_voltage(self, value: float) -> None:
        """Voltage mode is not modelled: the double accepts 0 mV only (what the bench and homing ask)."""
        if value != 0:
            raise ValueError(f"SimulatedActuator {self.tag}: motor voltage {value!r} mV; the double models only 0")

    def set_motor_position(self, value: float) -> None:
        raise NotImplementedError(f"SimulatedActuator {self.tag}: position control is not modelled")

    def set_current_gains(self, kp: float = 40, ki: float = 400, kd: float = 0, ff: float = 128) -> None:
        """The model's current loop is its lag; the gains are accepted and not used."""

    def set_position_gains(self, kp: float = 30, ki: float = 0, kd: float = 0, ff: float = 0) -> None:
        raise NotImplementedError(f"SimulatedActuator {self.tag}: position control is not modelled")

    def _set_impedance_gains(self, k: float, b: float) -> None:
        raise NotImplementedError(f"SimulatedActuator {self.tag}: impedance control is not modelled")

    # -- measurements ------------------------------------------------------------------------------

    @property
    def commanded_output_torque(self) -> float:
        """The joint torque [N·m] commanded now (the watchdog test's observable)."""
        return self._command_ma * self.MOTOR_CONSTANTS.NM_PER_MILLIAMP * self.gear_ratio

    @property
    def output_torque(self) -> float:
        """The joint torque [N·m] the motor delivers now."""
        return self.motor_torque * self.gear_ratio

    @property
    def motor_position(self) -> float:
        return self._theta * self.gear_ratio - self.motor_zero_position

    @property
    def motor_velocity(self) -> float:
        return self._omega * self.gear_ratio

    @property
    def motor_voltage(self) -> float:
        return self._voltage_mv

    @property
    def motor_current(self) -> float:
        return self._current_ma

    @property
    def motor_torque(self) -> float:
        return self._current_ma * self.MOTOR_CONSTANTS.NM_PER_MILLIAMP

    @property
    def case_temperature(self) -> float:
        return 25.0

    @property
    def winding_temperature(self) -> float:
        return 25.0
