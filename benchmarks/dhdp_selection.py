"""Selection of the pretrained dHDP tuner's hyperparameters, on the training subject only.

Usage: ``python benchmarks/dhdp_selection.py [--out results/dhdp_selection.md] [--policy build/policy.json]``

Each candidate (learning rates, hidden size, state scale, discount α) runs the whole training
session of :func:`kneecosim.dhdp_training.pretrain_dhdp` on the training subject (seeds 20 000 onwards)
and is then scored on ``--eval`` held-out trials of the same training subject (seeds 21 000 onwards,
online learning on, as in an evaluation). Score: converged trials, then the mean updates with a
trial that did not converge counted as the 80-update limit. No evaluation subject (nominal, AB1, AB2)
is walked. Stage 1 is a grid of the two learning rates and the hidden size at α = 0.8 and state scale
(10, 10); stage 2 tries α = 0.95 and state scales (5, 5) and (20, 20) around stage 1's best.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from kneecosim.dhdp_training import PretrainingConfig, pretrain_dhdp, session_trial
from kneecosim.files import write_text_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.tuner.dhdp import DHDPConfig
from kneecosim.tuner.tuning import Policy, TuningConfig

EVAL_SEED = 21_000


def score(fmu_dir: Path, policy: Policy, cfg: DHDPConfig, session: PretrainingConfig, n_eval: int,
          tuning: TuningConfig) -> tuple[int, float, float]:
    """Converged count, mean updates with failures counted as the limit, and time [s] of one candidate."""
    t0 = time.perf_counter()
    nets = pretrain_dhdp(fmu_dir, None, policy, tuning=tuning, dhdp=cfg, session=session, progress=None)
    ups, ok = [], 0
    for j in range(n_eval):
        r, _ = session_trial(fmu_dir, nets, EVAL_SEED + j, tuning)
        converged = r.summary["status"] == "converged"
        ok += converged
        ups.append(int(r.summary["updates_to_converge"]) if converged else tuning.max_updates)
    return ok, float(np.mean(ups)), time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/dhdp_selection.md")
    parser.add_argument("--policy", default="build/policy.json")
    parser.add_argument("--fmus", default=str(DEFAULT_FMU_DIR))
    parser.add_argument("--eval", type=int, default=8, help="held-out training-subject trials per candidate")
    args = parser.parse_args()
    fmu_dir, policy, tuning = Path(args.fmus), Policy.load(Path(args.policy)), TuningConfig()
    session = PretrainingConfig(critic_trials=4, trials=6)
    rows = []

    def run(cfg: DHDPConfig, stage: int) -> tuple[int, float]:
        ok, mean, dt = score(fmu_dir, policy, cfg, session, args.eval, tuning)
        rows.append((stage, cfg, ok, mean))
        print(f"stage {stage}: lr_actor {cfg.lr_actor} lr_critic {cfg.lr_critic} alpha {cfg.alpha} hidden "
              f"{cfg.hidden} state_scale {cfg.state_scale}: {ok}/{args.eval} converged, mean updates "
              f"{mean:.1f} ({dt:.0f} s)", flush=True)
        return ok, -mean

    base = DHDPConfig()
    grid = [replace(base, lr_actor=la, lr_critic=lc, alpha=0.8, hidden=h)
            for la, lc, h in itertools.product((0.001, 0.003), (0.01, 0.05), (6, 12))]
    scores = [run(c, 1) for c in grid]
    best = grid[int(max(range(len(grid)), key=lambda i: scores[i]))]
    stage2 = [replace(best, alpha=0.95)] + [replace(best, state_scale=s) for s in ((5.0, 5.0), (20.0, 20.0))]
    for c in stage2:
        scores.append(run(c, 2))
    every = grid + stage2
    best = every[int(max(range(len(every)), key=lambda i: scores[i]))]
    lines = ["# dHDP hyperparameter selection (training subject only)", "",
             f"Session: {session.critic_trials} critic-only + {session.trials} online trials (seeds "
             f"{session.seed}+); score on {args.eval} held-out training-subject trials (seeds {EVAL_SEED}+).", "",
             "| stage | lr_actor | lr_critic | alpha | hidden | state_scale | converged | mean updates (fail = 80) |",
             "|---|---|---|---|---|---|---|---|"]
    for stage, c, ok, mean in rows:
        lines.append(f"| {stage} | {c.lr_actor} | {c.lr_critic} | {c.alpha} | {c.hidden} | {c.state_scale} | "
                     f"{ok}/{args.eval} | {mean:.1f} |")
    lines += ["", f"Selected: lr_actor {best.lr_actor}, lr_critic {best.lr_critic}, alpha {best.alpha}, "
              f"hidden {best.hidden}, state_scale {best.state_scale}"]
    write_text_atomic(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
