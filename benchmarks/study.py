"""Throughput of the batch machinery on real trials: the same batch with 1 and with 2 local workers.

Usage: ``python benchmarks/study.py [--trials 6] [--fmus build/fmus] [--seed 0]``

Both runs use the default trial function (the co-simulation of :func:`kneecosim.trial.run_trial`), the
same seeds, and fresh temporary batch folders, in the same process one after the other; the wall
time includes starting the worker processes, as a user's batch does. Printed: wall time, trials per
minute, the trials' statuses, and the speed-up of 2 workers over 1. The two runs' summaries are
checked to be identical (same seeds give the same numbers whatever the number of workers).

With trials that end within a second (today the walker still falls early), start-up dominates and
the speed-up stays well below 2; with trials of minutes it approaches the number of free cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pandas as pd

from kneecosim.batch import run_batch
from kneecosim.batch_config import BatchConfig
from kneecosim.fmus.locations import DEFAULT_FMU_DIR


def timed_batch(fmu_dir: Path, trials: int, seed: int, workers: int) -> tuple[float, pd.DataFrame]:
    """Wall time [s] of a fresh batch and its summary."""
    with tempfile.TemporaryDirectory(prefix="kneecosim-study-") as tmp:
        t0 = time.perf_counter()
        summary = run_batch(Path(tmp) / "batch", BatchConfig(trials=trials, seed=seed, fmu_dir=fmu_dir),
                            workers=workers, progress=False)
        return time.perf_counter() - t0, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=6, help="trials per batch (default: %(default)s)")
    parser.add_argument("--fmus", default=str(DEFAULT_FMU_DIR),
                        help="FMU folder, built if needed (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of trial 0 (default: %(default)s)")
    args = parser.parse_args()

    from kneecosim.fmu_models import build_fmus

    fmu_dir = Path(args.fmus)
    build_fmus(fmu_dir)
    results = {}
    for workers in (1, 2):
        wall, summary = timed_batch(fmu_dir, args.trials, args.seed, workers)
        results[workers] = (wall, summary)
        counts = summary["status"].value_counts().to_dict()
        print(f"{workers} worker{'s' if workers > 1 else ' '}: {wall:7.2f} s  {60 * args.trials / wall:8.1f} trials/min"
              f"  statuses {counts}")
    pd.testing.assert_frame_equal(results[1][1], results[2][1])
    print(f"speed-up of 2 workers over 1: {results[1][0] / results[2][0]:.2f}x (summaries identical)")


if __name__ == "__main__":
    main()
