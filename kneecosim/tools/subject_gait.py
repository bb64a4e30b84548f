"""The gait of the 7-segment walker's virtual subjects (``walker = "walker_feet"`` in ``models/subjects``: the
transfemoral amputees): each walks with the nominal prosthesis, and one table gives whether it fell, its
speed and cadence, each side's stance share and step length, their asymmetry indices against the ranges
published for transfemoral gait with a microprocessor or powered knee (:data:`PUBLISHED_RANGES`,
``docs/amputee-subjects.md``), and the intact leg's normative measures.

``python -m kneecosim.tools.subject_gait [NAME ...] [--cycles 100]`` (every walker_feet subject by default).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim.files import write_json_atomic
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.tools.gait_search import (
    FEET_RECORD,
    GaitRunner,
    NormativeMeasures,
    Trial,
    nominal_from_params,
    normative_measures,
)
from kneecosim.tools.parameters import parse_parameters
from kneecosim.tuner.gait_events import stance_entries

GRAVITY = 9.81
"""[m/s²]"""
SKIP, COUNT = 3, 20
"""Intact cycles left out at the start (the start-up transient) and measured after them, as the normative
table of ``gait_search normative`` does."""


@dataclass(frozen=True)
class Range:
    """A published range of a gait measure: ``low``–``high`` in ``unit``, and where it comes from."""

    low: float
    high: float
    unit: str
    source: str

    def contains(self, x: float) -> bool:
        return math.isfinite(x) and self.low <= x <= self.high


PUBLISHED_RANGES: dict[str, Range] = {
    "speed": Range(1.1, 1.5, "m/s", "self-selected speed with a microprocessor knee, 1.30 ± 0.10 m/s (Segal et "
                   "al. 2006), mean ± 2 SD"),
    "stance_share_prosthesis": Range(58.0, 63.0, "%", "prosthetic-side stance, % of its cycle: as able-bodied "
                                     "walkers' (Petersen et al. 2010), whose band is normative_gait.py's"),
    "stance_si": Range(-20.0, 0.0, "%", "stance symmetry index: the intact stance the longer (Petersen et al. "
                       "2010; Cutti et al. 2018); -20 % a plausibility bound, not a published one"),
    "step_si": Range(0.0, 20.0, "%", "step-length symmetry index: the prosthetic step the longer (Vanicek et al. "
                     "2007), nearly symmetric with a microprocessor knee (Segal et al. 2006); 20 % a plausibility "
                     "bound"),
}
"""The ranges each transfemoral subject must fall in (``docs/amputee-subjects.md`` gives the sources in full).
Symmetry index SI = 100·(P − I)/((P + I)/2) [%], P the prosthetic side's value, I the intact side's."""


def symmetry_index(prosthesis: float, intact: float) -> float:
    """100·(P − I)/((P + I)/2) [%]: 0 symmetric, positive the prosthetic side's the larger."""
    return 100.0 * (prosthesis - intact) / (0.5 * (prosthesis + intact))


@dataclass(frozen=True)
class SubjectGait:
    """One subject's walk: fall, speed [m/s], cadence [steps/min], each side's stance share [% of its own
    cycle] and step length [m] (the foot that strikes ahead of the other, at its heel strike), their
    symmetry indices [%] (:func:`symmetry_index`), and the intact leg's normative measures."""

    name: str
    mass: float
    """[kg], with the prosthesis"""
    cycles: int
    fallen: bool
    fall_time: float
    speed: float
    cadence: float
    stance_share_prosthesis: float
    stance_share_intact: float
    step_prosthesis: float
    step_intact: float
    normative: NormativeMeasures

    @property
    def stance_si(self) -> float:
        return symmetry_index(self.stance_share_prosthesis, self.stance_share_intact)

    @property
    def step_si(self) -> float:
        return symmetry_index(self.step_prosthesis, self.step_intact)

    def value(self, name: str) -> float:
        """A measure of :data:`PUBLISHED_RANGES` by name."""
        return float(getattr(self, name))

    def in_ranges(self) -> dict[str, bool]:
        """Which published ranges the walk falls in (a fall fails them all)."""
        return {k: (not self.fallen) and r.contains(self.value(k)) for k, r in PUBLISHED_RANGES.items()}


def side_measures(trial: Trial, skip: int = SKIP, count: int = COUNT) -> dict[str, float]:
    """Each side's stance share [%] (the human FSM's STF and STE over its own heel-strike-to-heel-strike
    cycles) and step length [m] (its foot ahead of the other's at its heel strike, the feet at the mean of
    their heel and ball spheres), over the window of intact cycles ``skip`` … ``skip + count`` (NaN if the
    walk is shorter)."""
    s = trial.signals
    left = stance_entries(s["human_phase_l"])[skip:skip + count + 1]
    out = {k: math.nan for k in ("stance_share_prosthesis", "stance_share_intact", "step_prosthesis",
                                 "step_intact")}
    if len(left) < 2:
        return out
    lo, hi = left[0], left[-1]
    for side, other, key in (("r", "l", "prosthesis"), ("l", "r", "intact")):
        ph = s[f"human_phase_{side}"]
        strikes = stance_entries(ph)
        strikes = strikes[(strikes >= lo) & (strikes <= hi)]
        if len(strikes) < 2:
            continue
        out[f"stance_share_{key}"] = 100.0 * float(np.mean([np.mean(ph[a:b] <= 1)
                                                            for a, b in zip(strikes[:-1], strikes[1:], strict=True)]))
        out[f"step_{key}"] = float(np.mean(s[f"foot_{side}_x"][strikes] - s[f"foot_{other}_x"][strikes]))
    return out


def walk_subject(runner: GaitRunner, name: str, cycles: int = 100, overrides: dict[str, float] | None = None,
                 parameters: dict[str, float] | None = None, t_max: float | None = None) -> SubjectGait:
    """Walk walker_feet subject ``name`` (:func:`~kneecosim.models.subjects.read_subject`) ``cycles``
    prosthesis cycles (or ``t_max`` [s]) with the nominal prosthesis (the subject's intact knee rows,
    :func:`~kneecosim.tools.gait_search.nominal_from_params`). ``parameters``: over the file's
    ``[parameters]`` (for the reference body, scaled as the file's are); ``overrides``: FMU values over
    the result (a start state, say)."""
    from kneecosim.models.subjects import read_subject

    subject = read_subject(name, walker="walker_feet", overrides=parameters)
    params = dict(subject.parameters) | dict(overrides or {})
    trial = runner.run(params, nominal_from_params(params, feet=True), cycles=cycles, t_max=t_max,
                       record=(*FEET_RECORD, "foot_r_x", "foot_l_x"))
    trial.body_weight = subject.mass * GRAVITY
    nm = normative_measures(trial, skip=SKIP, count=COUNT)
    sides = side_measures(trial)
    return SubjectGait(subject.name, subject.mass, trial.cycles, trial.fallen, trial.fall_time,
                       nm.values["speed"], nm.values["cadence"], normative=nm, **sides)


def _is_start(name: str) -> bool:
    return name.endswith("_0") or name.startswith("human_phase_")


def subject_start(runner: GaitRunner, name: str, steps: int = 5, settle: int = 20,
                  parameters: dict[str, float] | None = None, log=None, partial: bool = False) -> dict[str, float]:
    """The prosthesis heel strike of subject ``name``'s own limit cycle, as start parameters (its file's
    ``[start]``): the heel strike after ``2·settle`` cycles from the file's own start (the FMU's default
    start scaled to the subject, or its ``[start]``), as ``walker.py``'s start was found; if that walk falls,
    a continuation from the FMU's defaults (whose start is on their limit cycle) to the subject's parameters
    in ``steps`` equal steps, each walking ``settle`` cycles from the previous one's heel strike
    (:func:`~kneecosim.tools.gait_search.limit_cycle_start`). A :class:`RuntimeError` says at which step the
    walk fell (``partial``: the last step's start that did not fall, instead)."""
    from kneecosim.models.subjects import read_subject
    from kneecosim.tools.gait_search import limit_cycle_start

    own = dict(read_subject(name, walker="walker_feet", overrides=parameters).parameters)
    try:
        return limit_cycle_start(runner, own, settle=2 * settle)
    except RuntimeError:
        if log is not None:
            log(f"{name}: fell from its own start; a continuation from the defaults")
    target = {k: v for k, v in own.items() if not _is_start(k)}
    start: dict[str, float] = {}
    for a in np.linspace(0.0, 1.0, steps + 1)[1:]:
        p = {k: runner.defaults[k] + a * (v - runner.defaults[k]) for k, v in target.items()}
        try:
            start = limit_cycle_start(runner, p | start, settle=settle)
        except RuntimeError as exc:
            if partial:
                if log is not None:
                    log(f"{name}: fell at {100 * a:.0f} % of the way; the last limit cycle's start")
                return start
            raise RuntimeError(f"subject {name}: at {100 * a:.0f} % of the way from the defaults: {exc}") from exc
        if log is not None:
            log(f"{name}: {100 * a:.0f} % of the way, on a limit cycle")
    return start


def start_table(start: dict[str, float]) -> str:
    """``start`` as a subject file's ``[start]`` table (6 significant digits)."""
    return "[start]\n" + "".join(f"{k} = {v:.6g}\n" for k, v in start.items())


def subject_cost(g: SubjectGait, t_end: float) -> float:
    """A search's cost of one walk (lower is better): a fall 30 to 50 (less the longer it walked), plus
    ``4·log(1 + Σ v²)``, ``v`` each published range's miss over :data:`COST_SCALES` and each intact-leg
    normative band's over :data:`~kneecosim.tools.gait_search.NORMATIVE_SCALES` (an unmeasured one 5)."""
    from kneecosim.models.normative_gait import BANDS
    from kneecosim.tools.gait_search import NORMATIVE_SCALES

    cost = 30.0 + 20.0 * (1.0 - min(1.0, g.fall_time / t_end)) if g.fallen else 0.0
    dev = 0.0
    for k, r in PUBLISHED_RANGES.items():
        x = g.value(k)
        dev += 25.0 if not math.isfinite(x) else (max(r.low - x, 0.0, x - r.high) / COST_SCALES[k]) ** 2
    for b in BANDS:
        x = g.normative.values[b.name]
        dev += 25.0 if not math.isfinite(x) else (max(b.low - x, 0.0, x - b.high) / NORMATIVE_SCALES[b.name]) ** 2
    return cost + 4.0 * math.log1p(dev)


COST_SCALES = {"speed": 0.05, "stance_share_prosthesis": 1.0, "stance_si": 2.0, "step_si": 3.0}
"""How far outside a published range a measure must be to cost 1 (squared), in the range's unit: the
published ranges weigh more than the intact leg's normative bands."""

SUBJECT_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "v_target": (0.9, 1.7),
    "hip_swing_K": (200.0, 1000.0),
    "hip_swing_B": (10.0, 90.0),
    "hip_swing_theta_d0": (0.2, 0.8),
    "hip_swf_offset": (0.0, 0.7),
    "c_v": (0.0, 1.0),
    "trunk_K": (500.0, 2000.0),
    "trunk_B": (50.0, 300.0),
    "hip_preswing_K": (0.0, 200.0),
    "hip_preswing_theta": (0.0, 0.8),
    "prosthesis_ankle_K": (200.0, 700.0),
    "prosthesis_ankle_B": (0.0, 10.0),
}
"""A subject's own human parameters a targeted search may set (units of ``FEET_PARAMETERS``, for the
reference body as a subject file states them): the speed target, the swing and pre-swing hip servos, the
trunk balance and the prosthetic foot. ``hip_r_strength`` is not among them: it is the subject's impairment."""


def search_subject(runner: GaitRunner, name: str, start: dict[str, float], iterations: int, t_end: float = 20.0,
                   sigma: float = 0.15, seed: int = 0, out: Path | None = None, log=print) -> dict[str, float]:
    """CMA-ES (:func:`~kneecosim.tools.cma.cma_search`) over :data:`SUBJECT_SEARCH_SPACE` from the
    subject's file (and the defaults), each candidate two walks of ``t_end`` [s], one from the file's own
    start and one from ``start`` (a gait that only one start leads into is not the subject's), scored by
    :func:`subject_cost` as their mean plus half the worse; the best parameters (for the file's
    ``[parameters]``), written to ``out`` as they improve."""
    import tomllib

    from kneecosim.models.subjects import subject_path
    from kneecosim.tools.cma import cma_search
    from kneecosim.tools.gait_search import to_params, to_unit

    space = SUBJECT_SEARCH_SPACE
    own = tomllib.loads(subject_path(name).read_text()).get("parameters", {})
    x0 = to_unit(own, space, feet=True)

    def f(x: np.ndarray) -> float:
        costs = []
        for st in ({}, start):
            g = walk_subject(runner, name, cycles=10_000, overrides=st, parameters=to_params(x, space), t_max=t_end)
            costs.append(subject_cost(g, t_end))
            if g.fallen and g.fall_time < 0.25 * t_end:
                costs.append(costs[-1])  # an early fall: no need of the second walk to reject it
                break
        return float(np.mean(costs) + 0.5 * max(costs))

    def save(x: np.ndarray, fx: float) -> None:
        if out is not None:
            write_json_atomic(out, to_params(x, space) | {"_cost": fx}, indent=1)

    best, fx = cma_search(f, x0, sigma, iterations, seed=seed, on_best=save,
                          log=lambda s: log(_time.strftime("%H:%M:%S"), s, flush=True))
    save(best, fx)
    return to_params(best, space)


_ROWS = (("walked", "", None), ("speed", "m/s", "{:.2f}"), ("cadence", "steps/min", "{:.0f}"),
         ("stance_share_prosthesis", "%", "{:.1f}"), ("stance_share_intact", "%", "{:.1f}"),
         ("stance_si", "%", "{:+.1f}"), ("step_prosthesis", "m", "{:.3f}"), ("step_intact", "m", "{:.3f}"),
         ("step_si", "%", "{:+.1f}"))


def report(gaits: list[SubjectGait]) -> str:
    """The subjects' table (Markdown): each measure, its published range, each subject's value (``*``:
    outside the range), then the intact leg's normative measures."""
    from kneecosim.models.normative_gait import BANDS

    head = "| measure | published range | " + " | ".join(g.name for g in gaits) + " |"
    rows = [head, "|---|---|" + "---|" * len(gaits)]
    for key, unit, fmt in _ROWS:
        if key == "walked":
            cells = [f"fell at {g.fall_time:.1f} s" if g.fallen else f"{g.cycles} cycles" for g in gaits]
            rows.append("| walked | no fall | " + " | ".join(cells) + " |")
            continue
        r = PUBLISHED_RANGES.get(key)
        band = f"{r.low:g}–{r.high:g} {r.unit}" if r else ""
        cells = []
        for g in gaits:
            x = g.value(key)
            cells.append(fmt.format(x) + ("" if r is None or r.contains(x) else " *"))
        rows.append(f"| {key} [{unit}] | {band} | " + " | ".join(cells) + " |")
    rows.append("| *intact leg (normative bands)* | | " + " | ".join("" for _ in gaits) + " |")
    for b in BANDS:
        if b.name in ("speed", "cadence"):
            continue
        cells = []
        for g in gaits:
            x = g.normative.values[b.name]
            cells.append(f"{x:.2f}" + ("" if b.contains(x) else " *"))
        rows.append(f"| {b.name} | {b.low:g}–{b.high:g} {b.unit} | " + " | ".join(cells) + " |")
    counts = [f"{g.name}: {sum(g.in_ranges().values())} of {len(PUBLISHED_RANGES)} published ranges, "
              f"{sum(g.normative.in_band().values())} of {len(BANDS)} normative bands" for g in gaits]
    return "\n".join(rows) + "\n\n" + "; ".join(counts) + f" (intact cycles {SKIP} to {SKIP + COUNT}; * outside)"


def main(argv: list[str] | None = None) -> int:  # noqa: D103
    from kneecosim.models.subjects import subject_names

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("subjects", nargs="*", help="walker_feet subjects (default: all of models/subjects)")
    ap.add_argument("--cycles", type=int, default=100, help="prosthesis gait cycles per walk")
    ap.add_argument("--params", default="{}", help="JSON dict (or @file) of parameters over every subject "
                    "file's [parameters] (stated for the reference body, scaled as the file's are)")
    ap.add_argument("--fmu-dir", default=str(DEFAULT_FMU_DIR))
    ap.add_argument("--start", action="store_true",
                    help="print each subject's [start] table (its limit cycle's prosthesis heel strike) instead")
    ap.add_argument("--search", action="store_true",
                    help="CMA-ES of the one subject's own human parameters (SUBJECT_SEARCH_SPACE) instead; "
                         "--params are then over its file's [parameters] (reference body)")
    ap.add_argument("--iterations", type=int, default=20, help="CMA-ES generations (--search)")
    ap.add_argument("--t-end", type=float, default=20.0, help="seconds per search walk (--search)")
    ap.add_argument("--sigma", type=float, default=0.05,
                    help="CMA-ES step in the unit box (--search; small: the 7-segment gait is fragile)")
    ap.add_argument("--out", type=Path, default=Path("subject_search_best.json"), help="--search's best")
    args = ap.parse_args(argv)
    names = args.subjects or list(subject_names("walker_feet"))
    overrides = parse_parameters(args.params)
    runner = GaitRunner(Path(args.fmu_dir), walker="walker_feet")
    gaits = []
    try:
        if args.start:
            for name in names:
                print(f"# {name}\n" + start_table(subject_start(runner, name, parameters=overrides, log=print)))
            return 0
        if args.search:
            if len(names) != 1:
                ap.error("--search takes one subject")
            start = subject_start(runner, names[0], parameters=overrides, log=print, partial=True)
            best = search_subject(runner, names[0], start, args.iterations, args.t_end, sigma=args.sigma,
                                  out=args.out)
            print(json.dumps(best, indent=1))
            return 0
        for name in names:
            t0 = _time.perf_counter()
            g = walk_subject(runner, name, args.cycles, parameters=overrides)
            how = f"fell at {g.fall_time:.1f} s" if g.fallen else f"walked {g.cycles} cycles"
            print(f"{name}: {how} ({_time.perf_counter() - t0:.0f} s)", flush=True)
            gaits.append(g)
    finally:
        runner.close()
    print(report(gaits))
    return 1 if any(g.fallen or g.cycles < args.cycles for g in gaits) else 0


if __name__ == "__main__":
    sys.exit(main())
