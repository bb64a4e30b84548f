"""The full benchmark of tuners: every subject but the training subject × 10 seeds × every tuner.

Usage: ``python benchmarks/compare.py [--out results/compare] [--seeds 10] [--workers 2] [--policy FILE]
[--mode sim|human] [--subjects S1,S2]``

The human-experiment protocol on the co-adapting subjects:
``python benchmarks/compare.py --mode human --subjects AB1,AB2 --out results/compare-human``.

Runs ``kneecosim compare`` (resumable: a stopped run continues) and prints its table. The policy
defaults to ``build/policy.json`` (trained first on the training subject if missing).
"""

from __future__ import annotations

import argparse
import sys

from kneecosim.cli import main as kneecosim
from kneecosim.fmus.locations import DEFAULT_FMU_DIR


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/compare", help="output folder (default: %(default)s)")
    parser.add_argument("--seeds", type=int, default=10, help="trials per subject and tuner (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes (default: %(default)s)")
    parser.add_argument("--policy", help="transferred policy file (default: build/policy.json)")
    parser.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="FMU folder (default: %(default)s)")
    parser.add_argument("--mode", choices=("sim", "human"), default="sim", help="protocol (default: %(default)s)")
    parser.add_argument("--subjects", help="comma-separated subjects (default: all but the training subject)")
    args = parser.parse_args()
    argv = ["compare", "--out", args.out, "--seeds", str(args.seeds), "--workers", str(args.workers),
            "--fmus", args.fmus, "--quiet", "--mode", args.mode]
    if args.subjects:
        argv += ["--subjects", args.subjects]
    if args.policy:
        argv += ["--policy", args.policy]
    return kneecosim(argv)


if __name__ == "__main__":
    sys.exit(main())
