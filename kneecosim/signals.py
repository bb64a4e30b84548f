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


def knee(side: str) -> str:
    """Knee angle [rad] of leg ``side`` (``"r"`` or ``"l"``)."""
    return walker(f"knee_{side}")


def knee_velocity(side: str) -> str:
    """Knee angular velocity [rad/s] of leg ``side``."""
    return walker(f"knee_{side}_u")


def grf_y(side: str) -> str:
    """Vertical ground reaction force [N] on the foot of leg ``side``."""
    return walker(f"grf_{side}_y")


def grf_x(side: str) -> str:
    """Horizontal ground reaction force [N] on the foot of leg ``side``."""
    return walker(f"grf_{side}_x")


def foot_x(side: str) -> str:
    """Horizontal position [m] of the foot of leg ``side``."""
    return walker(f"foot_{side}_x")


def hip(side: str) -> str:
    """Hip angle [rad] of leg ``side``."""
    return walker(f"hip_{side}")


def phase(fsm: str) -> str:
    """The phase output (0..3) of the FSM component ``fsm`` (:data:`CONTROLLER` or :data:`INTACT_PHASE`)."""
    return signal(fsm, "phase")


KNEE_R, KNEE_L = knee("r"), knee("l")
KNEE_R_U, KNEE_L_U = knee_velocity("r"), knee_velocity("l")
GRF_R_Y, GRF_L_Y = grf_y("r"), grf_y("l")
GRF_R_X, GRF_L_X = grf_x("r"), grf_x("l")
FOOT_R_X, FOOT_L_X = foot_x("r"), foot_x("l")
HIP_R, HIP_L = hip("r"), hip("l")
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
ACTUATOR_HIL_FAULTED = signal(ACTUATOR, "hil_faulted")


def fsm_connections(fsm: str, side: str) -> tuple[str, str, str]:
    """The inputs of the FSM component ``fsm`` (knee angle, knee velocity, load) wired from leg ``side``."""
    return (connection(knee(side), signal(fsm, "knee_angle")),
            connection(knee_velocity(side), signal(fsm, "knee_velocity")),
            connection(grf_y(side), signal(fsm, "grf_y")))
