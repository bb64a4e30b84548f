"""The walker FMU as the engine of this co-simulation, against OpenSim 4.6 on the same run.

Usage: ``python benchmarks/walker_vs_opensim.py [--duration 2] [--repeats 3]`` (about 45 s)

The run: the bare body of ``models/walker.osim`` (``human_control = 0``: no hip or intact-knee torques)
from the integration study's dropped-and-moving start (``kneecosim.tools.integration_study.dropped_start``: pelvis
3 cm above standing height, moving forward at 1.2 m/s and down at 0.3 m/s, legs apart; the right foot
strikes at 0.08 s and the body folds onto its joint limits), with a prosthesis-knee torque sequence held
over each 1 ms communication step (:func:`torque_sequence`). Both sides use the same ``.osim`` file, the
same start and the same torques.

(a) **Co-simulation**, what this project does every millisecond. The FMU: ``walker.fmu`` in a
:class:`kneecosim.cosim.master.Execution` (a torque source connected to it, a recorder of the coordinates),
and, to show the master's share, the FMU's fast path alone in a plain loop:
:class:`kneecosim.cosim.fmu_component.FMUComponent`'s ``step_io`` (one foreign call per step, the wrapper's
``kneecosim_step``, as the master steps it) and, for comparison, its ``set_inputs``/``step``/``get_outputs``
(three calls). OpenSim: one ``Manager``, a ``PrescribedController`` of ``Constant`` s set before each 1 ms
``Manager.integrate``, q and u read after every step (how osim-rl drives OpenSim; a new Manager per step,
also timed, is some 3x slower and gives the same answer; see ``benchmarks/opensim_side.py``). Errors: the
largest |Δq| over the run at the 1 ms samples against OpenSim stepped at accuracy 1e-8 (angles in rad,
pelvis position in m). OpenSim is timed at several accuracies and compared at the *loosest* one whose errors
are no larger than the FMU's (the fastest OpenSim at least as accurate); the whole table is printed.

(b) **One long call each**, each side's best case: OpenSim's single ``Manager.integrate(duration)`` with
the knee control held by a ``Constant`` (the sequence's first command, 10 N·m) against the FMU's single
``fmi2DoStep(0, duration)`` with the same input (10 000 internal steps in C), from the same start; errors
at the end against OpenSim at 1e-8 on that run. For information also OpenSim's single call with the
sequence as ``PiecewiseConstantFunction`` s (its error control has to find every jump).

Wall times exclude loading and initialisation on both sides (``Model``/``initSystem``; the FMU's
instantiation and the master's set-up). OpenSim runs in a subprocess (it cannot share a process with
casadi), alternating with the FMU repetition by repetition so both see the same machine load; each
figure is the median over the repetitions.

Where the time goes (measured on the team's loaded 2-core machine): OpenSim ~0.5 ms per 1 ms step at any
accuracy up to 1e-4 (one ``realizeAcceleration`` of this model is ~60 µs, and each ``integrate`` call
restarts the Runge-Kutta-Merson step); the FMU a few µs of C per 1 ms step (5 substeps) plus one foreign
call through ctypes (``kneecosim_step``; the three standard FMI calls cost about 0.7 µs more). The
Execution's torque source is the sequence as a table (:class:`kneecosim.cosim.python_component.SampledSource`),
so that the master's native loop runs the whole co-simulation (source, walker, recorder) in C, as it runs
the prosthesis system's FMUs between the controller's ticks. For comparison (all checked equal): the same
in the master's Python loop, and the source as a Python function stepped every millisecond (what this
benchmark used before: a Python part in every base step, which keeps the system in the Python loop).
Timings vary with the load of a shared machine: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent, SampledSource
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System

ROOT = Path(__file__).resolve().parents[1]
OPENSIM_SIDE = ROOT / "benchmarks" / "opensim_side.py"
H = 1e-3
"""Communication step [s]."""
REFERENCE_ACCURACY = 1e-8
CANDIDATE_ACCURACIES = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6)
"""OpenSim accuracies tried for the match (looser ones take no less time: see the printed table)."""


def torque_sequence(n: int, h: float = H) -> np.ndarray:
    """Prosthesis-knee torque [N·m] for each of ``n`` steps of ``h`` s: a 2 Hz swing of ±30 N·m plus a
    ±10 N·m square wave that jumps every 20 ms (a discrete controller's held command)."""
    k = np.arange(n)
    return 30.0 * np.sin(2 * np.pi * 2.0 * k * h) + np.where((k // 20) % 2 == 0, 10.0, -10.0)


@dataclass(frozen=True)
class Problem:
    """The run in both sides' terms."""

    coordinate_names: tuple[str, ...]
    """Every OpenSim coordinate (locked ones included): the FMU's coordinate outputs."""
    actuator_names: tuple[str, ...]
    q0: np.ndarray
    """(C,) [m or rad]"""
    u0: np.ndarray
    """(C,) [m/s or rad/s]"""
    fmu_parameters: dict[str, float]
    angle_columns: tuple[int, ...]
    position_columns: tuple[int, ...]


def osim_of(walker: str) -> Path:
    """The ``.osim`` file of a walker FMU name (``walker`` or ``walker_feet``)."""
    from kneecosim.prosthesis_system import walker_model

    return walker_model(walker).osim


def problem(walker: str = "walker") -> Problem:
    """The dropped-and-moving start of the integration study, as FMU parameters and OpenSim state."""
    from kneecosim.models.multibody import load_walker
    from kneecosim.tools.integration_study import dropped_start

    eq = load_walker(osim_of(walker))
    b = eq.body
    x0 = dropped_start(eq)
    params = {"human_control": 0.0}  # the bare body
    q0 = np.zeros(len(b.all_coordinate_names))
    u0 = np.zeros_like(q0)
    for name, value in b.locked:
        q0[b.all_coordinate_names.index(name)] = value
    for i, name in enumerate(b.coordinate_names):
        params[f"{name}_0"] = float(x0[i])
        params[f"{name}_u_0"] = float(x0[b.n_q + i])
        q0[b.all_coordinate_names.index(name)] = x0[i]
        u0[b.all_coordinate_names.index(name)] = x0[b.n_q + i]
    motion = dict(zip(b.coordinate_names, b.coordinate_motion, strict=True))
    free = [b.all_coordinate_names.index(n) for n in b.coordinate_names]
    return Problem(
        coordinate_names=b.all_coordinate_names,
        actuator_names=b.actuator_names,
        q0=q0,
        u0=u0,
        fmu_parameters=params,
        angle_columns=tuple(i for i in free if motion[b.all_coordinate_names[i]] == "rotational"),
        position_columns=tuple(i for i in free if motion[b.all_coordinate_names[i]] == "translational"),
    )


# ------------------------------------------------------------------------------------------- the FMU side


def fmu_cosim(path: Path, pb: Problem, knee: np.ndarray, native: bool = True,
              table: bool = True) -> tuple[np.ndarray, float]:
    """(a) walker.fmu through the master: q (N + 1, C) at every step, and the wall time [s] of the run.
    ``native``: the master's native loop steps the walker (else its Python loop, as before it existed);
    ``table``: the torque source is a :class:`kneecosim.cosim.python_component.SampledSource` of the
    sequence (which the native loop steps in C), else a Python function of time stepped every millisecond."""
    n = knee.size
    system = System(base_step=H)
    # The source steps first (Gauss-Seidel), so the walker's step from t_k gets knee[k].
    if table:
        system.add(SampledSource("prosthesis", knee, outputs=("torque",)))
    else:
        system.add(FunctionComponent("prosthesis", lambda t, _h, _u: (knee[round(t / H)],), inputs=(),
                                     outputs=("torque",)))
    system.add(FMUComponent(path, "walker"), parameters=pb.fmu_parameters)
    system.connect("prosthesis.torque -> walker.prosthesis_knee_torque")
    try:
        ex = Execution(system, native_loop=native)
        rec = Recorder([f"walker.{c}" for c in pb.coordinate_names], capacity=n + 1)
        ex.add_observer(rec)
        ex.initialize()
        t0 = time.perf_counter()
        ex.run_until(n * H)
        wall = time.perf_counter() - t0
        df = rec.to_dataframe()
    finally:
        system.close()
    return df[[f"walker.{c}" for c in pb.coordinate_names]].to_numpy(), wall


def _fmu(path: Path, pb: Problem) -> tuple[FMUComponent, np.ndarray]:
    w = FMUComponent(path, "walker")
    w.setup(0.0, pb.fmu_parameters)
    cols = np.array([w.outputs.index(c) for c in pb.coordinate_names])
    return w, cols


def fmu_fast_path(path: Path, pb: Problem, knee: np.ndarray, fused: bool = True) -> tuple[np.ndarray, float]:
    """(a) the same run on the FMU's fast path alone, no Execution: each 1 ms, set the input, ``doStep``,
    read the outputs and keep the coordinates (what the OpenSim loop does). q (N + 1, C), wall time [s].

    ``fused``: the three in one foreign call (``FMUComponent.step_io``, the wrapper's ``kneecosim_step``,
    what the master uses); else ``set_inputs``/``step``/``get_outputs``, three foreign calls."""
    w, cols = _fmu(path, pb)
    try:
        n = knee.size
        q = np.empty((n + 1, cols.size))
        q[0] = w.get_outputs()[cols]
        u = w.input_buffer
        step_io = w.step_io
        t0 = time.perf_counter()
        if fused:
            for k in range(n):
                u[0] = knee[k]
                q[k + 1] = step_io(u, k * H, H)[cols]
        else:
            for k in range(n):
                u[0] = knee[k]
                w.set_inputs(u)
                w.step(k * H, H)
                q[k + 1] = w.get_outputs()[cols]
        wall = time.perf_counter() - t0
        return q, wall
    finally:
        w.close()


def fmu_one_call(path: Path, pb: Problem, torque: float, duration: float) -> tuple[np.ndarray, float]:
    """(b) a single ``fmi2DoStep(0, duration)`` with the input held at ``torque``: q (C,), wall time [s]."""
    w, cols = _fmu(path, pb)
    try:
        w.set_inputs(np.array([torque]))
        t0 = time.perf_counter()
        w.step(0.0, duration)
        wall = time.perf_counter() - t0
        return w.get_outputs()[cols].copy(), wall
    finally:
        w.close()


# ------------------------------------------------------------------------------------------- the OpenSim side


def opensim(pb: Problem, knee: np.ndarray, held: float, tmp: Path, tag: str, model: Path,
            **accuracies: list[float]) -> dict[str, np.ndarray]:
    """One run of ``benchmarks/opensim_side.py``: ``accuracies`` maps each of its modes (``stepped``,
    ``restarted``, ``one_call``, ``constant``) to the accuracies to run it at; returns its outputs."""
    tau = np.zeros((knee.size, len(pb.actuator_names)))
    knee_col = pb.actuator_names.index("knee_r")
    tau[:, knee_col] = knee
    tau_constant = np.zeros(len(pb.actuator_names))
    tau_constant[knee_col] = held
    job, out = tmp / f"job_{tag}.npz", tmp / f"out_{tag}.npz"
    np.savez(job, model=str(model), coordinate_names=np.array(pb.coordinate_names),
             actuator_names=np.array(pb.actuator_names), q0=pb.q0, u0=pb.u0, tau=tau, h=H,
             tau_constant=tau_constant,
             **{f"{mode}_accuracies": np.array(acc, dtype=float) for mode, acc in accuracies.items()})
    subprocess.run([sys.executable, str(OPENSIM_SIDE), str(job), str(out)], check=True)
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


# ------------------------------------------------------------------------------------------- report


def errors(pb: Problem, q: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """Largest |Δ| of the joint angles [rad] and of the pelvis position [m] over all rows."""
    d = np.abs(np.atleast_2d(q) - np.atleast_2d(ref))
    return float(d[:, list(pb.angle_columns)].max()), float(d[:, list(pb.position_columns)].max())


def _line(label: str, wall: float, err: tuple[float, float], extra: str = "") -> str:
    return f"  {label:<52} {wall * 1e3:8.1f} ms   errors {err[0]:.1e} rad, {err[1]:.1e} m{extra}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time [s] (default 2)")
    ap.add_argument("--repeats", type=int, default=3, help="repetitions, the median is reported (default 3)")
    ap.add_argument("--walker", default="walker", choices=("walker", "walker_feet"),
                    help="the 5-segment walker or the 7-segment one with feet (default walker)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0:
        ap.error("--repeats must be >= 1 and --duration > 0")

    from kneecosim.fmu_models import build_fmus

    path = build_fmus(ROOT / "build" / "fmus", [args.walker])[args.walker]
    model = osim_of(args.walker)
    pb = problem(args.walker)
    n = round(args.duration / H)
    knee = torque_sequence(n)
    held = float(knee[0])  # (b)'s constant torque [N·m]
    cands = list(CANDIDATE_ACCURACIES)
    wall: dict[str, list[float]] = {k: [] for k in ("cosim", "cosim_python", "cosim_fn", "fast", "fast3",
                                                    "fmu_call", "restarted", "one_call", "constant")}
    wall |= {f"stepped {a:g}": [] for a in cands}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for r in range(args.repeats):
            print(f"repetition {r + 1} of {args.repeats} ...", flush=True)
            q_cosim, w = fmu_cosim(path, pb, knee)
            wall["cosim"].append(w)
            for key, native, table in (("cosim_python", False, True), ("cosim_fn", True, False)):
                q_other, w = fmu_cosim(path, pb, knee, native=native, table=table)
                if not np.array_equal(q_other, q_cosim):
                    raise SystemExit(f"the master's runs disagree ({key})")
                wall[key].append(w)
            q_fast, w = fmu_fast_path(path, pb, knee)
            if not np.array_equal(q_fast, q_cosim):
                raise SystemExit("the FMU's fast path alone and the master disagree")
            wall["fast"].append(w)
            q_fast3, w = fmu_fast_path(path, pb, knee, fused=False)
            if not np.array_equal(q_fast3, q_cosim):
                raise SystemExit("the FMU's fused step and its three calls disagree")
            wall["fast3"].append(w)
            q_call, w = fmu_one_call(path, pb, held, n * H)
            wall["fmu_call"].append(w)
            if r == 0:
                # the references (accuracy 1e-8, not timed) and each candidate, to find the matching accuracy
                o = opensim(pb, knee, held, tmp, "ref", model, stepped=[REFERENCE_ACCURACY, *cands],
                            constant=[REFERENCE_ACCURACY])
                ref_q, ref_const = o["stepped_q"][0], o["constant_q"][0]
                os_q, os_wall = o["stepped_q"][1:], o["stepped_wall"][1:]
                err_fmu = errors(pb, q_cosim, ref_q)
                err_os = {a: errors(pb, q, ref_q) for a, q in zip(cands, os_q, strict=True)}
                ok = [a for a in cands if err_os[a][0] <= err_fmu[0] and err_os[a][1] <= err_fmu[1]]
                matched = max(ok) if ok else min(cands)
                o = opensim(pb, knee, held, tmp, "r0", model, restarted=[matched], one_call=[matched],
                            constant=[matched])
            else:
                o = opensim(pb, knee, held, tmp, f"r{r}", model, stepped=cands, restarted=[matched], one_call=[matched],
                            constant=[matched])
                os_wall = o["stepped_wall"]
            for a, w in zip(cands, os_wall, strict=True):
                wall[f"stepped {a:g}"].append(float(w))
            for mode in ("restarted", "one_call", "constant"):
                wall[mode].append(float(o[f"{mode}_wall"][0]))
            q_restarted, q_piece, q_const = o["restarted_q"][0], o["one_call_q"][0], o["constant_q"][0]

    t = {k: statistics.median(v) for k, v in wall.items()}
    print(f"\nbare walker (human_control = 0) from the dropped-and-moving start, {args.duration:g} s; "
          f"wall times: medians of {args.repeats} repetitions")
    print(f"(a) co-simulation, the knee torque sequence held per {H * 1e3:g} ms. Errors: largest |dq| over the "
          f"run at the {H * 1e3:g} ms samples against OpenSim stepped at accuracy {REFERENCE_ACCURACY:g}")
    print(_line("walker.fmu in an Execution (table source -> walker, recorder)", t["cosim"], err_fmu))
    print(_line("  the same in the master's Python loop", t["cosim_python"], err_fmu))
    print(_line("  a Python function as the source (before)", t["cosim_fn"], err_fmu))
    print(_line("walker.fmu fast path alone (no Execution)", t["fast"], err_fmu))
    print(_line("  the same with three FMI calls per step", t["fast3"], err_fmu))
    print(f"  per 1 ms step: Execution {t['cosim'] / n * 1e6:.2f} us (Python loop "
          f"{t['cosim_python'] / n * 1e6:.2f} us; Python source {t['cosim_fn'] / n * 1e6:.2f} us), "
          f"fast path {t['fast'] / n * 1e6:.2f} us "
          f"(three calls {t['fast3'] / n * 1e6:.2f} us), the C of one long doStep {t['fmu_call'] / n * 1e6:.2f} us")
    for a in cands:
        os_t = t[f"stepped {a:g}"]
        print(_line(f"OpenSim stepped, accuracy {a:g}", os_t, err_os[a],
                    f"   ratio {os_t / t['cosim']:5.1f}x / {os_t / t['fast']:5.1f}x"
                    + ("   <- matched" if a == matched else "")))
    print(_line(f"OpenSim, a new Manager each step, accuracy {matched:g}", t["restarted"],
                errors(pb, q_restarted, ref_q), f"   ratio {t['restarted'] / t['cosim']:5.1f}x"))
    ratio, ratio_fast = t[f"stepped {matched:g}"] / t["cosim"], t[f"stepped {matched:g}"] / t["fast"]
    verdict = "met" if ratio >= 50 else "NOT met"
    others = ", ".join(f"{t[f'stepped {matched:g}'] / t[k]:.0f}x {what}" for k, what in (
        ("cosim_python", "in the Python loop"), ("cosim_fn", "with a Python source, as before")))
    print(f"  => at the matched accuracy {matched:g} the co-simulation with walker.fmu is {ratio:.0f}x faster "
          f"than OpenSim (target >= 50x: {verdict}; {others}); the FMU's fast path alone is {ratio_fast:.0f}x "
          "faster")

    e_call, e_const = errors(pb, q_call, ref_const), errors(pb, q_const, ref_const)
    print(f"(b) one long call each, the knee torque held at {held:g} N.m. Errors at {args.duration:g} s against "
          f"OpenSim at {REFERENCE_ACCURACY:g} on the same run")
    print(_line(f"walker.fmu, one fmi2DoStep(0, {args.duration:g})", t["fmu_call"], e_call))
    print(_line(f"OpenSim, one Manager.integrate({args.duration:g}), accuracy {matched:g}", t["constant"], e_const,
                f"   ratio {t['constant'] / t['fmu_call']:.0f}x"))
    print("    the torque sequence in one call (PiecewiseConstantFunction controls), errors at the end:")
    print(_line(f"OpenSim, one Manager.integrate({args.duration:g}), accuracy {matched:g}", t["one_call"],
                errors(pb, q_piece, ref_q[-1]), f"   ratio to the FMU's fast path {t['one_call'] / t['fast']:.0f}x"))
    print(_line("walker.fmu fast path alone (as in (a))", t["fast"], errors(pb, q_cosim[-1], ref_q[-1])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
