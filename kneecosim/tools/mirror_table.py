"""The prosthesis's nominal table for a walker: a CMA-ES search of the 12 impedances for the table that mirrors the
intact knee (:mod:`kneecosim.tools.mirror_bound`'s score) and that a tuner can start about and move: the score adds
the falls of trial starts drawn about the candidate and the walking lost while the table moves as a tuner's does
(:func:`kneecosim.tools.gait_search.tuning_walk_falls`). ``docs/walker-feet-study.md`` has what it found.

``python -m kneecosim.tools.mirror_table --params @GAIT.json --start TABLE.json --out BEST.json``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.cosim.executors import LocalExecutor
from kneecosim.files import write_json_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.tools.cma import cma_search
from kneecosim.tools.controllability import HALVING_CAP, halving_trial_lengths
from kneecosim.tools.gait_search import GaitRunner, tuning_walk_falls
from kneecosim.tools.mirror_bound import robust_score, table_at, unit_of
from kneecosim.tools.parameters import nominal_for, parse_parameters
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.tuning import TuningConfig

MOVING_WEIGHT = 4.0
"""Score per whole moving-table walk lost (a fall at its start costs this much, one at its end nothing)."""


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.mirror_table", description=__doc__.split("\n")[0])
    ap.add_argument("--params", default="{}",
                    help="walker_feet FMU parameters: a JSON object (SI), @file or subject:NAME")
    ap.add_argument("--start", type=Path, required=True, help="the impedance table file the search starts at")
    ap.add_argument("--factor", type=float, default=4.0, help="K and B over nominal / F to nominal · F")
    ap.add_argument("--theta-span", type=float, default=15.0, help="θe over the nominal ± this [deg]")
    ap.add_argument("--robust", type=int, default=4, help="trial starts drawn about the candidate, walked fixed")
    ap.add_argument("--moving", type=int, default=2, help="30 s walks with a table moving as a tuner's")
    ap.add_argument("--controllability", type=float, default=0.0,
                    help="weight of the slowest controllable error mode's halving time under the optimal joint gain, "
                         "in trial lengths (80 updates), measured by the training session's 24 walks about the "
                         "candidate (kneecosim.tools.controllability) (default: 0, not measured)")
    ap.add_argument("--iterations", type=int, default=25)
    ap.add_argument("--popsize", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=0.04)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    ap.add_argument("--out", type=Path, default=Path("mirror_table.json"))
    args = ap.parse_args(argv)
    check_int("--robust", args.robust, 0, 100)
    check_int("--moving", args.moving, 0, 100)
    check_number("--factor", args.factor, 1.0)
    check_number("--theta-span", args.theta_span, 0.0)
    check_number("--controllability", args.controllability, 0.0)
    params = parse_parameters(args.params)
    nominal = nominal_for("walker_feet", params)
    cfg = TuningConfig()
    tol = np.array([cfg.tol_peak_deg, cfg.tol_duration_pct])
    runner = GaitRunner(args.fmu_dir, actuator=True, build=False, walker="walker_feet")

    def box(x: np.ndarray) -> ImpedanceTable:
        return table_at(x, nominal, args.factor, args.theta_span)

    def parts(x: np.ndarray) -> tuple[float, int, float, float]:
        table = box(x)
        fit, falls = robust_score(args.fmu_dir, table, "walker_feet", tol, args.robust, 0.2, params or None)
        if fit >= 1e3:
            return fit, 0, 0.0, HALVING_CAP
        lost = tuning_walk_falls(runner, params, table, seeds=tuple(range(args.moving))) if args.moving else 0.0
        slow = (halving_trial_lengths(args.fmu_dir, table, "walker_feet", params, executor=executor)
                if args.controllability else 0.0)
        return fit, falls, lost, slow

    def f(x: np.ndarray) -> float:
        fit, falls, lost, slow = parts(x)
        return fit + falls + MOVING_WEIGHT * lost + args.controllability * slow

    x0 = unit_of(ImpedanceTable.load(args.start), nominal, args.factor, args.theta_span)
    with LocalExecutor(2, keep_pool=True) as executor:  # the controllability's walks: one pool for the search
        # the best so far is kept on every improvement: a search stopped early leaves its table
        best, fx = cma_search(f, x0, args.sigma, args.iterations, popsize=args.popsize, seed=args.seed,
                              log=lambda s: print(s, flush=True), on_best=lambda x, _fx: box(x).save(args.out))
        table = box(best)
        fit, falls, lost, slow = parts(best)
    table.save(args.out)
    write_json_atomic(args.out.with_suffix(".search.json"), {
        "score": fx, "mirror_score": fit, "perturbed_falls": falls, "moving_walks_lost": lost,
        "halving_trial_lengths": slow, "controllability": args.controllability,
        "params": args.params, "start": str(args.start), "factor": args.factor, "theta_span_deg": args.theta_span,
        "robust": args.robust, "moving": args.moving, "iterations": args.iterations, "popsize": args.popsize,
        "sigma": args.sigma, "seed": args.seed, "phases": list(PHASES)})
    print(f"wrote {args.out}: mirror score {fit:.3f}, {falls} of {args.robust} starts fall, "
          f"{lost:.2f} moving walks lost, slowest mode halves in {slow:.2f} trial lengths")


if __name__ == "__main__":
    main()
