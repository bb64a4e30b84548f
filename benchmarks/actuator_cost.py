"""The actuator FMU's C per simulated millisecond: the composed step against the sample-by-sample one, and the flags.

Usage: ``python benchmarks/actuator_cost.py [--rounds R] [--no-flags] [--walk-seconds S] [--figure PNG]``
(about 1.5 min)

Two actuator FMUs are built from this tree in the same run, with the shipped compiler flags
(``kneecosim.fmus.build.CFLAGS``):

- ``sample by sample``: ``models.actuator.fmu_spec(compose_samples=False)``, the parent commit's code path:
  every 1 ms ``doStep`` runs the current loop's 20 samples one by one (``kc_step`` is the same generated
  code as before the composed step);
- ``composed``: the shipped FMU, which covers the 20 samples of a step with one affine map wherever the
  voltage rail does not bind and runs them one by one where it does (``docs/actuator.md``, "One
  communication step in one map").

1. **Agreement**, on the tapes of :func:`kneecosim.actuator_run.input_tapes` (10 gait cycles each, 11 000
   steps of 1 ms): for every output the largest difference between the two FMUs over the run, divided by the
   output's largest magnitude (the worst output is printed), the steps whose ``saturated`` flag differs, and
   how the composed FMU ran its steps (``FMUComponent.substep_counts``). ``--figure``: the trajectories of
   both FMUs over the first 2.2 s of each gait tape and 0.1 s of the random one (knee torque and motor
   voltage), and their differences over the whole run.
2. **Cost**, best of ``--rounds`` interleaved rounds (the machine is shared; the least disturbed run is the
   minimum), as ratios sample by sample / composed:
   - one long ``fmi2DoStep(0, 2)`` with the inputs held (10 N·m, 0.4 rad, 0.5 rad/s; the issue's measure of the
     C per simulated ms: one foreign call, 2000 communication steps' worth of substeps in C);
   - the same held at the rail (120 N·m, 46.5 deg, 12 rad/s, where the back-EMF exceeds the rail): every
     group runs its samples one by one, after the composed map was computed and discarded;
   - 1 ms steps of the normative gait tape through ``FMUComponent.step_io`` (one foreign call a step, as the
     master steps an FMU): wall time per step, the ctypes call and the output evaluation included.
3. **A walk** (``kneecosim.prosthesis_system``, the nominal impedance, ``--walk-seconds``): the share of the
   actuator's steps that the composed map covered in the closed loop, and how far the walker's knee angle
   drifts between the two actuators by the rounding differences.
4. **Compiler flags and CasADi options** (skipped with ``--no-flags``): both actuators and the walker
   built with ``-O2`` and ``-O3``, with and without ``-march=native``, and ``-O3 -fno-math-errno``; then with
   the shipped flags and CasADi's code generator option ``avoid_stack`` (work vector instead of local
   variables), and with every generated function made with ``cse`` (common subexpressions once). The C per
   simulated ms of one long ``doStep`` each (actuator: the held inputs above, 2 s; walker: its default start
   and parameters, no knee torque, 1 s; the same work under every variant). The shipped FMUs use no
   ``-march``: they must run on any x86-64.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from unittest import mock

import casadi as ca
import numpy as np

import kneecosim.fmus.codegen as codegen
from kneecosim.actuator_run import input_tapes
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.files import write_atomic
from kneecosim.fmu_models import MODELS
from kneecosim.fmus.build import CFLAGS, build
from kneecosim.models import actuator as A
from kneecosim.prosthesis_system import build_prosthesis_system
from kneecosim.tuner.fsm import ProsthesisController

H = 1e-3
HELD = np.array([10.0, 0.4, 0.5])  # torque_command [N·m], knee_angle [rad], knee_velocity [rad/s]
AT_RAIL = np.array([120.0, math.radians(46.5), 12.0])
FLAG_SETS = {"-O2": ("-O2",), "-O3 (shipped)": ("-O3",), "-O2 -march=native": ("-O2", "-march=native"),
             "-O3 -march=native": ("-O3", "-march=native"), "-O3 -fno-math-errno": ("-O3", "-fno-math-errno")}
CASADI_VARIANTS = {"CasADi avoid_stack": ({"avoid_stack": True}, {}), "CasADi cse": ({}, {"cse": True})}
LABELS = ("sample by sample", "composed")


def component(path: Path, name: str) -> FMUComponent:
    c = FMUComponent(path, name)
    c.setup(0.0, {})
    return c


def long_call(path: Path, name: str, u: np.ndarray, duration: float) -> float:
    """C per simulated ms [µs] of one ``fmi2DoStep(0, duration)`` with the inputs ``u`` held."""
    c = component(path, name)
    try:
        c.set_inputs(u)
        t0 = time.perf_counter()
        c.step(0.0, duration)
        return (time.perf_counter() - t0) / (duration * 1e3) * 1e6
    finally:
        c.close()


def stepped(path: Path, tape: np.ndarray) -> float:
    """Wall time per 1 ms ``step_io`` [µs] over ``tape``."""
    c = component(path, "actuator")
    try:
        step_io = c.step_io
        t0 = time.perf_counter()
        for k, u in enumerate(tape):
            step_io(u, k * H, H)
        return (time.perf_counter() - t0) / len(tape) * 1e6
    finally:
        c.close()


def run_tape(path: Path, tape: np.ndarray) -> tuple[np.ndarray, tuple[int, int] | None]:
    c = component(path, "actuator")
    try:
        return np.array([c.step_io(u, k * H, H).copy() for k, u in enumerate(tape)]), c.substep_counts()
    finally:
        c.close()


def best(rounds: int, measures: dict[str, Callable[[], float]]) -> dict[str, float]:
    """The minimum of each measure over ``rounds`` rounds, the measures interleaved within each round."""
    out = {k: math.inf for k in measures}
    for _ in range(rounds):
        for k, m in measures.items():
            out[k] = min(out[k], m())
    return out


@contextlib.contextmanager
def casadi_options(generator: dict[str, object], function: dict[str, object]) -> Iterator[None]:
    """Within the block, the FMU pipeline generates C with these code generator and function options."""
    dense = codegen.dense_column_function

    def with_options(f: ca.Function, c_name: str, sizes: tuple[int, ...], role: str) -> ca.Function:
        g = dense(f, c_name, sizes, role)
        args = g.sx_in() if g.is_a("SXFunction") else g.mx_in()
        return ca.Function(c_name, args, g.call(args), g.name_in(), g.name_out(), function)

    with mock.patch.dict(codegen.CODEGEN_OPTIONS, generator), \
            mock.patch.object(codegen, "dense_column_function", with_options if function else dense):
        yield


Runs = dict[str, tuple[np.ndarray, np.ndarray]]
"""Per tape: the outputs of the sample-by-sample FMU and of the composed one, one row per step."""


def agreement(fmus: dict[str, Path]) -> Runs:
    names = A.OUTPUT_NAMES
    runs: Runs = {}
    print("1. Agreement, composed against sample by sample (10 gait cycles, 11 000 steps of 1 ms each)")
    print(f"   {'tape':16s} {'max |diff| / max |y|':>21s} {'(output)':>15s} {'flag differs':>13s} "
          f"{'steps composed':>15s} {'saturated':>10s}")
    for name, tape in input_tapes().items():
        (want, _), (got, (composed, explicit)) = (run_tape(fmus[k], tape) for k in LABELS)
        runs[name] = (want, got)
        scale = np.max(np.abs(want), axis=0)
        scale[scale == 0.0] = 1.0
        rel = np.max(np.abs(got - want), axis=0) / scale
        k = int(np.argmax(rel))
        flags = int(np.sum(got[:, 6] != want[:, 6]))
        print(f"   {name:16s} {rel[k]:21.1e} {names[k]:>15s} {flags:13d} "
              f"{100 * composed / len(tape):14.1f}% {100 * np.mean(want[:, 6]):9.1f}%")
        assert explicit == 20 * (len(tape) - composed)
    return runs


def figure(runs: Runs, path: Path) -> None:
    """Both FMUs' knee torque and motor voltage at the start of each tape, and their differences over all of it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = {"knee_torque": "knee torque [N·m]", "motor_voltage": "motor voltage [V]"}
    cols = [A.OUTPUT_NAMES.index(n) for n in shown]
    fig, axes = plt.subplots(len(cols) + 1, len(runs), figsize=(5 * len(runs), 8), squeeze=False)
    for j, (name, (want, got)) in enumerate(runs.items()):
        t = (np.arange(len(want)) + 1) * H
        window = t <= (0.1 if name == "random" else 2.2)  # a jump every step: a tenth of a second shows them
        for i, (col, label) in enumerate(zip(cols, shown.values(), strict=True)):
            ax = axes[i, j]
            ax.plot(t[window], want[window, col], lw=2.5, color="0.7", label=LABELS[0])
            ax.plot(t[window], got[window, col], lw=0.8, color="C0", label=LABELS[1])
            ax.set_ylabel(label)
        axes[0, j].set_title(name)
        axes[0, j].legend(loc="upper right", fontsize=8)
        ax = axes[-1, j]
        for col, label in zip(cols, shown, strict=True):
            scale = max(float(np.max(np.abs(want[:, col]))), 1e-300)
            ax.semilogy(t, np.maximum(np.abs(got[:, col] - want[:, col]) / scale, 1e-18), lw=0.5, label=label)
        ax.set_ylabel("|difference| / max |y|")
        ax.set_xlabel("time [s]")
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    print(f"   figure: {path}")


def costs(fmus: dict[str, Path], walker: Path, rounds: int) -> None:
    gait = input_tapes(cycles=3)["normative gait"]
    measures: dict[str, Callable[[], float]] = {"walker": lambda: long_call(walker, "walker", np.zeros(1), 1.0)}
    for label in LABELS:
        measures[f"long {label}"] = lambda p=fmus[label]: long_call(p, "actuator", HELD, 2.0)
        measures[f"rail {label}"] = lambda p=fmus[label]: long_call(p, "actuator", AT_RAIL, 2.0)
        measures[f"steps {label}"] = lambda p=fmus[label]: stepped(p, gait)
    t = best(rounds, measures)
    for label in LABELS:  # the pair: the walker's C does not depend on the actuator's build
        t[f"pair {label}"] = t[f"long {label}"] + t["walker"]
    print(f"\n2. Cost, best of {rounds} rounds [µs per simulated ms]")
    print(f"   {'':56s} {LABELS[0]:>16s} {LABELS[1]:>9s} {'ratio':>7s}")
    for key, text in (("long", "actuator, one fmi2DoStep(0, 2), held inputs (C only)"),
                      ("rail", "actuator, one fmi2DoStep(0, 2), held at the rail (C only)"),
                      ("steps", "actuator, 1 ms steps of the normative gait, step_io (wall)"),
                      ("pair", "actuator + walker (one fmi2DoStep(0, 1)), C only")):
        a, b = t[f"{key} {LABELS[0]}"], t[f"{key} {LABELS[1]}"]
        print(f"   {text:56s} {a:16.3f} {b:9.3f} {a / b:6.2f}x")


def walk(fmu_dirs: dict[str, Path], seconds: float) -> None:
    knees, counts = {}, {}
    for label, d in fmu_dirs.items():
        system = build_prosthesis_system(d, ProsthesisController("controller"))
        with system:
            ex = Execution(system)
            ex.initialize()
            knee = []
            while ex.time < seconds - 1e-9:
                ex.step()
                knee.append(float(system.component("walker").get_outputs()[
                    system.component("walker").outputs.index("knee_r")]))
            counts[label] = system.component("actuator").substep_counts()
        knees[label] = np.array(knee)
    composed, explicit = counts[LABELS[1]]
    steps = composed + explicit // 20
    drift = np.max(np.abs(knees[LABELS[0]] - knees[LABELS[1]]))
    print(f"\n3. A walk of {seconds:g} s at the nominal impedance: the composed map covered "
          f"{100 * composed / steps:.1f} % of the actuator's {steps} steps; the walker's knee angle "
          f"differs between the two actuators by at most {drift:.1e} rad")


def flags(tmp: Path, rounds: int) -> None:
    base = tuple(f for f in CFLAGS if not f.startswith("-O"))
    specs = {LABELS[0]: lambda: A.fmu_spec(compose_samples=False), LABELS[1]: A.fmu_spec, "walker": MODELS["walker"]}
    paths = {(fl, s): build(make(), tmp / f"flags{i}_{j}", cflags=(*opt[:1], *base, *opt[1:])).path
             for i, (fl, opt) in enumerate(FLAG_SETS.items()) for j, (s, make) in enumerate(specs.items())}
    for i, (variant, (generator, function)) in enumerate(CASADI_VARIANTS.items()):
        with casadi_options(generator, function):
            paths |= {(variant, s): build(make(), tmp / f"casadi{i}_{j}").path
                      for j, (s, make) in enumerate(specs.items())}
    measures: dict[tuple[str, str], Callable[[], float]] = {}
    for (fl, s), p in paths.items():
        if s == "walker":
            measures[fl, s] = lambda p=p: long_call(p, "walker", np.zeros(1), 1.0)
        else:
            measures[fl, s] = lambda p=p: long_call(p, "actuator", HELD, 2.0)
    t = best(rounds, measures)
    print(f"\n4. Compiler flags and CasADi options: C per simulated ms of one long doStep [µs], best of {rounds}")
    print(f"   {'variant':22s} " + " ".join(f"{s:>17s}" for s in specs))
    for variant in (*FLAG_SETS, *CASADI_VARIANTS):
        print(f"   {variant:22s} " + " ".join(f"{t[variant, s]:17.3f}" for s in specs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7, help="interleaved rounds of every timing (default 7)")
    ap.add_argument("--no-flags", action="store_true", help="skip the compiler flags (part 4)")
    ap.add_argument("--walk-seconds", type=float, default=10.0, help="length of the walk of part 3 [s]")
    ap.add_argument("--figure", type=Path, default=None, help="write the trajectories' figure here (PNG)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    with tempfile.TemporaryDirectory(prefix="kc_actuator_cost_") as tmp_name:
        tmp = Path(tmp_name)
        dirs = {LABELS[0]: tmp / "sample_by_sample", LABELS[1]: tmp / "composed"}
        fmus = {LABELS[0]: build(A.fmu_spec(compose_samples=False), dirs[LABELS[0]]).path,
                LABELS[1]: build(A.fmu_spec(), dirs[LABELS[1]]).path}
        for d in dirs.values():
            build(MODELS["walker"](), d)
        runs = agreement(fmus)
        if args.figure is not None:
            figure(runs, args.figure)
        costs(fmus, dirs[LABELS[1]] / "walker.fmu", args.rounds)
        walk(dirs, args.walk_seconds)
        if not args.no_flags:
            flags(tmp, args.rounds)


if __name__ == "__main__":
    main()
