"""``kneecosim tune --mode human``: one trial of the human-experiment protocol (:mod:`kneecosim.human_mode`)
into a one-trial batch folder, with its protocol file and the paper's Fig. 4 report
(:mod:`kneecosim.report_human`)."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path

from kneecosim.batch import run_batch
from kneecosim.batch_config import load_batch_config
from kneecosim.files import read_json, write_json_atomic
from kneecosim.human_mode import (
    HUMAN_TUNING,
    PROTOCOL_FILE,
    HumanProtocol,
    human_trial,
    subject_speed,
    treadmill_parameters,
    walker_parameter_names,
)
from kneecosim.report_human import human_summary, write_human_report
from kneecosim.trial_store import batch_verdict, cause_line, read_trial, trial_path


def _check_protocol_file(out_dir: Path, record: dict) -> None:
    """A folder may only be resumed with the same protocol (the batch's own check covers the rest)."""
    path = out_dir / PROTOCOL_FILE
    if path.exists():
        old = read_json(path, "human protocol file")
        if old != record:
            raise ValueError(f"{path} holds another human protocol ({old}); use another folder")


def cli_tune_human(args: argparse.Namespace, policy: Callable[[], Path]) -> int:
    """``kneecosim tune --mode human``: one human-mode trial into a one-trial batch folder ``args.out``,
    with ``human_protocol.json`` and the Fig. 4 report (:mod:`kneecosim.report_human`). ``policy`` gives the
    initial policy's file; it is called once the subject and the treadmill have been checked (it may
    run a training session)."""
    speed = subject_speed(args.subject) if args.treadmill_speed is None else args.treadmill_speed
    fmu_dir = Path(args.fmus)
    belt = treadmill_parameters(speed, walker_parameter_names(fmu_dir / "walker.fmu"))
    tuning = HUMAN_TUNING if args.max_updates is None else dataclasses.replace(HUMAN_TUNING,
                                                                               max_updates=args.max_updates)
    protocol = HumanProtocol(tuning=tuning, treadmill_speed=speed)
    config = load_batch_config(None, trials=1, seed=args.seed, policy=policy(), fmu_dir=fmu_dir, spread=protocol.spread,
                               tuner=getattr(args, "tuner", None),
                               actuator=args.actuator, initial_impedance=args.initial_impedance, tuning=tuning,
                               nominal_impedance=getattr(args, "nominal_impedance", None),
                               subject=args.subject, walker_parameters=belt)
    out = Path(args.out)
    record = protocol.record() | {"subject": args.subject}
    record = _json_record(record)
    _check_protocol_file(out, record)
    trial_fn = functools.partial(human_trial, protocol=protocol, verbose=True)
    summary = run_batch(out, config, workers=1, trial_fn=trial_fn, progress=False, wait=args.wait)
    write_json_atomic(out / PROTOCOL_FILE, record)
    row = summary.iloc[0]
    print(f"human mode, subject {args.subject}, treadmill {speed:g} m/s: trial {int(row['trial'])} "
          f"(seed {int(row['seed'])}): {row['status']} - {row['reason']}")
    report = write_human_report(out)
    print(human_summary(read_trial(trial_path(out, int(row["trial"]))), tuning, args.subject))
    print(f"report: {report}")
    code, _ = batch_verdict(summary)
    if code:
        print(f"kneecosim tune: error: trial {row['status']}: {cause_line(row['reason'])}", file=sys.stderr)
    return code


def _json_record(record: dict) -> dict:
    """``record`` as it reads back from JSON (tuples as lists), so a stored one compares equal."""
    return json.loads(json.dumps(record))
