"""The paper's Section IV-A from a batch folder: its headline numbers beside the paper's, a one-way
ANOVA of initial against final errors, and figures like the paper's Fig. 3.

    write_report("results/study")      # report.md, fig_rmse.png, fig_example.png, fig_profiles.png,
                                       # fig_gains.png, fig_symmetry.png
    print(headline_table("results/study"))

Definitions (written into the report as well):

- *converged*: trials with status ``converged``, out of the N rows of ``summary.parquet``;
- *updates to converge*: mean and sample standard deviation (ddof = 1) over the converged trials;
- *RMSE over the first / last 10 updates*, per phase: each trial's errors of that phase at its first
  10 and at its last 10 updates (ordered by ``k``; the two overlap when a trial has fewer than 20),
  pooled over every trial that has updates (converged or not), ``sqrt(mean(e²))``; peak errors in
  degrees, duration errors in percent of the gait cycle;
- *ANOVA*: ``scipy.stats.f_oneway`` of the pooled absolute errors of the first 10 updates against
  those of the last 10, per phase. Absolute, because the question is whether the error's size fell:
  signed errors of trials perturbed in opposite directions would cancel in the first group's mean.

Missing numbers (nothing converged, no updates) are shown as "–"; nothing here fails on them.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kneecosim.batch import IDENTITY_DEFAULTS
from kneecosim.cosim.hardware import LinkThresholds
from kneecosim.files import write_text_atomic
from kneecosim.first_last import WINDOW, anova_p, first_last, rms
from kneecosim.models.phases import PHASES
from kneecosim.report_figures import FigureWorker, draw_example, draw_gains, draw_profiles, draw_rmse
from kneecosim.report_learning import FIGURE as SUBJECT_MODEL_FIGURE
from kneecosim.report_learning import batch_subject_model, learning_trace_section
from kneecosim.symmetry_report import FIGURE_FILE as SYMMETRY_FIGURE
from kneecosim.symmetry_report import symmetry_section
from kneecosim.trial import TrialResult
from kneecosim.trial_store import (
    RETRIED,
    STATUSES,
    TrialFileError,
    degraded_note,
    read_batch_config,
    read_summary,
    read_trial,
    trial_path,
)
from kneecosim.tuner.reference import relative_distance
from kneecosim.tuner.tuning import GAIN_COLUMNS, Policy, TuningConfig

DEFAULT_POLICY_FILE = Path("build/policy.json")
"""Where the training session writes its policy (``kneecosim train-policy``): the reference's source
for batches started from zero gains."""

REPORT_FILE = "report.md"
FIGURES = {"rmse": "fig_rmse.png", "example": "fig_example.png", "profiles": "fig_profiles.png",
           "gains": "fig_gains.png", "symmetry": SYMMETRY_FIGURE}
DASH = "–"
ERROR_COLUMNS = {"peak": "error_peak_deg", "duration": "error_duration_pct"}


@dataclass(frozen=True)
class Headline:
    """The numbers of the paper's Section IV-A. ``rmse[(what, when)]`` with ``what`` in peak [deg] /
    duration [%] and ``when`` in initial / final is a (4,) array over the phases; ``p_value[what]``
    likewise. ``sd_updates`` is NaN where it is not known (the paper does not give it)."""

    trials: int
    converged: int
    mean_updates: float
    sd_updates: float
    rmse: Mapping[tuple[str, str], np.ndarray]
    p_value: Mapping[str, np.ndarray]


_NAN4 = np.full(4, np.nan)
PAPER = Headline(
    trials=30, converged=30, mean_updates=18.9, sd_updates=math.nan,
    rmse={("peak", "initial"): np.array([3.31, 2.80, 1.65, 2.64]),
          ("peak", "final"): np.array([0.64, 0.64, 0.53, 0.99]),
          ("duration", "initial"): np.array([2.7, 1.5, 4.1, 1.5]),
          ("duration", "final"): np.array([1.3, 0.66, 0.80, 1.1])},
    p_value={"peak": _NAN4, "duration": _NAN4},
)
"""Section IV-A of the paper (30 trials, all converged, 18.9 updates on average; p-values not given)."""


@dataclass(frozen=True)
class Batch:
    """A finished batch folder read back: the summary, each trial by index, and ``config.json``."""

    path: Path
    summary: pd.DataFrame
    trials: Mapping[int, TrialResult]
    config: Mapping | None

    @property
    def tuning(self) -> TuningConfig:
        """The batch's tuning settings (defaults if the folder has no ``config.json``)."""
        t = (self.config or {}).get("tuning") or {}
        return TuningConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in t.items()})


def load_batch(batch_dir: Path | str) -> Batch:
    """The batch in ``batch_dir``; a clear error if its summary or one of its trial files is missing."""
    batch_dir = Path(batch_dir)
    summary = read_summary(batch_dir)
    trials = {}
    for i in summary["trial"].astype(int):
        try:
            trials[i] = read_trial(trial_path(batch_dir, i))
        except (TrialFileError, FileNotFoundError) as exc:
            raise ValueError(f"batch {batch_dir}: trial {i} cannot be read ({exc}); resume the batch to recompute it"
                             ) from exc
    return Batch(batch_dir, summary, trials, read_batch_config(batch_dir))


def pooled_errors(trials: Mapping[int, TrialResult], what: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per phase, the first-10 and last-10 errors (``what``: peak or duration) of all trials, pooled."""
    column = ERROR_COLUMNS[what]
    parts = [first_last(r.updates, column) for _, r in sorted(trials.items())]
    return {ph: (np.concatenate([p[ph][0] for p in parts] or [np.array([])]),
                 np.concatenate([p[ph][1] for p in parts] or [np.array([])])) for ph in PHASES}


def compute_headline(summary: pd.DataFrame, trials: Mapping[int, TrialResult]) -> Headline:
    """The batch's numbers in the paper's terms (definitions in the module docstring)."""
    conv = summary.loc[summary["status"] == "converged", "updates_to_converge"].dropna().to_numpy(dtype=float)
    rmse, p = {}, {}
    for what in ERROR_COLUMNS:
        pooled = pooled_errors(trials, what)
        rmse[(what, "initial")] = np.array([rms(pooled[ph][0]) for ph in PHASES])
        rmse[(what, "final")] = np.array([rms(pooled[ph][1]) for ph in PHASES])
        p[what] = np.array([anova_p(np.abs(pooled[ph][0]), np.abs(pooled[ph][1])) for ph in PHASES])
    return Headline(
        trials=len(summary), converged=int((summary["status"] == "converged").sum()),
        mean_updates=float(conv.mean()) if conv.size else math.nan,
        sd_updates=float(conv.std(ddof=1)) if conv.size > 1 else math.nan, rmse=rmse, p_value=p)


def _num(x: float, fmt: str = ".2f") -> str:
    return DASH if x is None or not np.isfinite(x) else format(x, fmt)


def _vec(v: np.ndarray, fmt: str = ".2f") -> str:
    return "[" + " ".join(_num(x, fmt) for x in v) + "]"


def format_table(batch: Headline, paper: Headline = PAPER) -> str:
    """The headline numbers as a Markdown table: the paper's beside the batch's."""
    def updates(h: Headline) -> str:
        return f"{_num(h.mean_updates, '.1f')} ({_num(h.sd_updates, '.1f')})"

    rows = [("trials converged", f"{paper.converged}/{paper.trials}", f"{batch.converged}/{batch.trials}"),
            ("updates to converge, mean (SD)", updates(paper), updates(batch))]
    units = {"peak": "deg", "duration": "%"}
    for what in ("peak", "duration"):
        for when, label in (("initial", "first"), ("final", "last")):
            rows.append((f"RMSE {what} error, {label} {WINDOW} updates [{units[what]}]",
                         _vec(paper.rmse[(what, when)]), _vec(batch.rmse[(what, when)])))
    # (no "|" in the labels: it would split a Markdown cell)
    rows.append((f"ANOVA p, abs. peak error, first vs last {WINDOW}", "decrease called significant, p not given",
                 _vec(batch.p_value["peak"], ".2g")))
    rows.append((f"ANOVA p, abs. duration error, first vs last {WINDOW}", "not given",
                 _vec(batch.p_value["duration"], ".2g")))
    head = ("phases " + " ".join(PHASES), "paper (Section IV-A)", "this batch")
    width = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, width, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (w + 2) for w in width) + "|", *map(line, rows)])


def headline_table(batch_dir: Path | str) -> str:
    """The table ``kneecosim report`` prints (see :func:`format_table`)."""
    batch = load_batch(batch_dir)
    return format_table(compute_headline(batch.summary, batch.trials))


# ---------------------------------------------------------------------------------------- figures

def figure_rmse(h: Headline, path: Path, paper: Headline = PAPER, figures: FigureWorker | None = None) -> Path:
    """Fig. A: initial and final RMSE per phase, peak [deg] and duration [%], bars; the paper as marks (drawn
    by ``figures`` if given: see :func:`_draw`)."""
    return _draw(figures, draw_rmse, dict(h.rmse), dict(paper.rmse), h.converged, h.trials, path)


def _draw(figures: FigureWorker | None, fn: Callable[..., Path], *args: Any) -> Path:
    """``fn(*args)`` (its last argument the PNG's path) now, or by ``figures``, perhaps in its second process:
    then the file is there once ``figures`` has been waited for. The path."""
    if figures is None:
        return fn(*args)
    figures.draw(fn, *args)
    return args[-1]


def example_trial(batch: Batch) -> int | None:
    """The trial shown in Figs. B and C: the first converged, else the first (None for an empty batch)."""
    s = batch.summary.sort_values("trial")
    conv = s.loc[s["status"] == "converged", "trial"]
    if len(conv):
        return int(conv.iloc[0])
    return int(s["trial"].iloc[0]) if len(s) else None


def figure_example(result: TrialResult | None, tuning: TuningConfig, path: Path,
                   figures: FigureWorker | None = None) -> Path:
    """Fig. B: one trial's peak and duration errors per phase against the update k, tolerance bands."""
    u = result.updates if result is not None else pd.DataFrame()
    lines: dict[str, list] = {"error_peak_deg": [], "error_duration_pct": []}  # per column: (phase, k, error)
    if len(u):
        for ph in PHASES:
            d = u.loc[u["phase"] == ph].sort_values("k")
            for col, out in lines.items():
                out.append((ph, d["k"].to_numpy(), d[col].to_numpy()))
    title = None
    if result is not None:
        s = result.summary
        title = f"trial {s['trial']} (seed {s['seed']}): {s['status']}"
    return _draw(figures, draw_example, lines, (tuning.tol_peak_deg, tuning.tol_duration_pct), title, path)


def figure_profiles(result: TrialResult | None, path: Path, figures: FigureWorker | None = None) -> Path:
    """Fig. C: knee angle over the gait cycle, prosthesis and intact side, every 5 updates, light to dark."""
    profiles = sorted(result.profiles, key=lambda p: p["k"]) if result is not None else []
    curves = [(p["k"], np.asarray(p["knee_r_deg"]), np.asarray(p["knee_l_deg"])) for p in profiles]
    return _draw(figures, draw_profiles, curves, path)


def _reference(batch: Batch) -> tuple[np.ndarray, str] | None:
    """The reference gains (4, 3, 2) and the walker their training session ran on (the file's
    ``training.walker``; a file from before walkers were recorded ran on the 5-segment ``walker``), from the batch's
    policy file, else the default trained policy; None when neither holds them."""
    c = batch.config or {}
    for candidate in (c.get("policy_file"), DEFAULT_POLICY_FILE):
        if not candidate:
            continue
        path = Path(candidate)
        if not path.is_absolute() and not path.is_file():
            path = batch.path / path
        try:
            extras = Policy.extras(path)
            ref = extras.get("reference") or {}
            gains = np.array([ref["gains"][ph] for ph in PHASES], dtype=float)
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if gains.shape == (4, 3, 2) and np.all(np.isfinite(gains)):
            training = extras.get("training")
            return gains, str(training.get("walker", "walker")) if isinstance(training, dict) else "walker"
    return None


def reference_gains(batch: Batch) -> np.ndarray | None:
    """The cost-optimal reference gains (4, 3, 2) of the training subject's identified local model
    (:mod:`tuner.reference`), as the training session stored them in the batch's policy file, else in
    the default trained policy; None when neither holds one."""
    found = _reference(batch)
    return None if found is None else found[0]


def _other_walker_note(batch: Batch, trained: str | None) -> str:
    """A sentence when the reference was identified on the walker ``trained``, not the batch's (e.g. the 5-segment
    walker's transferred policy tuning the walker with feet): its distances are then to another plant's optimum."""
    ran = (batch.config or {}).get("walker", "walker")
    if trained is None or trained == ran:
        return ""
    return (f" That model was identified on the walker {trained!r} (the policy file's training session), not this "
            f"batch's {ran!r}: the distances below are to another walker's optimum, not this one's.")


def trial_gains(result: TrialResult) -> tuple[np.ndarray, np.ndarray]:
    """The updates ``k`` (K,) and the gain in use at each (K, 4, 3, 2) of one trial (NaN where the rule
    has no gain)."""
    # the gain columns first: sorting the whole frame copies its ~40 columns
    u = result.updates[["k", "phase", *GAIN_COLUMNS]].sort_values("k", kind="stable")
    ks = np.unique(u["k"].to_numpy())
    G = np.full((len(ks), 4, 3, 2), np.nan)
    for p, ph in enumerate(PHASES):
        d = u.loc[u["phase"] == ph]
        idx = np.searchsorted(ks, d["k"].to_numpy())
        G[idx, p] = d[list(GAIN_COLUMNS)].to_numpy().reshape(-1, 3, 2)
    return ks, G


def learning_summary(batch: Batch, reference: np.ndarray | None,
                     gains: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None) -> dict:
    """Per phase: the share of updates whose policy improved, and the median over trials of the relative
    distance to the reference at the first and the last update (NaN without a reference). ``gains``: each
    trial's :func:`trial_gains` by trial, if already computed."""
    improved, first, last = [], [], []
    for i, r in batch.trials.items():
        if not len(r.updates):
            continue
        u = r.updates[["phase", "improved"]]
        improved.append([u.loc[u["phase"] == ph, "improved"].mean() for ph in PHASES])
        if reference is not None:
            _, G = gains[i] if gains is not None and i in gains else trial_gains(r)
            d = relative_distance(G, reference)
            first.append(d[0])
            last.append(d[-1])
    nan4 = np.full(4, np.nan)
    with warnings.catch_warnings():  # a tuner without a gain (hand tuning) has only NaN distances: NaN, said once
        warnings.simplefilter("ignore", RuntimeWarning)
        return {"improved": np.nanmean(improved, axis=0) if improved else nan4,
                "distance_first": np.nanmedian(first, axis=0) if first else nan4,
                "distance_last": np.nanmedian(last, axis=0) if last else nan4}


def gains_arrays(batch: Batch, reference: np.ndarray | None,
                 gains: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
                 ) -> tuple[np.ndarray | None, np.ndarray]:
    """What Fig. D draws, over the trials with updates, updates k = 0..K-1 (K: the last k of any trial + 1)
    and phases: the relative distance of each trial's gain to ``reference`` (trials, K, 4), None without
    a reference; and the gain's dominant entry, Δθe per degree of peak error [deg/deg] (trials, K, 4). NaN
    where a trial has no gain at k. ``gains``: as in :func:`learning_summary`."""
    series = [gains[i] if gains is not None and i in gains else trial_gains(r)
              for i, r in batch.trials.items() if len(r.updates)]
    kmax = max((int(ks[-1]) for ks, _ in series), default=0) + 1
    grid = np.full((len(series), kmax, 4, 3, 2), np.nan)
    for j, (ks, G) in enumerate(series):
        grid[j, ks.astype(int)] = G
    distance = relative_distance(grid, reference) if reference is not None and series else None
    return distance, grid[:, :, :, 2, 0]


def figure_gains(batch: Batch, reference: np.ndarray | None, path: Path,
                 figures: FigureWorker | None = None,
                 gains: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None) -> Path:
    """Fig. D: the learning itself. Top: each trial's relative distance of the gain in use to the
    reference against k (grey) and their median (black); bottom: the dominant entry, Δθe per degree of
    peak error, median and interquartile range over trials, the reference dashed. ``gains``: as in
    :func:`learning_summary`."""
    distance, dominant = gains_arrays(batch, reference, gains)
    return _draw(figures, draw_gains, distance, dominant, reference[:, 2, 0] if reference is not None else None,
                 path)


# ---------------------------------------------------------------------------------------- report

def _definitions() -> str:
    return (f"Definitions: RMSE per phase over each trial's first {WINDOW} and last {WINDOW} updates (ordered by k; "
            "they overlap when a trial has fewer than 20), errors pooled over every trial with updates (converged or "
            "not), sqrt(mean(e²)); peak errors in degrees, duration errors in % of the gait cycle. Updates to "
            f"converge: mean and sample SD over converged trials. ANOVA: scipy.stats.f_oneway of the pooled |errors| "
            f"of the first {WINDOW} against the last {WINDOW} updates, per phase. \"{DASH}\": not available.")


def _config_line(batch: Batch) -> str:
    c = batch.config
    if not c:
        return "No config.json in this folder."
    t = batch.tuning
    policy = c.get("policy_file") or "none (zero initial gains)"
    return (f"{c['trials']} trials, seeds {c['seed']}..{c['seed'] + c['trials'] - 1}, initial impedance nominal "
            f"±{100 * c['spread']:g} % (uniform); converged when |ΔP| ≤ {t.tol_peak_deg:g}° and |ΔD| ≤ "
            f"{t.tol_duration_pct:g} % in every phase for {t.required} of {t.window} consecutive updates, at most "
            f"{t.max_updates} updates; initial policy: {policy}; tuner: {c.get('tuner', IDENTITY_DEFAULTS['tuner'])}; "
            f"walker: {c.get('walker', IDENTITY_DEFAULTS['walker'])}; actuator: {c.get('actuator')}.")


def unfinished_note(batch: Batch) -> str | None:
    """One line saying the batch is unfinished (trials missing from its summary, or faulted or errored
    ones a resume runs again), None when every trial of its configuration has a result."""
    c, summary = batch.config or {}, batch.summary
    expected = c.get("trials", len(summary))
    retried = int(summary["status"].isin(RETRIED).sum())
    missing = max(0, expected - len(summary))
    if not missing and not retried:
        return None
    parts = [f"{missing} have not run" if missing else "", f"{retried} faulted or errored" if retried else ""]
    return (f"Unfinished batch: {len(summary) - retried} of its {expected} trials have a result "
            f"({', '.join(p for p in parts if p)}); the numbers below cover only the trials in the summary. "
            "Run `kneecosim batch` on this folder again to finish it.")


def _trial_lines(summary: pd.DataFrame) -> list[str]:
    counts = summary["status"].value_counts()
    lines = [", ".join(f"{counts.get(s, 0)} {s}" for s in STATUSES) + "."]
    for _, r in summary.sort_values("trial").iterrows():
        if r["status"] != "converged":
            last = (str(r["reason"]).strip().splitlines() or [""])[-1]  # a traceback's last line says what
            lines.append(f"- trial {r['trial']} (seed {r['seed']}): {r['status']}: {last}")
    return lines


def write_report(batch_dir: Path | str, *, parallel: bool | None = None) -> Path:
    """``report.md`` and its PNG figures in ``batch_dir``; the report's path. ``parallel``: the
    figures drawn in a second process (:class:`~kneecosim.report_figures.FigureWorker`; None: with 2
    cores or more); the files are the same either way."""
    with FigureWorker(parallel) as figures:  # started first: its imports overlap the reading of the trials
        return _write_report(load_batch(batch_dir), figures=figures)[0]


def _write_report(batch: Batch, link_thresholds: LinkThresholds | None = None,
                  figures: FigureWorker | None = None) -> tuple[Path, Headline]:
    """The report of ``batch``; a degraded bench judged by ``link_thresholds`` (None: as each trial recorded).
    The figures handed to ``figures`` are written once it has been waited for (None: all drawn here)."""
    path = batch.path
    degraded = degraded_note(batch.summary, link_thresholds)
    found = _reference(batch)  # read once: the gains and the walker they were identified on
    reference, trained = found if found is not None else (None, None)
    # the figures first, so that a second process draws them while this one computes the tables
    gains = {i: trial_gains(r) for i, r in batch.trials.items() if len(r.updates)}  # for Fig. D and the table
    figure_gains(batch, reference, path / FIGURES["gains"], figures, gains)
    symmetry = symmetry_section(batch.trials.values(), path / FIGURES["symmetry"], figures=figures)
    subject = learning_trace_section(batch.trials.values(), path / SUBJECT_MODEL_FIGURE, figures,
                                     batch_subject_model(batch.config))
    h = compute_headline(batch.summary, batch.trials)
    ex = example_trial(batch)
    example = batch.trials.get(ex) if ex is not None else None
    figure_rmse(h, path / FIGURES["rmse"], figures=figures)
    figure_example(example, batch.tuning, path / FIGURES["example"], figures)
    figure_profiles(example, path / FIGURES["profiles"], figures)
    learned = learning_summary(batch, reference, gains)
    converged = example is not None and example.summary["status"] == "converged"
    which = f"trial {ex} ({'the first converged' if converged else 'none converged: the first trial'})"
    text = "\n".join([
        f"# Batch report: {path.name}", "", _config_line(batch), "",
        *((f"**{unfinished_note(batch)}**", "") if unfinished_note(batch) else ()),
        *((f"**Warning: {degraded}.**", "") if degraded else ()),
        "## Headline numbers (the paper's Section IV-A)", "", format_table(h), "", _definitions(), "",
        "## Trials", "", *_trial_lines(batch.summary), "",
        "## Figures (as the paper's Fig. 3)", "",
        f"A) RMSE of the peak and duration errors per phase, first and last {WINDOW} updates (bars), the paper's "
        "values as diamonds.", "", f"![RMSE per phase]({FIGURES['rmse']})", "",
        f"B) Peak and duration errors against the update k, {which}; grey: the tolerance.", "",
        f"![example trial]({FIGURES['example']})", "",
        "C) Knee angle over the gait cycle of the same trial, every 5 updates, light (early) to dark (late): the "
        "prosthesis knee (left panel) as the tuning makes it mirror the intact knee (right panel).", "",
        f"![knee profiles]({FIGURES['profiles']})", "",
        "## Learning", "",
        "What the tuner optimises, per phase: Σ γ^k (xᵀ R_x x + uᵀ R_u u) with x = [ΔP deg, ΔD %] and u = [ΔK, ΔB, "
        f"Δθe deg], γ = {batch.tuning.gamma:g}, R_x = diag{batch.tuning.Rx}, R_u = diag{batch.tuning.Ru}. "
        "The reference G* is its optimum for the training subject's identified local model x' = x + J u "
        "(`control.dlqr(√γ I, √γ J, R_x, R_u)`)" + ("." if reference is not None else
                                                  "; this batch's policy file holds none, so distances are not given.")
        + _other_walker_note(batch, trained),
        "",
        "| phases STF STE SWF SWE | |", "|---|---|",
        f"| updates whose policy improved | {_vec(100 * learned['improved'], '.0f')} % |",
        f"| relative distance ‖G − G*‖/‖G*‖ at the first update, median of trials | "
        f"{_vec(learned['distance_first'])} |",
        f"| the same at the last update | {_vec(learned['distance_last'])} |", "",
        "D) The learning itself: the relative distance of each trial's gain to the reference against k (grey; "
        "black: median), and the dominant gain entry (Δθe per degree of peak error; median and IQR) beside the "
        "reference (dashed).", "", f"![learned gains]({FIGURES['gains']})", "",
        *((subject,) if subject else ()),
        symmetry,
    ])
    return write_text_atomic(path / REPORT_FILE, text), h


def cli_report(args: argparse.Namespace) -> int:
    """``kneecosim report DIR``: write the report, print the headline table and the report's path."""
    with FigureWorker() as figures:  # started first: its imports overlap the reading of the trials
        batch = load_batch(Path(args.dir))
        path, headline = _write_report(batch, getattr(args, "link_thresholds", None), figures)
    print(format_table(headline))
    print(f"report: {path}")
    if unfinished_note(batch):
        print(f"kneecosim report: warning: {unfinished_note(batch)}", file=sys.stderr)
    degraded = degraded_note(batch.summary, getattr(args, "link_thresholds", None))
    if degraded:
        print(f"kneecosim report: warning: {degraded}", file=sys.stderr)
    return 0
