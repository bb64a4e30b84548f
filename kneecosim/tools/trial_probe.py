"""Probe tuning trials on a walker: their outcome under other FSM thresholds, and a trace of one trial's signals.

The diagnosis of ``docs/walker-feet-study.md`` comes from these two views:

- ``python -m kneecosim.tools.trial_probe outcomes --seeds 0,1,2,3 --grf-on 60 --load-swing 25`` runs the
  paper's trial (``kneecosim.trial.run_trial``) for each seed with the prosthesis FSM's heel-strike and toe-off
  load thresholds [N] set, and prints how each ended;
- ``python -m kneecosim.tools.trial_probe trace --seed 0 --from 8.7 --to 10.2`` runs one trial and prints every
  50 ms of it: knees, hips and ankles [deg], both feet's vertical forces [N], both FSM phases, pelvis height
  [m] and trunk pitch [deg], and the actuator's torque [N·m] and saturation flag;
- ``python -m kneecosim.tools.trial_probe fixed --params '{"track_wait": 0.53}' --set SWE.theta_e=2`` walks the
  walker's nominal table (``--set PHASE.K|B|theta_e=VALUE``: entries replaced, SI but θe in degrees) fixed for 8
  cycles after the tuner's warm-up, with walker FMU parameters ``--params``, and prints the mean mirror errors
  (:func:`kneecosim.tools.mirror_errors.mirror_errors`) and each foot's largest vertical force [BW].
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kneecosim import signals as S
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walkers
from kneecosim.tools.parameters import add_param_option, nominal_for, parameters_of
from kneecosim.trial import run_trial
from kneecosim.tuner.fsm import FSMThresholds
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.joint_learner import joint_prior_from_extras
from kneecosim.tuner.tuners import check_tuner_name, rule_factory
from kneecosim.tuner.tuning import Policy

TRACE = (S.HIP_R, S.HIP_L, S.ANKLE_R, S.ANKLE_L, S.PELVIS_TY, S.PELVIS_TILT, S.ACTUATOR_KNEE_TORQUE,
         S.ACTUATOR_SATURATED)
"""Signals a trace records besides the trial's own (:data:`kneecosim.trial.SIGNALS`)."""


def run(fmu_dir: Path, seed: int, walker: str, policy: Policy, thresholds: FSMThresholds,
        trace: bool = False, params: dict[str, float] | None = None,
        tuner: str = "policy-iteration", nominal: ImpedanceTable | None = None, joint_prior: tuple | None = None,
        ) -> tuple[dict, dict[str, np.ndarray] | None]:
    """One trial's summary row and (``trace``) its whole record, with the FSM's ``thresholds`` and walker FMU
    parameters ``params`` (SI; the initial table drawn, and the trust region scaled, about :func:`nominal_for`),
    tuned by ``tuner`` (:func:`kneecosim.tuner.tuners.rule_factory`; the joint learner starts from ``joint_prior``,
    None: without one). ``nominal``: the table the initial draw and the trust region are about, instead of the
    intact knee's rows."""
    nominal = nominal if nominal is not None else nominal_for(walker, params or {})
    rule = None if tuner == "policy-iteration" else rule_factory(tuner, policy, joint_prior=joint_prior)
    result = run_trial(fmu_dir, seed, policy=policy, rule=rule, walker=walker, nominal=nominal,
                       walker_parameters=params or None,
                       thresholds=thresholds, extra_signals=TRACE if trace else ())
    return result.summary, result.record


def print_trace(r: dict[str, np.ndarray], t0: float, t1: float) -> None:
    """Every 50 ms of a record from ``t0`` to ``t1`` [s] (units as the module docstring)."""
    d = np.degrees
    t = r["time"]
    for tt in np.arange(t0, t1, 0.05):
        i = min(int(np.searchsorted(t, tt)), len(t) - 1)
        print(f"{t[i]:6.2f}  knee {d(r[S.KNEE_R][i]):6.1f} {d(r[S.KNEE_L][i]):6.1f}  "
              f"hip {d(r[S.HIP_R][i]):6.1f} {d(r[S.HIP_L][i]):6.1f}  "
              f"ankle {d(r[S.ANKLE_R][i]):6.1f} {d(r[S.ANKLE_L][i]):6.1f}  "
              f"grf {r[S.GRF_R_Y][i]:6.0f} {r[S.GRF_L_Y][i]:6.0f}  "
              f"phase {r[S.CONTROLLER_PHASE][i]:.0f} {r[S.INTACT_PHASE_PHASE][i]:.0f}  "
              f"pelvis {r[S.PELVIS_TY][i]:.3f} m, {d(r[S.PELVIS_TILT][i]):6.1f}  "
              f"torque {r[S.ACTUATOR_KNEE_TORQUE][i]:7.1f} sat {r[S.ACTUATOR_SATURATED][i]:.0f}")


def table_with(nominal: ImpedanceTable, settings: list[str]) -> ImpedanceTable:
    """``nominal`` with entries replaced by ``PHASE.COLUMN=VALUE`` settings (COLUMN K [N·m/rad], B [N·m·s/rad] or
    theta_e [deg]); a clear error naming a malformed setting."""
    values = nominal.values.copy()
    columns = ("K", "B", "theta_e")
    for item in settings:
        name, _, value = item.partition("=")
        phase, _, column = name.partition(".")
        if phase not in PHASES or column not in columns or not value:
            raise SystemExit(f"--set {item!r} must be PHASE.COLUMN=VALUE with PHASE in {', '.join(PHASES)} and "
                             f"COLUMN in {', '.join(columns)}")
        v = float(value)
        values[PHASES.index(phase), columns.index(column)] = np.radians(v) if column == "theta_e" else v
    return ImpedanceTable(values)


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.trial_probe", description=__doc__.split("\n")[0])
    ap.add_argument("view", choices=("outcomes", "trace", "fixed"))
    ap.add_argument("--walker", choices=walkers(), default="walker_feet")
    ap.add_argument("--seeds", default="0,1,2,3", help="outcomes: comma-separated trial seeds")
    ap.add_argument("--seed", type=int, default=0, help="trace: the trial's seed")
    ap.add_argument("--from", dest="t0", type=float, default=0.0, help="trace: from [s]")
    ap.add_argument("--to", dest="t1", type=float, default=5.0, help="trace: to [s]")
    defaults = FSMThresholds()
    ap.add_argument("--grf-on", type=float, default=defaults.grf_on, help="heel-strike load [N]")
    ap.add_argument("--load-swing", type=float, default=defaults.load_swing, help="toe-off load [N]")
    ap.add_argument("--policy", default="build/policy.json", help="policy file, or zero")
    ap.add_argument("--tuner", default="policy-iteration", type=check_tuner_name,
                    help="outcomes, trace: the tuner (kneecosim.tuner.tuners)")
    ap.add_argument("--prior", action="store_true", help="outcomes, trace: the joint learner starts from the policy "
                                                          "file's joint prior (default: without a prior)")
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    ap.add_argument("--params", default="{}", help="walker FMU parameters: a JSON object (SI), @file (a gait "
                                                   "search's result) or subject:NAME (a walker_feet subject); the "
                                                   "nominal table follows its knee rows")
    ap.add_argument("--set", action="append", default=[], help="fixed: PHASE.COLUMN=VALUE (θe in degrees)")
    ap.add_argument("--nominal", type=Path, help="an impedance table file (kneecosim's JSON): outcomes and trace draw "
                                                 "the initial table and scale the trust region about it, fixed walks "
                                                 "it, instead of the intact knee's rows")
    add_param_option(ap)
    args = ap.parse_args(argv)
    params = parameters_of(args)
    nominal = ImpedanceTable.load(args.nominal) if args.nominal else None  # read once, for every trial
    if args.view == "fixed":
        from kneecosim.tools.mirror_errors import mirror_errors

        table = table_with(nominal if nominal is not None else nominal_for(args.walker, params), args.set)
        e = mirror_errors(args.fmu_dir, table, args.walker, cycles=8, walker_parameters=params or None)
        if e.mean is None:
            print("fell (or the co-simulation refused a step) within 8 cycles")
            return
        print(f"largest vertical force: prosthesis {e.peak_grf_bw[0]:.2f} BW, intact {e.peak_grf_bw[1]:.2f} BW "
              f"({e.cycles} paired cycles); the prosthesis heel strikes at {100 * e.strike_phase:.1f} % of the intact "
              f"stride; the intact foot leaves {1000 * e.double_support_s[0]:.0f} ms after it, the prosthesis foot "
              f"{1000 * e.double_support_s[1]:.0f} ms after the intact heel strike; STF lasts "
              f"{1000 * e.stance_flexion_s[0]:.0f} ms on the prosthesis, {1000 * e.stance_flexion_s[1]:.0f} ms intact")
        for k, ph in enumerate(PHASES):
            print(f"  {ph}  ΔP {e.mean[k, 0]:+6.2f}°  ΔD {e.mean[k, 1]:+6.2f} %")
        return
    thresholds = FSMThresholds(grf_on=args.grf_on, load_swing=args.load_swing)
    policy = Policy(np.zeros((4, 3, 2))) if args.policy == "zero" else Policy.load(args.policy)
    prior = None
    if args.prior:
        if args.policy == "zero":
            raise SystemExit("trial_probe: error: --prior needs a policy file (--policy), not zero")
        prior = joint_prior_from_extras(Policy.extras(args.policy), f"policy file {args.policy}")
    if args.view == "outcomes":
        for seed in (int(s) for s in args.seeds.split(",") if s):
            summary, _ = run(args.fmu_dir, seed, args.walker, policy, thresholds, params=params, tuner=args.tuner,
                             nominal=nominal, joint_prior=prior)
            print(f"seed {seed}: {summary['status']} after {summary['gait_cycles']} gait cycles: "
                  f"{summary['reason'].splitlines()[0] if summary['reason'] else ''}", flush=True)
    else:
        summary, record = run(args.fmu_dir, args.seed, args.walker, policy, thresholds, trace=True, params=params,
                              tuner=args.tuner, nominal=nominal, joint_prior=prior)
        reason = summary["reason"].splitlines()[0] if summary["reason"] else ""
        print(f"seed {args.seed}: {summary['status']}: {reason}")
        print_trace(record, args.t0, args.t1)


if __name__ == "__main__":
    from kneecosim.cosim.component import ComponentError

    try:
        main()
    except (ComponentError, ValueError, OSError) as exc:  # a bad parameter, table or file: one line, no traceback
        raise SystemExit(f"trial_probe: {exc}") from None
