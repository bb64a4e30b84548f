"""What the HIL protocol's values are to kneecosim's actuator: the channels of its UDP adapter (the application's
configuration of :class:`kneecosim.cosim.hil.HILAdapter`, which knows only the protocol's fields).

A command carries the actuator FMU's inputs, a reply its outputs (``docs/hil-protocol.md`` §2 lists both against
the wire fields), so ``udp://HOST:PORT`` with :data:`ACTUATOR_CHANNELS` has the inputs and outputs of
``actuator.fmu`` and two more: the knee angle and velocity the device measured (``device_knee_angle``,
``device_knee_velocity``). A device serving another FMU (the emulator, :mod:`kneecosim.hil_emulator`) maps its
variables with the same table.
"""

from __future__ import annotations

from collections.abc import Mapping

from kneecosim.cosim.hardware import hardware_scheme
from kneecosim.cosim.hil import SATURATED, HILChannels

COMMAND_CHANNELS = ("torque_command", "knee_angle", "knee_velocity")
"""The actuator's inputs a command carries, as its ``effort``, ``position``, ``velocity``."""
REPLY_CHANNELS = {"knee_angle": "position", "knee_velocity": "velocity", "knee_torque": "effort",
                  "motor_current": "current", "motor_voltage": "voltage", "motor_speed": "speed",
                  "screw_force": "aux_0", "moment_arm": "aux_1"}
"""The actuator's measured signals a reply carries, by reply field (``saturated`` is the SATURATED status bit)."""
ACTUATOR_OUTPUTS = ("knee_torque", "motor_current", "motor_voltage", "motor_speed", "screw_force", "moment_arm",
                    SATURATED)
"""The actuator FMU's outputs, in its order, as a reply carries them."""

ACTUATOR_CHANNELS = HILChannels(
    inputs=COMMAND_CHANNELS,
    outputs=(*((name, REPLY_CHANNELS.get(name, name)) for name in ACTUATOR_OUTPUTS),
             ("device_knee_angle", "position"), ("device_knee_velocity", "velocity")),
    zero_at_fault=("knee_torque", "motor_current", "motor_voltage", "screw_force", SATURATED),
)
"""The actuator's UDP adapter: the FMU's inputs and outputs, then the knee angle [rad] and velocity [rad/s] the
device measured; at a fault the torque, current, voltage, screw force and saturation go to zero."""


def adapter_options(setting: object, options: Mapping[str, object] | None = None) -> dict[str, object]:
    """The options of the actuator's hardware adapter for ``setting``: a ``udp://`` one gets
    :data:`ACTUATOR_CHANNELS` unless ``options`` give channels."""
    out = dict(options or {})
    if hardware_scheme(setting) == "udp":
        out.setdefault("channels", ACTUATOR_CHANNELS)
    return out
