"""The ``kneecosim`` command line. Each sub-command lives in its own function; heavy imports are lazy
so ``kneecosim --help`` answers at once."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kneecosim import bounds
from kneecosim.batch_names import COMPARE_MODES, CONFIG_KEYS, DEFAULT_TUNER
from kneecosim.checks import check_int, check_number
from kneecosim.files import EXIT_BUSY, FolderBusy
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.stopping import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, sigterm_raises
from kneecosim.tuner.gait_events import DEFAULT_THRESHOLD_N

if TYPE_CHECKING:
    from kneecosim.batch import TrialFn


def _cmd_build(args: argparse.Namespace) -> int:
    from kneecosim.cosim.native_loop import build_native_loop
    from kneecosim.fmu_models import build_fmus

    paths = build_fmus(Path(args.out), args.model or None)
    for name, path in paths.items():
        print(f"{name}: {path}")
    # the master's inner loop in C (cached by a hash of its inputs, like the FMUs)
    print(f"native loop: {build_native_loop()}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from kneecosim.actuator_run import run_actuator_trajectory

    summary = run_actuator_trajectory(
        fmu_dir=Path(args.fmus), out_dir=Path(args.out), cycles=args.cycles, cycle_duration=args.cycle_duration
    )
    print(summary.as_text())
    return 0


def _cmd_walk(args: argparse.Namespace) -> int:
    from kneecosim.tuner.impedance import ImpedanceTable
    from kneecosim.walk import walk, write_walk

    check_number("--grf-threshold", args.grf_threshold, 0.0, what="a finite force", unit="N")
    from kneecosim.cosim.hardware import DeviceUnavailable, link_thresholds
    from kneecosim.files import ensure_folder
    from kneecosim.prosthesis_system import TORQUE_LIMIT, check_fmus, fmu_files, subject_walker_parameters

    thresholds = link_thresholds(args)
    # every input read and checked before the output folder is made
    impedance = ImpedanceTable.load(Path(args.impedance)) if args.impedance else None
    args.walker, walker = subject_walker_parameters(args.subject, args.walker)
    actuator = None if args.actuator == NO_ACTUATOR else args.actuator
    fmus = fmu_files(Path(args.fmus), actuator, args.walker)
    check_fmus(fmus)
    if args.treadmill_speed is not None:
        from kneecosim.human_mode import treadmill_parameters, walker_parameter_names

        walker |= treadmill_parameters(args.treadmill_speed, walker_parameter_names(fmus[f"{args.walker}.fmu"]))
    ensure_folder(Path(args.out))  # before the walk, not after it
    try:
        result = walk(Path(args.fmus), args.cycles, impedance, actuator=actuator,
                      walker_parameters=walker or None, grf_threshold=args.grf_threshold, link_thresholds=thresholds,
                      walker=args.walker, torque_limit=TORQUE_LIMIT if actuator is None else None)
    except DeviceUnavailable as exc:  # no bench: the walk could not be done, exit 1 as when the bench is lost
        print(f"kneecosim walk: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    paths = write_walk(result, Path(args.out))
    if result.interrupted is not None:  # what was walked is on disk: now stop as interrupted
        for name, path in paths.items():
            print(f"{name}: {path} (partial)")
        raise result.interrupted
    gait = result.gait
    if len(gait):
        from kneecosim.tuner.symmetry import SYMMETRY_COLUMNS
        from kneecosim.walk import symmetry_lines

        mean = gait.drop(columns=["cycle", "start_s", *SYMMETRY_COLUMNS]).mean()
        print(f"gait table: {len(gait)} cycles; mean row:")
        for name, value in mean.items():
            print(f"  {name:32s} {value:10.3f}")
        print("\n".join(symmetry_lines(gait)))
    if result.normative is not None:
        from kneecosim.normative import normative_lines

        print("\n".join(normative_lines(result.normative)))
    for name, path in paths.items():
        print(f"{name}: {path}")
    hw = result.hardware
    for warning in (hw or {}).get("degraded", []):
        print(f"kneecosim walk: warning: degraded bench: {warning}", file=sys.stderr)
    if hw is not None and hw.get("faulted"):
        print(f"kneecosim walk: error: the hardware actuator faulted at t = {hw['fault_time']:.3f} s after "
              f"{len(gait)} complete cycles: {hw['fault_reason']}", file=sys.stderr)
        return 1
    if result.fallen_at is not None:
        print(f"the walker fell at t = {result.fallen_at:.3f} s after {len(gait)} complete cycles", file=sys.stderr)
        return 1
    return 0


DEFAULT_POLICY = Path("build/policy.json")
SUBJECT_HELP = "virtual subject: a name of models/subjects or a subject file's path (.toml) (default: %(default)s)"
TUNE_MODES = ("sim", "human")


def _policy_choice(arg: str | None, fmu_dir: Path, config_file: str | None = None) -> Path | None:
    """The initial policy of ``batch``, ``tune`` and ``compare``: ``--policy zero`` is zero gains (None),
    ``--policy FILE`` that file; unset, the configuration file's ``policy`` if it sets one, else the
    training session's (:func:`_default_policy`, trained first if missing)."""
    from kneecosim.batch_config import ZERO_POLICY, load_batch_config, read_config_file

    if arg == ZERO_POLICY:
        return None
    if arg:
        return Path(arg)
    if config_file is not None and "policy" in read_config_file(config_file):
        return load_batch_config(config_file).policy
    return _default_policy(fmu_dir)


def _default_policy(fmu_dir: Path) -> Path:
    """The trained policy at :data:`DEFAULT_POLICY`, made by a training session first if missing: only from the
    default FMU folder, i.e. in the project's folder; elsewhere (``--fmus`` from another folder) a policy trained
    into this folder's ``build/`` would be a stray file, so the user is asked to choose instead."""
    if not DEFAULT_POLICY.is_file():
        if Path(fmu_dir).resolve() != DEFAULT_FMU_DIR.resolve():
            raise ValueError(f"no policy at {DEFAULT_POLICY} (relative to this folder) for the FMUs in {fmu_dir}: "
                             f"pass --policy FILE or --policy zero, or train one with `kneecosim train-policy --fmus "
                             f"{fmu_dir} --out FILE`")
        from kneecosim.models.subjects import TRAINING_SUBJECT, training_subject
        from kneecosim.prosthesis_system import check_fmus, fmu_files
        from kneecosim.training import train_policy

        check_fmus(fmu_files(fmu_dir))  # a broken FMU named now, not after a failed training session

        print(f"no policy at {DEFAULT_POLICY}: running the training session on the training subject first")
        train_policy(fmu_dir, DEFAULT_POLICY, walker_parameters=training_subject(), subject=TRAINING_SUBJECT)
    return DEFAULT_POLICY


DEFAULT_DHDP_NETWORKS = Path("build/dhdp.json")


def _default_dhdp_networks(fmu_dir: Path, policy: Path | None) -> Path:
    """The pretrained dHDP networks at :data:`DEFAULT_DHDP_NETWORKS`, made by their training session on
    the training subject first if missing or cloned from another policy than ``policy``."""
    import numpy as np

    from kneecosim.dhdp_training import networks_match_policy, pretrain_dhdp
    from kneecosim.tuner.tuning import Policy

    transferred = Policy.load(policy) if policy is not None else Policy(np.zeros((4, 3, 2)))
    if not (DEFAULT_DHDP_NETWORKS.is_file() and networks_match_policy(DEFAULT_DHDP_NETWORKS, transferred)):
        print(f"no dHDP networks from {policy} at {DEFAULT_DHDP_NETWORKS}: running their training session on the "
              "training subject first")
        pretrain_dhdp(fmu_dir, DEFAULT_DHDP_NETWORKS, transferred)
    return DEFAULT_DHDP_NETWORKS


def _cmd_tune(args: argparse.Namespace) -> int:
    from kneecosim.batch import check_batch_fmus, run_batch, verbose_tuning_trial
    from kneecosim.batch_config import BatchConfig, load_batch_config
    from kneecosim.prosthesis_system import DEFAULT_WALKER, nominal_subject
    from kneecosim.report import cli_report
    from kneecosim.trial_store import batch_verdict, cause_line

    args.walker = getattr(args, "walker", None)
    if args.subject is None:  # the nominal subject is the 5-segment walker's; the 7-segment one's is its FMU's defaults
        args.subject = nominal_subject(args.walker or DEFAULT_WALKER)
    # an unknown subject, or one of another walker, is an error before any training session
    walker = BatchConfig(subject=args.subject, walker=args.walker).walker_name()
    if args.mode == "human" and walker != "walker":
        raise ValueError(f"--mode human runs on the 5-segment walker (its treadmill and goniometer protocol); the "
                         f"trial asked for is on {walker!r}: use --mode sim")
    if args.mode == "sim" and (args.treadmill_speed is not None or args.max_updates is not None):
        raise ValueError("--treadmill-speed and --max-updates belong to --mode human")
    if args.mode == "human" and args.no_compensation:
        raise ValueError("--no-compensation belongs to --mode sim")
    if args.mode == "human" and args.subject_model:
        raise ValueError("--subject-model belongs to --mode sim (the human mode's trials have no learning trace)")
    if args.mode == "human" and args.serve_leg is not None:
        raise ValueError("--serve-leg belongs to --mode sim (the human mode's intact knee is a goniometer's)")
    if args.mode == "human":
        from kneecosim.tune_human import cli_tune_human

        return cli_tune_human(args, lambda: _policy_choice(args.policy, Path(args.fmus)))
    policy = _policy_choice(args.policy, Path(args.fmus))
    config = load_batch_config(None, trials=1, seed=args.seed, policy=policy, fmu_dir=args.fmus,
                               actuator=args.actuator, initial_impedance=args.initial_impedance,
                               nominal_impedance=args.nominal_impedance, subject=args.subject,
                               compensation=False if args.no_compensation else None, walker=args.walker,
                               tuner=args.tuner, serve_leg=args.serve_leg, subject_model=args.subject_model)
    check_batch_fmus(config)
    from kneecosim.osl_bench import check_compensation

    check_compensation(config.actuator, config.compensation, "kneecosim tune --no-compensation")
    summary = run_batch(Path(args.out), config, workers=1, trial_fn=verbose_tuning_trial, progress=False,
                        wait=args.wait)
    row = summary.iloc[0]
    print(f"trial {int(row['trial'])} (seed {int(row['seed'])}): {row['status']} - {row['reason']}")
    from kneecosim.cosim.hardware import link_thresholds

    cli_report(argparse.Namespace(dir=args.out, link_thresholds=link_thresholds(args)))
    code, why = batch_verdict(summary)
    if code:
        print(f"kneecosim tune: error: trial {row['status']}: {cause_line(row['reason'])}", file=sys.stderr)
    return code


def _cmd_train_policy(args: argparse.Namespace) -> int:
    from kneecosim.files import ensure_folder
    from kneecosim.models.phases import PHASES
    from kneecosim.prosthesis_system import check_fmus, fmu_files
    from kneecosim.training import train_policy
    from kneecosim.tuner.impedance import ImpedanceTable

    subject, args.walker, walker_parameters = training_session_subject(getattr(args, "subject", None),
                                                                       getattr(args, "walker", None))
    check_fmus(fmu_files(Path(args.fmus), walker=args.walker))
    nominal = ImpedanceTable.load(Path(args.nominal)) if getattr(args, "nominal", None) else None
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"policy file {out} is a folder (--out names the policy file to write)")
    ensure_folder(out.parent, "folder of the policy file")  # a read-only target refused before the training
    policy = train_policy(Path(args.fmus), out, walker_parameters=walker_parameters, cycles=args.cycles,
                          rounds=args.rounds, trials=args.trials, workers=args.workers, walker=args.walker,
                          subject=subject, nominal=nominal)
    for i, ph in enumerate(PHASES):
        print(f"{ph}: gain {policy.gains[i].round(4).tolist()}")
    print(f"policy: {args.out}")
    return 0


def training_session_subject(subject: str | None, walker: str | None) -> tuple[str | None, str, dict[str, float]]:
    """The subject, walker and walker FMU parameters (SI) of ``kneecosim train-policy --subject --walker``: the
    walker is the option, else the subject's declared one, else the default walker; the subject is the option (a
    name of models/subjects or a subject file), else the training subject on the 5-segment walker and the FMU's
    defaults (None) on the 7-segment one, which has no training subject of its own (none of its amputees, TF1 and
    TF2, is its FMU's intact body). An unknown subject, or one of another walker, is a :class:`ValueError` naming it
    and the subjects there are, before any walk."""
    from kneecosim.models.subjects import TRAINING_SUBJECT, load_subject, subject_walker
    from kneecosim.prosthesis_system import DEFAULT_WALKER, check_walker

    if subject is None:
        name = check_walker(walker or DEFAULT_WALKER)
        if name != "walker":
            return None, name, {}
        subject = TRAINING_SUBJECT
    name = check_walker(walker or subject_walker(subject) or DEFAULT_WALKER)
    return subject, name, load_subject(subject, name)


def _cmd_batch(args: argparse.Namespace) -> int:
    from kneecosim.batch_config import load_batch_config

    fmu_dir = Path(args.fmus) if args.fmus else load_batch_config(args.config).fmu_dir
    return cli_batch(args, policy=_policy_choice(args.policy, fmu_dir, args.config))


def _cmd_compare(args: argparse.Namespace) -> int:
    from kneecosim.batch_config import load_batch_config
    from kneecosim.compare import cli_compare

    fmu_dir = Path(args.fmus) if args.fmus else load_batch_config(args.config).fmu_dir
    policy = _policy_choice(args.policy, fmu_dir, args.config)
    return cli_compare(args, policy=policy, dhdp_networks=lambda: _default_dhdp_networks(fmu_dir, policy))


def _cmd_report(args: argparse.Namespace) -> int:
    from kneecosim.report import cli_report

    return cli_report(args)


# ---------------------------------------------------------------------------------------- batch, compare, report

class _Parser(argparse.ArgumentParser):
    """An argument parser some of whose options' help is made only when the help is printed (:func:`_help_later`):
    the help that names the registered tuners needs the tuner registry (:mod:`kneecosim.tuner.tuners`, which imports
    SciPy and Gymnasium), and parsing, or rejecting, the arguments needs none of it. Its sub-commands' parsers are of
    this class too (``add_subparsers`` makes them of the parent's)."""

    def format_help(self) -> str:
        for action in self._actions:
            make = getattr(action, "make_help", None)
            if make is not None:
                action.help = make()
                del action.make_help
        return super().format_help()


def _help_later(action: argparse.Action, make: Callable[[], str]) -> None:
    """``action``'s help is ``make()``, called when the help is printed by a :class:`_Parser` (another parser prints
    the help given when the option was added)."""
    action.make_help = make  # type: ignore[attr-defined]  # read by _Parser.format_help


def _add_tuner_argument(parser: argparse.ArgumentParser, default_from: str) -> None:
    """``--tuner NAME``: the tuner of every trial (``kneecosim batch`` and ``tune``)."""

    def tuner_help() -> str:
        from kneecosim.tuner.tuners import needs_networks, tuners

        names = [n for n in tuners() if not needs_networks(n)]
        return (f"the tuner of the trials: {', '.join(names)}, or agent:MODULE:ATTR (default: {default_from}"
                f"{DEFAULT_TUNER}, the paper's)")

    action = parser.add_argument("--tuner", help=f"the tuner of the trials: a registered tuner's name "
                                                 f"(kneecosim.tuner.tuners), or agent:MODULE:ATTR (default: "
                                                 f"{default_from}{DEFAULT_TUNER}, the paper's)")
    _help_later(action, tuner_help)


SUBJECT_MODEL_HELP = ("also record, at every update, the learning against the subject's own local model (its J, "
                      "measured once by the training session's 24 walks and cached beside the FMUs): the model's and "
                      "the gain's distances, the exploration's share of the errors; report.md draws them "
                      "(docs/learning.md §9)")


def add_batch_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``kneecosim batch`` (see :func:`cli_batch`)."""
    from kneecosim.cosim.hardware import add_link_arguments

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
    _add_tuner_argument(parser, "the config file's, else ")
    parser.add_argument("--subject-model", action="store_const", const=True, help=SUBJECT_MODEL_HELP)
    add_walker_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_wait_argument(parser)
    add_link_arguments(parser)
    return parser


def add_compare_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``kneecosim compare`` (see :func:`kneecosim.compare.cli_compare`)."""
    from kneecosim.models.subjects import TRAINING_SUBJECT

    def tuners_choice_help() -> str:
        from kneecosim.tuner.tuners import BUILT_IN, tuners_help

        return (f"comma-separated tuners, of those registered (kneecosim.tuner.tuners.register_tuner): "
                f"{tuners_help()} (default: {','.join(BUILT_IN)})")

    parser.add_argument("--out", required=True, help="output folder (created; an unfinished comparison there resumes)")
    tuners_action = parser.add_argument("--tuners", help="comma-separated tuners, of those registered "
                                                         "(kneecosim.tuner.tuners.register_tuner) (default: the "
                                                         "built-in ones)")
    _help_later(tuners_action, tuners_choice_help)
    parser.add_argument("--agent", action="append", default=[], metavar="MODULE:ATTR",
                        help="also compare this Gymnasium agent (predict(obs) or callable; repeatable)")
    parser.add_argument("--subjects", help="comma-separated virtual subjects (default: all but the training "
                                           f"subject {TRAINING_SUBJECT!r})")
    parser.add_argument("--config", help="batch configuration file (.toml or .json, as `kneecosim batch --config`): "
                                         "spread, subject, walker and actuator parameters, compensation, tuning, "
                                         "initial impedance, policy; the options here override it")
    parser.add_argument("--seeds", type=int, help="trials per subject and tuner (default: the config file's trials, "
                                                  "else 10)")
    parser.add_argument("--seed", type=int, help="seed of trial 0; trial i uses seed + i (default: the config "
                                                 "file's, else 0)")
    parser.add_argument("--spread", type=float,
                        help="initial impedances uniform within ± this fraction of nominal (default: the config "
                             "file's, else 0.2)")
    parser.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", help="Dask scheduler address tcp://host:port (instead of local workers)")
    parser.add_argument("--policy", help="transferred initial policy (JSON), or 'zero' (a reserved word: zero "
                                         "gains, no transfer) (default: the config file's, else build/policy.json, "
                                         "trained first if missing)")
    parser.add_argument("--dhdp-networks", help="pretrained dHDP networks (JSON) of the tuner dhdp (default: "
                                                "build/dhdp.json, trained first on the training subject if "
                                                "missing or made from another policy)")
    parser.add_argument("--fmus", help=f"folder holding the FMUs (default: the config file's, else {DEFAULT_FMU_DIR})")
    parser.add_argument("--mode", choices=COMPARE_MODES, default="sim",
                        help="sim: the paper's simulation protocol; human: its human-experiment protocol (4 cycles "
                             "per update, 2° and 3 %%, goniometer, treadmill) (default: %(default)s)")
    parser.add_argument("--subject-model", action="store_const", const=True, help=SUBJECT_MODEL_HELP + " (--mode sim)")
    add_walker_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress")
    add_wait_argument(parser)
    return parser


def add_report_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``kneecosim report`` (see :func:`kneecosim.report.cli_report`)."""
    parser.add_argument("dir", help="batch folder (written by `kneecosim batch`)")
    return parser


def add_walker_argument(parser: argparse.ArgumentParser) -> None:
    """``--walker``, of the commands that run trials (batch, tune, compare, train-policy): unset, the config
    file's, else the subject's, else the default walker (:meth:`kneecosim.batch_config.BatchConfig.walker_name`)."""
    from kneecosim.prosthesis_system import DEFAULT_WALKER, walkers

    parser.add_argument("--walker", choices=walkers(),
                        help="the walker FMU the prosthesis is put on; walker_feet: the 7-segment walker with feet "
                             f"(default: the config file's, else the subject's, else {DEFAULT_WALKER})")


def add_wait_argument(parser: argparse.ArgumentParser) -> None:
    """``--wait``, of the commands that write a batch folder (batch, tune, compare)."""
    parser.add_argument("--wait", action="store_true",
                        help="if another process is writing the folder, wait for it to end (default: refuse, exit "
                             f"{EXIT_BUSY})")


_FROM_ARGS = object()


def cli_batch(args: argparse.Namespace, *, trial_fn: TrialFn | None = None, policy: Any = _FROM_ARGS) -> int:
    """``kneecosim batch``: run the batch, print one line of counts; the exit code of
    :func:`batch_verdict` (0 when the batch completed, 1 when a trial faulted or every trial errored,
    with one line on stderr naming the cause). Errors raise ``ValueError``/``FileNotFoundError``/``RuntimeError``.

    ``policy``: the initial policy file, None for zero gains (the command line resolves ``--policy`` and
    its default); left out, ``args.policy`` (``zero`` or a file) or else the config file's is used."""
    import dataclasses

    from kneecosim.batch import check_batch_fmus, run_batch
    from kneecosim.batch_config import ZERO_POLICY, load_batch_config
    from kneecosim.cosim.hardware import link_thresholds
    from kneecosim.trial_store import STATUSES, SUMMARY_FILE, batch_verdict, degraded_note

    arg_policy = getattr(args, "policy", None)
    config = load_batch_config(getattr(args, "config", None), trials=getattr(args, "trials", None),
                               seed=getattr(args, "seed", None),
                               policy=None if arg_policy == ZERO_POLICY else arg_policy,
                               fmu_dir=getattr(args, "fmus", None), subject=getattr(args, "subject", None),
                               walker=getattr(args, "walker", None), tuner=getattr(args, "tuner", None),
                               subject_model=getattr(args, "subject_model", None))
    if policy is not _FROM_ARGS:
        config = dataclasses.replace(config, policy=policy)
    elif arg_policy == ZERO_POLICY:
        config = dataclasses.replace(config, policy=None)
    if trial_fn is None:  # the real trials load the FMUs: a broken one is found now, by its name, not in each trial
        check_batch_fmus(config)
        from kneecosim.osl_bench import check_compensation

        check_compensation(config.actuator, config.compensation, "compensation = false in the batch configuration")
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

# Sub-commands whose options need their (heavy) implementation's names: added only when chosen.
_LAZY_ARGUMENTS = {"batch": add_batch_arguments, "report": add_report_arguments, "compare": add_compare_arguments}


NO_ACTUATOR = "none"
"""``walk --actuator none`` (a reserved word): no actuator, the controller's command on the knee."""


def _add_actuator_arguments(p: argparse.ArgumentParser, none: bool = False) -> None:
    """``--actuator`` and ``--fmus``, shared by the commands that run the full co-simulation; ``none``: the
    command also takes ``--actuator none``."""
    also = (f", or '{NO_ACTUATOR}' (a reserved word: the controller's command straight on the knee, clipped to "
            "the walker's ±500 N·m, its feed-forward of the actuator kept: the gait search's walk)") if none else ""
    from kneecosim.fmu_models import actuators

    built = ", ".join(f"{name}.fmu" for name in actuators())
    p.add_argument("--actuator", default="actuator.fmu",
                   help=f"actuator: an FMU (relative to --fmus; those `kneecosim build` makes: {built}) or "
                        f"hardware: udp://host:port (or a scheme registered with kneecosim.cosim.hardware."
                        f"register_hardware){also} (default: %(default)s)")
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="folder holding the FMUs (default: %(default)s)")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of every sub-command (exposed for tests and documentation).

    The options of ``batch``, ``report`` and ``compare`` are added only when ``argv`` names that command, so that
    the other commands (and ``--help``) start without importing the whole simulation stack."""
    from kneecosim.cosim.hardware import add_link_arguments
    from kneecosim.fmu_models import models, models_help
    from kneecosim.prosthesis_system import DEFAULT_WALKER, walkers

    parser = _Parser(
        prog="kneecosim",
        description="Co-simulation and RL tuning of a powered knee prosthesis that mirrors the intact knee.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build", help="build the FMUs and the master's native loop (cached by a hash of their "
                                     "inputs) and print their paths")
    p.add_argument("--out", default=str(DEFAULT_FMU_DIR), help="folder for the FMUs (default: %(default)s)")
    p.add_argument("--model", action="append", choices=list(models()), metavar="MODEL",
                   help=f"build only this model (repeatable; default: all); the registered models "
                        f"(kneecosim.fmu_models.register_model, register_actuator): {models_help()}")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser(
        "run",
        help="the actuator FMU alone, driven over a normative knee trajectory (make actuator); prints a summary",
    )
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="folder holding the FMUs (default: %(default)s)")
    p.add_argument("--out", default="results/main", help="output folder (default: %(default)s)")
    p.add_argument("--cycles", type=int, default=10, help="gait cycles to run (default: %(default)s)")
    p.add_argument(
        "--cycle-duration", type=float, default=1.1, help="gait cycle duration in s (default: %(default)s)"
    )
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("walk", help="walk N gait cycles at a fixed prosthesis impedance; prints the gait table")
    p.add_argument("--cycles", type=int, default=20, help="prosthesis gait cycles (default: %(default)s)")
    p.add_argument("--impedance", help="impedance table JSON (phases STF..SWE with K, B, theta_e_deg)")
    p.add_argument("--subject", help="virtual subject: a name of models/subjects or a subject file's path (.toml) "
                                     "(default: nominal on walker, the FMU's defaults on walker_feet)")
    p.add_argument("--walker", choices=walkers(),
                   help="the walker FMU the prosthesis is put on; walker_feet: the 7-segment walker with feet "
                        f"(default: the subject's, else {DEFAULT_WALKER})")
    p.add_argument("--treadmill-speed", type=float, help="walk on a treadmill belt at this speed [m/s] (default: "
                                                          "overground)")
    p.add_argument("--grf-threshold", type=float, default=DEFAULT_THRESHOLD_N,
                   help="vertical foot force [N] above which a foot is on the ground, for the gait events of the "
                        "symmetry columns (default: %(default)s)")
    _add_actuator_arguments(p, none=True)
    add_link_arguments(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_walk)

    p = sub.add_parser("tune", help="one tuning trial from impedances drawn within ±20 %% of nominal")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial impedance draw (default: %(default)s)")
    p.add_argument("--initial-impedance", help="start from this impedance table (JSON) instead of a draw")
    p.add_argument("--nominal-impedance", help="impedance table (JSON) the draw, the exploration and the trust region "
                   "are about, instead of the walker's nominal")
    p.add_argument("--policy", help=f"initial policy file, or 'zero' (a reserved word: zero gains, no transfer) "
                                    f"(default: {DEFAULT_POLICY}, trained first if missing)")
    _add_tuner_argument(p, "")
    p.add_argument("--subject-model", action="store_const", const=True, help=SUBJECT_MODEL_HELP)
    p.add_argument("--mode", choices=TUNE_MODES, default="sim",
                   help="sim: the paper's simulation protocol; human: its human-experiment protocol (update every 4 "
                        "cycles, 2° and 3 %%, goniometer on the intact knee, treadmill) (default: %(default)s)")
    p.add_argument("--subject", help="virtual subject: a name of models/subjects or a subject file's path (.toml) "
                                     "(default: nominal on walker, the FMU's defaults on walker_feet)")
    p.add_argument("--walker", choices=walkers(),
                   help="the walker FMU the prosthesis is put on; walker_feet: the 7-segment walker with feet "
                        f"(default: the subject's, else {DEFAULT_WALKER})")
    p.add_argument("--treadmill-speed", type=float,
                   help="human mode: belt speed in m/s, 0 = overground (default: the subject's speed)")
    p.add_argument("--max-updates", type=int, help="human mode: end the trial after this many updates (default: 80)")
    p.add_argument("--no-compensation", action="store_true",
                   help="the controller's plain impedance law, without feed-forward of the actuator FMU's inertia and "
                        "friction (e.g. on an Open Source Leg, whose actuator is another; docs/osl.md)")
    p.add_argument("--serve-leg", metavar="udp://HOST:PORT",
                   help="serve the trial's co-simulation there to an Open Source Leg controller (PORT 0: any free "
                        "port; examples/osl_knee_fsm.py --leg ADDRESS): its torque drives the knee and the tuner "
                        "tunes its table (docs/osl.md)")
    _add_actuator_arguments(p)
    p.add_argument("--out", required=True, help="output folder (a one-trial batch folder)")
    p.add_argument("--wait", action="store_true", help="if another process is writing the folder, wait for it to "
                                                        f"end (default: refuse, exit {EXIT_BUSY})")
    add_link_arguments(p)
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("train-policy", help="the training session (default: on the training subject): the initial "
                       "policy")
    p.add_argument("--out", required=True, help="policy file to write (JSON)")
    p.add_argument("--cycles", type=int, default=6, help="gait cycles per sensitivity walk (default: %(default)s)")
    p.add_argument("--rounds", type=int, default=4, help="policy-iteration rounds (default: %(default)s)")
    p.add_argument("--trials", type=int, default=4, help="tuning trials per round (default: %(default)s)")
    p.add_argument("--workers", type=int, help="local worker processes for the walks and trials (default: one "
                   "per core; the policy is the same for any number)")
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="folder holding the FMUs (default: %(default)s)")
    p.add_argument("--subject", help="virtual subject of the session: a name of models/subjects or a subject "
                   "file's path (.toml) (default: the training subject transfer on walker; walker_feet's FMU "
                   "defaults on walker_feet)")
    p.add_argument("--walker", choices=walkers(),
                   help=f"the walker FMU of the session (default: the subject's, else {DEFAULT_WALKER})")
    p.add_argument("--nominal", help="impedance table file (JSON, as --impedance) the sensitivities are taken and "
                   "the trials drawn about (default: the walker's nominal table)")
    p.set_defaults(func=_cmd_train_policy)

    from kneecosim import hil_emulator

    p = sub.add_parser("hil-emulator", help="serve the actuator FMU behind the hardware-in-the-loop UDP protocol")
    hil_emulator.add_arguments(p)
    p.set_defaults(func=hil_emulator.run)

    from kneecosim import virtual_leg

    p = sub.add_parser("virtual-leg", help="serve the walker co-simulation as an Open Source Leg knee (docs/osl.md)")
    virtual_leg.add_arguments(p)
    p.set_defaults(func=virtual_leg.run)

    from kneecosim import osl_bench

    p = sub.add_parser("osl-bench", help="an Open Source Leg actuator behind the hardware-in-the-loop protocol, run "
                                         "in .venv-osl (docs/osl.md)")
    osl_bench.add_arguments(p)
    p.set_defaults(func=osl_bench.run)

    chosen = next((a for a in (argv if argv is not None else sys.argv[1:]) if not a.startswith("-")), None)
    for name, helptext, func in (
        ("batch", "N tuning trials (the paper's simulation study) into a batch folder; resumes", _cmd_batch),
        ("report", "the paper's Section IV-A table and figures from a batch folder", _cmd_report),
        ("compare", "a benchmark of tuners on the same trials: table and plot into a folder; resumes", _cmd_compare),
    ):
        p = sub.add_parser(name, help=helptext)
        if chosen == name:
            _LAZY_ARGUMENTS[name](p)
        p.set_defaults(func=func)
    return parser


# The bounds of the counts and seeds of every command, by option (kneecosim.bounds): checked before any work.
OPTION_BOUNDS = {"trials": (1, bounds.MAX_TRIALS), "seeds": (1, bounds.MAX_TRIALS), "workers": (1, bounds.MAX_WORKERS),
                 "cycles": (1, bounds.MAX_CYCLES), "rounds": (1, bounds.MAX_ROUNDS),
                 "max_updates": (1, bounds.MAX_UPDATES), "port": (0, 65535)}


def check_options(args: argparse.Namespace) -> None:
    """Each count and seed given on the command line within its range (:data:`OPTION_BOUNDS`; a seed and the
    seeds of the trials after it within numpy's): a :class:`ValueError` naming the option, its value and the
    range. Unset options (None) are the defaults', which are in range."""
    values = vars(args)
    for dest, (low, high) in OPTION_BOUNDS.items():
        if values.get(dest) is not None:
            check_int(_option(dest), values[dest], low, high)
    if "max_held_fraction" in values:  # the degraded-bench thresholds of the commands that take them
        from kneecosim.cosim.hardware import link_thresholds

        link_thresholds(args)
    for dest in ("subject", "subjects"):  # a folder is neither a subject's name nor its file
        for name in str(values.get(dest) or "").split(","):
            if name and Path(name).expanduser().is_dir():
                raise ValueError(f"{_option(dest)} {name} is a folder; a subject is a name of models/subjects or a "
                                 "subject file (.toml)")
    if values.get("seed") is not None:
        count = next(((values[d], d) for d in ("trials", "seeds") if values.get(d) is not None), (1, "trials"))
        if args.command == "hil-emulator":  # the seed of the injected faults, one stream
            count = (1, "trials")
        bounds.check_seed("--seed", values["seed"], count[0], _option(count[1]))


def _option(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``kneecosim`` console script; returns the exit code."""
    with sigterm_raises():  # a scheduler's SIGTERM stops a command as Ctrl-C does (kneecosim.stopping)
        return _run(build_parser(argv), argv)


def _run(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run its command; every expected ending is one line and an exit code."""
    args = parser.parse_args(argv)
    try:
        check_options(args)
        return int(args.func(args))
    except Terminated:
        # as for Ctrl-C below: the workers are stopped, what finished is on disk
        print(f"kneecosim {args.command}: terminated (SIGTERM); finished work is kept", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        # what finished is on disk (every file is written atomically); a batch resumes from it
        print(f"kneecosim {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except FolderBusy as exc:  # another process writes the folder: a temporary condition, its own exit code
        print(f"kneecosim {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BUSY
    except (ValueError, OSError, RuntimeError) as exc:  # RuntimeError: ComponentError too
        # the expected failures (bad settings and files, the file system, ports, lost devices): one line
        print(f"kneecosim {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    """An expected error as one line: its message (an OSError's with its file), lines joined."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        text = f"{exc.strerror}: {exc.filename}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


if __name__ == "__main__":
    sys.exit(main())
