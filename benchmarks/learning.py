"""Does policy iteration learn? The tables of docs/learning.md, measured side by side in one run.

Usage: ``python benchmarks/learning.py [--only NAME ...] [--out results/learning] [--policy build/policy.json]``

Every row is a batch of real trials (``kneecosim.batch.run_batch`` on local workers) in its own folder
under ``--out`` (resumable, so a second run only prints), on the nominal subject unless said:

- ``zero``: policy iteration from zero gains (no transfer), seeds 0–29, default spread;
- ``poor``: the transferred gains scaled by ``--poor-scale`` (a poor admissible start), frozen
  (``learn = false``) against policy iteration, seeds 100–119;
- ``default``: the transferred policy, frozen against policy iteration, seeds 0–29 and 200–229;
- ``paper``: ``studies/paper_difficulty.toml``'s spread, policy iteration, frozen, and policy iteration
  from zero, seeds 0–29;
- ``training``: the training session's rounds, read from the policy file.

Printed: converged count, mean (SD) updates to converge, the mean over all trials with a failure
counted as ``max_updates``, the first-10 RMSEs, and the final relative distance of the learned gains
to the reference (``kneecosim.report``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np

from kneecosim.batch import run_batch
from kneecosim.batch_config import BatchConfig
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.report import PAPER, compute_headline, learning_summary, load_batch, reference_gains
from kneecosim.tuner.tuning import Policy, TuningConfig

ROOT = Path(__file__).resolve().parent.parent


def run(out: Path, name: str, *, policy: Path | None, seed: int, trials: int = 30, spread: float = 0.2,
        learn: bool = True) -> dict:
    """One batch row: the batch in ``out/name`` (resumed if there), its headline and learning summary."""
    cfg = BatchConfig(trials=trials, seed=seed, spread=spread, policy=policy,
                      tuning=dataclasses.replace(TuningConfig(), learn=learn), fmu_dir=DEFAULT_FMU_DIR)
    summary = run_batch(out / name, cfg, progress=False)
    batch = load_batch(out / name)
    h = compute_headline(summary, batch.trials)
    conv = summary["status"] == "converged"
    upd = np.where(conv, summary["updates_to_converge"].fillna(0), cfg.tuning.max_updates).astype(float)
    learned = learning_summary(batch, reference_gains(batch))
    return {"name": name, "converged": int(conv.sum()), "trials": len(summary), "mean": h.mean_updates,
            "sd": h.sd_updates, "all": float(upd.mean()), "peak0": h.rmse[("peak", "initial")],
            "dur0": h.rmse[("duration", "initial")], "improved": learned["improved"],
            "distance": learned["distance_last"]}


def line(r: dict) -> str:
    v = lambda a, f=".2f": "[" + " ".join(format(x, f) for x in a) + "]"  # noqa: E731
    return (f"| {r['name']} | {r['converged']}/{r['trials']} | {r['mean']:.1f} ({r['sd']:.1f}) | {r['all']:.1f} | "
            f"{v(r['peak0'])} | {v(r['dur0'])} | {v(100 * r['improved'], '.0f')} | {v(r['distance'])} |")


HEADER = ("| row | converged | updates, mean (SD) of converged | mean of all (failure = max) | first-10 RMSE peak "
          "[deg] | first-10 RMSE duration [%] | updates that improved [%] | distance to reference, last update |\n"
          "|---|---|---|---|---|---|---|---|")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=["zero", "poor", "default", "paper", "training"])
    parser.add_argument("--out", default="results/learning")
    parser.add_argument("--policy", default="build/policy.json", help="the transferred policy (trained first)")
    parser.add_argument("--poor-scale", type=float, default=0.1,
                        help="factor on the transferred gains (0.1: frozen convergence takes over 30 updates)")
    args = parser.parse_args()
    out, policy = Path(args.out), Path(args.policy)
    out.mkdir(parents=True, exist_ok=True)
    zero = out / "policy_zero.json"
    Policy.zero().save(zero, **Policy.extras(policy))  # zero gains, the same reference for the report
    print(HEADER)
    if "zero" in args.only:
        print(line(run(out, "from zero, seeds 0-29", policy=zero, seed=0)), flush=True)
    if "poor" in args.only:
        poor = out / f"policy_x{args.poor_scale:g}.json"
        Policy(Policy.load(policy).gains * args.poor_scale).save(poor, **Policy.extras(policy))
        print(line(run(out, f"poor start (x{args.poor_scale:g}) frozen, seeds 100-119", policy=poor, seed=100,
                       trials=20, learn=False)), flush=True)
        print(line(run(out, f"poor start (x{args.poor_scale:g}) policy iteration, seeds 100-119", policy=poor,
                       seed=100, trials=20)), flush=True)
    if "default" in args.only:
        for seed in (0, 200):
            for learn in (False, True):
                what = "policy iteration" if learn else "frozen"
                print(line(run(out, f"transferred, {what}, seeds {seed}-{seed + 29}", policy=policy, seed=seed,
                               learn=learn)), flush=True)
    if "paper" in args.only:
        spread = tomllib.loads((ROOT / "studies/paper_difficulty.toml").read_text())["spread"]
        for name, pol, learn in (("policy iteration", policy, True), ("frozen", policy, False),
                                 ("policy iteration from zero", zero, True)):
            print(line(run(out, f"paper difficulty ±{100 * spread:.1f} %, {name}", policy=pol, seed=0,
                           spread=spread, learn=learn)), flush=True)
        print(f"| paper | 30/30 | {PAPER.mean_updates} | | {PAPER.rmse[('peak', 'initial')].tolist()} | "
              f"{PAPER.rmse[('duration', 'initial')].tolist()} | | |")
    if "training" in args.only:
        extras = Policy.extras(policy)
        print("\n| training round | converged | mean updates (failure = max) | Bellman fit R² | distance to the "
              "optimum " + " ".join(PHASES) + " |\n|---|---|---|---|---|")
        for r in extras.get("training", {}).get("rounds", []):
            print(f"| {r['round']} | {r['converged']}/{r['trials']} | {r['mean_updates']:.1f} | "
                  f"{r['bellman_fit']:.2f} | {r['distance']} |")
        print("\nreference gains (dlqr on the training subject's sensitivities):")
        print(json.dumps(extras.get("reference", {}).get("gains", {})))


if __name__ == "__main__":
    main()
