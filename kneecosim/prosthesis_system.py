"""The standard system of a trial: the walker, the prosthesis actuator and the prosthesis controller, with the
intact leg's FSM observer and optional sensors; the actuator is configuration (an FMU file, ``udp://host:port``,
a component, or none). Stepping order and wiring: ``docs/architecture.md``, "The prosthesis system".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from kneecosim import signals as S
from kneecosim.cosim.component import Component
from kneecosim.cosim.hardware import is_hardware, make_adapter
from kneecosim.cosim.python_component import FunctionComponent
from kneecosim.cosim.system import System, closed_on_failure, make_component
from kneecosim.fmu_models import import_attribute
from kneecosim.fmu_models import walkers as registered_walkers
from kneecosim.tuner.fsm import ProsthesisController
from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance

if TYPE_CHECKING:
    from kneecosim.models.human_controller import Param

BASE_STEP = 1e-3
"""Communication step of the walker and the actuator [s] (1 kHz)."""
CONTROLLER_STEP = 1e-2
"""Step of the prosthesis controller [s] (the paper's 100 Hz)."""
DEFAULT_WALKER = "walker"
"""The walker unless told: the study's 5-segment walker (issue #18 switches it to ``walker_feet``)."""
TORQUE_LIMIT = 500.0
"""Range of the walker FMU's ``prosthesis_knee_torque`` input [N·m]; beyond it the walker refuses the torque."""

CONTROLLER_CONNECTIONS = S.fsm_connections(S.CONTROLLER, S.PROSTHESIS_SIDE)
ACTUATOR_CONNECTIONS = (
    S.connection(S.KNEE_R, S.ACTUATOR_KNEE_ANGLE),
    S.connection(S.KNEE_R_U, S.ACTUATOR_KNEE_VELOCITY),
    S.connection(S.ACTUATOR_KNEE_TORQUE, S.PROSTHESIS_KNEE_TORQUE),
)
CONNECTIONS = (*CONTROLLER_CONNECTIONS, S.connection(S.CONTROLLER_TORQUE_COMMAND, S.ACTUATOR_TORQUE_COMMAND),
               *ACTUATOR_CONNECTIONS)
"""The standard system's wiring (controller, actuator FMU, walker); its signal names: :mod:`kneecosim.signals`."""


INTACT_OBSERVER_CONNECTIONS = S.fsm_connections(S.INTACT_PHASE, S.INTACT_SIDE)


@dataclass(frozen=True)
class Sensor:
    """A measuring component added to the standard system (e.g. :class:`kneecosim.cosim.goniometer.Goniometer`):
    stepped every ``step`` [s], its inputs wired by ``connections`` (``"walker.x -> name.y"``)."""

    component: Component
    step: float
    connections: tuple[str, ...]


def torque_limiter(limit: float = TORQUE_LIMIT) -> FunctionComponent:
    """``torque_limit``: input ``torque_command``, output ``torque``, the command clipped to ±``limit`` [N·m]."""
    return FunctionComponent(S.TORQUE_LIMITER, lambda _t, _h, u: (min(max(u[0], -limit), limit),),
                             inputs=("torque_command",), outputs=("torque",))


def build_prosthesis_system(
    fmu_dir: Path,
    controller: ProsthesisController | None = None,
    *,
    actuator: str | Component | None = "actuator.fmu",
    walker: str | Component = f"{DEFAULT_WALKER}.fmu",
    torque_limit: float | None = None,
    walker_parameters: Mapping[str, float] | None = None,
    actuator_parameters: Mapping[str, float] | None = None,
    actuator_options: Mapping[str, object] | None = None,
    intact_observer: bool = True,
    sensors: Sequence[Sensor] = (),
    controller_step: float = CONTROLLER_STEP,
) -> System:
    """Walker + actuator + controller, connected. ``actuator``: an FMU path (relative paths are taken
    in ``fmu_dir``) or a hardware setting (``udp://host:port``, or a scheme of
    :func:`kneecosim.cosim.hardware.register_hardware`) for hardware in the loop; ``actuator_options`` are its
    constructor's keyword arguments (e.g. ``deadline_s`` of a hardware adapter). ``walker`` and
    ``actuator`` may also be components already made (reused across systems: the caller closes them);
    ``actuator=None`` puts the torque command straight on the walker's knee (an ideal actuator).
    ``torque_limit`` clips the command to ± that torque [N·m] (:func:`torque_limiter`, stepped with the
    controller, right after it).

    ``intact_observer`` adds ``intact_phase``: the prosthesis's own FSM run on the intact leg's knee
    and load (its torque goes nowhere), so that the intact knee's phases follow exactly the rules and
    the 100 Hz sampling of the prosthesis's phases and both sides' phase durations are comparable.
    Its output ``intact_phase.phase`` is what the tuner segments the intact knee with.

    ``sensors`` are stepped after the controller and before the walker, so that, like the controller,
    they sample the walker's outputs at the start of their step. ``controller_step`` [s]: the controller's
    (and the intact observer's and limiter's) sampling period, a multiple of :data:`BASE_STEP`."""
    fmu_dir = Path(fmu_dir)
    system = System(BASE_STEP)
    controller = controller or ProsthesisController(S.CONTROLLER)
    made: list[Component] = []  # components made here, closed if the system cannot be completed
    command = S.CONTROLLER_TORQUE_COMMAND
    with closed_on_failure(made):  # e.g. the actuator's extraction folder when the walker's FMU is missing
        system.add(controller, step=controller_step)
        if torque_limit is not None:
            system.add(torque_limiter(torque_limit), step=controller_step)
            system.connect(S.connection(S.CONTROLLER_TORQUE_COMMAND, S.signal(S.TORQUE_LIMITER, S.TORQUE_COMMAND)))
            command = S.LIMITED_TORQUE
        if intact_observer:
            system.add(ProsthesisController(S.INTACT_PHASE, thresholds=controller.thresholds, compensation=False),
                       step=controller_step)
        for sensor in sensors:
            system.add(sensor.component, step=sensor.step)
        if actuator is not None:
            if is_hardware(actuator):  # udp://..., or a scheme of kneecosim.cosim.hardware.register_hardware
                from kneecosim.hil_channels import adapter_options  # the udp adapter's channels: the actuator's

                made.append(make_adapter(actuator, S.ACTUATOR, adapter_options(actuator, actuator_options), fmu_dir))
            elif isinstance(actuator, str):
                made.append(make_component("fmu", actuator, S.ACTUATOR, fmu_dir, dict(actuator_options or {})))
            if isinstance(actuator, str):
                actuator = made[-1]
            system.add(actuator, parameters=actuator_parameters)
        if isinstance(walker, str):
            made.append(make_component("fmu", walker, S.WALKER, fmu_dir, {}))
            walker = made[-1]
        system.add(walker, parameters=walker_parameters)
        system.connect(*CONTROLLER_CONNECTIONS)
        if actuator is not None:
            system.connect(S.connection(command, S.ACTUATOR_TORQUE_COMMAND), *ACTUATOR_CONNECTIONS)
        else:
            system.connect(S.connection(command, S.PROSTHESIS_KNEE_TORQUE))
        if intact_observer:
            system.connect(*INTACT_OBSERVER_CONNECTIONS)
        for sensor in sensors:
            system.connect(*sensor.connections)
    return system


def walkers() -> tuple[str, ...]:
    """The walker FMUs (``<name>.fmu``) the prosthesis can be put on: the walker models registered in
    :mod:`kneecosim.fmu_models` (:func:`~kneecosim.fmu_models.register_walker`), in registration order: the
    5-segment walker, and the 7-segment one with feet (``docs/architecture.md``, "The walker")."""
    return tuple(registered_walkers())


def check_walker(walker: str) -> str:
    """``walker`` if it names a walker FMU of :func:`walkers`; else a ``ValueError`` naming it and the allowed."""
    names = walkers()
    if walker not in names:
        raise ValueError(f"walker = {walker!r} is not a walker FMU; allowed: {', '.join(names)}")
    return walker


@dataclass(frozen=True)
class WalkerModel:
    """What a walk takes of a walker besides its FMU: its body, its human and where its controller starts (its
    registration's :class:`~kneecosim.fmu_models.WalkerParts`, read)."""

    name: str
    """Its registered name (:func:`walkers`)."""
    osim: Path
    """The body's ``.osim`` (its masses are the body weight the forces are measured in)."""
    human: tuple[Param, ...]
    """Its human controller's parameters, whose intact knee's rows are the prosthesis's nominal table."""
    initial_phase: int
    """The prosthesis controller's phase at the start (why each walker's is what it is: its registration in
    :mod:`kneecosim.fmu_models`)."""
    segments: int
    """Its body's segments (5, or 7 with feet)."""
    prosthesis: Path | None = None
    """Its prosthesis's nominal table file, when that is not the intact knee's rows (None)."""

    @property
    def fmu(self) -> str:
        """Its FMU's file name in the FMU folder."""
        return f"{self.name}.fmu"

    @property
    def nominal(self) -> ImpedanceTable:
        """The prosthesis's nominal impedance table on this walker: its registered table, else its human's intact
        knee's rows (on the 5-segment walker these mirror the intact knee; on a walker whose prosthesis is built
        unlike the intact leg they need not, ``docs/walker-feet-study.md``)."""
        return ImpedanceTable.load(self.prosthesis) if self.prosthesis else nominal_impedance(self.human)


def walker_model(walker: str = DEFAULT_WALKER) -> WalkerModel:
    """The :class:`WalkerModel` of ``walker`` (a name of :func:`walkers`): its registered parts, their modules
    imported now."""
    parts = registered_walkers()[check_walker(walker)].walker
    assert parts is not None  # register_model gives every walker its parts
    return WalkerModel(walker, Path(import_attribute(parts.osim)), tuple(import_attribute(parts.human)),
                       parts.initial_phase, parts.segments,
                       Path(import_attribute(parts.prosthesis)) if parts.prosthesis else None)


def nominal_subject(walker: str) -> str | None:
    """The subject a command walks on ``walker`` when none is named: the 5-segment walker's ``nominal`` subject;
    None on the 7-segment walker, whose nominal is its FMU's defaults (it has no subject file of that name)."""
    return "nominal" if check_walker(walker) == "walker" else None


def subject_walker_parameters(subject: str | None, walker: str | None) -> tuple[str, dict[str, float]]:
    """The walker and its FMU parameters for a command's ``--subject`` and ``--walker``: the walker is the option,
    else the subject's declared one, else :data:`DEFAULT_WALKER`; the subject is the option, else the walker's
    nominal (the 5-segment walker's ``nominal`` subject, the 7-segment walker's FMU defaults). A subject of another
    walker than the option's is refused (:func:`~kneecosim.models.subjects.load_subject` names both)."""
    from kneecosim.models.subjects import load_subject, subject_walker

    name = check_walker(walker or (subject_walker(subject) if subject else None) or DEFAULT_WALKER)
    subject = subject if subject is not None else nominal_subject(name)
    return name, (load_subject(subject, name) if subject is not None else {})


def fmu_files(fmu_dir: Path, actuator: str | None = "actuator.fmu", walker: str = DEFAULT_WALKER) -> dict[str, Path]:
    """The FMU files the standard system loads: the ``walker``'s (a name of :func:`walkers`), and the actuator
    when it is an FMU (relative paths taken in ``fmu_dir``, as :func:`build_prosthesis_system` takes them), by
    file name."""
    name = f"{check_walker(walker)}.fmu"
    files = {name: Path(fmu_dir) / name}
    if actuator is not None and not is_hardware(actuator):
        path = Path(actuator)
        files[path.name] = path if path.is_absolute() else Path(fmu_dir) / path
    return files


def check_fmus(paths: Mapping[str, Path]) -> None:
    """Each FMU of ``paths`` (name → file) there and whole (its archive, model description and binary, as loading
    it checks them), before any work is done with it: a ``FileNotFoundError`` or ``ValueError`` naming the file
    as given, not a worker's copy of it."""
    from kneecosim.cosim.fmu_cache import acquire_fmu, release_fmu

    for name, path in paths.items():
        if not Path(path).is_file():
            raise FileNotFoundError(f"FMU {name} not found at {path} (build it with `kneecosim build`)")
        release_fmu(acquire_fmu(path))
