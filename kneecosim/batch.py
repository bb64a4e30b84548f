"""A batch of tuning trials: the paper's simulation study (Section IV-A) from one call.

    config = load_batch_config("study.toml", trials=30)        # or BatchConfig(trials=30, seed=0)
    summary = run_batch("results/study", config, workers=2)    # or scheduler="tcp://host:8786"

The trials run through the generic resumable batch (:mod:`kneecosim.cosim.resumable`); this module is the
runner: the trial function, the configuration resolved (its files read) and the batch run into its folder.
What a trial is configured by: :mod:`kneecosim.batch_config`; its trial file and the summary:
:mod:`kneecosim.trial_store`; the command ``kneecosim batch``: :mod:`kneecosim.cli`. The folder's contract:
``docs/architecture.md``, "Batch folders".
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kneecosim.batch_config import DEFAULT_TUNER, BatchConfig, TrialSpec, check_listen_address, recorded_tuning
from kneecosim.cosim.executors import FmuBundle, Job, check_workers
from kneecosim.cosim.hardware import is_hardware
from kneecosim.cosim.resumable import record_identity, run_resumable, scan
from kneecosim.files import locked_folder, write_json_atomic, write_parquet_atomic
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walker_model, walkers
from kneecosim.subject_model import SubjectModel
from kneecosim.trial import TrialResult, run_trial
from kneecosim.trial_store import (
    CONFIG_FILE,
    CONFIG_FORMAT,
    FORMAT_VERSION,
    STATUSES,
    SUMMARY_FILE,
    TrialFileError,
    TrialFiles,
    json_safe,
    read_batch_config,
    read_trial,
    summary_frame,
)
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.tuner.joint_learner import joint_prior_from_extras
from kneecosim.tuner.tuners import uses_joint_prior
from kneecosim.tuner.tuning import Policy, RuleFactory

log = logging.getLogger("kneecosim.batch")

# Settings that may differ between runs on one folder (they do not change any trial's numbers).
NOT_IDENTITY = ("trials", "fmu_dir", "policy_file")
IDENTITY_DEFAULTS = {"walker": "walker", "tuner": DEFAULT_TUNER, "joint_prior": None, "nominal_impedance": None,
                     "serve_leg": None, "subject_model": None, "safe_envelope": None}
"""The settings of ``config.json`` newer than some batch folders, with the value those folders ran with: every
folder written before ``walker`` was recorded ran on the 5-segment walker (literally ``"walker"``, not
:data:`DEFAULT_WALKER`, which may change), so it resumes as that walker's batch, its trial files still its own.
``tuner``, ``joint_prior``, ``nominal_impedance``, ``serve_leg``, ``subject_model`` (the key of the subject's
model, :mod:`kneecosim.subject_model`) and ``safe_envelope`` are recorded only when they are not these (the paper's
tuner, no joint prior, the walker's nominal, kneecosim's own controller, no learning trace, the FSM's envelope), so
that a default batch's ``config.json`` is the same as before they existed."""



def tuning_trial(fmu_dir: Path, spec: TrialSpec, *, rule: RuleFactory | None = None, progress=None) -> TrialResult:
    """The paper's trial (:func:`kneecosim.trial.run_trial`) for ``spec``: the default trial function.
    ``rule``: another tuner's decision rule (:mod:`kneecosim.tuner.tuners`) in the same trial; None: the spec's
    tuner's (:meth:`~kneecosim.batch_config.TrialSpec.rule`)."""
    leg = None
    if spec.serve_leg is not None:
        from kneecosim.virtual_leg import HostedLeg

        host, port = check_listen_address("serve_leg", spec.serve_leg)
        leg = HostedLeg(spec.walker, dict(spec.walker_parameters), port, host=host, announce=announce_leg)
    try:
        return run_trial(fmu_dir, spec.seed, trial=spec.trial, policy=spec.policy, config=spec.tuning,
                         initial=spec.initial_impedance,
                         walker_parameters=dict(spec.walker_parameters) or None, actuator=spec.actuator,
                         actuator_parameters=dict(spec.actuator_parameters) or None, compensation=spec.compensation,
                         rule=rule if rule is not None else spec.rule(), progress=progress, walker=spec.walker,
                         nominal=spec.nominal_table, leg=leg, bounds=spec.bounds,
                         reference=np.array(spec.reference) if spec.reference is not None else None)
    finally:
        if leg is not None:
            leg.close()  # also when the trial could not set up (then its co-simulation never took the leg)


def announce_leg(address: str) -> None:
    """The line a served trial prints once its leg listens: where to point the OSL controller."""
    print(f"kneecosim: the trial's leg is served at {address}: start the OSL controller on it, e.g. "
          f".venv-osl/bin/python examples/osl_knee_fsm.py --leg {address} --cycles 200", flush=True)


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
    """The actuator as the workers see it: an FMU name in the bundle, or a hardware setting (udp://host:port)."""
    initial: tuple | None = None
    joint_prior: tuple | None = None
    """The policy file's prior of the joint model (:attr:`~kneecosim.batch_config.TrialSpec.joint_prior`)."""
    nominal: tuple | None = None
    """The table of :attr:`~kneecosim.batch_config.BatchConfig.nominal_impedance` (4 × 3, SI); None: unset."""
    subject_model: SubjectModel | None = None
    """The subject's own model when :attr:`~kneecosim.batch_config.BatchConfig.subject_model` is set."""
    envelope: tuple | None = None
    """The envelope of :attr:`~kneecosim.batch_config.BatchConfig.safe_envelope`, ``(lower, upper)`` (4 × 3 each,
    SI); None: the FSM's."""

    def specs(self) -> list[TrialSpec]:
        c = self.config
        values, walker = c.walker_values(), c.walker_name()
        return [TrialSpec(i, c.seed + i, c.spread, c.tuning, self.policy_gains, values, self.actuator,
                          self.initial, c.actuator_parameters, c.compensation, walker, self.joint_prior, c.tuner,
                          self.nominal, c.serve_leg,
                          self.subject_model.sensitivity if self.subject_model is not None else None,
                          self.envelope)
                for i in range(c.trials)]

    def record(self) -> dict:
        """The content of ``config.json``."""
        c = self.config
        return json_safe({
            "format": CONFIG_FORMAT, "version": FORMAT_VERSION, "trials": c.trials, "seed": c.seed,
            "spread": c.spread, "tuning": recorded_tuning(c.tuning),
            "policy_file": str(c.policy) if c.policy else None,
            "policy_gains": {ph: self.policy_gains[i] for i, ph in enumerate(PHASES)},
            "subject": c.subject, "walker": c.walker_name(), "walker_parameters": dict(c.walker_values()),
            "actuator": self.actuator,
            "actuator_parameters": dict(c.actuator_parameters), "compensation": c.compensation,
            "fmu_dir": str(c.fmu_dir.resolve()), "fmu_sha256": self.fmus.hashes(),
            "initial_impedance": self.initial,
            # only when not the defaults (IDENTITY_DEFAULTS): a default batch's record is as it always was
            **({"tuner": c.tuner} if c.tuner != DEFAULT_TUNER else {}),
            **({"joint_prior": self.joint_prior} if self.joint_prior is not None else {}),
            **({"nominal_impedance": self.nominal} if self.nominal is not None else {}),
            **({"serve_leg": c.serve_leg} if c.serve_leg is not None else {}),
            **({"subject_model": self.subject_model.key} if self.subject_model is not None else {}),
            **({"safe_envelope": {"lower": self.envelope[0], "upper": self.envelope[1]}}
               if self.envelope is not None else {}),
        })


def plain_rows(a: np.ndarray) -> tuple:
    """An array (a table, a policy's gains) as nested tuples of Python floats: the plain, picklable values a
    :class:`~kneecosim.batch_config.TrialSpec` carries to its worker."""
    a = np.asarray(a, dtype=float)
    return tuple(plain_rows(x) for x in a) if a.ndim > 1 else tuple(float(x) for x in a)


def resolve(config: BatchConfig, workers: int | None = None) -> ResolvedBatch:
    """Read the policy file and the FMUs named by ``config`` (clear errors when one is missing); with
    ``subject_model``, the subject's own model from its cache, else measured now on ``workers`` local processes
    (default: one per core)."""
    policy = Policy.load(config.policy) if config.policy is not None else Policy(np.zeros((4, 3, 2)))
    gains = plain_rows(policy.gains)
    # only a tuner that starts from it reads the prior: the other tuners' trials (and their records) stay as they
    # were before the training session wrote one
    joint_prior = (joint_prior_from_extras(Policy.extras(config.policy), f"policy file {config.policy}")
                   if config.policy is not None and uses_joint_prior(config.tuner) else None)
    walker_fmu = walker_model(config.walker_name()).fmu
    paths = {walker_fmu: config.fmu_dir / walker_fmu}  # the workers find it under its own name
    actuator = config.actuator
    if not is_hardware(actuator):
        p = Path(actuator)
        # in the bundle, files are by name: an actuator named like a walker FMU would take a walker's place
        walker_files = sorted(f"{w}.fmu" for w in walkers())
        if p.name in walker_files:
            raise ValueError(f"batch config actuator = {actuator!r} must not be named like a walker FMU "
                             f"({', '.join(walker_files)})")
        paths[p.name] = p if p.is_absolute() else config.fmu_dir / p
        actuator = p.name
    if paths[walker_fmu].is_file():
        check_parameters("walker_parameters", config.walker_values(), paths[walker_fmu])
    if not is_hardware(config.actuator) and paths[actuator].is_file():
        check_parameters("actuator_parameters", config.actuator_parameters, paths[actuator])
    envelope, bounds = None, DEFAULT_BOUNDS
    if config.safe_envelope is not None:
        bounds = ImpedanceBounds.load(config.safe_envelope)
        envelope = (plain_rows(bounds.lower), plain_rows(bounds.upper))
    initial = None
    if config.initial_impedance is not None:
        table = ImpedanceTable.load(config.initial_impedance)
        bad = table.violations(bounds)
        if bad:  # the tuner starts from the table clipped to the safe bounds: say so
            log.warning("initial impedance file %s: clipped to the safe bounds: %s", config.initial_impedance,
                        "; ".join(bad))
        initial = plain_rows(table.values)
    nominal = None
    if config.nominal_impedance is not None:
        table = ImpedanceTable.load(config.nominal_impedance).checked_inside(
            f"batch config nominal_impedance {config.nominal_impedance}", bounds)
        nominal = plain_rows(table.values)
    bundle = FmuBundle.from_paths(paths)
    model = None
    if config.subject_model:
        model = _subject_model(config, nominal, workers)
    return ResolvedBatch(config, gains, bundle, actuator, initial, joint_prior, nominal, model, envelope)


def _subject_model(config: BatchConfig, nominal: tuple | None, workers: int | None) -> SubjectModel:
    """The batch subject's own model about its trials' nominal table (cached, :mod:`kneecosim.subject_model`)."""
    from kneecosim.training import cached_subject_model  # the training session's walks: only when asked for

    walker = config.walker_name()
    table = ImpedanceTable(np.array(nominal, dtype=float)) if nominal is not None else walker_model(walker).nominal
    model, measured = cached_subject_model(config.fmu_dir, walker, dict(config.walker_values()) or None, table,
                                           workers=check_workers(workers if workers is not None
                                                                 else (os.cpu_count() or 1)))
    if measured:
        log.info("measured the subject's own model (24 walks) for the learning trace: cached as %s", model.key[:24])
    return model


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
    # the files it names read before the folder is touched (and the subject's model measured, if asked for)
    resolved = resolve(config, 1 if scheduler is not None else workers)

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


