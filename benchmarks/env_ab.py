"""The Gymnasium environment's speed, this checkout's code against a baseline revision's, in one run.

Usage: ``python benchmarks/env_ab.py [--baseline main] [--repeats 3] [--inner 5]``

Two copies are made as ``benchmarks/make_run.py`` makes them (the baseline revision by ``git archive``, this
checkout's files as they are; each sharing this checkout's ``.venv`` and built FMUs). Each repeat runs
``benchmarks/master_overhead.py --clock cpu --repeats INNER`` in both, alternating which goes first, and reads its
part 3: the environment's gait cycles per second (native loop), its ratio to the C floor measured in the same run,
and the time per cycle split into the stepping and the rest (features, symmetry, tuner).

Printed: each run's numbers, and per repeat the ratio now / baseline of the time per cycle (the pair run one after
the other: on a machine shared with other jobs the load drifts between repeats far more than within one).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_run import make_tree  # noqa: E402 - the same two copies

RATE = re.compile(r"native loop\s+:\s+([\d.]+) gait cycles/s.*?([\d.]+) x the C floor")
SPLIT = re.compile(r"per cycle : ([\d.]+) ms = ([\d.]+) ms stepping .*?\+ ([\d.]+) ms features")


def part3(tree: Path, inner: int) -> dict[str, float]:
    """``master_overhead.py``'s part 3 in ``tree``: cycles/s, ratio to the C floor, ms per cycle, stepping, rest."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "benchmarks/master_overhead.py", "--clock", "cpu", "--repeats", str(inner)],
                         cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode:
        sys.exit(f"master_overhead.py failed in {tree}:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    rate, split = RATE.search(out.stdout), SPLIT.search(out.stdout)
    if rate is None or split is None:
        sys.exit(f"no part 3 in the output of master_overhead.py in {tree}:\n{out.stdout[-2000:]}")
    return {"rate": float(rate[1]), "floor_ratio": float(rate[2]), "cycle_ms": float(split[1]),
            "stepping_ms": float(split[2]), "rest_ms": float(split[3])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=3, help="pairs of runs (default: %(default)s)")
    parser.add_argument("--inner", type=int, default=5, help="master_overhead.py --repeats (default: %(default)s)")
    args = parser.parse_args()
    repo = Path(__file__).resolve().parent.parent
    if not (repo / "build" / "fmus").is_dir():
        sys.exit("no build/fmus in this checkout: run `make fmus` first")
    with tempfile.TemporaryDirectory(prefix="kneecosim-env-ab-") as tmp:
        trees = {"baseline": make_tree(Path(tmp), "baseline", args.baseline), "now": make_tree(Path(tmp), "now", None)}
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        for rep in range(args.repeats):
            for name in (("baseline", "now") if rep % 2 == 0 else ("now", "baseline")):
                r = part3(trees[name], args.inner)
                runs[name].append(r)
                print(f"repeat {rep + 1} {name:8s} {r['rate']:6.1f} cycles/s = {r['floor_ratio']:.2f} x the C floor; "
                      f"per cycle {r['cycle_ms']:.2f} ms = {r['stepping_ms']:.2f} stepping + {r['rest_ms']:.2f} rest",
                      flush=True)
        print(f"\nGymnasium environment, medians of {args.repeats} (baseline {args.baseline}):")
        for name in trees:
            med = {k: statistics.median(r[k] for r in runs[name]) for k in runs[name][0]}
            print(f"  {name:8s} {med['rate']:6.1f} cycles/s, {med['floor_ratio']:.2f} x the C floor, per cycle "
                  f"{med['cycle_ms']:.2f} ms = {med['stepping_ms']:.2f} stepping + {med['rest_ms']:.2f} rest")
        pairs = {k: [n[k] / b[k] for b, n in zip(runs["baseline"], runs["now"], strict=True)]
                 for k in ("cycle_ms", "stepping_ms", "rest_ms")}
        for k, v in pairs.items():
            print(f"  ratio now/baseline of {k:11s} per repeat {' '.join(f'{x:.2f}' for x in v)}, "
                  f"median {statistics.median(v):.2f}")


if __name__ == "__main__":
    main()
