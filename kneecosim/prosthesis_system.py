"""The standard system of a trial: the walker, the prosthesis actuator and the prosthesis controller.

Stepping order (Gauss-Seidel, DESIGN.md §6): the 100 Hz controller reads the walker's knee and load
cell and commands a torque; the 1 kHz actuator turns it into the delivered torque at the walker's
knee angle and speed; the walker steps with that torque. Which actuator is used is configuration:
an FMU file (relative to the FMU folder) or a hardware address ``udp://host:port``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from kneecosim.cosim.component import Component
from kneecosim.cosim.system import System, make_component
from kneecosim.tuner.fsm import ProsthesisController

BASE_STEP = 1e-3  # s, walker and actuator
CONTROLLER_STEP = 1e-2  # s, the prosthesis controller's 100 Hz (the paper's)

CONNECTIONS = (
    "walker.knee_r -> controller.knee_angle",
    "walker.knee_r_u -> controller.knee_velocity",
    "walker.grf_r_y -> controller.grf_y",
    "controller.torque_command -> actuator.torque_command",
    "walker.knee_r -> actuator.knee_angle",
    "walker.knee_r_u -> actuator.knee_velocity",
    "actuator.knee_torque -> walker.prosthesis_knee_torque",
)


INTACT_OBSERVER_CONNECTIONS = (
    "walker.knee_l -> intact_phase.knee_angle",
    "walker.knee_l_u -> intact_phase.knee_velocity",
    "walker.grf_l_y -> intact_phase.grf_y",
)


@dataclass(frozen=True)
class Sensor:
    """A measuring component added to the standard system (e.g. :class:`kneecosim.cosim.goniometer.Goniometer`):
    stepped every ``step`` [s], its inputs wired by ``connections`` (``"walker.x -> name.y"``)."""

    component: Component
    step: float
    connections: tuple[str, ...]


def build_prosthesis_system(
    fmu_dir: Path,
    controller: ProsthesisController | None = None,
    *,
    actuator: str = "actuator.fmu",
    walker_parameters: Mapping[str, float] | None = None,
    actuator_parameters: Mapping[str, float] | None = None,
    actuator_options: Mapping[str, object] | None = None,
    intact_observer: bool = True,
    sensors: Sequence[Sensor] = (),
) -> System:
    """Walker + actuator + controller, connected. ``actuator``: an FMU path (relative paths are taken
    in ``fmu_dir``) or ``udp://host:port`` for hardware in the loop; ``actuator_options`` are its
    constructor's keyword arguments (e.g. ``deadline_s`` of a hardware adapter).

    ``intact_observer`` adds ``intact_phase``: the prosthesis's own FSM run on the intact leg's knee
    and load (its torque goes nowhere), so that the intact knee's phases follow exactly the rules and
    the 100 Hz sampling of the prosthesis's phases and both sides' phase durations are comparable.
    Its output ``intact_phase.phase`` is what the tuner segments the intact knee with.

    ``sensors`` are stepped after the controller and before the walker, so that, like the controller,
    they sample the walker's outputs at the start of their step."""
    fmu_dir = Path(fmu_dir)
    system = System(BASE_STEP)
    controller = controller or ProsthesisController("controller")
    made: list[Component] = []  # components made here, closed if the system cannot be completed
    try:
        system.add(controller, step=CONTROLLER_STEP)
        if intact_observer:
            system.add(ProsthesisController("intact_phase", thresholds=controller.thresholds, compensation=False),
                       step=CONTROLLER_STEP)
        for sensor in sensors:
            system.add(sensor.component, step=sensor.step)
        made.append(make_component("fmu", actuator, "actuator", fmu_dir, dict(actuator_options or {})))
        system.add(made[-1], parameters=actuator_parameters)
        made.append(make_component("fmu", "walker.fmu", "walker", fmu_dir, {}))
        system.add(made[-1], parameters=walker_parameters)
        system.connect(*CONNECTIONS)
        if intact_observer:
            system.connect(*INTACT_OBSERVER_CONNECTIONS)
        for sensor in sensors:
            system.connect(*sensor.connections)
    except BaseException:
        for comp in made:  # e.g. the actuator's extraction folder when the walker's FMU is missing
            try:
                comp.close()
            except Exception:  # the build error is the one to report
                pass
        raise
    return system
