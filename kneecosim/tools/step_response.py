"""How the tuner's errors answer a table change, cycle by cycle: walk a table fixed until the gait settles, change one
entry, and print each following cycle's feature errors (prosthesis minus its intact partner) less their mean over
the settled cycles before the change. ``docs/learning.md`` §8 has what it measured.

``python -m kneecosim.tools.step_response --walker walker --entry STE.K --factor 1.3``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walkers
from kneecosim.tools.parameters import nominal_for, parse_parameters
from kneecosim.trial import GaitCycles
from kneecosim.tuner.features import feature_errors
from kneecosim.tuner.impedance import ImpedanceTable

COLUMNS = ("K", "B", "theta_e")


def step_response(fmu_dir: Path, table: ImpedanceTable, changed: ImpedanceTable, walker: str,
                  params: dict[str, float] | None = None, before: int = 6, after: int = 8) -> np.ndarray:
    """The errors (``after`` × 8: STF..SWE, peak [deg] and duration [%]) of the ``after`` cycles after ``table`` is
    replaced by ``changed``, less their mean over the ``before`` cycles before it (the tuner's warm-up first); NaN
    where a cycle had no intact partner."""
    gait = GaitCycles(fmu_dir, table, walker=walker, walker_parameters=params or None)
    try:
        gait.warm_up()
        rows = []
        for k in range(before + after):
            if k == before:
                gait.apply(changed)
            pair = gait.next_cycle()
            rows.append(np.column_stack(feature_errors(pair.prosthesis, pair.intact)).reshape(-1) if pair is not None
                        else np.full(8, np.nan))
    finally:
        gait.close()
    errors = np.array(rows)
    return errors[before:] - np.nanmean(errors[:before], axis=0)


def parse_entry(text: str) -> tuple[int, int]:
    """``PHASE.COLUMN`` (e.g. ``SWE.B``) as (phase, column) indices; a ValueError naming what is allowed."""
    phase, _, column = text.partition(".")
    if phase not in PHASES or column not in COLUMNS:
        raise ValueError(f"--entry {text!r} must be PHASE.COLUMN with PHASE one of {', '.join(PHASES)} and COLUMN one "
                         f"of {', '.join(COLUMNS)}")
    return PHASES.index(phase), COLUMNS.index(column)


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.step_response", description=__doc__.split("\n")[0])
    ap.add_argument("--walker", default="walker", choices=walkers())
    ap.add_argument("--params", default="{}", help="walker FMU parameters: a JSON object (SI), @file or subject:NAME")
    ap.add_argument("--table", type=Path, help="the impedance table walked (default: the walker's nominal)")
    ap.add_argument("--entry", required=True, help="the entry changed, PHASE.COLUMN (e.g. SWE.B)")
    ap.add_argument("--factor", type=float, default=1.3, help="what the entry is multiplied by (default: 1.3)")
    ap.add_argument("--before", type=int, default=6, help="settled cycles measured before the change (default: 6)")
    ap.add_argument("--after", type=int, default=8, help="cycles printed after it (default: 8)")
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    args = ap.parse_args(argv)
    entry = parse_entry(args.entry)
    check_number("--factor", args.factor, 0.0, low_open=True)
    check_int("--before", args.before, 1, 100)
    check_int("--after", args.after, 1, 100)
    params = parse_parameters(args.params, args.walker)
    table = ImpedanceTable.load(args.table) if args.table else nominal_for(args.walker, params)
    values = table.values.copy()
    values[entry] *= args.factor
    response = step_response(args.fmu_dir, table, ImpedanceTable(values), args.walker, params, args.before,
                             args.after)
    print(f"{args.entry} × {args.factor:g} on {args.walker}: each cycle's errors less their settled mean before it")
    print("cycle  " + "  ".join(f"{p} ΔP [deg]  {p} ΔD [%]" for p in PHASES))
    for k, row in enumerate(response, 1):
        print(f"{k:5d}  " + "  ".join(f"{row[2 * i]:+12.2f}  {row[2 * i + 1]:+10.2f}" for i in range(4)))


if __name__ == "__main__":
    main()
