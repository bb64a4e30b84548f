"""Where a tuner's errors can stall about a table, whatever the learner: the joint sensitivity of the 8 feature
errors to the 12 impedances (the training session's 24 walks of central differences), its weighted singular
values, and the closed loop of its optimal gain (:func:`kneecosim.tuner.reference.controllability`).
``docs/walker-feet-study.md`` ("The study as a batch") has what it measured.

``python -m kneecosim.tools.controllability --policy FILE`` (a policy file's joint prior), or
``python -m kneecosim.tools.controllability --walker walker_feet --params @GAIT.json --table TABLE.json``
(24 walks about the table).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kneecosim.cosim.executors import LocalExecutor
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.prosthesis_system import walker_model, walkers
from kneecosim.tools.parameters import nominal_for, parse_parameters
from kneecosim.training import measure_sensitivity, walk_features
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.joint_learner import joint_prior_from_extras
from kneecosim.tuner.reference import Controllability, controllability
from kneecosim.tuner.tuning import Policy, TuningConfig, nominal_scale


def errors_sensitivity(fmu_dir: Path, table: ImpedanceTable, walker: str, params: dict[str, float] | None = None,
                       cycles: int = 6, workers: int = 1, executor: LocalExecutor | None = None) -> np.ndarray:
    """The errors' (prosthesis minus intact) joint sensitivity J (8, 12) about ``table``, from the training
    session's 24 walks of ``cycles`` cycles each (bounded steps at the safe envelope's edges), as
    :func:`kneecosim.training.train_policy` writes it into ``reference.joint_prior``."""
    measure = walk_features(fmu_dir, cycles, params or None, against_intact=True, walker=walker)
    return measure_sensitivity(measure, table, workers, executor).sensitivity().reshape(8, 12)


def of_model(J: np.ndarray, config: TuningConfig | None = None) -> Controllability:
    """:func:`~kneecosim.tuner.reference.controllability` of ``J`` (8, 12) with ``config``'s weights and discount."""
    cfg = config or TuningConfig()
    return controllability(J, cfg.Rx, cfg.Ru, cfg.gamma)


def exploration_effect(J: np.ndarray, table: ImpedanceTable, config: TuningConfig | None = None) -> np.ndarray:
    """The SD of each of the 8 errors [in its tolerance] that the tuner's exploration causes about ``table``: the
    exploration's table offset (independent draws of ``config.exploration``, fractions of ``table``'s K and B and
    degrees of θe, :func:`~kneecosim.tuner.tuning.nominal_scale`) through ``J`` (8, 12; errors per action unit),
    ``sqrt(Σ_j (J_ij σ_j)²) / tol_i``; the errors in the order STF, STE, SWF, SWE, each peak then duration."""
    cfg = config or TuningConfig()
    sd = nominal_scale(cfg.exploration, tuple(map(tuple, table.values))).ravel()
    tol = np.tile([cfg.tol_peak_deg, cfg.tol_duration_pct], 4)
    return np.sqrt(((np.asarray(J) * sd[None, :]) ** 2).sum(axis=1)) / tol


HALVING_CAP = 5.0
""":func:`halving_trial_lengths`' largest value [trial lengths]: a mode that no gain moves, or a table about which a
walk falls, costs this, not infinity (a search's score term)."""


def halving_trial_lengths(fmu_dir: Path, table: ImpedanceTable, walker: str, params: dict[str, float] | None = None,
                          workers: int = 2, executor: LocalExecutor | None = None) -> float:
    """The slowest controllable error mode's halving time about ``table`` under the optimal joint gain, in trial
    lengths (``TuningConfig().max_updates`` updates), at most :data:`HALVING_CAP`: the searches' controllability
    term, from :func:`errors_sensitivity`'s 24 walks."""
    cfg = TuningConfig()
    try:
        J = errors_sensitivity(fmu_dir, table, walker, params, workers=workers, executor=executor)
    except RuntimeError:  # a walk fell (or the co-simulation refused a step): nothing to control about it
        return HALVING_CAP
    if not np.all(np.isfinite(J)):  # a walk without a whole cycle
        return HALVING_CAP
    return min(of_model(J, cfg).halving_updates() / cfg.max_updates, HALVING_CAP)


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.controllability", description=__doc__.split("\n")[0])
    ap.add_argument("--policy", type=Path, help="a policy file: its joint prior's J (no walks)")
    ap.add_argument("--walker", default="walker_feet", choices=walkers())
    ap.add_argument("--params", default="{}", help="walker FMU parameters: a JSON object (SI), @file or subject:NAME")
    ap.add_argument("--table", type=Path, help="the impedance table the 24 walks are about (default: the nominal)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    args = ap.parse_args(argv)
    if args.policy is not None:
        prior = joint_prior_from_extras(Policy.extras(args.policy), f"policy file {args.policy}")
        if prior is None:
            raise SystemExit(f"controllability: error: policy file {args.policy} holds no joint prior (train it again "
                             "with kneecosim train-policy)")
        J = np.asarray(prior[0])
        training = Policy.extras(args.policy).get("training", {})
        table = (ImpedanceTable.from_json(training["nominal"]) if "nominal" in training
                 else walker_model(training.get("walker", args.walker)).nominal)
    else:
        params = parse_parameters(args.params, args.walker)
        table = ImpedanceTable.load(args.table) if args.table else nominal_for(args.walker, params)
        J = errors_sensitivity(args.fmu_dir, table, args.walker, params, workers=args.workers)
    c = of_model(J)
    print("singular values of J R_u^(-1/2):", np.array2string(c.singular_values, precision=3, suppress_small=True))
    print("closed-loop moduli of the optimal gain:", np.array2string(c.contraction, precision=3, suppress_small=True))
    print(f"updates for the slowest controllable mode to halve: {c.halving_updates():.1f}")
    effect = exploration_effect(J, table)
    print("errors' SD from the exploration, in tolerances (STF, STE, SWF, SWE; peak, duration):",
          np.array2string(effect, precision=2), f"RMS {np.sqrt(np.mean(effect ** 2)):.2f}")


if __name__ == "__main__":
    main()
