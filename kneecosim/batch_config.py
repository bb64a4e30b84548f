"""A batch's configuration: :class:`BatchConfig` (what a batch runs), its TOML/JSON file and the checks of its
settings, and :class:`TrialSpec` (what one trial of it needs, as plain picklable values).

    config = load_batch_config("study.toml", trials=30)        # or BatchConfig(trials=30, seed=0)

The keys of a configuration file: :data:`CONFIG_KEYS` (``docs/architecture.md``, "Batch folders").
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# CONFIG_KEYS, DEFAULT_TUNER and ZERO_POLICY are the command line's too: they live in a module its parser can import
# without the trial (kneecosim.batch_names), and are imported from here as before.
from kneecosim.batch_names import CONFIG_KEYS, DEFAULT_TUNER, ZERO_POLICY
from kneecosim.bounds import MAX_TRIALS, check_seed
from kneecosim.checks import check_choice, check_int, check_number
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.prosthesis_system import DEFAULT_WALKER, walker_model, walkers
from kneecosim.trial import perturbed_impedance
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.tuner.tuners import check_tuner_name, needs_networks, rule_factory
from kneecosim.tuner.tuning import Policy, RuleFactory, TuningConfig

TUNING_KEYS = tuple(f.name for f in dataclasses.fields(TuningConfig))

TUNING_SINCE = {"scale_table": None, "target_window": 10, "target_peak_threshold_deg": 1.5, "settle_cycles": 0}
"""Tuning settings newer than some batch folders, with the value those folders ran with: ``config.json`` leaves
each out while it has that value, so that a folder written before it resumes (its identity unchanged)."""


def recorded_tuning(tuning: TuningConfig) -> dict:
    """The tuning settings as ``config.json`` records them: every field, but those of :data:`TUNING_SINCE` at the
    value the older folders ran with."""
    return {k: v for k, v in dataclasses.asdict(tuning).items() if not (k in TUNING_SINCE and v == TUNING_SINCE[k])}



_TUNING_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TuningConfig)}
_TUNING_RANGES = {  # what TuningConfig itself does not check: (low, high), both included
    "window": (1, math.inf), "max_updates": (1, math.inf), "pi_window": (1, math.inf),
    "blend": (0.0, 1.0), "min_fit": (-math.inf, 1.0), "max_gain_growth": (0.0, math.inf),
}


def _is_number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating) \
        and math.isfinite(value)


def check_tuning_values(values: Mapping[str, Any], source: str) -> None:
    """Each tuning setting of ``values`` checked by type, the type of :class:`TuningConfig`'s default
    (an integer, a number, true/false, or a list of that many numbers), and by the ranges
    ``TuningConfig`` does not check itself; a :class:`ValueError` naming ``source`` and the key."""
    for key, value in values.items():
        default = _TUNING_DEFAULTS[key]
        if isinstance(default, bool):
            ok, want = isinstance(value, bool | np.bool_), "true or false"
        elif isinstance(default, int):
            ok, want = not isinstance(value, bool) and isinstance(value, int | np.integer), "an integer"
        elif isinstance(default, float):
            ok, want = _is_number(value), "a finite number"
        elif isinstance(default, tuple):
            ok = isinstance(value, list | tuple) and len(value) == len(default) and all(map(_is_number, value))
            want = f"a list of {len(default)} finite numbers"
        else:  # a setting of another kind: TuningConfig checks it
            continue
        if not ok:
            raise ValueError(f"{source}: tuning {key} = {value!r} must be {want}")
        if key in _TUNING_RANGES:
            check_number(f"{source}: tuning {key}", value, *_TUNING_RANGES[key])


def _positive_int(name: str, value: Any, minimum: int = 1, maximum: int | float = math.inf) -> int:
    return check_int(f"batch config {name}", value, minimum, maximum)


def _parameter_pairs(key: str, params: Any) -> tuple[tuple[str, float], ...]:
    """``{name: value}`` or pairs as sorted ``(name, float)`` pairs, with errors naming ``key``."""
    items = params.items() if isinstance(params, Mapping) else params
    try:
        pairs = tuple(sorted((k, v) for k, v in items))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"batch config {key} = {params!r} must map names to numbers") from exc
    for name, value in pairs:
        if not isinstance(name, str) or not name:
            raise ValueError(f"batch config {key}: name {name!r} must be a non-empty string")
        check_number(f"batch config {key}[{name!r}]", value)
    return tuple((k, float(v)) for k, v in pairs)


@dataclass(frozen=True)
class BatchConfig:
    """What a batch runs: ``trials`` trials, trial ``i`` with seed ``seed + i`` and an initial
    impedance drawn uniformly within ±``spread`` of nominal; the tuning settings; the initial policy
    file (None: zero gains, policy iteration starts from exploration alone); the virtual subject
    (``subject``, a name of :mod:`kneecosim.models.subjects`, whose walker parameters ``walker_parameters`` (FMU
    parameter name → value, SI) extend or override); the actuator (an FMU file name relative to
    ``fmu_dir``, an absolute path, or ``udp://host:port``); the walker the prosthesis is put on (``walker``, a
    name of :func:`~kneecosim.prosthesis_system.walkers`; unset: the subject's, else
    :data:`~kneecosim.prosthesis_system.DEFAULT_WALKER`; :meth:`walker_name`)."""

    trials: int = 30
    seed: int = 0
    spread: float = 0.2
    tuning: TuningConfig = field(default_factory=TuningConfig)
    policy: Path | None = None
    subject: str | None = None
    walker_parameters: tuple[tuple[str, float], ...] = ()
    actuator: str = "actuator.fmu"
    fmu_dir: Path = DEFAULT_FMU_DIR
    initial_impedance: Path | None = None
    """An impedance table file (JSON) every trial starts from instead of a ±spread draw."""
    actuator_parameters: tuple[tuple[str, float], ...] = ()
    """Actuator FMU parameters that differ from its defaults (e.g. ``rotor_inertia = 0`` for an ideal
    actuator), name → value, SI."""
    compensation: bool = True
    """Whether the prosthesis controller feeds forward its actuator's inertia and friction."""
    walker: str | None = None
    """The walker FMU (``<walker>.fmu``) of the trials, a name of :func:`~kneecosim.prosthesis_system.walkers`;
    None: the subject's declared walker, else :data:`~kneecosim.prosthesis_system.DEFAULT_WALKER`. A subject of
    another walker is an error (its body and controller are another FMU's parameters)."""
    tuner: str = DEFAULT_TUNER
    """The tuner of every trial, a name of :func:`kneecosim.tuner.tuners.tuners` (not one that needs pretrained
    dHDP networks: those are compared with ``kneecosim compare --dhdp-networks``)."""
    nominal_impedance: Path | None = None
    """An impedance table file (JSON) that stands for the walker's nominal table: the ±``spread`` draws and the
    tuner's exploration and trust region are about it (the prosthesis as fitted to this subject, e.g. a table
    that mirrors a gait whose intact knee rows do not); inside the safe bounds. None: the walker's nominal."""
    serve_leg: str | None = None
    """``udp://HOST:PORT`` (PORT 0: any free port): the trial's co-simulation is served there to an Open Source Leg
    controller (:class:`kneecosim.virtual_leg.HostedLeg`), whose torque drives the knee instead of kneecosim's
    FSM-IC, and which the tuner's tables are sent to; one trial. None: kneecosim's FSM-IC."""
    subject_model: bool = False
    """Whether every update also records the learning against the subject's own local model (its ``J``, measured
    once by the training session's central differences about the trials' nominal table and cached,
    :mod:`kneecosim.subject_model`; the columns of :mod:`kneecosim.tuner.learning_trace`). No other number
    changes."""
    safe_envelope: Path | None = None
    """A what-if safe envelope file (JSON ``{"lower": TABLE, "upper": TABLE}``, :meth:`ImpedanceBounds.load
    <kneecosim.tuner.impedance.ImpedanceBounds.load>`) that the controller and the tuner keep every table inside
    instead of the FSM's :data:`~kneecosim.tuner.impedance.DEFAULT_BOUNDS`: whether the envelope is what binds a
    study. None: the FSM's."""

    def __post_init__(self) -> None:
        check_tuner_name(self.tuner)
        if needs_networks(self.tuner):
            raise ValueError(f"batch config tuner = {self.tuner!r} starts from pretrained dHDP networks, which a batch "
                             "does not take: compare it with `kneecosim compare --tuners "
                             f"{self.tuner} --dhdp-networks FILE`")
        object.__setattr__(self, "trials", _positive_int("trials", self.trials, maximum=MAX_TRIALS))
        object.__setattr__(self, "seed", check_seed("batch config seed", self.seed, self.trials, "trials"))
        object.__setattr__(self, "spread", check_number("batch config spread", self.spread, 0.0, 1.0, high_open=True))
        if not isinstance(self.tuning, TuningConfig):
            raise ValueError(f"batch config tuning = {self.tuning!r} must be a TuningConfig")
        check_tuning_values(dataclasses.asdict(self.tuning), "batch config")
        if self.policy is not None:
            if not isinstance(self.policy, str | os.PathLike) or not str(self.policy):
                raise ValueError(f"batch config policy = {self.policy!r} must be a file path or None")
            object.__setattr__(self, "policy", Path(self.policy))
        for key in ("compensation", "subject_model"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"batch config {key} = {getattr(self, key)!r} must be true or false")
        for key in ("walker_parameters", "actuator_parameters"):
            object.__setattr__(self, key, _parameter_pairs(key, getattr(self, key)))
        if self.walker is not None:
            check_choice("batch config walker", self.walker, walkers(), hint="the walker FMU the prosthesis is put on")
        if self.subject is not None:
            if not isinstance(self.subject, str):
                raise ValueError(f"batch config subject = {self.subject!r} must be a subject name (models/subjects) "
                                 "or a subject file's path")
            self._check_subject_walker()
            self.walker_values()  # an unknown subject is an error here, naming the subjects there are
        if not isinstance(self.actuator, str) or not self.actuator:
            raise ValueError(f"batch config actuator = {self.actuator!r} must be an FMU file name or a hardware "
                             "setting (udp://host:port)")
        if not isinstance(self.fmu_dir, str | os.PathLike) or not str(self.fmu_dir):
            raise ValueError(f"batch config fmu_dir = {self.fmu_dir!r} must be a folder path")
        object.__setattr__(self, "fmu_dir", Path(self.fmu_dir))
        if self.initial_impedance is not None:
            if not isinstance(self.initial_impedance, str | os.PathLike) or not str(self.initial_impedance):
                raise ValueError(f"batch config initial_impedance = {self.initial_impedance!r} must be an impedance "
                                 "file path (JSON) or unset")
            object.__setattr__(self, "initial_impedance", Path(self.initial_impedance))
        if self.nominal_impedance is not None:
            if not isinstance(self.nominal_impedance, str | os.PathLike) or not str(self.nominal_impedance):
                raise ValueError(f"batch config nominal_impedance = {self.nominal_impedance!r} must be an impedance "
                                 "file path (JSON) or unset")
            object.__setattr__(self, "nominal_impedance", Path(self.nominal_impedance))
        if self.safe_envelope is not None:
            if not isinstance(self.safe_envelope, str | os.PathLike) or not str(self.safe_envelope):
                raise ValueError(f"batch config safe_envelope = {self.safe_envelope!r} must be an envelope file path "
                                 "(JSON) or unset")
            object.__setattr__(self, "safe_envelope", Path(self.safe_envelope))
        if self.subject_model and (self.actuator != "actuator.fmu" or self.actuator_parameters
                                   or not self.compensation or self.serve_leg is not None):
            # the model is measured by the training session's walks, which drive the default actuator FMU with its
            # feed-forward and kneecosim's own controller: another plant's trials would be compared with this one's
            raise ValueError("batch config subject_model = true measures the subject's model with the default actuator "
                             "(actuator.fmu, its own parameters, compensation on) and kneecosim's controller; this "
                             f"batch has actuator = {self.actuator!r}, actuator_parameters = "
                             f"{dict(self.actuator_parameters)}, compensation = {self.compensation}, serve_leg = "
                             f"{self.serve_leg!r}")
        if self.serve_leg is not None:
            check_listen_address("batch config serve_leg", self.serve_leg)
            if self.trials != 1:
                raise ValueError(f"batch config serve_leg = {self.serve_leg!r} serves one trial to one controller; "
                                 f"trials = {self.trials} must be 1")

    def _check_subject_walker(self) -> None:
        """A subject declared for another walker than the given ``walker``: a :class:`ValueError` naming both
        (before the subject's parameters are read for the wrong FMU)."""
        from kneecosim.models.subjects import subject_names, subject_walker

        declared = subject_walker(self.subject)
        if self.walker is not None and declared in walkers() and declared != self.walker:
            raise ValueError(f"batch config subject = {self.subject!r} is a subject of walker {declared!r}, not of "
                             f"walker = {self.walker!r}: set walker = {declared!r} (or leave it unset), or choose a "
                             f"subject of {self.walker!r} ({', '.join(subject_names(self.walker))})")

    def walker_name(self) -> str:
        """The walker the trials run on: ``walker`` if given, else the subject's declared walker, else
        :data:`~kneecosim.prosthesis_system.DEFAULT_WALKER`."""
        if self.walker is not None:
            return self.walker
        if self.subject is not None:
            from kneecosim.models.subjects import subject_walker

            declared = subject_walker(self.subject)
            if declared in walkers():
                return declared
        return DEFAULT_WALKER

    def walker_values(self) -> tuple[tuple[str, float], ...]:
        """The walker FMU parameters of the trials (name → value, SI): the subject's for :meth:`walker_name`,
        extended or overridden by ``walker_parameters`` (kept apart, so that another subject given later is not
        mixed with this one)."""
        if self.subject is None:
            return self.walker_parameters
        from kneecosim.models.subjects import load_subject

        return _parameter_pairs("walker_parameters",
                                load_subject(self.subject, self.walker_name()) | dict(self.walker_parameters))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "batch config", base: Path | None = None,
                     ) -> BatchConfig:
        """From a parsed TOML/JSON table (keys :data:`CONFIG_KEYS`; ``tuning`` a table of
        :class:`TuningConfig` fields). Relative ``policy`` and ``fmu_dir`` are taken in ``base``."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: must be a table of settings, got {type(data).__name__}")
        unknown = sorted(set(data) - set(CONFIG_KEYS))
        if unknown:
            raise ValueError(f"{source}: unknown keys {unknown}; allowed keys: {', '.join(CONFIG_KEYS)}")
        kwargs = dict(data)
        tuning = kwargs.pop("tuning", {})
        if not isinstance(tuning, Mapping):
            raise ValueError(f"{source}: tuning must be a table of {', '.join(TUNING_KEYS)}, got {tuning!r}")
        unknown = sorted(set(tuning) - set(TUNING_KEYS))
        if unknown:
            raise ValueError(f"{source}: unknown keys in tuning {unknown}; allowed keys: {', '.join(TUNING_KEYS)}")
        check_tuning_values(tuning, source)  # by type first: TuningConfig's own checks assume the types
        tuning = {k: tuple(v) if isinstance(v, list) else v for k, v in tuning.items()}
        try:
            kwargs["tuning"] = TuningConfig(**tuning)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from exc
        from kneecosim.models.subjects import is_subject_file

        if kwargs.get("policy") == ZERO_POLICY:
            kwargs["policy"] = None
        for key in ("policy", "fmu_dir", "initial_impedance", "nominal_impedance", "safe_envelope", "subject"):
            value = kwargs.get(key)
            if key == "subject" and not (isinstance(value, str) and is_subject_file(value)):
                continue  # a subject's name, not a file
            if isinstance(value, str) and value and base is not None and not Path(value).is_absolute():
                kwargs[key] = base / value if key != "subject" else str(base / value)
        try:
            return cls(**kwargs)
        except ValueError as exc:  # the settings' own checks: named by the file they came from
            text = str(exc)
            raise ValueError(text.replace("batch config", source, 1) if text.startswith("batch config ")
                             else f"{source}: {text}") from exc

    def with_overrides(self, **overrides: Any) -> BatchConfig:
        """A copy with the given fields replaced; ``None`` values are ignored (an unset CLI option)."""
        unknown = sorted(set(overrides) - set(CONFIG_KEYS))
        if unknown:
            raise ValueError(f"batch config: unknown keys {unknown}; allowed keys: {', '.join(CONFIG_KEYS)}")
        return dataclasses.replace(self, **{k: v for k, v in overrides.items() if v is not None})


def read_config_file(path: Path | str) -> dict:
    """The settings of a batch configuration file as written (``.toml`` or ``.json``), unchecked; a
    clear error if it is missing or does not parse."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"batch config file {path} does not exist")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ValueError(f"batch config file {path}: suffix {path.suffix!r} must be .toml or .json")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"batch config file {path} does not parse: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"batch config file {path}: must be a table of settings, got {type(data).__name__}")
    return data


def load_batch_config(path: Path | str | None = None, **overrides: Any) -> BatchConfig:
    """The configuration in ``path`` (``.toml`` or ``.json``; None: the defaults), with ``overrides``
    (e.g. ``trials=30, seed=None``: command-line options win over the file, unset ones are ignored)."""
    if path is None:
        return BatchConfig().with_overrides(**overrides)
    path = Path(path)
    data = read_config_file(path)
    return BatchConfig.from_mapping(data, source=f"batch config file {path}", base=path.parent).with_overrides(
        **overrides)


def check_listen_address(what: str, address: object) -> tuple[str, int]:
    """``udp://HOST:PORT`` to listen on, as ``(host, port)``: HOST an IPv4 address (0.0.0.0: every interface) or
    ``localhost``, PORT 0..65535 (0: any free port); else a ValueError naming ``what`` and the value."""
    import ipaddress

    text = address if isinstance(address, str) else ""
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    host = "127.0.0.1" if host == "localhost" else host
    try:
        ok = scheme == "udp" and ipaddress.ip_address(host).version == 4 and port.isdigit() and int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{what} = {address!r} must be udp://HOST:PORT with HOST an IPv4 address or localhost and "
                         "PORT in 0..65535 (0: any free port)")
    return host, int(port)


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs, as plain picklable values (a worker may not share the client's disk).
    ``actuator`` is relative to the worker's FMU folder or ``udp://host:port``."""

    trial: int
    seed: int
    spread: float
    tuning: TuningConfig
    policy_gains: tuple
    walker_parameters: tuple[tuple[str, float], ...]
    actuator: str
    initial: tuple | None = None
    """The initial impedance table (4 × 3, SI) when the batch fixes it; None: drawn from ``seed``."""
    actuator_parameters: tuple[tuple[str, float], ...] = ()
    compensation: bool = True
    walker: str = DEFAULT_WALKER
    """The walker FMU the trial runs on (:func:`~kneecosim.prosthesis_system.walkers`); ``<walker>.fmu`` is in the
    worker's FMU folder under that name."""
    joint_prior: tuple | None = None
    """The policy file's prior of the joint model, ``(J, sd)`` (8 × 12 each; the tuner ``joint-learner``'s,
    :func:`kneecosim.tuner.joint_learner.joint_prior_from_extras`); None: the file has none, or no file."""
    tuner: str = DEFAULT_TUNER
    """The batch's tuner (:attr:`BatchConfig.tuner`)."""
    nominal: tuple | None = None
    """The table (4 × 3, SI) the draw, the exploration and the trust region are about instead of the walker's
    nominal (:attr:`BatchConfig.nominal_impedance`); None: the walker's."""
    serve_leg: str | None = None
    """Where the trial's co-simulation is served to an OSL controller (:attr:`BatchConfig.serve_leg`); None: none."""
    reference: tuple | None = None
    """The subject's own local model ``J`` (8 × 12, :attr:`BatchConfig.subject_model`), the reference of the
    learning trace (:func:`kneecosim.trial.run_trial`'s ``reference``); None: no trace."""
    envelope: tuple | None = None
    """The batch's what-if safe envelope, ``(lower, upper)`` (4 × 3 each, SI; :attr:`BatchConfig.safe_envelope`);
    None: the FSM's."""

    def rule(self) -> RuleFactory | None:
        """The decision rule's factory of :attr:`tuner` for this trial; None for the default tuner, which the trial
        makes itself (:func:`kneecosim.trial.run_trial`'s policy iteration from :attr:`policy`)."""
        if self.tuner == DEFAULT_TUNER:
            return None
        return rule_factory(self.tuner, self.policy, joint_prior=self.joint_prior)

    @property
    def policy(self) -> Policy:
        return Policy(np.array(self.policy_gains, dtype=float))

    @property
    def initial_impedance(self) -> ImpedanceTable:
        """The trial's initial table (SI): the batch's, or drawn from ``seed`` within ±``spread`` of :attr:`nominal`,
        else of the walker's nominal (each walker's human has its own intact knee, whose table is the prosthesis's
        nominal)."""
        if self.initial is None:
            base = self.nominal_table or walker_model(self.walker).nominal
            return perturbed_impedance(self.seed, self.spread, base=base)
        return ImpedanceTable(np.array(self.initial, dtype=float))

    @property
    def bounds(self) -> ImpedanceBounds:
        """The trial's safe envelope: :attr:`envelope`'s, else the FSM's."""
        if self.envelope is None:
            return DEFAULT_BOUNDS
        return ImpedanceBounds(*(np.array(a, dtype=float) for a in self.envelope))

    @property
    def nominal_table(self) -> ImpedanceTable | None:
        """:attr:`nominal` as a table (SI), the trial's ``nominal`` (:func:`kneecosim.trial.run_trial`)."""
        return None if self.nominal is None else ImpedanceTable(np.array(self.nominal, dtype=float))


