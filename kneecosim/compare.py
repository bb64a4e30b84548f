"""``kneecosim compare``: the same trials (subjects × seeds × initial impedances) run by several tuners, each
(tuner, subject) a resumable batch folder, in the simulation or the human protocol; writes
``comparison.parquet``, ``comparison.md`` and ``comparison.png``.

The protocols, the outputs and the excursion measure: ``docs/tuners.md``, "The comparison".
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from kneecosim.batch import check_batch_fmus, run_batch, tuning_trial
from kneecosim.batch_config import BatchConfig, TrialSpec
from kneecosim.batch_names import COMPARE_MODES
from kneecosim.bounds import MAX_TRIALS, check_seed
from kneecosim.checks import check_choice, check_int
from kneecosim.files import locked_folder, save_figure, write_parquet_atomic, write_text_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import (
    TRAINING_SUBJECT,
    is_subject_file,
    read_subject,
    subject_names,
    tuning_subjects,
)
from kneecosim.symmetry_report import MEASURE_LABELS
from kneecosim.trial import TrialResult
from kneecosim.trial_store import read_trial, trial_path
from kneecosim.tuner.dhdp import DHDPNetworks
from kneecosim.tuner.gait_events import MEASURES
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, nominal_impedance
from kneecosim.tuner.symmetry import INDEX_COLUMNS, INDEX_LABELS, INDICES, index_column
from kneecosim.tuner.tuners import (
    AGENT_PREFIX,
    BUILT_IN,
    check_tuner_name,
    needs_networks,
    rule_factory,
    uses_joint_prior,
)
from kneecosim.tuner.tuning import Policy, TuningConfig

RESULT_FILE, TABLE_FILE, PLOT_FILE = "comparison.parquet", "comparison.md", "comparison.png"
NETWORKS_FILE = "dhdp_networks.json"
"""In a tuner's folder (``trials/dhdp/``): the networks its trials started from (a resume must use the same)."""
ROW_COLUMNS = ("tuner", "subject", "seed", "status", "reason", "updates_to_converge", "gait_cycles") + tuple(
    f"final_rmse_{what}_{ph}" for what in ("peak_deg", "duration_pct") for ph in PHASES) + (
    "worst_excursion_pct", "worst_excursion_parameter") + tuple(f"final_{c}" for c in INDEX_COLUMNS)
"""A ``comparison.parquet`` row; ``final_sym_*``: each symmetry index's mean over the trial's last 10 updates."""


MODES = COMPARE_MODES  # defined where the command line's parser reads it without this module's imports


def default_subjects() -> tuple[str, ...]:
    """Every virtual subject except the training subject."""
    return tuning_subjects()


@dataclass(frozen=True)
class ComparisonConfig:
    """What a comparison runs: ``tuners`` (names of :mod:`kneecosim.tuner.tuners`) × ``subjects`` (names of
    :mod:`kneecosim.models.subjects`; default all but the training subject) × ``seeds`` trials (seeds ``seed`` to
    ``seed + seeds − 1``), initial impedances within ±``spread`` of nominal, the transferred ``policy``
    file (policy iteration starts from it; the linear agent is it), the tuning settings, and the
    pretrained dHDP networks file (needed by ``dhdp``; trained on a subject not compared). ``policy``
    None starts from zero gains (no transfer). ``base``: a batch configuration whose other settings
    (the walker, walker and actuator parameters, the actuator, compensation, initial impedance) every (tuner,
    subject) batch takes (``kneecosim compare --config FILE``); its ``walker`` unset, each subject's batch runs
    on that subject's walker (:meth:`kneecosim.batch_config.BatchConfig.walker_name`)."""

    policy: Path | None
    tuners: tuple[str, ...] = BUILT_IN
    subjects: tuple[str, ...] = field(default_factory=default_subjects)
    seeds: int = 10
    seed: int = 0
    spread: float = 0.2
    tuning: TuningConfig = field(default_factory=TuningConfig)
    fmu_dir: Path = DEFAULT_FMU_DIR
    dhdp_networks: Path | None = None
    mode: str = "sim"
    """``sim`` or ``human`` (module docstring); ``human`` replaces the default ``tuning`` by the human
    protocol's."""
    base: BatchConfig = field(default_factory=BatchConfig)

    def __post_init__(self) -> None:
        check_choice("comparison mode", self.mode, MODES)
        if self.mode == "human" and self.tuning == TuningConfig():
            from kneecosim.human_mode import HUMAN_TUNING

            object.__setattr__(self, "tuning", HUMAN_TUNING)
        if not self.tuners:
            raise ValueError("comparison tuners = () must name at least one tuner")
        for t in self.tuners:
            check_tuner_name(t)
        if len(set(self.tuners)) != len(self.tuners):
            raise ValueError(f"comparison tuners = {list(self.tuners)} must not repeat a tuner")
        if not self.subjects:
            raise ValueError(f"comparison subjects = () must name at least one subject; subjects are "
                             f"{list(subject_names())}")
        if not isinstance(self.base, BatchConfig):
            raise ValueError(f"comparison base = {self.base!r} must be a BatchConfig")
        for s in self.subjects:
            # a clear error naming the subjects there are, or the subject's walker when it is not the base's
            dataclasses.replace(self.base, subject=s)
        check_int("comparison seeds (trials per subject)", self.seeds, 1, MAX_TRIALS)
        check_seed("comparison seed", self.seed, self.seeds, "seeds")
        if self.policy is not None and not Path(self.policy).is_file():
            raise FileNotFoundError(f"policy file {self.policy} does not exist (make it: `kneecosim train-policy`)")
        self.batch(self.subjects[0])  # the batch settings' own checks (spread, tuning)
        needs = [t for t in self.tuners if needs_networks(t)]
        if needs and self.dhdp_networks is None:
            raise ValueError(f"comparison tuners {needs} start from pretrained dHDP networks: dhdp_networks "
                             "must name their file (kneecosim compare --dhdp-networks FILE)")
        if needs:
            networks = self.networks()
            if networks.trained_on in self.subjects:
                raise ValueError(f"dHDP networks {self.dhdp_networks} were trained on subject "
                                 f"{networks.trained_on!r}, which is compared; train them on the training "
                                 f"subject {TRAINING_SUBJECT!r}")
            networks.check_trust_region(self.tuning)

    def networks(self) -> DHDPNetworks | None:
        """The pretrained dHDP networks (None without a file)."""
        return DHDPNetworks.load(self.dhdp_networks) if self.dhdp_networks is not None else None

    def batch(self, subject: str) -> BatchConfig:
        """The batch of one subject (the same for every tuner); in the human protocol on a treadmill at
        the subject's speed."""
        belt = {"treadmill_speed": self._speed(subject)} if self.mode == "human" else {}
        return dataclasses.replace(
            self.base, trials=self.seeds, seed=self.seed, spread=self.spread, tuning=self.tuning,
            policy=Path(self.policy) if self.policy is not None else None, subject=subject,
            walker_parameters=dict(self.base.walker_parameters) | belt, fmu_dir=self.fmu_dir)

    def protocol(self, subject: str):
        """The human protocol of ``subject`` (:class:`kneecosim.human_mode.HumanProtocol`; None in ``sim``)."""
        if self.mode != "human":
            return None
        from kneecosim.human_mode import HumanProtocol

        return HumanProtocol(tuning=self.tuning, treadmill_speed=self._speed(subject), spread=self.spread)

    def _speed(self, subject: str) -> float:
        """The self-selected walking speed of ``subject`` on its batch's walker [m/s]."""
        walker = dataclasses.replace(self.base, subject=subject).walker_name()
        return read_subject(subject, walker=walker).speed


def comparison_trial(tuner: str, fmu_dir: Path, spec: TrialSpec, dhdp_networks: DHDPNetworks | None = None,
                     protocol=None) -> TrialResult:
    """The batch trial ``spec`` run by ``tuner`` (a module-level function: workers import it; the
    networks and the human protocol, if any, travel with it as data)."""
    rule = rule_factory(tuner, spec.policy, dhdp_networks, spec.joint_prior)
    if protocol is None:
        return tuning_trial(fmu_dir, spec, rule=rule)
    from kneecosim.human_mode import human_trial

    return human_trial(fmu_dir, spec, protocol=protocol, rule=rule)


def _same_networks(a: DHDPNetworks, b: DHDPNetworks) -> bool:
    return all(np.array_equal(x[k], y[k]) for xs, ys in ((a.actors, b.actors), (a.critics, b.critics))
               for x, y in zip(xs, ys, strict=True) for k in x) and a.config == b.config


def record_networks(folder: Path, networks: DHDPNetworks) -> None:
    """Keep ``networks`` in a tuner's folder; a :class:`ValueError` if the folder's trials started from others."""
    path = Path(folder) / NETWORKS_FILE
    if path.is_file():
        if not _same_networks(DHDPNetworks.load(path), networks):
            raise ValueError(f"{path}: the trials in {folder} started from other dHDP networks; use another "
                             "output folder (or the networks they started from)")
        return
    networks.save(path)


def tuner_folder(out_dir: Path, tuner: str, subject: str) -> Path:
    """The batch folder of one tuner and subject (``agent:m:a`` → ``agent_m_a``; a subject file by its stem)."""
    label = Path(subject).stem if is_subject_file(subject) else subject
    return Path(out_dir) / "trials" / tuner.replace(":", "_").replace(os.sep, "_") / label


def worst_excursion(updates: pd.DataFrame) -> tuple[float, str]:
    """The worst excursion of a trial's applied impedances (module docstring) [% of the safe range] and
    the parameter where it happened (``"SWF K"``); ``(nan, "")`` without updates."""
    if not len(updates):
        return math.nan, ""
    nominal = nominal_impedance().values
    span = DEFAULT_BOUNDS.upper - DEFAULT_BOUNDS.lower
    worst, where = -1.0, ""
    for i, ph in enumerate(PHASES):
        d = updates[updates["phase"] == ph]
        applied = np.column_stack([d["K"] + d["dK"], d["B"] + d["dB"], np.radians(d["theta_e"] + d["dtheta_e"])])
        rel = np.abs(applied - nominal[i]) / span[i] * 100.0
        j = int(np.argmax(rel.max(axis=0)))
        if rel[:, j].max() > worst:
            worst, where = float(rel[:, j].max()), f"{ph} {('K', 'B', 'theta_e')[j]}"
    return worst, where


def trial_row(tuner: str, subject: str, result: TrialResult) -> dict:
    """One ``comparison.parquet`` row from a trial."""
    s = result.summary
    excursion, where = worst_excursion(result.updates)
    converged = s["status"] == "converged"
    row = {"tuner": tuner, "subject": subject, "seed": int(s["seed"]), "status": s["status"], "reason": s["reason"],
           "updates_to_converge": s["updates_to_converge"] if converged else None,
           "gait_cycles": int(s["gait_cycles"]) if converged else None}
    for what, key in (("peak_deg", "peak"), ("duration_pct", "duration")):
        for ph in PHASES:
            row[f"final_rmse_{what}_{ph}"] = float(s[f"rmse_{key}_final_{ph}"])
    row.update(worst_excursion_pct=excursion, worst_excursion_parameter=where)
    row.update({f"final_{c}": float(s[f"{c}_final"]) for c in INDEX_COLUMNS})
    return row


def censored_updates(d: pd.DataFrame, max_updates: int) -> pd.Series:
    """Updates to converge with a trial that did not converge counted as ``max_updates``: the tuner's
    cost of the whole set (the mean over converged trials alone favours a tuner that converges only
    on the easy trials)."""
    return d["updates_to_converge"].astype("Float64").fillna(float(max_updates)).astype(float)


def comparison_frame(rows: list[dict]) -> pd.DataFrame:
    df = pd.DataFrame(rows, columns=list(ROW_COLUMNS))
    for c in ("updates_to_converge", "gait_cycles"):
        df[c] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v) for v in df[c]],
                         dtype="Int64")
    return df


def run_comparison(out_dir: Path | str, config: ComparisonConfig, *, workers: int | None = None,
                   scheduler: str | None = None, progress: bool = True, wait: bool = False) -> pd.DataFrame:
    """Run (or resume) the comparison into ``out_dir``; writes the three outputs and returns the rows. One process
    writes a comparison folder at a time (:func:`kneecosim.files.locked_folder`; ``wait``: wait for the other)."""
    out_dir = Path(out_dir)
    with locked_folder(out_dir, "comparison folder", wait=wait):
        return _run_comparison_locked(out_dir, config, workers, scheduler, progress, wait)


def _run_comparison_locked(out_dir: Path, config: ComparisonConfig, workers: int | None, scheduler: str | None,
                           progress: bool, wait: bool) -> pd.DataFrame:
    """:func:`run_comparison` once it holds the folder's lock."""
    rows = []
    networks = config.networks() if any(needs_networks(t) for t in config.tuners) else None
    for tuner in config.tuners:
        tuner_networks = networks if needs_networks(tuner) else None
        if tuner_networks is not None:
            record_networks(tuner_folder(out_dir, tuner, config.subjects[0]).parent, tuner_networks)
        for subject in config.subjects:
            folder = tuner_folder(out_dir, tuner, subject)
            if progress:
                print(f"{tuner} on {subject}: {config.seeds} trials -> {folder}", flush=True)
            batch = config.batch(subject)
            if uses_joint_prior(tuner):  # its batch reads the policy file's joint prior (kneecosim.batch.resolve)
                batch = dataclasses.replace(batch, tuner=tuner)
            trial_fn = partial(comparison_trial, tuner, dhdp_networks=tuner_networks,
                               protocol=config.protocol(subject))
            run_batch(folder, batch, workers=workers, scheduler=scheduler, trial_fn=trial_fn, progress=progress,
                      wait=wait)
            for i in range(config.seeds):
                rows.append(trial_row(tuner, subject, read_trial(trial_path(folder, i))))
    df = comparison_frame(rows)
    write_parquet_atomic(out_dir / RESULT_FILE, df)
    table = comparison_table(df, config.tuning.max_updates, config)
    write_text_atomic(out_dir / TABLE_FILE, table)
    plot_comparison(df, out_dir / PLOT_FILE)
    return df


# ---------------------------------------------------------------------------------------- table, plot

def _mean_sd(values: pd.Series, digits: int = 1) -> str:
    v = values.dropna().astype(float)
    if not len(v):
        return "–"
    sd = float(v.std(ddof=1)) if len(v) > 1 else 0.0
    return f"{v.mean():.{digits}f} ({sd:.{digits}f})"


def comparison_table(df: pd.DataFrame, max_updates: int = TuningConfig().max_updates,
                     config: ComparisonConfig | None = None) -> str:
    """``comparison.md``: the protocol, the per-tuner table, then success and updates per tuner and subject."""
    head = ("| tuner | success | updates to converge, mean (SD) | updates, not converged = "
            f"{max_updates}, mean (SD) | gait cycles to converge, mean (SD) | "
            + " | ".join(f"final \\|ΔP\\| {ph} [°]" for ph in PHASES) + " | "
            + " | ".join(f"final \\|ΔD\\| {ph} [%]" for ph in PHASES)
            + " | worst excursion, median (max) [% of safe range] |")
    protocol = []
    if config is not None:
        t = config.tuning
        protocol = [f"Protocol: {config.mode} (one update per {t.cycles_per_update} gait cycle(s), tolerance "
                    f"{t.tol_peak_deg:g}° and {t.tol_duration_pct:g} % for {t.required} of {t.window} updates, "
                    f"at most {t.max_updates} updates).", ""]
    lines = ["# Comparison of tuners", "", *protocol,
             f"{df['subject'].nunique()} subject(s) ({', '.join(df['subject'].unique())}) × "
             f"{df['seed'].nunique()} seed(s) per tuner. Updates and gait cycles over the converged trials; "
             "final errors: RMSE of the last 10 updates, mean over the trials.", "",
             head, "|" + "---|" * (6 + 2 * len(PHASES))]
    for tuner, d in df.groupby("tuner", sort=False):
        n, ok = len(d), int((d["status"] == "converged").sum())
        cells = [tuner, f"{ok}/{n} ({100 * ok / n:.0f} %)", _mean_sd(d["updates_to_converge"]),
                 _mean_sd(censored_updates(d, max_updates)), _mean_sd(d["gait_cycles"])]
        cells += [f"{d[f'final_rmse_peak_deg_{ph}'].mean():.2f}" for ph in PHASES]
        cells += [f"{d[f'final_rmse_duration_pct_{ph}'].mean():.2f}" for ph in PHASES]
        cells.append(f"{d['worst_excursion_pct'].median():.1f} ({d['worst_excursion_pct'].max():.1f})")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Per subject", "", "| tuner | subject | success | updates to converge, mean (SD) |",
              "|---|---|---|---|"]
    for (tuner, subject), d in df.groupby(["tuner", "subject"], sort=False):
        ok = int((d["status"] == "converged").sum())
        lines.append(f"| {tuner} | {subject} | {ok}/{len(d)} | {_mean_sd(d['updates_to_converge'])} |")
    lines += ["", "## Gait symmetry at the end of tuning", "",
              "Each index's mean over a trial's last 10 updates, mean (SD) over the trials (every trial, converged "
              "or not); Robinson's SI and (i − p)/(i + p) are 0 for a symmetric gait, the ratio p/i is 1 "
              "(`docs/symmetry.md`).", "",
              "| tuner | index | " + " | ".join(MEASURE_LABELS[m] for m in MEASURES) + " |",
              "|---|---|" + "---|" * len(MEASURES)]
    for tuner, d in df.groupby("tuner", sort=False):
        for x in INDICES:
            digits = 2 if x == "si" else 4
            cells = [_mean_sd(d[f"final_{index_column(x, m)}"], digits) for m in MEASURES]
            lines.append(f"| {tuner} | {INDEX_LABELS[x]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_comparison(df: pd.DataFrame, path: Path) -> Path:
    """``comparison.png``: updates to converge per tuner (box and points), success rate per tuner (bars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tuners = list(dict.fromkeys(df["tuner"]))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    data = [df.loc[(df["tuner"] == t) & (df["status"] == "converged"), "updates_to_converge"].astype(float).to_numpy()
            for t in tuners]
    positions = np.arange(1, len(tuners) + 1)
    nonempty = [i for i, d in enumerate(data) if len(d)]
    if nonempty:
        ax1.boxplot([data[i] for i in nonempty], positions=positions[nonempty], widths=0.5, showfliers=False)
    jitter = np.random.default_rng(0)
    for i, d in enumerate(data):
        ax1.plot(positions[i] + jitter.uniform(-0.12, 0.12, len(d)), d, "o", alpha=0.6, ms=4)
    ax1.set_xticks(positions, tuners, rotation=15)
    ax1.set_ylabel("updates to converge (converged trials)")
    ax1.set_title("Updates to converge")
    rates = [100.0 * float((df.loc[df["tuner"] == t, "status"] == "converged").mean()) for t in tuners]
    ax2.bar(positions, rates, color="tab:blue", alpha=0.8)
    for x, r in zip(positions, rates, strict=True):
        ax2.text(x, r + 1, f"{r:.0f} %", ha="center", va="bottom", fontsize=9)
    ax2.set_xticks(positions, tuners, rotation=15)
    ax2.set_ylim(0, 110)
    ax2.set_ylabel("success rate [%]")
    ax2.set_title("Converged trials")
    fig.tight_layout()
    try:
        return save_figure(fig, Path(path))
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------- command line

def _names(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(t.strip() for t in text.split(",") if t.strip())


def cli_compare(args: argparse.Namespace, *, policy: Path | None,
                dhdp_networks: Callable[[], Path] | None = None) -> int:
    """``kneecosim compare``: run the comparison, print the table; 0 when it completed. ``policy``: the
    initial policy file (None: zero gains). ``dhdp_networks`` gives the pretrained networks' file (called
    only when a tuner needs them and ``--dhdp-networks`` is not given, so that they are trained only
    then). ``--config FILE`` gives the batch settings; the other options override them."""
    from kneecosim.batch_config import load_batch_config, read_config_file

    config_file = getattr(args, "config", None)
    base = load_batch_config(config_file, walker=getattr(args, "walker", None),
                             subject_model=getattr(args, "subject_model", None))
    if base.subject_model and args.mode == "human":
        raise ValueError("--subject-model (subject_model = true) belongs to --mode sim: the human mode's trials "
                         "have no learning trace")
    raw = read_config_file(config_file) if config_file else {}
    tuners = _names(args.tuners) or BUILT_IN
    tuners = tuple(tuners) + tuple(f"{AGENT_PREFIX}{a}" for a in args.agent)
    for t in tuners:
        check_tuner_name(t)
    networks_file = None
    if any(needs_networks(t) for t in tuners):
        if getattr(args, "dhdp_networks", None):
            networks_file = Path(args.dhdp_networks)
        elif dhdp_networks is not None:
            networks_file = dhdp_networks()
    kwargs = {}
    if args.subjects is not None:
        kwargs["subjects"] = _names(args.subjects)
    elif base.subject is not None:
        kwargs["subjects"] = (base.subject,)
    elif base.walker is not None:  # the default subjects are the asked walker's
        kwargs["subjects"] = tuning_subjects(base.walker)
    if "tuning" in raw:
        kwargs["tuning"] = base.tuning
    seeds = args.seeds if args.seeds is not None else (base.trials if "trials" in raw else 10)
    config = ComparisonConfig(
        policy=Path(policy) if policy is not None else None, tuners=tuners, seeds=seeds,
        seed=args.seed if args.seed is not None else base.seed,
        spread=args.spread if args.spread is not None else base.spread,
        fmu_dir=Path(args.fmus) if args.fmus else base.fmu_dir, dhdp_networks=networks_file, mode=args.mode,
        base=dataclasses.replace(base, subject=None, policy=None), **kwargs)
    check_batch_fmus(config.batch(config.subjects[0]))  # the FMUs are the same for every tuner and subject
    transferred = Policy.load(Path(policy)) if policy is not None else Policy(np.zeros((4, 3, 2)))
    networks = config.networks()
    for name in config.tuners:
        rule_factory(name, transferred, networks)  # an agent that cannot be loaded fails here, before any trial
    df = run_comparison(Path(args.out), config, workers=args.workers, scheduler=args.scheduler,
                        progress=not args.quiet, wait=getattr(args, "wait", False))
    print(comparison_table(df, config.tuning.max_updates, config))
    print(f"-> {Path(args.out) / RESULT_FILE}, {TABLE_FILE}, {PLOT_FILE}")
    return 0

