"""The 7-segment walker FMU's C per simulated millisecond and its accuracy, per integration variant.

Usage: ``python benchmarks/walker_feet_cost.py [--rounds R] [--cycles C] [--skip-walks]`` (about 10 min on
2 shared cores; the study of docs/walker-feet-integration.md)

Every variant is a ``walker_feet.fmu`` built from this tree in the same run, with the shipped compiler flags,
from :func:`kneecosim.models.walker.fmu_spec_feet` (internal step = the human controller's period, body
steps per internal step, body scheme):

- ``baseline``: the parent commit's FMU (0.05 ms, 1 semi-implicit Euler step, the human every 0.05 ms);
- ``body only``: the baseline with the human removed from the expression (its torques 0, its state held):
  what the body's equations alone cost, so the human's share is the difference;
- ``walker.fmu``: the 5-segment walker, for scale (its own default start, human walking);
- the candidates, the shipped one marked.

1. **Cost**: one long ``fmi2DoStep(0, 1)`` from the FMU's default start with the human walking (the issue's
   measure: one foreign call, 1000 communication steps' worth of substeps in C), ``--rounds`` interleaved
   rounds; median and minimum [µs per simulated ms] and the ratio baseline / variant of the medians.
2. **The bare body's drop** (``feet_drop_start`` of ``tests/test_walker_model.py``, τ = 0, 0.3 s, the
   OpenSim check's run): the largest |Δq| over 1 ms samples against scipy DOP853 at rtol 1e-10 (which
   agrees with OpenSim to 2.6e-10), per body scheme and step. 2b: the bare body on
   ``benchmarks/walker_vs_opensim.py``'s run (another start, a knee-torque sequence, 1 s), each FMU against
   the reference FMU (below), over 0–0.3, 0–0.8 and 0–1 s.
3. **A walk** (``--cycles`` prosthesis cycles of the nominal human with the nominal prosthesis, the gait
   search's ``normative`` walk) against a 10× finer reference (the baseline's scheme at 0.005 ms, the human
   every 0.005 ms): each normative measure's difference from the reference's (cycles 3–22), and the
   largest difference of the intact and prosthesis heel-strike times over the first 5 and 20 strikes (a walk
   is sensitive to its state: the baseline itself drifts by about 20 ms from the reference over 20 strikes),
   and the largest difference of the study's knee features (each knee's four FSM-phase peaks, mean over the
   cycles after the third).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import casadi as ca
import numpy as np

from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.fmus.build import build
from kneecosim.fmus.spec import ModelSpec
from kneecosim.models import walker as W
from kneecosim.models.multibody import load_walker, velocity_implicit_euler
from kneecosim.normative import normative_measures
from kneecosim.tools.integration_study import integrate_fixed, make_step, reference
from kneecosim.tuner.gait_events import stance_entries

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_walker_model import feet_drop_start  # noqa: E402

SIE, VIE = "semi_implicit_euler", "velocity_implicit_euler"
SHIPPED = (W.FEET_INTERNAL_STEP, W.FEET_BODY_SUBSTEPS, W.FEET_SCHEME)
VARIANTS: dict[str, tuple[float, int, str]] = {
    "baseline (human 0.05 ms, SIE 0.05 ms)": (5e-5, 1, SIE),
    "human 0.2 ms, SIE 0.05 ms": (2e-4, 4, SIE),
    "human 0.2 ms, VIE 0.2 ms": (2e-4, 1, VIE),
    "human 0.2 ms, VIE 0.1 ms": (2e-4, 2, VIE),
    "human 1 ms, VIE 0.1 ms": (1e-3, 10, VIE),
}
"""Label -> (internal step = human period [s], body steps per internal step, body scheme)."""
BASELINE = next(iter(VARIANTS))
BODY_ONLY = "body only (baseline, human removed)"
FIVE_SEGMENT = "walker.fmu (5-segment, for scale)"
REFERENCE = (5e-6, 1, SIE)
"""The walk's reference: the baseline's scheme and human at a 10× finer step."""


def label(name: str) -> str:
    return name + (" [shipped]" if VARIANTS.get(name) == SHIPPED else "")


def _no_human(cstate: ca.SX, *_args: object) -> tuple[ca.SX, ca.SX]:
    """A stand-in for the human: its state held, no torques (for the body-only cost)."""
    return cstate, ca.SX.zeros(5)


def build_variants(out: Path, names: list[str]) -> dict[str, Path]:
    """Each variant's ``walker_feet.fmu`` in its own folder under ``out``."""
    paths = {}
    for name in names:
        d = out / f"v{len(paths)}"
        t0 = time.perf_counter()
        if name == FIVE_SEGMENT:
            spec = W.fmu_spec()
        elif name == BODY_ONLY:
            with mock.patch.object(W, "controller_step_feet", _no_human):
                spec = W.fmu_spec_feet(*VARIANTS[BASELINE])
        else:
            spec = W.fmu_spec_feet(*(REFERENCE if name == "reference" else VARIANTS[name]))
        paths[name] = build(spec, d, force=True).path
        print(f"   built {name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return paths


def long_call(path: Path, duration: float = 1.0) -> float:
    """CPU time per simulated ms [µs] of one ``fmi2DoStep(0, duration)`` from the default start, human walking."""
    c = FMUComponent(path, path.stem)
    try:
        c.setup(0.0, {})
        c.set_inputs(np.zeros(1))
        # CPU time of this process, not wall time: the machine is shared, and a preempted run would
        # otherwise count the other processes' time.
        t0 = time.process_time()
        c.step(0.0, duration)
        return (time.process_time() - t0) / (duration * 1e3) * 1e6
    finally:
        c.close()


def costs(paths: dict[str, Path], rounds: int) -> None:
    runs: dict[str, list[float]] = {k: [] for k in paths}
    for _ in range(rounds):
        for k, p in paths.items():
            runs[k].append(long_call(p))
    base = statistics.median(runs[BASELINE])
    print(f"\n1. Cost: CPU time per simulated ms of one fmi2DoStep(0, 1) [µs], {rounds} interleaved rounds")
    print(f"   {'variant':50s} {'median':>8s} {'min':>8s} {'baseline/variant':>17s}")
    for k, v in runs.items():
        med = statistics.median(v)
        print(f"   {label(k):50s} {med:8.2f} {min(v):8.2f} {base / med:17.2f}")


def drop() -> None:
    eq = load_walker(W.FEET_OSIM)
    b = eq.body
    n = b.n_q
    x0 = feet_drop_start(eq)
    tau = np.zeros(b.n_tau)
    ref = reference(eq, x0, tau, np.arange(301) * 1e-3)[:, :n]
    x, t, h = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", b.n_tau), ca.SX.sym("h")
    q1, qd1 = velocity_implicit_euler(eq)(x[:n], x[n:], t, h)
    q2, qd2 = velocity_implicit_euler(eq, substeps=2, frozen=True)(x[:n], x[n:], t, h)
    steps = {SIE: make_step(eq, SIE), VIE: ca.Function("vie", [x, t, h], [ca.vertcat(q1, qd1)]),
             f"{VIE} 2 steps, M + h·D of the 1st": ca.Function("vie2f", [x, t, h], [ca.vertcat(q2, qd2)])}
    print("\n2. The bare body's drop (0.3 s, τ = 0): largest |Δq| against DOP853 rtol 1e-10 [rad or m]")
    spans = (2.5e-5, 5e-5, 1e-4, 2e-4, 5e-4)
    print(f"   {'scheme (step: the span of one call)':48s} " + " ".join(f"{s * 1e3:>10g} ms" for s in spans))
    for scheme, step in steps.items():
        cells = []
        for hh in spans:
            xs = integrate_fixed(step, x0, tau, hh, 1e-3, 0.3)[:, :n]
            err = np.abs(xs - ref).max(axis=0)
            k = int(np.argmax(err))
            cells.append(f"{err[k]:.1e} {b.coordinate_names[k][:6]:>6s}" if np.isfinite(err[k]) else "diverged")
        print(f"   {scheme:48s} " + " ".join(f"{c:>13s}" for c in cells))


def torque_run(paths: dict[str, Path]) -> None:
    """The bare body on ``benchmarks/walker_vs_opensim.py``'s run (its start and knee-torque sequence, 1 s) per
    variant, against the reference FMU."""
    import walker_vs_opensim as vs

    pb = vs.problem("walker_feet")
    knee = vs.torque_sequence(1000)
    cols = [*pb.angle_columns, *pb.position_columns]
    ref, _ = vs.fmu_fast_path(paths["reference"], pb, knee)
    print("\n2b. The bare body on walker_vs_opensim.py's run (1 s, its knee torques): largest |Δq| against the "
          "reference [rad or m]")
    print(f"   {'variant':50s} {'0-0.3 s':>8s} {'0-0.8 s':>8s} {'0-1 s':>8s}")
    for name, path in paths.items():
        if name in ("reference", BODY_ONLY, FIVE_SEGMENT):
            continue
        q, _ = vs.fmu_fast_path(path, pb, knee)
        err = np.abs(q - ref)[:, cols].max(axis=1)
        print(f"   {label(name):50s} {err[:301].max():8.1e} {err[:801].max():8.1e} {err.max():8.1e}")


def _strike_times(phase: np.ndarray, dt: float) -> np.ndarray:
    return stance_entries(phase) * dt


def walks(paths: dict[str, Path], cycles: int) -> None:
    from kneecosim.tools.gait_search import FEET_RECORD, GaitRunner, metrics, nominal_from_params

    nominal = nominal_from_params({}, feet=True)
    results = {}
    for name, p in paths.items():
        runner = GaitRunner(p.parent, walker="walker_feet", build=False)
        try:
            t0 = time.perf_counter()
            tr = runner.run({}, nominal, cycles=cycles, record=FEET_RECORD)
        finally:
            runner.close()
        wall = time.perf_counter() - t0
        nm = normative_measures(tr, skip=3, count=20)
        results[name] = (tr, nm, wall, metrics(tr))
    ref_tr, ref_nm, _, ref_m = results["reference"]
    ref_features = [np.mean(ref_m.peaks_r, axis=0), np.mean(ref_m.peaks_l, axis=0)]
    print(f"\n3. A {cycles}-cycle walk of the nominal human against the reference (human and SIE at 0.005 ms)")
    bands = list(ref_nm.values)
    print(f"   reference: fallen {ref_tr.fallen}, {ref_tr.cycles} cycles; measures "
          + ", ".join(f"{k} {v:.2f}" for k, v in ref_nm.values.items()))
    for name, (tr, nm, wall, gait) in results.items():
        if name == "reference":
            continue
        diffs = {k: nm.values[k] - ref_nm.values[k] for k in bands}
        worst = max(diffs, key=lambda k: abs(diffs[k]) if math.isfinite(diffs[k]) else math.inf)
        strikes = []
        for count in (5, 20):
            for side in ("l", "r"):
                a = _strike_times(tr.signals[f"human_phase_{side}"], 1e-3)[:count]
                r = _strike_times(ref_tr.signals[f"human_phase_{side}"], 1e-3)[:count]
                k = min(len(a), len(r))
                strikes.append(np.abs(a[:k] - r[:k]).max() * 1e3 if k else math.nan)
        inband = sum(nm.in_band().values())
        # The study's features: each knee's four FSM-phase peaks (STF, STE, SWF, SWE) [deg], mean over cycles.
        features = [np.mean(gait.peaks_r, axis=0), np.mean(gait.peaks_l, axis=0)]
        feature_diff = [float(np.abs(f - r).max()) for f, r in zip(features, ref_features, strict=True)]
        print(f"   {label(name)}: fallen {tr.fallen}, {tr.cycles} cycles, {inband} of {len(bands)} in band, "
              f"wall {wall:.1f} s; worst measure difference {worst} {diffs[worst]:+.3f}; "
              f"heel-strike times, first 5 / 20: intact {strikes[0]:.0f} / {strikes[2]:.0f} ms, "
              f"prosthesis {strikes[1]:.0f} / {strikes[3]:.0f} ms")
        print(f"      knee features (4 peaks, mean over cycles 3-): largest difference prosthesis "
              f"{feature_diff[0]:.2f} deg, intact {feature_diff[1]:.2f} deg")
        print("      " + ", ".join(f"{k} {d:+.3f}" for k, d in diffs.items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--cycles", type=int, default=30)
    ap.add_argument("--skip-walks", action="store_true")
    ap.add_argument("--skip-drop", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="walker_feet_cost_") as tmp:
        names = [*VARIANTS, BODY_ONLY, FIVE_SEGMENT] + ([] if args.skip_walks else ["reference"])
        print("Building the variants")
        paths = build_variants(Path(tmp), names)
        costs({k: v for k, v in paths.items() if k != "reference"}, args.rounds)
        if not args.skip_drop:
            drop()
            if not args.skip_walks:
                torque_run(paths)
        if not args.skip_walks:
            walks({k: v for k, v in paths.items() if k not in (BODY_ONLY, FIVE_SEGMENT)}, args.cycles)
    return 0


_: Callable[..., ModelSpec] = W.fmu_spec_feet

if __name__ == "__main__":
    raise SystemExit(main())
