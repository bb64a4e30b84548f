"""Cost of one 1 ms step: the FMU fast path against fmpy's wrappers, and the master's overhead on a real system.

Usage: ``python benchmarks/master_overhead.py [--steps N] [--repeats R] [--duration S] [--updates U]
[--clock wall|cpu]``

Part 1, the actuator FMU alone. Three loops over the same FMU with the same inputs, measured in the
same run, each repeated and summarised by the median:

- ``fmpy``: :class:`fmpy.fmi2.FMU2Slave`'s ``setReal``/``doStep``/``getReal`` with Python lists (the baseline);
- ``fast``: :class:`kneecosim.cosim.fmu_component.FMUComponent`'s ``set_inputs``/``step``/``get_outputs``
  (raw FMI calls on preallocated ctypes buffers, three foreign calls);
- ``fused``: its ``step_io`` (the same three in one foreign call, the wrapper's ``kneecosim_step``: how the
  master steps an FMU that exports it);
- ``master``: a whole :class:`kneecosim.cosim.master.Execution` base step of a two-component system, a Python
  source (as the prosthesis controller would be) connected to the FMU's three inputs: the fast path
  plus one Python component plus the master's data flow.

The outputs of the three FMU paths are checked to be identical, so the comparison is like for like.

Part 2, the realistic system: :func:`kneecosim.prosthesis_system.build_prosthesis_system` (the 100 Hz
prosthesis controller and the intact leg's FSM observer, the actuator FMU, the walker FMU) run by an
:class:`kneecosim.cosim.master.Execution` with a :class:`kneecosim.cosim.recorder.Recorder` of
:data:`kneecosim.walk.RECORDED` at every base step and the heel-strike/fall stop condition of
:func:`kneecosim.walk.walk`, for ``--duration`` simulated seconds, against the same work without the
master, measured in the same run:

- ``FMUs``: the two FMUs' fast paths (``step_io``, one foreign call per step) in a plain loop, fed the
  inputs the execution gave them (replayed from an untimed run), so the C work is the very same: the
  walker's outputs are checked to be bit-identical to the execution's;
- ``Python components``: the two controllers' own ``set_inputs``/``step``/``get_outputs`` at their 100 Hz,
  replayed the same way;
- the **master's overhead**: the execution's time less those two, i.e. the data flow, the scheduling,
  the recorder, the stop condition. Reported per base step [µs] and as a ratio to the FMUs' own cost.

Timings of part 2 are the best of ``--repeats`` (the machine is shared; the minimum is the least
disturbed), the three loops alternating within each repetition.

Part 3, the Gymnasium environment: its gait cycles per second (``--updates`` zero-action updates after a
reset) in the Python loop and the native loop, against the C floor (part 2's tapes replayed in C, scaled to
a gait cycle), with the ratio taken within each repetition, and the native loop's time per cycle split into
the stepping (``run_until``) and the rest (features, symmetry, the tuner's bookkeeping).

``--clock cpu`` times parts 2 and 3 by the process's CPU time instead of the wall clock: on a machine whose
other jobs come and go it measures the same work with far less scatter.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.native_loop import NATIVE_LOOP_ENV, native_loop_dir
from kneecosim.cosim.python_component import FunctionComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.fmus.build import build_shared_library
from kneecosim.prosthesis_system import BASE_STEP, CONTROLLER_STEP, build_prosthesis_system
from kneecosim.tuner.fsm import ProsthesisController
from kneecosim.walk import RECORDED, HeelStrikeStop

H = 0.001
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
clock = time.perf_counter
"""What the timings of parts 2 and 3 read (``--clock``): wall time, or this process's CPU time, which a
shared machine's other jobs disturb much less (each loop is one thread and never sleeps, so on an idle core
the two agree)."""
REPLAY_SOURCE = Path(__file__).resolve().parent / "c" / "fmu_replay.c"
INPUTS = {"torque_command": 10.0, "knee_angle": 0.4, "knee_velocity": 0.5}


def fmpy_slave(path: Path) -> tuple[FMU2Slave, list[int], list[int]]:
    md = read_model_description(str(path))
    unzipdir = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="baseline")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, [vr[n] for n in INPUTS], [vr[n] for n in outs]


def time_fmpy(slave: FMU2Slave, vr_in: list[int], vr_out: list[int], n: int) -> tuple[float, list[float]]:
    u = list(INPUTS.values())
    y: list[float] = []
    t0 = time.perf_counter()
    for j in range(n):
        slave.setReal(vr_in, u)
        slave.doStep(j * H, H)
        y = slave.getReal(vr_out)
    return (time.perf_counter() - t0) / n, y


def time_fast(c: FMUComponent, n: int) -> tuple[float, list[float]]:
    u = np.array([INPUTS[k] for k in c.inputs])
    y = np.empty(0)
    t0 = time.perf_counter()
    for j in range(n):
        c.set_inputs(u)
        c.step(j * H, H)
        y = c.get_outputs()
    return (time.perf_counter() - t0) / n, list(y)


def time_fused(c: FMUComponent, n: int) -> tuple[float, list[float]]:
    u = np.array([INPUTS[k] for k in c.inputs])
    step_io = c.step_io
    y = np.empty(0)
    t0 = time.perf_counter()
    for j in range(n):
        y = step_io(u, j * H, H)
    return (time.perf_counter() - t0) / n, list(y)


def time_master(ex: Execution, n: int) -> float:
    t0 = time.perf_counter()
    ex.run_until(ex.time + n * H)
    return (time.perf_counter() - t0) / n


# ------------------------------------------------------------------------------------ part 2: the real system

FMU_NAMES = ("actuator", "walker")
PYTHON_NAMES = ("controller", "intact_phase")
Step = tuple[float, float, np.ndarray]  # (t, h, the inputs the component was given for that step)


def tape(component: object) -> list[Step]:
    """Make ``component`` log every step it is given (time, step size, inputs): a list filled as it runs.

    The component's ``set_inputs``/``step`` are wrapped on the instance (before an Execution binds them),
    so whatever the master does, the tape holds exactly what the component saw (the master then makes the
    three calls instead of an FMU's ``step_io``, which would bypass the wrappers: the untaped runs that are
    timed must reproduce the taped one bit for bit, which checks the two paths against each other)."""
    steps: list[Step] = []
    last: list[np.ndarray] = [np.zeros(len(component.inputs))]
    set_inputs, step = component.set_inputs, component.step

    def logged_set_inputs(values: np.ndarray) -> None:
        last[0] = np.array(values, dtype=float)
        set_inputs(values)

    def logged_step(t: float, h: float) -> None:
        steps.append((t, h, last[0]))
        step(t, h)

    component.set_inputs = logged_set_inputs
    component.step = logged_step
    return steps


def prosthesis_system(fmu_dir: Path) -> tuple[System, ProsthesisController]:
    """The system :func:`kneecosim.walk.walk` runs, at the nominal impedance."""
    controller = ProsthesisController("controller")
    return build_prosthesis_system(fmu_dir, controller), controller


def time_execution(fmu_dir: Path, duration: float, native: bool,
                   taped: bool = False) -> tuple[float, int, dict[str, np.ndarray], dict[str, list[Step]]]:
    """One run as :func:`kneecosim.walk.walk` does it (recorder of :data:`kneecosim.walk.RECORDED`
    at every base step, its heel-strike/fall stop condition), in the native loop or the Python loop.
    Returns the wall time of ``run_until`` [s], the base steps, every component's final outputs and
    (``taped``) each component's steps (taped components are stepped by the Python loop)."""
    system, controller = prosthesis_system(fmu_dir)
    tapes = {m.name: tape(m.component) for m in system.members} if taped else {}
    with system:
        ex = Execution(system, native_loop=native)
        ex.add_observer(Recorder(RECORDED, capacity=round(duration / BASE_STEP) + 2))
        ex.initialize()
        stop = HeelStrikeStop(ex, controller, cycles=10**6)
        t0 = clock()
        r = ex.run_until(duration, stop=stop)
        wall = clock() - t0
        if native and not taped and ex.native_components != FMU_NAMES:
            raise SystemExit(f"the native loop steps {ex.native_components}, not {FMU_NAMES}")
        final = {m.name: np.array(m.component.get_outputs()) for m in system.members}
    return wall, r.steps, final, tapes


def _interleaved(members: dict, tapes: dict[str, list[Step]], names: tuple[str, ...]) -> list[tuple]:
    """(t, name, u, h) of every taped step of ``names``, in the order the execution made them."""
    calls = [(t, name, u, h) for name in names for t, h, u in tapes[name]]
    calls.sort(key=lambda x: x[0])  # stable: same-time steps keep the order of ``names``
    return calls


def replay(fmu_dir: Path, tapes: dict[str, list[Step]], names: tuple[str, ...]) -> tuple[float, dict[str, np.ndarray]]:
    """Fresh instances of the components ``names`` stepped alone through their tapes from Python, interleaved
    base step by base step as in the execution: wall time [s] and their final outputs."""
    system, _ = prosthesis_system(fmu_dir)
    with system:
        members = {m.name: m for m in system.members}
        for name in names:
            members[name].component.setup(0.0, dict(members[name].parameters))
        # an FMU's step_io (one foreign call, as the master steps it), else the three methods
        fns = {}
        for name in names:
            c = members[name].component
            fns[name] = getattr(c, "step_io", None) or (lambda u, t, h, c=c: (c.set_inputs(u), c.step(t, h),
                                                                             c.get_outputs())[2])
        calls = [(t, fns[name], u, h) for t, name, u, h in _interleaved(members, tapes, names)]
        t0 = clock()
        for t, step_io, u, h in calls:
            step_io(u, t, h)
        wall = clock() - t0
        final = {name: np.array(members[name].component.get_outputs()) for name in names}
    return wall, final


class _Fmu(ctypes.Structure):
    _fields_ = [("instance", ctypes.c_void_p), ("fused", ctypes.c_void_p), ("vr_in", ctypes.c_void_p),
                ("n_in", ctypes.c_int64), ("u", ctypes.c_void_p), ("vr_out", ctypes.c_void_p),
                ("n_out", ctypes.c_int64), ("y", ctypes.c_void_p), ("failed_call", ctypes.c_void_p)]


def _replay_function() -> ctypes._CFuncPtr:
    lib = ctypes.CDLL(str(build_shared_library("fmu_replay", [REPLAY_SOURCE], native_loop_dir())))
    fn = lib.kc_replay
    fn.restype = ctypes.c_int64
    return fn


def replay_in_c(fmu_dir: Path, tapes: dict[str, list[Step]]) -> tuple[float, dict[str, np.ndarray]]:
    """The FMUs' C floor: fresh instances of the two FMUs stepped through their tapes by a plain C loop
    (``benchmarks/c/fmu_replay.c``: copy the inputs, one ``kneecosim_step`` per step, nothing else):
    wall time [s] and their final outputs."""
    system, _ = prosthesis_system(fmu_dir)
    with system:
        members = {m.name: m for m in system.members}
        table = (_Fmu * len(FMU_NAMES))()
        for k, name in enumerate(FMU_NAMES):
            c = members[name].component
            c.setup(0.0, dict(members[name].parameters))
            b = c.native_binding()
            if b is None or not b.fused:
                raise SystemExit(f"{name}: no kneecosim_step to replay in C")
            table[k] = _Fmu(b.instance, b.fused, b.vr_in, b.n_in, b.u, b.vr_out, b.n_out, b.y, b.failed_call)
        calls = _interleaved(members, tapes, FMU_NAMES)
        stride = max(len(members[n].component.inputs) for n in FMU_NAMES)
        which = np.array([FMU_NAMES.index(name) for _, name, _, _ in calls], dtype=np.int64)
        t = np.array([c[0] for c in calls])
        h = np.array([c[3] for c in calls])
        u = np.zeros((len(calls), stride))
        for k, (_, _, uk, _) in enumerate(calls):
            u[k, :uk.size] = uk
        fn = _replay_function()
        ptr = ctypes.c_void_p
        t0 = clock()
        failed = fn(table, ctypes.c_int64(len(calls)), ptr(which.ctypes.data), ptr(t.ctypes.data),
                    ptr(h.ctypes.data), ptr(u.ctypes.data), ctypes.c_int64(stride))
        wall = clock() - t0
        if failed:
            raise SystemExit(f"the C replay failed at call {failed - 1}")
        final = {name: np.array(members[name].component.get_outputs()) for name in FMU_NAMES}
    return wall, final


def realistic(fmu_dir: Path, duration: float, repeats: int) -> tuple[dict[str, float], dict[str, list[float]],
                                                                      dict[str, list[Step]]]:
    """Part 2: best-of-``repeats`` per-base-step times [s] of the execution (Python loop and native loop),
    the FMUs alone (from Python and in C) and the Python components alone, on the same work (checked
    bit-identical); the ratios of each repetition's loops to its own C floor (the machine's load changes
    from one repetition to the next, less within one); and the tapes."""
    _, steps, final, tapes = time_execution(fmu_dir, duration, native=False, taped=True)
    keys = ("python loop", "native loop", "fmus", "fmus in C", "python")
    best = dict.fromkeys(keys, math.inf)
    ratios: dict[str, list[float]] = {"python loop": [], "native loop": []}
    for _ in range(repeats):
        now: dict[str, float] = {}
        for key, native in (("python loop", False), ("native loop", True)):
            wall, n, final_again, _ = time_execution(fmu_dir, duration, native)
            if n != steps or any(not np.array_equal(final[k], final_again[k]) for k in final):
                raise SystemExit(f"the execution ({key}) does not reproduce the taped run")
            now[key] = wall / steps
        for key, names in (("fmus", FMU_NAMES), ("python", PYTHON_NAMES), ("fmus in C", FMU_NAMES)):
            wall, out = replay(fmu_dir, tapes, names) if key != "fmus in C" else replay_in_c(fmu_dir, tapes)
            bad = [k for k in names if not np.array_equal(out[k], final[k])]
            if bad:
                raise SystemExit(f"replaying {bad} alone ({key}) does not reproduce the execution's outputs")
            now[key] = wall / steps
        for key in keys:
            best[key] = min(best[key], now[key])
        for key in ratios:
            ratios[key].append(now[key] / now["fmus in C"])
    best["steps"] = steps
    return best, ratios, tapes


def report_realistic(t: dict[str, float], ratios: dict[str, list[float]], repeats: int) -> None:
    us = {k: v * 1e6 for k, v in t.items() if k != "steps"}
    floor = us["fmus in C"]
    print(f"prosthesis system (controller and intact_phase at {1 / CONTROLLER_STEP:g} Hz, actuator and walker "
          f"FMUs, recorder of {len(RECORDED)} signals at every step, heel-strike stop), {t['steps']} base steps "
          f"of {BASE_STEP * 1e3:g} ms; times: best of {repeats}; ratios: median over the repetitions of each "
          "one's own ratio")
    for key, what in (("python loop", "Execution, Python loop (before)"), ("native loop", "Execution, native loop")):
        print(f"  {what:34s}: {us[key]:7.2f} us/step   = {statistics.median(ratios[key]):.2f} x the FMUs' C")
    r = statistics.median(ratios["native loop"])
    print(f"  {'native / Python loop':34s}: {us['native loop'] / us['python loop']:.2f}   "
          f"(target: native <= 1.5 x the FMUs' C: {'met' if r <= 1.5 else 'NOT met'})")
    print(f"  {'the two FMUs in C (replayed)':34s}: {floor:7.2f} us/step   (the floor: one kneecosim_step each, "
          "from a C loop)")
    print(f"  {'the two FMUs from Python (step_io)':34s}: {us['fmus']:7.2f} us/step   = {us['fmus'] / floor:.2f} x "
          "(one ctypes call each)")
    print(f"  {'the Python controllers':34s}: {us['python']:7.2f} us/step   (their own steps, replayed)")


def env_cycles(fmu_dir: Path, native: bool, updates: int) -> tuple[float, float, int, int]:
    """The Gymnasium environment stepped ``updates`` times with a zero action after its reset: the time
    of the steps [s], the part of it in the co-simulation's ``run_until`` (the stepping; the rest is the
    features, the symmetry and the tuner's bookkeeping) [s], the gait cycles and base steps they ran."""
    from kneecosim.env import TuningEnv

    os.environ[NATIVE_LOOP_ENV] = "1" if native else "0"  # the env's executions read it when made
    env = TuningEnv(fmu_dir)
    try:
        env.reset(seed=7)
        ex = env._cycles.execution
        stepping = [0.0]
        run_until = ex.run_until

        def timed(*args, **kwargs):  # on the instance: the trial's own calls, nothing else
            t = clock()
            try:
                return run_until(*args, **kwargs)
            finally:
                stepping[0] += clock() - t

        ex.run_until = timed
        c0, j0 = env._cycles.cycles, ex.step_count
        t0 = clock()
        for _ in range(updates):
            _, _, terminated, truncated, _ = env.step(np.zeros((4, 3)))
            if terminated or truncated:
                break
        wall = clock() - t0
        return wall, stepping[0], env._cycles.cycles - c0, ex.step_count - j0
    finally:
        env.close()
        os.environ.pop(NATIVE_LOOP_ENV, None)


def report_env(fmu_dir: Path, updates: int, repeats: int, tapes: dict[str, list[Step]], steps: int) -> None:
    """Part 3: the environment's gait cycles per second, Python loop against native loop, and the C floor:
    the cycles per second if only the FMUs' C ran, from part 2's tapes (``steps`` base steps) replayed in C
    in each repetition, whose ratios are taken within it."""
    best = {False: 0.0, True: 0.0, "floor": 0.0}
    ratios: list[float] = []
    split: list[tuple[float, float]] = []  # the native loop's (stepping, rest) per cycle [s], per repetition
    per_cycle = 0.0
    for _ in range(repeats):
        now = {}
        for native in (False, True):
            wall, stepping, cycles, n = env_cycles(fmu_dir, native, updates)
            now[native] = cycles / wall
            per_cycle = n / cycles
            if native:
                split.append((stepping / cycles, (wall - stepping) / cycles))
        now["floor"] = 1.0 / (replay_in_c(fmu_dir, tapes)[0] / steps * per_cycle)
        for key, value in now.items():
            best[key] = max(best[key], value)
        ratios.append(now[True] / now["floor"])
    r = statistics.median(ratios)
    print(f"Gymnasium environment (kneecosim/Tuning-v0), {updates} updates of one gait cycle "
          f"(~{per_cycle:.0f} base steps each), one process; best of {repeats}, ratio: median of the repetitions'")
    print(f"  Python loop (before)   : {best[False]:7.1f} gait cycles/s")
    ok = best[True] >= 150 and r >= 0.7
    print(f"  native loop            : {best[True]:7.1f} gait cycles/s   = {best[True] / best[False]:.2f} x the "
          f"Python loop, {r:.2f} x the C floor (target >= 150/s and >= 0.7 x: {'met' if ok else 'NOT met'})")
    print(f"  C floor (FMUs' C only) : {best['floor']:7.1f} gait cycles/s")
    stepping, rest = min(split, key=sum)
    print(f"  native loop, per cycle : {(stepping + rest) * 1e3:.2f} ms = {stepping * 1e3:.2f} ms stepping (run_until) "
          f"+ {rest * 1e3:.2f} ms features, symmetry and tuner (the fastest repetition)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per repetition (default 20000)")
    ap.add_argument("--repeats", type=int, default=5, help="repetitions (default 5)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated time of part 2 [s] (default 3)")
    ap.add_argument("--updates", type=int, default=30, help="environment steps of part 3 (default 30)")
    ap.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                    help="what parts 2 and 3 time: wall time or the process's CPU time (default wall)")
    args = ap.parse_args()
    global clock
    clock = CLOCKS[args.clock]

    from kneecosim.fmu_models import build_fmus
    from kneecosim.fmus.locations import DEFAULT_FMU_DIR

    fmu_dir = DEFAULT_FMU_DIR
    path = build_fmus(fmu_dir, ["actuator", "walker"])["actuator"]
    slave, vr_in, vr_out = fmpy_slave(path)
    fast = FMUComponent(path, "actuator")
    fast.setup(0.0, {})
    system = System(base_step=H)
    u = list(INPUTS.values())
    system.add(FunctionComponent("source", lambda t, h, _u: u, inputs=(), outputs=tuple(INPUTS)))
    system.add(FMUComponent(path, "actuator"))
    system.connect(*(f"source.{k} -> actuator.{k}" for k in INPUTS))
    ex = Execution(system)
    ex.initialize()

    n = args.steps
    fused = FMUComponent(path, "actuator")
    fused.setup(0.0, {})
    if not fused.has_fused_step:
        raise SystemExit(f"{path} does not export kneecosim_step (an FMU built before it existed?)")
    t_fmpy, t_fast, t_fused, t_master = [], [], [], []
    for _ in range(args.repeats):
        dt, y_ref = time_fmpy(slave, vr_in, vr_out, n)
        t_fmpy.append(dt)
        dt, y_fast = time_fast(fast, n)
        t_fast.append(dt)
        dt, y_fused = time_fused(fused, n)
        t_fused.append(dt)
        t_master.append(time_master(ex, n))
        if y_ref != y_fast or y_ref != y_fused:
            raise SystemExit(f"fast paths and fmpy disagree: {y_fast}, {y_fused} vs {y_ref}")
    m_fmpy, m_fast, m_fused, m_master = (statistics.median(x) * 1e6 for x in (t_fmpy, t_fast, t_fused, t_master))
    print(f"actuator FMU, {n} steps of {H * 1e3:g} ms, median of {args.repeats} repetitions")
    print(f"  fmpy FMU2Slave wrappers : {m_fmpy:7.2f} us/step")
    print(f"  fast path, three calls  : {m_fast:7.2f} us/step   ratio fast/fmpy = {m_fast / m_fmpy:.2f}")
    print(f"  fast path, step_io      : {m_fused:7.2f} us/step   ratio fused/fmpy = {m_fused / m_fmpy:.2f}, "
          f"fused/three calls = {m_fused / m_fast:.2f}")
    print(f"  master base step        : {m_master:7.2f} us/step   (Python source -> FMU, whole Execution step)")
    slave.terminate()
    slave.freeInstance()
    fast.close()
    fused.close()
    system.close()

    t, ratios, tapes = realistic(fmu_dir, args.duration, args.repeats)
    report_realistic(t, ratios, args.repeats)
    report_env(fmu_dir, args.updates, args.repeats, tapes, int(t["steps"]))


if __name__ == "__main__":
    main()
