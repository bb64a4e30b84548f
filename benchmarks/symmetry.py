"""Does mirroring the intact knee make the gait symmetric? The measurements behind the README's "Gait symmetry".

Usage: ``python benchmarks/symmetry.py [--cycles 40] [--seeds 30] [--study results/study]
[--human results/human_AB1 results/human_AB2]``

1. **Walks at a fixed impedance** on the nominal subject (deterministic: no stride noise), ``--cycles``
   prosthesis cycles after 3 of start-up, each index's mean and cycle-to-cycle SD:

   - ``mirror 1 kHz``: the prosthesis runs the intact knee's own law (the nominal impedance, the command
     straight on the knee, no actuator compensation, the intact knee's 150 N·m limit) at the walker's 1 kHz:
     the walker's symmetric case and its noise floor;
   - ``mirror 100 Hz``: the same at the prosthesis controller's 100 Hz;
   - ``ideal actuator, compensation on``: 100 Hz, no actuator, but the controller still adds its
     feed-forward of the (absent) actuator's friction and inertia;
   - ``actuator FMU (the study's prosthesis)``: the nominal impedance through the actuator FMU with the
     compensation, as every trial of the study walks;
   - ``mirror 1 kHz, AB1's stride noise``: the mirror case with the co-adapting subject's stride noise
     (no adaptation), the noise a human-like subject adds.

2. **Knee mirroring against symmetry over impedances**: ``--seeds`` impedances drawn within ±20 % of
   nominal (the study's starts), each walked frozen for 15 cycles with the actuator FMU; per walk the RMS of
   the four knee peak errors [deg] and duration errors [% of cycle] against the intact knee half a cycle
   earlier, and each measure's mean |SI|; printed: their Spearman correlations (``scipy.stats.spearmanr``).

3. **Before and after tuning**: with ``--study`` (a batch folder, e.g. ``make run``'s ``results/study``)
   and ``--human`` (folders of ``kneecosim tune --mode human``) the reports' first-10 against last-10
   symmetry tables (``kneecosim.symmetry_report``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import stats

from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import load_subject
from kneecosim.report import load_batch
from kneecosim.symmetry_report import pooled_symmetry, symmetry_markdown, symmetry_stats
from kneecosim.trial import perturbed_impedance
from kneecosim.trial_store import read_summary, read_trial, trial_path
from kneecosim.tuner.gait_events import MEASURES
from kneecosim.tuner.symmetry import index_column
from kneecosim.walk import walk

START_UP = 3


def walk_row(name: str, cycles: int, **kwargs) -> dict:
    gait = walk(DEFAULT_FMU_DIR, cycles + START_UP, **kwargs).gait.iloc[START_UP:]
    row = {"name": name, "cycles": len(gait)}
    for m in MEASURES:
        v = gait[index_column("si", m)].to_numpy()
        row[m] = (float(np.nanmean(v)), float(np.nanstd(v, ddof=1)))
    return row


def walks(cycles: int) -> None:
    mirror = dict(actuator=None, torque_limit=150.0, compensation=False)
    noise = {k: v for k, v in load_subject("AB1").items() if k.startswith("noise_")}
    rows = [
        walk_row("mirror 1 kHz", cycles, controller_step=1e-3, **mirror),
        walk_row("mirror 100 Hz", cycles, **mirror),
        walk_row("ideal actuator, compensation on, 100 Hz", cycles, actuator=None, torque_limit=150.0),
        walk_row("actuator FMU (the study's prosthesis), 100 Hz", cycles),
        walk_row("mirror 1 kHz, AB1's stride noise", cycles, controller_step=1e-3, walker_parameters=noise,
                 **mirror),
    ]
    print("\n1. Walks at the nominal impedance, nominal subject: Robinson SI [%], mean (cycle-to-cycle SD)\n")
    print("| walk | cycles | " + " | ".join(m.replace("_", " ") for m in MEASURES) + " |")
    print("|---|---|" + "---|" * len(MEASURES))
    for r in rows:
        print(f"| {r['name']} | {r['cycles']} | " + " | ".join(f"{r[m][0]:+.2f} ({r[m][1]:.2f})" for m in MEASURES)
              + " |")


def mirroring_against_symmetry(seeds: int) -> None:
    knee_peak, knee_dur, si = [], [], {m: [] for m in MEASURES}
    for seed in range(seeds):
        g = walk(DEFAULT_FMU_DIR, 15 + START_UP, perturbed_impedance(seed)).gait.iloc[START_UP:]
        dp = np.column_stack([g[f"prosthesis_peak_{ph}_deg"] - g[f"intact_peak_{ph}_deg"] for ph in PHASES])
        dd = np.column_stack([(g[f"prosthesis_duration_{ph}_s"] - g[f"intact_duration_{ph}_s"]) / g["duration_s"]
                              for ph in PHASES]) * 100.0
        knee_peak.append(float(np.sqrt(np.nanmean(dp ** 2))))
        knee_dur.append(float(np.sqrt(np.nanmean(dd ** 2))))
        for m in MEASURES:
            si[m].append(float(np.nanmean(np.abs(g[index_column("si", m)]))))
    print(f"\n2. {seeds} impedances within ±20 % of nominal, frozen, 15 cycles each (actuator FMU)\n")
    print(f"knee mirror error: RMS peak error {np.mean(knee_peak):.2f} deg (range {min(knee_peak):.2f}–"
          f"{max(knee_peak):.2f}), RMS duration error {np.mean(knee_dur):.2f} % ({min(knee_dur):.2f}–"
          f"{max(knee_dur):.2f})\n")
    print("| measure | mean abs SI [%] (range) | Spearman rho with the peak error (p) | with the duration error (p) |")
    print("|---|---|---|---|")
    for m in MEASURES:
        a = stats.spearmanr(knee_peak, si[m])
        b = stats.spearmanr(knee_dur, si[m])
        print(f"| {m.replace('_', ' ')} | {np.mean(si[m]):.2f} ({min(si[m]):.2f}–{max(si[m]):.2f}) | "
              f"{a.statistic:+.2f} ({a.pvalue:.2g}) | {b.statistic:+.2f} ({b.pvalue:.2g}) |")


def tables(study: Path | None, human: list[Path]) -> None:
    if study is not None:
        batch = load_batch(study)
        print(f"\n3a. {study}: {len(batch.summary)} trials, first against last 10 updates\n")
        print(symmetry_markdown(symmetry_stats(pooled_symmetry(batch.trials.values()))))
    for folder in human:
        s = read_summary(folder).iloc[0]
        result = read_trial(trial_path(folder, int(s["trial"])))
        print(f"\n3b. {folder}: human mode, {s['status']} after {result.updates['k'].nunique()} updates, first "
              "against last 10 updates\n")
        print(symmetry_markdown(symmetry_stats(pooled_symmetry([result]))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=40, help="cycles per walk of part 1 (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=30, help="impedances of part 2 (default: %(default)s)")
    ap.add_argument("--study", type=Path, help="a batch folder for part 3")
    ap.add_argument("--human", type=Path, nargs="*", default=[], help="human-mode folders for part 3")
    ap.add_argument("--only", choices=("walks", "impedances", "tables"), nargs="*")
    args = ap.parse_args()
    only = set(args.only or ("walks", "impedances", "tables"))
    if "walks" in only:
        walks(args.cycles)
    if "impedances" in only:
        mirroring_against_symmetry(args.seeds)
    if "tables" in only:
        tables(args.study, args.human)


if __name__ == "__main__":
    main()
