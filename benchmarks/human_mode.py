"""The human-experiment mode on the co-adapting subjects: `kneecosim tune --mode human` for AB1 and AB2 over
several seeds, and the numbers the paper reports for its two subjects (Section IV-B).

    .venv/bin/python benchmarks/human_mode.py [--seeds 5] [--out results/human-bench]

Per trial: status, updates to converge, the STE peak error at the first update and over the last 10,
and the intact knee's stance-flexion peak (goniometer profile, first 30 % of its cycle) over the first 3
and the last 5 updates: the co-adaptation as the tuner saw it. Trial folders are kept, so a rerun
resumes (a finished trial is not recomputed).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kneecosim.cli import main as kneecosim  # noqa: E402
from kneecosim.trial_store import read_trial, trial_path  # noqa: E402

PAPER = {"AB1": "STE peak error 10° → 0.3°; intact stance flexion rose",
         "AB2": "STE peak error 10° → 0°; intact stance flexion fell"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "human-bench")
    ap.add_argument("--subjects", default="AB1,AB2")
    args = ap.parse_args(argv)
    # The trials print their updates (from worker processes too); the table comes after them.
    rows = ["| subject | seed | status | updates | STE peak error k=0 → last 10 [deg] | intact STF peak [deg] |",
            "|---|---|---|---|---|---|"]
    for subject in args.subjects.split(","):
        updates = []
        for seed in range(args.seeds):
            out = args.out / f"{subject}-{seed}"
            with contextlib.redirect_stdout(io.StringIO()):
                code = kneecosim(["tune", "--mode", "human", "--subject", subject, "--seed", str(seed),
                                  "--out", str(out)])
            if code != 0:
                rows.append(f"| {subject} | {seed} | error (exit {code}) | | | |")
                continue
            r = read_trial(trial_path(out, 0))
            u = r.updates
            ste = u[u.phase == "STE"].error_peak_deg.to_numpy()
            stf = np.array([np.max(p["knee_l_deg"][:30]) for p in r.profiles])
            n = r.summary["updates_to_converge"]
            if n is not None and n == n:
                updates.append(int(n))
            rows.append(f"| {subject} | {seed} | {r.summary['status']} | {n if n == n else '–'} | "
                  f"{ste[0]:+.1f} → {ste[-10:].mean():+.2f} | {stf[:3].mean():.1f} → {stf[-5:].mean():.1f} "
                  f"({stf[-5:].mean() - stf[:3].mean():+.1f}) |")
        mean = f"{np.mean(updates):.1f}" if updates else "–"
        rows.append(f"| {subject} | all | {len(updates)}/{args.seeds} converged | mean {mean} | "
                    f"paper: {PAPER.get(subject, '')} | |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
