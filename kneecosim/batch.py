"""A batch of tuning trials: the paper's simulation study (Section IV-A) from one call.

    config = load_batch_config("study.toml", trials=30)        # or BatchConfig(trials=30, seed=0)
    summary = run_batch("results/study", config, workers=2)    # or scheduler="tcp://host:8786"

The trials run through the generic resumable batch (:mod:`kneecosim.cosim.resumable`); this module holds
what a trial is: its configuration, its trial file and the summary. The folder's contract:
``docs/architecture.md``, "Batch folders".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import tomllib
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kneecosim.bounds import MAX_TRIALS, check_int, check_seed
from kneecosim.cosim.executors import FmuBundle, Job, Outcome
from kneecosim.cosim.hil import LinkThresholds, add_link_arguments, link_thresholds, link_warnings
from kneecosim.cosim.resumable import ResultFileError, read_record, record_identity, run_resumable, scan
from kneecosim.files import EXIT_BUSY, locked_folder, write_atomic, write_json_atomic, write_parquet_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import DEFAULT_WALKER, WALKERS, walker_model
from kneecosim.trial import TrialResult, perturbed_impedance, run_trial, summarize
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.symmetry import INDEX_COLUMNS, SYMMETRY_COLUMNS
from kneecosim.tuner.tuning import GAIN_COLUMNS, Policy, RuleFactory, TuningConfig

log = logging.getLogger("kneecosim.batch")

TRIAL_COLUMNS = ("k", "phase", "peak_prosthesis_deg", "peak_target_deg", "duration_prosthesis_s",
                 "duration_target_s", "error_peak_deg", "error_duration_pct", "dK", "dB", "dtheta_e",
                 "K", "B", "theta_e", "cost", "gain_K_dP", "gain_K_dD", "gain_B_dP", "gain_B_dD", "gain_theta_dP",
                 "gain_theta_dD", "improved", "bellman_fit", "pi_samples") + SYMMETRY_COLUMNS
LEARNING_DEFAULTS = {**dict.fromkeys(GAIN_COLUMNS + ("bellman_fit",), math.nan), "improved": False, "pi_samples": 0.0}
"""The learning columns (:class:`kneecosim.tuner.tuning.UpdateRecord`) and their values for a rule that does
not learn: a trial function may leave them out."""
SYMMETRY_DEFAULTS = dict.fromkeys(SYMMETRY_COLUMNS, math.nan)
"""Both legs' gait measures and symmetry indices per update (:mod:`kneecosim.tuner.symmetry`); a trial
function may leave them out (unknown)."""
RMSE_COLUMNS = tuple(
    f"rmse_{what}_{when}_{ph}" for ph in PHASES for what in ("peak", "duration") for when in ("initial", "final"))
HARDWARE_COLUMN = "hardware"
"""The summary's column of the hardware record (JSON text: counters, fault, fault time, pacer; null
without hardware). A trial function's summary row may leave it out: it is filled from the result's
``hardware``."""
SYMMETRY_SUMMARY_COLUMNS = tuple(f"{c}_{when}" for c in INDEX_COLUMNS for when in ("initial", "final"))
"""Each symmetry index's mean over a trial's first and last 10 updates (:func:`kneecosim.trial.summarize`);
a trial function's summary row may leave them out (NaN)."""
SUMMARY_COLUMNS = ("trial", "seed", "status", "reason", "updates_to_converge", "gait_cycles") + RMSE_COLUMNS + (
    SYMMETRY_SUMMARY_COLUMNS + (HARDWARE_COLUMN,))
STATUSES = ("converged", "failed", "faulted", "errored")
RETRIED = ("faulted", "errored")
"""Statuses a resumed batch runs again: the trial did not end on its own terms (a hardware fault, an
error), so a rerun (the bench back, the FMUs fixed) may finish it. ``converged`` and ``failed`` are results."""
CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.parquet"
TRIALS_DIR = "trials"
TRIAL_META_KEY = b"kneecosim.trial"
CONFIG_FORMAT, TRIAL_FORMAT, FORMAT_VERSION = "kneecosim-batch", "kneecosim-trial", 1
CONFIG_KEYS = ("trials", "seed", "spread", "tuning", "policy", "subject", "walker", "walker_parameters", "actuator",
               "fmu_dir", "initial_impedance", "actuator_parameters", "compensation")
TUNING_KEYS = tuple(f.name for f in dataclasses.fields(TuningConfig))
ZERO_POLICY = "zero"
"""The reserved policy name: start from zero gains (no transfer), on the command line (``--policy zero``)
and in a configuration file (``policy = "zero"``)."""
# Settings that may differ between runs on one folder (they do not change any trial's numbers).
NOT_IDENTITY = ("trials", "fmu_dir", "policy_file")
IDENTITY_DEFAULTS = {"walker": "walker"}
"""The settings of ``config.json`` newer than some batch folders, with the value those folders ran with: every
folder written before ``walker`` was recorded ran on the 5-segment walker (literally ``"walker"``, not
:data:`DEFAULT_WALKER`, which may change), so it resumes as that walker's batch, its trial files still its own."""

TUNING_SINCE = {"scale_table": None, "target_window": 10, "target_peak_threshold_deg": 1.5}
"""Tuning settings newer than some batch folders, with the value those folders ran with: ``config.json`` leaves
each out while it has that value, so that a folder written before it resumes (its identity unchanged)."""


def recorded_tuning(tuning: TuningConfig) -> dict:
    """The tuning settings as ``config.json`` records them: every field, but those of :data:`TUNING_SINCE` at the
    value the older folders ran with."""
    return {k: v for k, v in dataclasses.asdict(tuning).items() if not (k in TUNING_SINCE and v == TUNING_SINCE[k])}


class TrialFileError(ResultFileError):
    """A trial file that cannot be read or is not a kneecosim trial."""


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
        lo, hi = _TUNING_RANGES.get(key, (-math.inf, math.inf))
        if key in _TUNING_RANGES and not lo <= value <= hi:
            raise ValueError(f"{source}: tuning {key} = {value!r} must be in [{lo:g}, {hi:g}]")


def _positive_int(name: str, value: Any, minimum: int = 1, maximum: int | float = math.inf) -> int:
    return check_int(f"batch config {name} =", value, minimum, maximum)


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
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"batch config {key}[{name!r}] = {value!r} must be a finite number")
    return tuple((k, float(v)) for k, v in pairs)


@dataclass(frozen=True)
class BatchConfig:
    """What a batch runs: ``trials`` trials, trial ``i`` with seed ``seed + i`` and an initial
    impedance drawn uniformly within ±``spread`` of nominal; the tuning settings; the initial policy
    file (None: zero gains, policy iteration starts from exploration alone); the virtual subject
    (``subject``, a name of :mod:`kneecosim.models.subjects`, whose walker parameters ``walker_parameters`` (FMU
    parameter name → value, SI) extend or override); the actuator (an FMU file name relative to
    ``fmu_dir``, an absolute path, or ``udp://host:port``); the walker the prosthesis is put on (``walker``, a
    name of :data:`~kneecosim.prosthesis_system.WALKERS`; unset: the subject's, else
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
    """The walker FMU (``<walker>.fmu``) of the trials, a name of :data:`~kneecosim.prosthesis_system.WALKERS`;
    None: the subject's declared walker, else :data:`~kneecosim.prosthesis_system.DEFAULT_WALKER`. A subject of
    another walker is an error (its body and controller are another FMU's parameters)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", _positive_int("trials", self.trials, maximum=MAX_TRIALS))
        object.__setattr__(self, "seed", check_seed("batch config seed =", self.seed, self.trials, "trials ="))
        spread = self.spread
        if isinstance(spread, bool) or not isinstance(spread, int | float) or not (0.0 <= spread < 1.0):
            raise ValueError(f"batch config spread = {spread!r} must be a number in [0, 1)")
        object.__setattr__(self, "spread", float(spread))
        if not isinstance(self.tuning, TuningConfig):
            raise ValueError(f"batch config tuning = {self.tuning!r} must be a TuningConfig")
        check_tuning_values(dataclasses.asdict(self.tuning), "batch config")
        if self.policy is not None:
            if not isinstance(self.policy, str | os.PathLike) or not str(self.policy):
                raise ValueError(f"batch config policy = {self.policy!r} must be a file path or None")
            object.__setattr__(self, "policy", Path(self.policy))
        if not isinstance(self.compensation, bool):
            raise ValueError(f"batch config compensation = {self.compensation!r} must be true or false")
        for key in ("walker_parameters", "actuator_parameters"):
            object.__setattr__(self, key, _parameter_pairs(key, getattr(self, key)))
        if self.walker is not None and (not isinstance(self.walker, str) or self.walker not in WALKERS):
            raise ValueError(f"batch config walker = {self.walker!r} must be one of {', '.join(WALKERS)} (the walker "
                             "FMU the prosthesis is put on)")
        if self.subject is not None:
            if not isinstance(self.subject, str):
                raise ValueError(f"batch config subject = {self.subject!r} must be a subject name (models/subjects) "
                                 "or a subject file's path")
            self._check_subject_walker()
            self.walker_values()  # an unknown subject is an error here, naming the subjects there are
        if not isinstance(self.actuator, str) or not self.actuator:
            raise ValueError(f"batch config actuator = {self.actuator!r} must be an FMU file name or udp://host:port")
        if not isinstance(self.fmu_dir, str | os.PathLike) or not str(self.fmu_dir):
            raise ValueError(f"batch config fmu_dir = {self.fmu_dir!r} must be a folder path")
        object.__setattr__(self, "fmu_dir", Path(self.fmu_dir))
        if self.initial_impedance is not None:
            if not isinstance(self.initial_impedance, str | os.PathLike) or not str(self.initial_impedance):
                raise ValueError(f"batch config initial_impedance = {self.initial_impedance!r} must be an impedance "
                                 "file path (JSON) or unset")
            object.__setattr__(self, "initial_impedance", Path(self.initial_impedance))

    def _check_subject_walker(self) -> None:
        """A subject declared for another walker than the given ``walker``: a :class:`ValueError` naming both
        (before the subject's parameters are read for the wrong FMU)."""
        from kneecosim.models.subjects import subject_names, subject_walker

        declared = subject_walker(self.subject)
        if self.walker is not None and declared in WALKERS and declared != self.walker:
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
            if declared in WALKERS:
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
        for key in ("policy", "fmu_dir", "initial_impedance", "subject"):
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
    """The walker FMU the trial runs on (:data:`~kneecosim.prosthesis_system.WALKERS`); ``<walker>.fmu`` is in the
    worker's FMU folder under that name."""

    @property
    def policy(self) -> Policy:
        return Policy(np.array(self.policy_gains, dtype=float))

    @property
    def initial_impedance(self) -> ImpedanceTable:
        """The trial's initial table (SI): the batch's, or drawn from ``seed`` within ±``spread`` of the walker's
        nominal (each walker's human has its own intact knee, whose table is the prosthesis's nominal)."""
        if self.initial is None:
            return perturbed_impedance(self.seed, self.spread, base=walker_model(self.walker).nominal)
        return ImpedanceTable(np.array(self.initial, dtype=float))


def tuning_trial(fmu_dir: Path, spec: TrialSpec, *, rule: RuleFactory | None = None, progress=None) -> TrialResult:
    """The paper's trial (:func:`kneecosim.trial.run_trial`) for ``spec``: the default trial function.
    ``rule``: another tuner's decision rule (:mod:`kneecosim.tuner.tuners`) in the same trial."""
    return run_trial(fmu_dir, spec.seed, trial=spec.trial, policy=spec.policy, config=spec.tuning,
                     initial=spec.initial_impedance,
                     walker_parameters=dict(spec.walker_parameters) or None, actuator=spec.actuator,
                     actuator_parameters=dict(spec.actuator_parameters) or None, compensation=spec.compensation,
                     rule=rule, progress=progress, walker=spec.walker)


def print_update(tuner: Any) -> None:
    """One line per update: k and each phase's peak [deg] and duration [%] errors."""
    rows = tuner.records[-4:]
    cells = "  ".join(f"{r.phase} {r.error_peak_deg:+6.2f}° {r.error_duration_pct:+6.2f}%" for r in rows)
    print(f"k={rows[0].k:3d}  {cells}", flush=True)


def verbose_tuning_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """:func:`tuning_trial` printing one line per update (k, each phase's peak and duration errors)."""
    return tuning_trial(fmu_dir, spec, progress=print_update)


TrialFn = Callable[[Path, TrialSpec], TrialResult]


@dataclass(frozen=True)
class ResolvedBatch:
    """A configuration with its files read: the policy's gains and the FMUs' bytes."""

    config: BatchConfig
    policy_gains: tuple
    fmus: FmuBundle
    actuator: str
    """The actuator as the workers see it: an FMU name in the bundle, or udp://host:port."""
    initial: tuple | None = None

    def specs(self) -> list[TrialSpec]:
        c = self.config
        values, walker = c.walker_values(), c.walker_name()
        return [TrialSpec(i, c.seed + i, c.spread, c.tuning, self.policy_gains, values, self.actuator,
                          self.initial, c.actuator_parameters, c.compensation, walker) for i in range(c.trials)]

    def record(self) -> dict:
        """The content of ``config.json``."""
        c = self.config
        return _json_safe({
            "format": CONFIG_FORMAT, "version": FORMAT_VERSION, "trials": c.trials, "seed": c.seed,
            "spread": c.spread, "tuning": recorded_tuning(c.tuning),
            "policy_file": str(c.policy) if c.policy else None,
            "policy_gains": {ph: self.policy_gains[i] for i, ph in enumerate(PHASES)},
            "subject": c.subject, "walker": c.walker_name(), "walker_parameters": dict(c.walker_values()),
            "actuator": self.actuator,
            "actuator_parameters": dict(c.actuator_parameters), "compensation": c.compensation,
            "fmu_dir": str(c.fmu_dir.resolve()), "fmu_sha256": self.fmus.hashes(),
            "initial_impedance": self.initial,
        })


def resolve(config: BatchConfig) -> ResolvedBatch:
    """Read the policy file and the FMUs named by ``config`` (clear errors when one is missing)."""
    policy = Policy.load(config.policy) if config.policy is not None else Policy(np.zeros((4, 3, 2)))
    gains = tuple(tuple(tuple(float(x) for x in row) for row in g) for g in policy.gains)
    walker_fmu = walker_model(config.walker_name()).fmu
    paths = {walker_fmu: config.fmu_dir / walker_fmu}  # the workers find it under its own name
    actuator = config.actuator
    if not actuator.startswith("udp://"):
        p = Path(actuator)
        # in the bundle, files are by name: an actuator named like a walker FMU would take a walker's place
        walker_files = sorted(f"{w}.fmu" for w in WALKERS)
        if p.name in walker_files:
            raise ValueError(f"batch config actuator = {actuator!r} must not be named like a walker FMU "
                             f"({', '.join(walker_files)})")
        paths[p.name] = p if p.is_absolute() else config.fmu_dir / p
        actuator = p.name
    if paths[walker_fmu].is_file():
        check_parameters("walker_parameters", config.walker_values(), paths[walker_fmu])
    if not config.actuator.startswith("udp://") and paths[actuator].is_file():
        check_parameters("actuator_parameters", config.actuator_parameters, paths[actuator])
    initial = None
    if config.initial_impedance is not None:
        table = ImpedanceTable.load(config.initial_impedance)
        bad = table.violations()
        if bad:  # the tuner starts from the table clipped to the safe bounds: say so
            log.warning("initial impedance file %s: clipped to the safe bounds: %s", config.initial_impedance,
                        "; ".join(bad))
        initial = tuple(tuple(float(x) for x in row) for row in table.values)
    return ResolvedBatch(config, gains, FmuBundle.from_paths(paths), actuator, initial)


def check_batch_fmus(config: BatchConfig) -> None:
    """The FMUs ``config``'s trials load, each there and whole (:func:`kneecosim.prosthesis_system.check_fmus`):
    an error naming the user's file before the first trial (the command line's batch, tune and compare)."""
    from kneecosim.prosthesis_system import check_fmus, fmu_files

    check_fmus(fmu_files(config.fmu_dir, config.actuator, config.walker_name()))


def check_parameters(key: str, params: tuple[tuple[str, float], ...], fmu: Path) -> None:
    """Each of ``params`` must be a parameter of the FMU ``fmu`` within its declared range: a
    :class:`ValueError` naming the setting ``key`` and the parameter (checked here, before any trial, as
    ``walk`` checks them before it starts; an unreadable FMU is left to the FMU's own checks)."""
    if not params:
        return
    from fmpy import read_model_description

    try:
        md = read_model_description(str(fmu))
    except Exception:  # noqa: BLE001 - a broken FMU gets its own clear error when it is loaded
        return
    declared = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    for name, value in params:
        v = declared.get(name)
        if v is None:
            raise ValueError(f"batch config {key}[{name!r}]: {fmu.name} has no parameter {name!r}")
        lo = float(v.min) if v.min is not None else -math.inf
        hi = float(v.max) if v.max is not None else math.inf
        if not lo <= value <= hi:
            raise ValueError(f"batch config {key}[{name!r}] = {value!r} is outside {fmu.name}'s range [{lo:g}, {hi:g}]")


def _json_safe(obj: Any) -> Any:
    """Plain JSON values: tuples → lists, numpy scalars → Python, NaN and ±inf → None (null)."""
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | np.ndarray):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.integer | bool | np.bool_):
        return obj.item() if isinstance(obj, np.generic) else obj
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, int | str):
        return obj
    if obj is pd.NA:
        return None
    raise TypeError(f"value {obj!r} of type {type(obj).__name__} cannot be stored as JSON")


# ---------------------------------------------------------------------------------------- trial files

def empty_updates() -> pd.DataFrame:
    """The updates table of a trial without updates (contract columns and types)."""
    return _typed_updates(pd.DataFrame({c: [] for c in TRIAL_COLUMNS}))


def _typed_updates(df: pd.DataFrame) -> pd.DataFrame:
    types = {c: "float64" for c in TRIAL_COLUMNS}
    types.update(k="int64", phase="str", improved="bool")
    return df.loc[:, list(TRIAL_COLUMNS)].astype(types).reset_index(drop=True)


def normalize_result(result: Any, spec: TrialSpec) -> TrialResult:
    """``result`` checked against the contract (columns, phases, summary keys, status, trial and seed)
    and typed; a :class:`ValueError` says what is wrong."""
    if not isinstance(result, TrialResult):
        raise ValueError(f"the trial function returned {type(result).__name__}, not a TrialResult")
    df = result.updates
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"updates is a {type(df).__name__}, not a DataFrame")
    if df.empty and not set(TRIAL_COLUMNS) <= set(df.columns):
        df = empty_updates()
    df = df.assign(**{c: v for c, v in (LEARNING_DEFAULTS | SYMMETRY_DEFAULTS).items() if c not in df.columns})
    missing = [c for c in TRIAL_COLUMNS if c not in df.columns]
    extra = [c for c in df.columns if c not in TRIAL_COLUMNS]
    if missing or extra:
        raise ValueError(f"updates columns: missing {missing}, unexpected {extra}; "
                         f"the contract is {list(TRIAL_COLUMNS)}")
    try:
        df = _typed_updates(df)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"updates columns have the wrong types: {exc}") from exc
    bad = sorted(set(df["phase"]) - set(PHASES))
    if bad:
        raise ValueError(f"updates phases {bad} are not among {list(PHASES)}")
    row = dict(result.summary)
    row.pop(HARDWARE_COLUMN, None)
    row = {**dict.fromkeys(SYMMETRY_SUMMARY_COLUMNS, math.nan), **row}
    hardware = result.hardware
    if hardware is not None and not isinstance(hardware, Mapping):
        raise ValueError(f"hardware is a {type(hardware).__name__}, not a mapping (or None)")
    missing = [c for c in SUMMARY_COLUMNS if c not in row and c != HARDWARE_COLUMN]
    extra = [c for c in row if c not in SUMMARY_COLUMNS]
    if missing or extra:
        raise ValueError(f"summary keys: missing {missing}, unexpected {extra}")
    if row["status"] not in STATUSES:
        raise ValueError(f"summary status {row['status']!r} is not one of {list(STATUSES)}")
    if (row["trial"], row["seed"]) != (spec.trial, spec.seed):
        raise ValueError(f"summary is for trial {row['trial']} seed {row['seed']}, expected trial {spec.trial} "
                         f"seed {spec.seed}")
    profiles = []
    for p in result.profiles:
        r, left = np.asarray(p["knee_r_deg"], dtype=float), np.asarray(p["knee_l_deg"], dtype=float)
        if r.ndim != 1 or r.shape != left.shape:
            raise ValueError(f"profile at k = {p.get('k')}: knee_r_deg and knee_l_deg must be 1-D of one length")
        profiles.append({"k": int(p["k"]), "knee_r_deg": r, "knee_l_deg": left})
    hardware = _json_safe(dict(hardware)) if hardware is not None else None
    row[HARDWARE_COLUMN] = hardware_text(hardware)
    return TrialResult(updates=df, summary=row, profiles=profiles, hardware=hardware)


def hardware_text(hardware: Mapping[str, Any] | None) -> str | None:
    """The summary's ``hardware`` cell: the record as JSON text (None without hardware)."""
    return None if hardware is None else json.dumps(_json_safe(hardware), sort_keys=True)


def errored_result(spec: TrialSpec, reason: str) -> TrialResult:
    """The result of a trial that raised or was lost: no updates, status ``errored`` with ``reason``."""
    summary = summarize(empty_updates(), spec.trial, spec.seed, "errored", reason, None, 0)
    summary[HARDWARE_COLUMN] = None
    return TrialResult(empty_updates(), summary)


def trial_path(batch_dir: Path, trial: int) -> Path:
    return Path(batch_dir) / TRIALS_DIR / f"trial_{trial:04d}.parquet"


def write_trial(path: Path, result: TrialResult, *, identity: str | None = None) -> Path:
    """One trial's file: its updates as rows, its summary and profiles as JSON in the schema metadata,
    with ``identity``, the identity of the batch configuration that made it
    (:func:`kneecosim.cosim.resumable.record_identity` of ``config.json``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(_typed_updates(result.updates), preserve_index=False)
    payload = {"format": TRIAL_FORMAT, "version": FORMAT_VERSION, "summary": result.summary,
               "profiles": [{"k": p["k"], "knee_r_deg": p["knee_r_deg"], "knee_l_deg": p["knee_l_deg"]}
                            for p in result.profiles],
               "hardware": result.hardware, "config_identity": identity}
    meta = dict(table.schema.metadata or {})
    meta[TRIAL_META_KEY] = json.dumps(_json_safe(payload), allow_nan=False).encode()
    table = table.replace_schema_metadata(meta)
    return write_atomic(path, lambda fh: pq.write_table(table, fh))


def _summary_row(row: Mapping[str, Any]) -> dict:
    """A summary row read back from JSON: null RMSEs and symmetry means (NaN when written) as NaN."""
    out = dict(row)
    for c in RMSE_COLUMNS + SYMMETRY_SUMMARY_COLUMNS:
        out[c] = math.nan if out.get(c) is None else float(out[c])
    return out


def _trial_payload(path: Path, schema) -> dict:
    try:
        payload = json.loads((schema.metadata or {})[TRIAL_META_KEY])
    except (KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != TRIAL_FORMAT:
        raise TrialFileError(f"trial file {path} is not a kneecosim trial (format must be {TRIAL_FORMAT!r})")
    return payload


def trial_identity(path: Path) -> str | None:
    """The identity of the configuration a trial file was made with (None in files written before
    trial files carried it); :class:`TrialFileError` if the file is unreadable."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    found = _trial_payload(Path(path), schema).get("config_identity")
    return found if isinstance(found, str) else None


def read_trial(path: Path) -> TrialResult:
    """A trial file back as a :class:`TrialResult`; :class:`TrialFileError` if it is unreadable,
    truncated or not a kneecosim trial."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        table = pq.read_table(path)
        payload = json.loads((table.schema.metadata or {})[TRIAL_META_KEY])
    except (OSError, pa.ArrowException, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != TRIAL_FORMAT:
        raise TrialFileError(f"trial file {path} is not a kneecosim trial (format must be {TRIAL_FORMAT!r})")
    df = table.to_pandas()
    summary = payload.get("summary")
    hardware = payload.get("hardware")
    if isinstance(summary, dict) and HARDWARE_COLUMN not in summary:  # written before the column existed
        summary = {**summary, HARDWARE_COLUMN: hardware_text(hardware) if isinstance(hardware, dict) else None}
    if isinstance(summary, dict) and not any(c in summary for c in SYMMETRY_SUMMARY_COLUMNS):
        summary = {**summary, **dict.fromkeys(SYMMETRY_SUMMARY_COLUMNS, math.nan)}  # written before symmetry
    if not any(c in df.columns for c in SYMMETRY_COLUMNS):
        df = df.assign(**SYMMETRY_DEFAULTS)
    if list(df.columns) != list(TRIAL_COLUMNS) or not isinstance(summary, dict) \
            or sorted(summary) != sorted(SUMMARY_COLUMNS) or summary.get("status") not in STATUSES:
        raise TrialFileError(f"trial file {path} does not hold the contract's columns and summary row")
    profiles = [{"k": int(p["k"]), "knee_r_deg": np.asarray(p["knee_r_deg"], dtype=float),
                 "knee_l_deg": np.asarray(p["knee_l_deg"], dtype=float)} for p in payload.get("profiles", [])]
    return TrialResult(updates=_typed_updates(df), summary=_summary_row(summary), profiles=profiles,
                       hardware=hardware)


def summary_frame(rows: list[Mapping[str, Any]]) -> pd.DataFrame:
    """``summary.parquet``'s table from summary rows (``updates_to_converge`` nullable)."""
    df = pd.DataFrame([{c: r[c] if c != HARDWARE_COLUMN else r.get(c) for c in SUMMARY_COLUMNS} for r in rows],
                      columns=list(SUMMARY_COLUMNS))
    df["updates_to_converge"] = pd.array(
        [None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v) for v in df["updates_to_converge"]],
        dtype="Int64")
    types = {c: "float64" for c in RMSE_COLUMNS + SYMMETRY_SUMMARY_COLUMNS}
    types.update(trial="int64", seed="int64", gait_cycles="int64", status="str", reason="str")
    df = df.astype(types)
    df[HARDWARE_COLUMN] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)
                                    for v in df[HARDWARE_COLUMN]], dtype=object)
    return df


# ---------------------------------------------------------------------------------------- the batch

def read_batch_config(batch_dir: Path) -> dict | None:
    """The ``config.json`` of a batch folder (None if there is none); an error if it is not one."""
    path = Path(batch_dir) / CONFIG_FILE
    data = read_record(path)
    if data is not None and (not isinstance(data, dict) or data.get("format") != CONFIG_FORMAT):
        raise ValueError(f"{path} is not a kneecosim batch configuration (format must be {CONFIG_FORMAT!r})")
    return data


class TrialFiles:
    """The batch's :class:`~kneecosim.cosim.resumable.ResultStore`: one Parquet file per trial."""

    def path(self, out_dir: Path, key: int) -> Path:
        return trial_path(out_dir, key)

    def files(self, out_dir: Path) -> list[Path]:
        return sorted((Path(out_dir) / TRIALS_DIR).glob("trial_*.parquet"))

    def identity(self, path: Path) -> str | None:
        return trial_identity(path)

    def read(self, path: Path, job: Job) -> TrialResult:
        spec: TrialSpec = job.arg
        result = read_trial(path)
        s = result.summary
        if (s["trial"], s["seed"]) != (spec.trial, spec.seed):
            raise TrialFileError(f"trial file {path} is for trial {s['trial']} seed {s['seed']}, "
                                 f"expected trial {spec.trial} seed {spec.seed}")
        return result

    def write(self, path: Path, result: TrialResult, identity: str | None = None) -> Path:
        return write_trial(path, result, identity=identity)

    def result(self, job: Job, outcome: Outcome) -> TrialResult:
        spec: TrialSpec = job.arg
        if not outcome.ok:
            return errored_result(spec, outcome.error)
        try:
            return normalize_result(outcome.value, spec)
        except (ValueError, TypeError, KeyError) as exc:
            return errored_result(spec, f"the trial function returned an invalid result: {exc}")

    def final(self, result: TrialResult) -> bool:
        return result.summary["status"] not in RETRIED


class _Progress:
    """The tqdm bar on stderr: trials done of N, ETA, and how many converged, failed, errored."""

    def __init__(self, total: int, done: dict[int, TrialResult], enabled: bool) -> None:
        from tqdm import tqdm

        self.counts = Counter(r.summary["status"] for r in done.values())
        self.bar = tqdm(total=total, initial=len(done), desc="trials", unit="trial", file=sys.stderr,
                        disable=not enabled, dynamic_ncols=True)
        self._postfix()

    def _postfix(self) -> None:
        self.bar.set_postfix({s: self.counts[s] for s in STATUSES}, refresh=False)

    def add(self, status: str) -> None:
        self.counts[status] += 1
        self._postfix()
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_batch(
    out_dir: Path | str, config: BatchConfig, *, workers: int | None = None, scheduler: str | None = None,
    trial_fn: TrialFn | None = None, progress: bool = True, wait: bool = False,
) -> pd.DataFrame:
    """Run (or resume) the batch ``config`` into ``out_dir``; the summary table (one row per trial).

    ``workers``: local worker processes (default one per core); ``scheduler``: a Dask scheduler
    address ``tcp://host:port`` instead (then ``workers`` must be unset). Everything that can be wrong
    — the configuration, a missing FMU or policy file, a folder holding another batch, an unreachable
    scheduler — raises before anything is written. One process writes a folder at a time: another one's
    batch there is a :class:`kneecosim.files.FolderBusy` naming it, or (``wait``) waited for."""
    if not isinstance(config, BatchConfig):
        raise ValueError(f"config = {config!r} must be a BatchConfig (see load_batch_config)")
    trial_fn = tuning_trial if trial_fn is None else trial_fn
    if not callable(trial_fn):
        raise ValueError(f"trial_fn = {trial_fn!r} must be callable as trial_fn(fmu_dir, spec)")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"batch folder {out_dir} exists and is not a folder")
    resolved = resolve(config)  # the files it names read before the folder is touched

    def waiting(pid: int | None) -> None:
        log.warning("batch folder %s is in use by %s: waiting for it to end (--wait)", out_dir,
                    f"process {pid}" if pid is not None else "another process")

    # The lock is taken before the folder's config.json is read: what this run does depends on what is there.
    with locked_folder(out_dir, "batch folder", wait=wait, on_wait=waiting):
        return _run_locked(out_dir, config, resolved, trial_fn, workers, scheduler, progress)


def _run_locked(out_dir: Path, config: BatchConfig, resolved: ResolvedBatch, trial_fn: TrialFn,
                workers: int | None, scheduler: str | None, progress: bool) -> pd.DataFrame:
    """:func:`run_batch` once it holds the folder's lock."""
    try:
        old = read_batch_config(out_dir)
    except ValueError:
        old = None  # run_resumable decides whether the folder can be taken without its record
    if old is not None and old.get("subject") != config.subject:
        config, resolved = _same_walker_as_folder(old, config, resolved)
    if old is not None and _fmus_replace_no_result(out_dir, old, resolved.record()):
        write_json_atomic(out_dir / CONFIG_FILE, {**old, "fmu_sha256": resolved.fmus.hashes()})
    held = old.get("trials") if old else None
    if isinstance(held, int) and not isinstance(held, bool) and held > config.trials:
        # A batch folder is extended, never shrunk: the trials beyond the ones asked for stay in it and in
        # its summary (trial i has seed seed + i whatever the count, so they are this batch's trials).
        log.warning("batch folder %s holds %d trials: running the first %d asked for; config.json and the "
                    "summary keep all %d (a batch folder is extended, never shrunk)", out_dir, held, config.trials,
                    held)
        resolved = dataclasses.replace(resolved, config=dataclasses.replace(config, trials=held))
    specs = resolved.specs()
    store = TrialFiles()
    jobs = [Job(s.trial, trial_fn, s) for s in specs]
    extra = jobs[config.trials:]  # only read: the trials already there beyond the ones asked for
    identity = record_identity(resolved.record(), NOT_IDENTITY, IDENTITY_DEFAULTS)
    kept, _ = scan(out_dir, extra, store, identity) if extra else ({}, {})
    bar: _Progress | None = None
    running: Mapping[int, TrialResult] | None = None  # run_resumable's results so far (it adds to this mapping)

    def on_start(done: Mapping[int, TrialResult]) -> None:
        nonlocal bar, running
        running = done
        bar = _Progress(len(specs), {**kept, **done}, progress)

    def on_result(job: Job, result: TrialResult, done: Mapping[int, TrialResult]) -> None:
        # a batch stopped now still has the summary of what finished
        _write_summary(out_dir, specs, {**kept, **done})
        bar.add(result.summary["status"])

    try:
        done = run_resumable(out_dir, jobs[:config.trials], resolved.fmus, store,
                             record=resolved.record(), record_file=CONFIG_FILE, not_identity=NOT_IDENTITY,
                             defaults=IDENTITY_DEFAULTS,
                             workers=workers, scheduler=scheduler, on_start=on_start, on_result=on_result)
    except BaseException:
        # Stopped (Ctrl-C, SIGTERM, a lost scheduler) maybe between a trial file's write and the summary's: the
        # summary is written again from every trial whose file was written, so that it never misses one.
        if running is not None:
            _write_summary(out_dir, specs, {**kept, **running})
        raise
    finally:
        if bar is not None:
            bar.close()
    return _write_summary(out_dir, specs, {**kept, **done})


def _same_walker_as_folder(old: Mapping[str, Any], config: BatchConfig, resolved: ResolvedBatch,
                           ) -> tuple[BatchConfig, ResolvedBatch]:
    """``config`` and ``resolved`` with the folder's subject name when both name the same walker parameters
    (``tune``'s default subject ``nominal`` is ``batch``'s default, no subject: one configuration, whose folder
    keeps its own name for it); unchanged otherwise."""
    if old.get("walker_parameters") != resolved.record()["walker_parameters"]:
        return config, resolved
    try:
        named = dataclasses.replace(config, subject=old.get("subject"))
    except ValueError:  # the folder's subject file is gone: not provably the same walker
        return config, resolved
    return named, dataclasses.replace(resolved, config=named)


def _fmus_replace_no_result(out_dir: Path, old: Mapping[str, Any], record: Mapping[str, Any]) -> bool:
    """Whether a folder whose configuration differs from ``record`` only by its FMUs' hashes may be taken with
    these FMUs: when none of its trials has a result (every trial file errored, as with broken FMUs), nothing
    would be mixed. Said on the logger when so; the trials are then run again."""
    keys = (set(old) | set(record)) - set(NOT_IDENTITY)
    differ = [k for k in keys if old.get(k, IDENTITY_DEFAULTS.get(k)) != record.get(k, IDENTITY_DEFAULTS.get(k))]
    if differ != ["fmu_sha256"]:
        return False
    files = TrialFiles().files(out_dir)
    try:
        if any(read_trial(path).summary["status"] != "errored" for path in files):
            return False
    except TrialFileError:
        return False
    log.warning("batch folder %s was made with other FMUs, and none of its %d trials has a result (every one "
                "errored): taking it with these FMUs, its trials are run again", out_dir, len(files))
    return True


def _write_summary(out_dir: Path, specs: list[TrialSpec], done: Mapping[int, TrialResult]) -> pd.DataFrame:
    """Write ``summary.parquet`` atomically: one row per finished trial of ``specs``, in trial order."""
    summary = summary_frame([done[s.trial].summary for s in specs if s.trial in done])
    write_parquet_atomic(out_dir / SUMMARY_FILE, summary)
    return summary


def read_summary(batch_dir: Path) -> pd.DataFrame:
    """``summary.parquet`` of a batch folder: a row per finished trial (all of them once the batch has
    ended); a clear error if no trial has finished yet."""
    path = Path(batch_dir) / SUMMARY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: run (or resume) the batch with `kneecosim batch` first")
    return pd.read_parquet(path)


# ---------------------------------------------------------------------------------------- command line

def add_batch_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``kneecosim batch`` (see :func:`cli_batch`)."""
    parser.add_argument("--trials", type=int, help="number of trials N (default: the config file's, else 30)")
    parser.add_argument("--out", required=True, help="batch folder (created; an unfinished batch there is resumed)")
    parser.add_argument("--seed", type=int, help="seed of trial 0; trial i uses seed + i (default: 0)")
    parser.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", help="Dask scheduler address tcp://host:port (instead of local workers)")
    parser.add_argument("--config", help=f"batch configuration file (.toml or .json; keys: {', '.join(CONFIG_KEYS)})")
    parser.add_argument("--policy", help="initial policy file (JSON), or 'zero' (a reserved word: zero gains, no "
                                         "transfer) (default: the config file's, else the training session's "
                                         "build/policy.json, trained first if missing)")
    parser.add_argument("--fmus", help=f"folder holding the FMUs (default: the config file's, else {DEFAULT_FMU_DIR})")
    parser.add_argument("--subject", help="virtual subject: a name of models/subjects or a subject file's path "
                                          "(.toml) (default: the config file's, else the nominal walker)")
    add_walker_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_wait_argument(parser)
    add_link_arguments(parser)
    return parser


def add_walker_argument(parser: argparse.ArgumentParser) -> None:
    """``--walker``, of the commands that run trials (batch, tune, compare, train-policy): unset, the config
    file's, else the subject's, else the default walker (:meth:`BatchConfig.walker_name`)."""
    parser.add_argument("--walker", choices=WALKERS,
                        help="the walker FMU the prosthesis is put on; walker_feet: the 7-segment walker with feet "
                             f"(default: the config file's, else the subject's, else {DEFAULT_WALKER})")


def add_wait_argument(parser: argparse.ArgumentParser) -> None:
    """``--wait``, of the commands that write a batch folder (batch, tune, compare)."""
    parser.add_argument("--wait", action="store_true",
                        help="if another process is writing the folder, wait for it to end (default: refuse, exit "
                             f"{EXIT_BUSY})")


def cause_line(reason: str) -> str:
    """The one line of a trial's reason that names the cause (a traceback's last line)."""
    lines = [line.strip() for line in str(reason).strip().splitlines() if line.strip()]
    return lines[-1] if lines else "(no reason recorded)"


def batch_verdict(summary: pd.DataFrame) -> tuple[int, str | None]:
    """The exit code of a batch's command and the line that says why it is not 0 (or a note, for 0).

    1 when a trial faulted (its hardware was lost: the batch could not do what was asked) or when
    every trial errored (nothing was measured); a batch with some errored trials exits 0 with a note.
    Faulted and errored trials are run again when the batch is resumed (:data:`RETRIED`)."""
    status = summary["status"]
    faulted = summary[status == "faulted"]
    errored = summary[status == "errored"]
    if len(faulted):
        first = faulted.iloc[0]
        return 1, (f"{len(faulted)} of {len(summary)} trials faulted (trial {int(first['trial'])}: "
                   f"{cause_line(first['reason'])}); run the batch again on this folder to retry them")
    if len(summary) and len(errored) == len(summary):
        return 1, (f"every trial errored (trial {int(errored.iloc[0]['trial'])}: "
                   f"{cause_line(errored.iloc[0]['reason'])})")
    if len(errored):
        return 0, (f"note: {len(errored)} of {len(summary)} trials errored (trial {int(errored.iloc[0]['trial'])}: "
                   f"{cause_line(errored.iloc[0]['reason'])}); a rerun on this folder retries them")
    return 0, None


def degraded_note(summary: pd.DataFrame, thresholds: LinkThresholds | None = None) -> str | None:
    """One sentence naming the trials that ran on a degraded bench, with the first one's reasons; None when
    none did. Degraded: by ``thresholds`` (:func:`kneecosim.cosim.hil.link_warnings` of the trial's counters),
    or, None, as the trial's hardware record says (``degraded``, by the default thresholds)."""
    found = []
    for _, row in summary.iterrows():
        text = row.get(HARDWARE_COLUMN)
        record = json.loads(text) if isinstance(text, str) else None
        if not isinstance(record, dict):
            continue
        why = link_warnings(record, thresholds) if thresholds is not None else record.get("degraded")
        if why:
            found.append((int(row["trial"]), why))
    if not found:
        return None
    trial, why = found[0]
    return (f"degraded bench in {len(found)} of {len(summary)} trials (trial {trial}: {'; '.join(why)}); their "
            "numbers come from a link below its thresholds")


_FROM_ARGS = object()


def cli_batch(args: argparse.Namespace, *, trial_fn: TrialFn | None = None, policy: Any = _FROM_ARGS) -> int:
    """``kneecosim batch``: run the batch, print one line of counts; the exit code of
    :func:`batch_verdict` (0 when the batch completed, 1 when a trial faulted or every trial errored,
    with one line on stderr naming the cause). Errors raise ``ValueError``/``FileNotFoundError``/``RuntimeError``.

    ``policy``: the initial policy file, None for zero gains (the command line resolves ``--policy`` and
    its default); left out, ``args.policy`` (``zero`` or a file) or else the config file's is used."""
    arg_policy = getattr(args, "policy", None)
    config = load_batch_config(getattr(args, "config", None), trials=getattr(args, "trials", None),
                               seed=getattr(args, "seed", None),
                               policy=None if arg_policy == ZERO_POLICY else arg_policy,
                               fmu_dir=getattr(args, "fmus", None), subject=getattr(args, "subject", None),
                               walker=getattr(args, "walker", None))
    if policy is not _FROM_ARGS:
        config = dataclasses.replace(config, policy=policy)
    elif arg_policy == ZERO_POLICY:
        config = dataclasses.replace(config, policy=None)
    if trial_fn is None:  # the real trials load the FMUs: a broken one is found now, by its name, not in each trial
        check_batch_fmus(config)
    summary = run_batch(Path(args.out), config, workers=getattr(args, "workers", None),
                        scheduler=getattr(args, "scheduler", None), trial_fn=trial_fn,
                        progress=not getattr(args, "quiet", False), wait=getattr(args, "wait", False))
    counts = summary["status"].value_counts()
    print(f"{len(summary)} trials: " + ", ".join(f"{counts.get(s, 0)} {s}" for s in STATUSES)
          + f" -> {Path(args.out) / SUMMARY_FILE}")
    degraded = degraded_note(summary, link_thresholds(args) if hasattr(args, "max_held_fraction") else None)
    if degraded:
        print(f"kneecosim batch: warning: {degraded}", file=sys.stderr)
    code, why = batch_verdict(summary)
    if why:
        print(f"kneecosim batch: {'error: ' if code else ''}{why}", file=sys.stderr)
    return code
