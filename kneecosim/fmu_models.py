"""The project's FMUs: a registry of the models the FMU pipeline builds (each model module declares its own
spec, a :data:`~kneecosim.fmus.build.SpecFactory`; one line here registers it), and building them into the
FMU folder.

A new actuator FMU is one module (e.g. ``models/my_actuator.py`` with an ``fmu_spec()`` returning a
:class:`~kneecosim.fmus.spec.ModelSpec` named ``my_actuator``, with the actuator's inputs and outputs,
:mod:`kneecosim.signals`) plus one :func:`register_actuator` call; ``kneecosim build`` then builds
``my_actuator.fmu`` and ``kneecosim build --help`` lists it, and ``--actuator my_actuator.fmu`` runs it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from kneecosim.checks import check_choice
from kneecosim.fmus.build import SpecFactory, build_all
from kneecosim.fmus.locations import DEFAULT_FMU_DIR

KINDS = ("actuator", "walker")
"""What a registered model is in the prosthesis system: the prosthesis's actuator, or a walker (body and human)."""


@dataclass(frozen=True)
class FMUModel:
    """A registered model: its FMU ``name`` (the FMU is ``<name>.fmu``, and the spec must be named so), its spec
    factory, its ``kind`` (:data:`KINDS`) and a one-line ``description``."""

    name: str
    spec: SpecFactory
    kind: str
    description: str


_REGISTRY: dict[str, FMUModel] = {}
MODELS: dict[str, SpecFactory] = {}
"""The models built into FMUs, by FMU name: the registry's spec factories (kept in step with it)."""


def lazy_spec(path: str) -> SpecFactory:
    """A spec factory that imports ``"package.module:function"`` only when called: the registry, and with it every
    command's ``--help``, is read without importing CasADi and the models (0.7 s of each command's start)."""
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise ValueError(f"spec path {path!r} must be 'package.module:function'")

    def factory() -> object:
        import importlib

        return getattr(importlib.import_module(module), attr)()

    factory.__qualname__ = factory.__name__ = path
    return factory


def register_model(name: str, spec: SpecFactory, description: str, *, kind: str, replace: bool = False) -> FMUModel:
    """Register model ``name`` (letters, digits and ``_``: the FMU's file name without ``.fmu``) of ``kind``
    (:data:`KINDS`), its :class:`~kneecosim.fmus.spec.ModelSpec` made by ``spec()`` (a spec named ``name``: the
    build checks it). A name already registered is a :class:`ValueError` unless ``replace``."""
    if not (isinstance(name, str) and name and all(c.isalnum() or c == "_" for c in name)):
        raise ValueError(f"model name {name!r} must be letters, digits and '_' (the FMU file's name)")
    check_choice(f"model {name!r}: kind", kind, KINDS)
    if not callable(spec):
        raise ValueError(f"model {name!r}: spec {spec!r} must be callable () -> ModelSpec")
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"model {name!r} needs a one-line description")
    if name in _REGISTRY and not replace:
        raise ValueError(f"model {name!r} is already registered (replace=True to replace it)")
    entry = FMUModel(name, spec, kind, description.strip())
    _REGISTRY[name] = entry
    MODELS[name] = spec
    return entry


def register_actuator(name: str, spec: SpecFactory, description: str, *, replace: bool = False) -> FMUModel:
    """Register an actuator FMU model (:func:`register_model` of kind ``actuator``): inputs ``torque_command``
    [N·m], ``knee_angle`` [rad], ``knee_velocity`` [rad/s]; output ``knee_torque`` [N·m] at least
    (:data:`kneecosim.prosthesis_system.ACTUATOR_CONNECTIONS`)."""
    return register_model(name, spec, description, kind="actuator", replace=replace)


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


def models_help() -> str:
    """The registered models as ``name (kind: description)``, semicolon-separated: for ``--help``."""
    return "; ".join(f"{m.name} ({m.kind}: {m.description})" for m in _REGISTRY.values())


def build_fmus(out_dir: Path | str = DEFAULT_FMU_DIR, names: Iterable[str] | None = None) -> dict[str, Path]:
    """Build (or take from cache) the registered models' FMUs, or only ``names``, into ``out_dir``: name -> FMU
    path."""
    return build_all(Path(out_dir), MODELS, names)


register_actuator("actuator", lazy_spec("kneecosim.models.actuator:fmu_spec"),
                  "the knee's ball-screw actuator with its current loop")
register_model("walker", lazy_spec("kneecosim.models.walker:fmu_spec"), "the 5-segment walker and its human",
               kind="walker")
register_model("walker_feet", lazy_spec("kneecosim.models.walker:fmu_spec_feet"),
               "the 7-segment walker with feet and its human", kind="walker")
