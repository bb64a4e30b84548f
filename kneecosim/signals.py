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
HIP_VELOCITY = "hip_{side}_u"
"""Hip angular velocity [rad/s] of a leg."""
ANKLE = "ankle_{side}"
"""Ankle angle [rad] of a leg (the walker with feet; the 5-segment walker's is 0)."""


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
HIP_R_U = leg(HIP_VELOCITY, "r")
ANKLE_R, ANKLE_L = leg(ANKLE, "r"), leg(ANKLE, "l")
PELVIS_TX, PELVIS_TY, PELVIS_TX_U = walker("pelvis_tx"), walker("pelvis_ty"), walker("pelvis_tx_u")
PELVIS_TILT = walker("pelvis_tilt")
"""Trunk (pelvis) pitch [rad]."""
FALLEN = walker("fallen")
STANCE_PEAK_L = walker("stance_peak_l")
ADAPT_THETA_E = walker("adapt_theta_e")
PROSTHESIS_KNEE_TORQUE = walker("prosthesis_knee_torque")
"""The walker's input: the torque on the prosthesis knee [N·m]."""

KNEE_ANGLE, KNEE_ANGULAR_VELOCITY, LOAD = "knee_angle", "knee_velocity", "grf_y"
"""An FSM's (the controller's and the intact observer's) inputs [rad, rad/s, N]; the actuator's knee inputs are
the first two."""
FSM_INPUTS = (KNEE_ANGLE, KNEE_ANGULAR_VELOCITY, LOAD)
"""The prosthesis controller's inputs, in its order."""
TORQUE_COMMAND = "torque_command"
"""The controller's output and the actuator's (and the torque limiter's) input [N·m]."""

CONTROLLER_PHASE = phase(CONTROLLER)
INTACT_PHASE_PHASE = phase(INTACT_PHASE)
CONTROLLER_TORQUE_COMMAND = signal(CONTROLLER, TORQUE_COMMAND)
LIMITED_TORQUE = signal(TORQUE_LIMITER, "torque")

ACTUATOR_KNEE_TORQUE = signal(ACTUATOR, "knee_torque")
ACTUATOR_TORQUE_COMMAND = signal(ACTUATOR, TORQUE_COMMAND)
ACTUATOR_KNEE_ANGLE = signal(ACTUATOR, KNEE_ANGLE)
ACTUATOR_KNEE_VELOCITY = signal(ACTUATOR, KNEE_ANGULAR_VELOCITY)
ACTUATOR_MOTOR_CURRENT = signal(ACTUATOR, "motor_current")
ACTUATOR_MOTOR_VOLTAGE = signal(ACTUATOR, "motor_voltage")
ACTUATOR_MOTOR_SPEED = signal(ACTUATOR, "motor_speed")
"""The motor's speed [rad/s]."""
ACTUATOR_SCREW_FORCE = signal(ACTUATOR, "screw_force")
"""The nut's force on the crank [N], positive pushing (lengthening the screw)."""
ACTUATOR_MOMENT_ARM = signal(ACTUATOR, "moment_arm")
"""The slider-crank's moment arm ds/dθ [m]."""
ACTUATOR_SATURATED = signal(ACTUATOR, "saturated")


def fsm_connections(fsm: str, side: str) -> tuple[str, str, str]:
    """The inputs of the FSM component ``fsm`` (knee angle, knee velocity, load) wired from leg ``side``."""
    return (connection(leg(KNEE, side), signal(fsm, KNEE_ANGLE)),
            connection(leg(KNEE_VELOCITY, side), signal(fsm, KNEE_ANGULAR_VELOCITY)),
            connection(leg(GRF_Y, side), signal(fsm, LOAD)))
