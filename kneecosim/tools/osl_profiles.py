"""The Open Source Leg example's prosthesis knee against kneecosim's own FSM-IC on the same subject and table.

``examples/osl_knee_fsm.py`` (the SDK's state machine at 200 Hz, without kneecosim's feed-forward of the actuator)
writes ``knee_angles.csv`` and ``summary.json``. This walks kneecosim's FSM-IC (``kneecosim.walk.walk``) on the
subject and the impedance table that walk was served, for as many cycles, at the controller rates and compensation
settings asked, and compares the mean knee profiles over the gait cycle. Every profile is cut the same way: from
the prosthesis foot's heel strikes (the project's heel-strike rule) at the example's own heel-strike threshold
(8 % of the body weight), the first cycle left out. ``docs/osl.md`` has what it measured.

``python -m kneecosim.tools.osl_profiles results/osl_example``
"""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim import signals as S
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import load_subject
from kneecosim.tuner.features import heel_strike_times
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.walk import walk

HEEL_STRIKE_BW = 0.08
"""The example's heel-strike threshold (``LOAD_ESTANCE``) as a fraction of the body weight."""
G = 9.81
SETTINGS = ((100.0, True), (100.0, False), (200.0, False))
"""(controller rate [Hz], compensation) of the FSM-IC walks compared by default: kneecosim's own, the same without
the actuator's feed-forward, and that at the example's rate."""


@dataclass(frozen=True)
class Profiles:
    """Knee flexion [deg] over the normalised gait cycle: ``cycles`` × 101, from heel strike to heel strike."""

    label: str
    cycles: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        """The mean profile (101) [deg]."""
        return self.cycles.mean(axis=0)

    @property
    def swing_peak(self) -> float:
        """The cycles' mean largest flexion [deg]."""
        return float(self.cycles.max(axis=1).mean())


def cycle_profiles(t: np.ndarray, knee_deg: np.ndarray, load_n: np.ndarray, threshold_n: float,
                   points: int = 101) -> np.ndarray:
    """``knee_deg`` on ``points`` instants of each cycle between consecutive heel strikes, where ``load_n`` (the
    foot's vertical force, compression positive [N]) rises through ``threshold_n`` by the project's one heel-strike
    rule (:func:`kneecosim.tuner.features.heel_strike_times`); the first cycle (from the start) is left out:
    cycles × points."""
    strikes = heel_strike_times(t, load_n, threshold_n)
    rows = [np.interp(np.linspace(a, b, points), t, knee_deg) for a, b in zip(strikes[:-1], strikes[1:], strict=True)]
    return np.array(rows[1:]).reshape(-1, points)


def read_example(folder: Path) -> tuple[dict, Profiles]:
    """The example's ``summary.json`` and its prosthesis knee's profiles from ``knee_angles.csv`` (its load cell
    reads compression negative)."""
    summary = json.loads((folder / "summary.json").read_text())
    with open(folder / "knee_angles.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in rows])
    knee = np.array([float(r["knee_deg"]) for r in rows])
    load = -np.array([float(r["loadcell_fz_n"]) for r in rows])
    threshold = HEEL_STRIKE_BW * summary["body_mass_kg"] * G
    return summary, Profiles("the example: the SDK's state machine, 200 Hz, no compensation",
                             cycle_profiles(t, knee, load, threshold))


def fsm_profiles(summary: dict, fmu_dir: Path, rate_hz: float, compensation: bool) -> Profiles:
    """kneecosim's FSM-IC on the example's subject and table for its cycles, at ``rate_hz`` [Hz]."""
    table = ImpedanceTable(np.array([summary["nominal"][p] for p in PHASES]))
    walker = "walker_feet" if summary["walker_segments"] == 7 else "walker"
    result = walk(fmu_dir, summary["cycles"], table, walker_parameters=load_subject(summary["subject"], walker),
                  compensation=compensation, controller_step=1.0 / rate_hz, walker=walker)
    ts = result.timeseries
    threshold = HEEL_STRIKE_BW * summary["body_mass_kg"] * G
    return Profiles(f"kneecosim's FSM-IC, {rate_hz:g} Hz, compensation {'on' if compensation else 'off'}",
                    cycle_profiles(ts["time"].to_numpy(), np.rad2deg(ts[S.KNEE_R].to_numpy()),
                                   ts[S.GRF_R_Y].to_numpy(), threshold))


def rms(a: Profiles, b: Profiles) -> float:
    """RMS [deg] of the difference of two mean profiles."""
    return float(np.sqrt(np.mean((a.mean - b.mean) ** 2)))


def compare(folder: Path, fmu_dir: Path = DEFAULT_FMU_DIR,
            settings: tuple[tuple[float, bool], ...] = SETTINGS) -> list[Profiles]:
    """The example's profiles (first), then the FSM-IC's at each of ``settings``."""
    summary, example = read_example(folder)
    return [example, *(fsm_profiles(summary, fmu_dir, rate, comp) for rate, comp in settings)]


def main(argv: list[str] | None = None) -> None:  # noqa: D103
    ap = argparse.ArgumentParser(prog="python -m kneecosim.tools.osl_profiles", description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path, help="the example's --out folder (knee_angles.csv, summary.json)")
    ap.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    args = ap.parse_args(argv)
    profiles = compare(args.folder, args.fmu_dir)
    for p in profiles:
        print(f"{p.label:60s} {len(p.cycles):3d} cycles, swing peak {p.swing_peak:6.2f} deg")
    print("RMS of the mean profiles' differences [deg], in the order above:")
    for a in profiles:
        print("  " + " ".join(f"{rms(a, b):6.2f}" for b in profiles))


if __name__ == "__main__":
    main()
