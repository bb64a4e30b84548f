"""The project's FMUs: a registry of the models the FMU pipeline builds (each model module declares its own
spec, a :data:`~kneecosim.fmus.build.SpecFactory`; one line here registers it), and building them into the
FMU folder.

A new actuator FMU is one module (e.g. ``models/my_actuator.py`` with an ``fmu_spec()`` returning a
:class:`~kneecosim.fmus.spec.ModelSpec` named ``my_actuator``, with the actuator's inputs and outputs,
:mod:`kneecosim.signals`) plus one :func:`register_actuator` call; ``kneecosim build`` then builds
``my_actuator.fmu`` and ``kneecosim build --help`` lists it, and ``--actuator my_actuator.fmu`` runs it. A walker
is one :func:`register_walker` call, with what the prosthesis system takes of it besides its FMU (its body, its
human, where the controller starts): it is then a walker everywhere (:func:`kneecosim.prosthesis_system.walkers`,
every ``--walker``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kneecosim.checks import check_choice, check_int
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import STF, SWE

if TYPE_CHECKING:  # the FMU pipeline (and CasADi) is imported when something is built, not to read the registry
    from kneecosim.fmus.build import SpecFactory
    from kneecosim.tuner.fsm import ActuatorModel

KINDS = ("actuator", "walker")
"""What a registered model is in the prosthesis system: the prosthesis's actuator, or a walker (body and human)."""


@dataclass(frozen=True)
class WalkerParts:
    """What the prosthesis system takes of a walker besides its FMU, each a ``"package.module:attribute"`` path read
    when first asked for (:func:`import_attribute`; the models are not imported to read the registry)."""

    osim: str
    """Its body's ``.osim`` file (a :class:`~pathlib.Path`): the masses that forces are measured in."""
    human: str
    """Its human controller's parameters (a tuple of :class:`~kneecosim.models.human_controller.Param`), whose
    intact knee's rows are the prosthesis's nominal table."""
    initial_phase: int
    """The prosthesis controller's phase at the start (0..3, :data:`~kneecosim.models.phases.PHASES`)."""
    segments: int
    """Its body's segments (5: pelvis, femurs, tibias; 7: with feet), as the virtual leg's INFO tells a controller."""
    prosthesis: str | None = None
    """The prosthesis's nominal impedance table on this walker, an impedance table file (a :class:`~pathlib.Path`,
    kneecosim's JSON), when it is not the intact knee's rows (None): the table a trial's start is drawn about and
    its trust region is scaled by."""

    def __post_init__(self) -> None:
        for name in ("osim", "human", "prosthesis"):
            value = getattr(self, name)
            if name == "prosthesis" and value is None:
                continue
            if not isinstance(value, str) or not all(value.partition(":")[::2]):
                raise ValueError(f"walker {name} = {value!r} must be a 'package.module:attribute' path")
        check_int("walker initial_phase", self.initial_phase, 0, 3, hint="STF, STE, SWF, SWE")
        check_int("walker segments", self.segments, 1)


@dataclass(frozen=True)
class ActuatorParts:
    """What the prosthesis controller knows of a registered actuator (:func:`register_actuator`), each a
    ``"package.module:attribute"`` path read when a controller is built, or None."""

    losses: str | None
    """``f(actuator_parameters) -> casadi.Function (theta, omega) -> (inertia, friction)``: what the compensation
    feeds forward (None: nothing to compensate)."""
    command_limit: str | None
    """The torque command range [N·m] its FMU accepts (None: the bundled actuator's)."""

    def __post_init__(self) -> None:
        for name in ("losses", "command_limit"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not all(value.partition(":")[::2])):
                raise ValueError(f"actuator {name} = {value!r} must be a 'package.module:attribute' path or None")


@dataclass(frozen=True)
class FMUModel:
    """A registered model: its FMU ``name`` (the FMU is ``<name>.fmu``, and the spec must be named so), its spec
    factory, its ``kind`` (:data:`KINDS`), a one-line ``description`` and, for a walker, its :class:`WalkerParts`."""

    name: str
    spec: SpecFactory
    kind: str
    description: str
    walker: WalkerParts | None = None
    actuator: ActuatorParts | None = None


_REGISTRY: dict[str, FMUModel] = {}
MODELS: dict[str, SpecFactory] = {}
"""The models built into FMUs, by FMU name: the registry's spec factories (kept in step with it)."""


def import_attribute(path: str) -> Any:
    """The attribute named by ``"package.module:attribute"``, its module imported now."""
    import importlib

    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


def lazy_spec(path: str) -> SpecFactory:
    """A spec factory that imports ``"package.module:function"`` only when called: the registry, and with it every
    command's ``--help``, is read without importing CasADi and the models (0.7 s of each command's start)."""
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise ValueError(f"spec path {path!r} must be 'package.module:function'")

    def factory() -> object:
        return import_attribute(path)()

    factory.__qualname__ = factory.__name__ = path
    return factory


def register_model(name: str, spec: SpecFactory, description: str, *, kind: str, replace: bool = False,
                   walker: WalkerParts | None = None, actuator: ActuatorParts | None = None) -> FMUModel:
    """Register model ``name`` (letters, digits and ``_``: the FMU's file name without ``.fmu``) of ``kind``
    (:data:`KINDS`), its :class:`~kneecosim.fmus.spec.ModelSpec` made by ``spec()`` (a spec named ``name``: the
    build checks it); a walker with its ``walker`` parts (:func:`register_walker`), only a walker with them. A name
    already registered is a :class:`ValueError` unless ``replace``."""
    if not (isinstance(name, str) and name and all(c.isalnum() or c == "_" for c in name)):
        raise ValueError(f"model name {name!r} must be letters, digits and '_' (the FMU file's name)")
    check_choice(f"model {name!r}: kind", kind, KINDS)
    if not callable(spec):
        raise ValueError(f"model {name!r}: spec {spec!r} must be callable () -> ModelSpec")
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"model {name!r} needs a one-line description")
    if (kind == "walker") != isinstance(walker, WalkerParts):
        raise ValueError(f"model {name!r}: a walker needs its WalkerParts (register_walker), and only a walker has "
                         f"them; got kind = {kind!r}, walker = {walker!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"model {name!r} is already registered (replace=True to replace it)")
    if actuator is not None and kind != "actuator":
        raise ValueError(f"model {name!r}: only an actuator has ActuatorParts; got kind = {kind!r}")
    entry = FMUModel(name, spec, kind, description.strip(), walker, actuator)
    _REGISTRY[name] = entry
    MODELS[name] = spec
    return entry


def register_actuator(name: str, spec: SpecFactory, description: str, *, losses: str | None = None,
                      command_limit: str | None = None, replace: bool = False) -> FMUModel:
    """Register an actuator FMU model (:func:`register_model` of kind ``actuator``): inputs ``torque_command``
    [N·m], ``knee_angle`` [rad], ``knee_velocity`` [rad/s]; output ``knee_torque`` [N·m] at least
    (:data:`kneecosim.prosthesis_system.ACTUATOR_CONNECTIONS`). What the prosthesis controller knows of it
    (:func:`actuator_model`), as ``"package.module:attribute"`` paths read when a controller is built: ``losses``,
    ``f(actuator_parameters) -> casadi.Function (theta, omega) -> (inertia [kg·m²], friction [N·m])``, the losses its
    compensation feeds forward, and ``command_limit``, the torque command range [N·m] its FMU accepts. Without
    them the controller runs with its compensation off and the bundled actuator's command range."""
    return register_model(name, spec, description, kind="actuator", replace=replace,
                          actuator=ActuatorParts(losses, command_limit))


def actuator_model(actuator: str) -> ActuatorModel:
    """What the prosthesis controller knows of the actuator ``actuator`` (an FMU path or name; ``<name>.fmu`` of a
    registered actuator is that registration's): its :class:`~kneecosim.tuner.fsm.ActuatorModel`, ``losses`` None
    when its registration names none (nothing to compensate). Anything not registered (an FMU of one's own, a
    hardware adapter) is taken for the bundled actuator, whose emulation the HIL emulator is."""
    from kneecosim.tuner.fsm import ActuatorModel, bundled_actuator

    model = _REGISTRY.get(Path(actuator).stem if actuator.endswith(".fmu") else actuator)
    bundled = bundled_actuator()
    if model is None or model.actuator is None:
        return bundled
    parts = model.actuator
    limit = float(import_attribute(parts.command_limit)) if parts.command_limit else bundled.command_limit
    return ActuatorModel(import_attribute(parts.losses) if parts.losses else None, limit)


def register_walker(name: str, spec: SpecFactory, description: str, *, osim: str, human: str, initial_phase: int,
                    segments: int, prosthesis: str | None = None, replace: bool = False) -> FMUModel:
    """Register a walker FMU model (:func:`register_model` of kind ``walker``) with its :class:`WalkerParts`:
    ``osim`` and ``human`` as ``"package.module:attribute"`` paths, ``initial_phase`` the controller's first phase,
    ``segments`` its body's, ``prosthesis`` the path of its prosthesis's nominal table file (None: the intact knee's
    rows).
    Its FMU's inputs and outputs are the walker's of :mod:`kneecosim.signals` (``prosthesis_knee_torque`` in;
    knees, hips, feet, forces, pelvis and ``fallen`` out)."""
    return register_model(name, spec, description, kind="walker", replace=replace,
                          walker=WalkerParts(osim, human, initial_phase, segments, prosthesis))


def unregister_model(name: str) -> None:
    """Remove model ``name`` from the registry (tests that register a toy one)."""
    _REGISTRY.pop(name, None)
    MODELS.pop(name, None)


def models(kind: str | None = None) -> dict[str, FMUModel]:
    """The registered models by name, in registration order; only those of ``kind`` if given."""
    return {n: m for n, m in _REGISTRY.items() if kind is None or m.kind == kind}


def actuators() -> dict[str, FMUModel]:
    """The registered actuator models by name (their FMUs: ``<name>.fmu``)."""
    return models("actuator")


def walkers() -> dict[str, FMUModel]:
    """The registered walker models by name, in registration order (their FMUs: ``<name>.fmu``)."""
    return models("walker")


def models_help() -> str:
    """The registered models as ``name (kind: description)``, semicolon-separated: for ``--help``."""
    return "; ".join(f"{m.name} ({m.kind}: {m.description})" for m in _REGISTRY.values())


def build_fmus(out_dir: Path | str = DEFAULT_FMU_DIR, names: Iterable[str] | None = None) -> dict[str, Path]:
    """Build (or take from cache) the registered models' FMUs, or only ``names``, into ``out_dir``: name -> FMU
    path."""
    from kneecosim.fmus.build import build_all

    return build_all(Path(out_dir), MODELS, names)


register_actuator("actuator", lazy_spec("kneecosim.models.actuator:fmu_spec"),
                  "the knee's ball-screw actuator with its current loop",
                  losses="kneecosim.models.actuator:compensation_losses",
                  command_limit="kneecosim.models.actuator:TORQUE_COMMAND_LIMIT")
# The 5-segment walker's walks have always started the controller in SWE, and their results are kept; the
# 7-segment walker's FMU starts at the prosthesis heel strike (its default state is a limit cycle's,
# human_phase_r_0 = STF), so its controller starts there, as the gait search's walks start it: without an actuator
# the walk is the gait search's, to the last bit of its measures.
register_walker("walker", lazy_spec("kneecosim.models.walker:fmu_spec"), "the 5-segment walker and its human",
                osim="kneecosim.models.multibody:WALKER_OSIM", human="kneecosim.models.human_controller:PARAMETERS",
                initial_phase=SWE, segments=5)
register_walker("walker_feet", lazy_spec("kneecosim.models.walker:fmu_spec_feet"),
                "the 7-segment walker with feet and its human", osim="kneecosim.models.walker:FEET_OSIM",
                human="kneecosim.models.human_controller:FEET_PARAMETERS", initial_phase=STF, segments=7)
