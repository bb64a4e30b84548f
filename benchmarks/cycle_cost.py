"""Cost of one prosthesis gait cycle's bookkeeping early and late in a long trial.

Usage: ``python benchmarks/cycle_cost.py [--cycles N] [--fmus DIR]``

:meth:`kneecosim.trial.GaitCycles.next_cycle` segments the last few cycles of the recording at every
heel strike. It takes them with :meth:`kneecosim.cosim.recorder.Recorder.since` (views, found by bisection);
it used to copy every recorded column whole and mask it, which costs O(samples so far) per cycle, so
O(trial²) over a trial. One walk at the nominal impedance (no tuning, so every cycle does the same
work) is run for ``N`` cycles, and at every heel strike, on the same recording, three costs are
measured in the same run:

- ``window (since)``: the recent samples as :meth:`Recorder.since` gives them;
- ``window (copy+mask)``: the old way, ``column(s)[time >= t_start]`` for every signal (the baseline);
- ``next_cycle bookkeeping``: the whole call less its co-simulation of the cycle (the window, the
  segmentation of both knees, the pairing and the profiles): what a cycle costs besides stepping.
- ``next_cycle``: the whole call, for scale (the co-simulation dominates it, and its time on a shared
  machine is noisy).

Each is summarised by its median over the first and the last 10 cycles; the ratio late / early is
about 1 when a cycle's cost does not grow with the trial's length. The windows are checked to hold
identical samples, so the comparison is like for like.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from kneecosim.trial import GaitCycles, WalkerFell
from kneecosim.tuner.impedance import nominal_impedance

ROOT = Path(__file__).resolve().parents[1]
SPAN = 10  # cycles summarised at each end


def copy_and_mask(cycles: GaitCycles, t_start: float) -> dict[str, np.ndarray]:
    """The window as ``next_cycle`` used to take it: every column copied whole, then masked."""
    rec = cycles.recorder
    t = rec.time
    keep = t >= t_start
    return {s: rec.column(s)[keep] for s in cycles.signals} | {"time": t[keep]}


def best_of(fn, *args: object, repeats: int = 5) -> float:
    """Smallest wall time of ``repeats`` calls ``fn(*args)`` [s] (the noise of a shared machine only adds)."""
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args)
        out.append(time.perf_counter() - t)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=150, help="gait cycles walked (default 150)")
    ap.add_argument("--fmus", type=Path, default=ROOT / "build" / "fmus", help="folder of the FMUs")
    args = ap.parse_args()
    if args.cycles < 3 * SPAN:
        ap.error(f"--cycles must be at least {3 * SPAN}")

    cycles = GaitCycles(args.fmus, nominal_impedance())
    costs: dict[str, list[float]] = {"window (since)": [], "window (copy+mask)": [], "next_cycle bookkeeping": [],
                                     "next_cycle": []}
    samples = []
    run_to_strike = cycles._run_to_strike
    stepping = [0.0]

    def timed_run_to_strike() -> float:
        t = time.perf_counter()
        try:
            return run_to_strike()
        finally:
            stepping[0] = time.perf_counter() - t

    try:
        cycles.warm_up()
        cycles._run_to_strike = timed_run_to_strike  # type: ignore[method-assign]
        for _ in range(args.cycles):
            t = time.perf_counter()
            cycles.next_cycle()
            costs["next_cycle"].append(time.perf_counter() - t)
            costs["next_cycle bookkeeping"].append(costs["next_cycle"][-1] - stepping[0])
            t0, t1 = cycles._strikes[-2], cycles._strikes[-1]
            start = t0 - 2.5 * (t1 - t0) - 0.05  # the window next_cycle takes
            new, old = cycles.recorder.since(start), copy_and_mask(cycles, start)
            assert all(np.array_equal(new[k], old[k]) for k in old), "the two windows differ"
            costs["window (since)"].append(best_of(cycles.recorder.since, start))
            costs["window (copy+mask)"].append(best_of(copy_and_mask, cycles, start))
            samples.append(len(cycles.recorder))
    except WalkerFell as exc:
        if len(samples) < 3 * SPAN:
            raise SystemExit(f"the walker fell after {len(samples)} cycles: {exc}") from exc
        print(f"(the walker fell after {len(samples)} cycles; measuring those)")
    finally:
        cycles.close()

    print(f"{len(samples)} cycles, recording grew from {samples[SPAN - 1]} to {samples[-1]} samples "
          f"of {len(cycles.signals)} signals")
    print(f"{'median per cycle':24s} {'first 10':>10s} {'last 10':>10s} {'late/early':>11s}")
    for name, c in costs.items():
        early, late = statistics.median(c[:SPAN]), statistics.median(c[-SPAN:])
        print(f"{name:24s} {1e3 * early:8.3f}ms {1e3 * late:8.3f}ms {late / early:10.2f}x")


if __name__ == "__main__":
    main()
