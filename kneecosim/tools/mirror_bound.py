"""How well can a fixed FSM-IC table mirror the intact knee on a walker? A CMA-ES search of the 12 impedances.

The tuner's task is reachable only if some table puts every feature error (each phase's peak angle [deg] and
duration [% of the cycle], prosthesis minus its intact partner, as :class:`kneecosim.trial.GaitCycles` pairs
them) inside the convergence tolerances. This tool searches for the table that comes closest: fixed-impedance
walks with the actuator FMU, scored by the mean squared error in units of the tolerances. A best score whose
errors stay outside the tolerances is a lower bound on what any tuner of this FSM-IC can reach on that walker.

``python -m kneecosim.tools.mirror_bound --walker walker_feet --iterations 40``; results: ``docs/walker-feet-study.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.files import write_json_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walkers
from kneecosim.tools.cma import cma_search
from kneecosim.tools.mirror_errors import mirror_errors, score
from kneecosim.tools.parameters import add_param_option, nominal_for, parameters_of
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.tuner.tuning import TuningConfig

FACTOR = 2.0
"""K and B range over [nominal / FACTOR, nominal · FACTOR] (log-uniform in the unit box)."""
THETA_SPAN_DEG = 10.0
"""θe ranges over the nominal ± this [deg]."""
FOOT_ALIGNMENT = (-0.05, 0.05)
"""``--foot``'s range of the prosthetic foot's neutral angle [rad] (its alignment: ±2.9°, plantar- to dorsiflexed)."""


def foot_space() -> dict[str, tuple[float, float]]:
    """What ``--foot`` searches besides the table: the prosthetic foot's stiffness and heel (the landing search's
    ranges), its progressive keel (the keel search's) and its alignment (:data:`FOOT_ALIGNMENT`), in the walker FMU's
    units. Its damping is left out: from about 2.5 N·m·s/rad the foot's toe-off is missed and the walker falls
    (``docs/walker-feet-study.md``)."""
    from kneecosim.tools.gait_search import KEEL_SEARCH_SPACE, LANDING_SEARCH_SPACE

    return {**{k: LANDING_SEARCH_SPACE[k] for k in ("prosthesis_ankle_K", "prosthesis_heel_K")}, **KEEL_SEARCH_SPACE,
            "prosthesis_ankle_theta_e": FOOT_ALIGNMENT}


def table_at(x: np.ndarray, nominal: ImpedanceTable, factor: float = FACTOR,
             theta_span_deg: float = THETA_SPAN_DEG, bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> ImpedanceTable:
    """The table of a point ``x`` of the unit box [0, 1]¹² (row-major STF..SWE × K, B, θe; 0.5 is the nominal),
    clipped to the FSM's safe bounds (``bounds``): K and B over [nominal / ``factor``, nominal · ``factor``], θe over
    the nominal ± ``theta_span_deg``."""
    u = np.asarray(x, dtype=float).reshape(4, 3)
    v = nominal.values.copy()
    v[:, :2] = nominal.values[:, :2] * factor ** ((u[:, :2] - 0.5) * 2.0)
    v[:, 2] = nominal.values[:, 2] + np.radians((u[:, 2] - 0.5) * 2.0 * theta_span_deg)
    return ImpedanceTable(np.clip(v, bounds.lower, bounds.upper))


def unit_of(table: ImpedanceTable, nominal: ImpedanceTable, factor: float = FACTOR,
            theta_span_deg: float = THETA_SPAN_DEG) -> np.ndarray:
    """The point of the unit box that :func:`table_at` maps to ``table`` (clipped into the box): where a search
    starts from a table of its own."""
    u = np.empty((4, 3))
    u[:, :2] = 0.5 + np.log(table.values[:, :2] / nominal.values[:, :2]) / (2.0 * np.log(factor))
    u[:, 2] = 0.5 + np.degrees(table.values[:, 2] - nominal.values[:, 2]) / (2.0 * theta_span_deg)
    return np.clip(u, 0.0, 1.0).ravel()


def perturbed_falls(fmu_dir: Path, table: ImpedanceTable, walker: str, seeds: range, spread: float,
                    walker_parameters: dict[str, float] | None = None, cycles: int = 6,
                    bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> int:
    """How many of the tables a trial would start from about ``table`` (its ±``spread`` draws of ``seeds``,
    :func:`kneecosim.trial.perturbed_impedance`) fall, or make the co-simulation refuse a step, within ``cycles``
    paired cycles walked fixed: a table the tuner is to converge to must not stand alone on a ridge."""
    from kneecosim.trial import perturbed_impedance

    return sum(mirror_errors(fmu_dir, perturbed_impedance(seed, spread, base=table), walker, cycles,
                             walker_parameters, bounds).mean is None for seed in seeds)


def robust_score(fmu_dir: Path, table: ImpedanceTable, walker: str, tolerance: np.ndarray, starts: int,
                 spread: float, walker_parameters: dict[str, float] | None = None,
                 bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> tuple[float, int]:
    """``table``'s mirror :func:`score` and the falls of ``starts`` trial starts drawn ±``spread`` about it
    (:func:`perturbed_falls`; not walked when the table itself fails, 0 then): the two parts of a search's score
    for a table a tuner is to start about."""
    fit = score(mirror_errors(fmu_dir, table, walker, walker_parameters=walker_parameters, bounds=bounds), tolerance)
    if not starts or fit >= 1e3:
        return fit, 0
    return fit, perturbed_falls(fmu_dir, table, walker, range(starts), spread, walker_parameters, bounds=bounds)


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.mirror_bound", description=__doc__.split("\n")[0])
    ap.add_argument("--walker", choices=walkers(), default="walker_feet")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--popsize", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    ap.add_argument("--out", type=Path, default=Path("mirror_bound.json"))
    ap.add_argument("--factor", type=float, default=FACTOR, help="K and B over nominal / F to nominal · F")
    ap.add_argument("--theta-span", type=float, default=THETA_SPAN_DEG, help="θe over the nominal ± this [deg]")
    ap.add_argument("--params", default="{}", help="walker FMU parameters: a JSON object (SI), @file (a gait "
                                                   "search's result) or subject:NAME (a walker_feet subject); the "
                                                   "nominal table follows its knee rows")
    ap.add_argument("--robust", type=int, default=0, help="add 1 to the score per fall of N tables drawn about the "
                                                          "candidate, as a trial's start (default 0: none)")
    ap.add_argument("--spread", type=float, default=0.2, help="--robust's draw: ±this fraction")
    ap.add_argument("--start", type=Path, help="an impedance table file to start the search at (default: the nominal)")
    ap.add_argument("--bounds", type=Path, help="a what-if safe envelope: JSON {\"lower\": TABLE, \"upper\": TABLE} "
                                                "(each kneecosim's impedance JSON) for the box and the controller "
                                                "(default: the FSM's)")
    ap.add_argument("--foot", action="store_true",
                    help="walker_feet: search the prosthetic foot too (stiffness, heel, keel, alignment: foot_space); "
                         "--params with the best foot is written beside --out as OUT.parameters.json")
    ap.add_argument("--normative-weight", type=float, default=0.0,
                    help="walker_feet: add this weight times the intact leg's normative cost on a 15 s walk of the "
                         "candidate (kneecosim.tools.gait_search.normative_cost): the human answers the table and the "
                         "foot too (default: 0, not walked)")
    add_param_option(ap)
    args = ap.parse_args(argv)
    cfg = TuningConfig()
    tol = np.array([cfg.tol_peak_deg, cfg.tol_duration_pct])
    params = parameters_of(args) or None
    nominal = nominal_for(args.walker, params or {})
    bounds = ImpedanceBounds.load(args.bounds) if args.bounds else DEFAULT_BOUNDS
    check_number("--factor", args.factor, 1.0, unit="×")
    check_number("--theta-span", args.theta_span, 0.0, unit="deg")

    if args.foot and args.walker != "walker_feet":
        raise SystemExit(f"--foot is for --walker walker_feet (the walker with a prosthetic foot), not {args.walker}")
    foot = foot_space() if args.foot else {}
    check_number("--normative-weight", args.normative_weight, 0.0)
    if args.normative_weight and args.walker != "walker_feet":
        raise SystemExit(f"--normative-weight is for --walker walker_feet (the normative bands), not {args.walker}")
    runner = None
    if args.normative_weight:
        from kneecosim.tools.gait_search import GaitRunner

        runner = GaitRunner(args.fmu_dir, actuator=True, walker=args.walker, build=False)

    def human_cost(x: np.ndarray) -> float:
        """The intact leg's normative cost on a 15 s walk of ``x``'s table and foot (0 without the weight)."""
        if runner is None:
            return 0.0
        from kneecosim.tools.gait_search import FEET_RECORD, normative_cost

        walk = runner.run(walker_parameters(x), box(x), cycles=10_000, t_max=15.0, record=FEET_RECORD)
        return args.normative_weight * normative_cost(walk, 15.0)[0]

    def box(x: np.ndarray) -> ImpedanceTable:
        return table_at(x[:12], nominal, args.factor, args.theta_span, bounds)

    def walker_parameters(x: np.ndarray) -> dict[str, float] | None:
        """``--params`` with the foot of ``x``'s coordinates after the table's (``--foot``)."""
        from kneecosim.tools.gait_search import to_params

        return (params or {}) | to_params(np.clip(x[12:], 0.0, 1.0), foot) if foot else params

    check_int("--robust", args.robust, 0, 100, hint="tables drawn per candidate")
    check_number("--spread", args.spread, 0.0, 1.0, low_open=True)

    def f(x: np.ndarray) -> float:
        return sum(robust_score(args.fmu_dir, box(x), args.walker, tol, args.robust, args.spread,
                                walker_parameters(x), bounds)) + human_cost(x)

    def report(name: str, x: np.ndarray) -> dict:
        walked = walker_parameters(x)
        e = mirror_errors(args.fmu_dir, box(x), args.walker, walker_parameters=walked, bounds=bounds)
        rows = {ph: {"peak_deg": float(e.mean[k, 0]), "duration_pct": float(e.mean[k, 1])}
                for k, ph in enumerate(PHASES)} if e.mean is not None else None
        print(f"{name}: score {score(e, tol):.3f}")
        for ph, r in (rows or {}).items():
            inside = abs(r["peak_deg"]) <= tol[0] and abs(r["duration_pct"]) <= tol[1]
            print(f"  {ph}  ΔP {r['peak_deg']:+6.2f}°  ΔD {r['duration_pct']:+6.2f} %  {'inside' if inside else 'OUT'}")
        out = {"score": score(e, tol), "errors": rows, "table": box(x).values.tolist()}
        if runner is not None:
            out["normative_cost"] = human_cost(x) / args.normative_weight
            print(f"  the intact leg's normative cost {out['normative_cost']:.3f}")
        if foot:
            out["foot"] = {k: walked[k] for k in foot}
            out["parameters"] = walked
            print("  foot: " + ", ".join(f"{k} {v:.4g}" for k, v in out["foot"].items()))
        return out

    from kneecosim.tools.gait_search import to_unit

    x_foot = to_unit(params or {}, foot, feet=True) if foot else np.empty(0)
    x0 = np.concatenate([unit_of(ImpedanceTable.load(args.start), nominal, args.factor, args.theta_span)
                         if args.start else np.full(12, 0.5), x_foot])
    result = {"walker": args.walker, "parameters": args.params, "tolerance": tol.tolist(),
              "nominal": report("nominal", np.concatenate([np.full(12, 0.5), x_foot]))}
    if args.start:
        result["start"] = report("start", x0)
    best, _ = cma_search(f, x0, args.sigma, args.iterations, popsize=args.popsize, seed=args.seed,
                         log=lambda s: print(s, flush=True))
    result["best"] = report("best", best)
    if args.robust:
        falls = perturbed_falls(args.fmu_dir, box(best), args.walker, range(args.robust), args.spread,
                                walker_parameters(best), bounds=bounds)
        result["best"]["perturbed_falls"] = falls
        print(f"best: {falls} of {args.robust} tables drawn ±{100 * args.spread:g} % about it fall")
    result["search"] = {"iterations": args.iterations, "popsize": args.popsize, "sigma": args.sigma,
                        "seed": args.seed, "factor": args.factor, "theta_span_deg": args.theta_span,
                        "robust": args.robust, "spread": args.spread, "start": str(args.start) if args.start else None,
                        "foot": sorted(foot), "normative_weight": args.normative_weight,
                        "bounds": str(args.bounds) if args.bounds else None}
    write_json_atomic(args.out, result)
    if foot:  # what --params takes: the gait with the best foot
        write_json_atomic(args.out.with_suffix(".parameters.json"), result["best"]["parameters"], indent=1)
    rows = result["best"]["errors"] or {}
    out = [f"{ph} {k}" for ph, r in rows.items() for k, tk in (("peak_deg", 0), ("duration_pct", 1))
           if abs(r[k]) > tol[tk]]
    print(f"wrote {args.out}; {args.iterations * args.popsize} evaluations; best table's errors outside the "
          f"tolerances: {', '.join(out) if rows else 'all (it fell)'}" if out or not rows else
          f"wrote {args.out}; the best table mirrors every feature within the tolerances")


if __name__ == "__main__":
    main()
