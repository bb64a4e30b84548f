"""The standard system's signal names, declared once: its components (:mod:`kneecosim.prosthesis_system`) and
their variables as the master names them (``component.variable``), and the wiring strings made of them.

The walker's outputs are the walker FMU's (both walkers have these), the controller's and the intact observer's
those of :class:`kneecosim.tuner.fsm.ProsthesisController`, the actuator's the actuator FMU's. The walker's own
outputs without the component (``knee_l``, as :mod:`kneecosim.normative` reads them) are its FMU's names.
"""

from __future__ import annotations

WALKER = "walker"
ACTUATOR = "actuator"
CONTROLLER = "controller"
"""The prosthesis controller (the FSM-IC of the right knee)."""
INTACT_PHASE = "intact_phase"
"""The intact leg's FSM observer: the prosthesis's FSM run on the left knee and foot."""
TORQUE_LIMITER = "torque_limit"

PROSTHESIS_SIDE = "r"
INTACT_SIDE = "l"
"""The walker's legs by their suffix: the prosthesis is the right leg."""


def signal(component: str, variable: str) -> str:
    """``component.variable``, the master's name of a signal."""
    return f"{component}.{variable}"


def connection(source: str, target: str) -> str:
    """A wiring string, ``source -> target`` (signal names)."""
    return f"{source} -> {target}"


def walker(variable: str) -> str:
    """A walker output's (or input's) signal name, e.g. ``walker("pelvis_tx")``."""
    return signal(WALKER, variable)


KNEE = "knee_{side}"
"""Knee angle [rad] of a leg: a walker output's name with the leg's suffix for ``{side}`` (:func:`leg`)."""
KNEE_VELOCITY = "knee_{side}_u"
"""Knee angular velocity [rad/s] of a leg."""
GRF_Y, GRF_X = "grf_{side}_y", "grf_{side}_x"
"""Vertical and horizontal ground reaction force [N] on a leg's foot."""
FOOT_X = "foot_{side}_x"
"""Horizontal position [m] of a leg's foot."""
HIP = "hip_{side}"
"""Hip angle [rad] of a leg."""


def leg(output: str, side: str) -> str:
    """The signal name of walker output ``output`` (e.g. :data:`KNEE`) of leg ``side`` (``"r"`` or ``"l"``)."""
    return walker(output.format(side=side))


def phase(fsm: str) -> str:
    """The phase output (0..3) of the FSM component ``fsm`` (:data:`CONTROLLER` or :data:`INTACT_PHASE`)."""
    return signal(fsm, "phase")


KNEE_R, KNEE_L = leg(KNEE, "r"), leg(KNEE, "l")
KNEE_R_U, KNEE_L_U = leg(KNEE_VELOCITY, "r"), leg(KNEE_VELOCITY, "l")
GRF_R_Y, GRF_L_Y = leg(GRF_Y, "r"), leg(GRF_Y, "l")
GRF_R_X, GRF_L_X = leg(GRF_X, "r"), leg(GRF_X, "l")
FOOT_R_X, FOOT_L_X = leg(FOOT_X, "r"), leg(FOOT_X, "l")
HIP_R, HIP_L = leg(HIP, "r"), leg(HIP, "l")
PELVIS_TX, PELVIS_TY, PELVIS_TX_U = walker("pelvis_tx"), walker("pelvis_ty"), walker("pelvis_tx_u")
FALLEN = walker("fallen")
STANCE_PEAK_L = walker("stance_peak_l")
ADAPT_THETA_E = walker("adapt_theta_e")
PROSTHESIS_KNEE_TORQUE = walker("prosthesis_knee_torque")
"""The walker's input: the torque on the prosthesis knee [N·m]."""

CONTROLLER_PHASE = phase(CONTROLLER)
INTACT_PHASE_PHASE = phase(INTACT_PHASE)
CONTROLLER_TORQUE_COMMAND = signal(CONTROLLER, "torque_command")
LIMITED_TORQUE = signal(TORQUE_LIMITER, "torque")

ACTUATOR_KNEE_TORQUE = signal(ACTUATOR, "knee_torque")
ACTUATOR_TORQUE_COMMAND = signal(ACTUATOR, "torque_command")
ACTUATOR_MOTOR_CURRENT = signal(ACTUATOR, "motor_current")
ACTUATOR_MOTOR_VOLTAGE = signal(ACTUATOR, "motor_voltage")
ACTUATOR_SATURATED = signal(ACTUATOR, "saturated")


def fsm_connections(fsm: str, side: str) -> tuple[str, str, str]:
    """The inputs of the FSM component ``fsm`` (knee angle, knee velocity, load) wired from leg ``side``."""
    return (connection(leg(KNEE, side), signal(fsm, "knee_angle")),
            connection(leg(KNEE_VELOCITY, side), signal(fsm, "knee_velocity")),
            connection(leg(GRF_Y, side), signal(fsm, "grf_y")))
