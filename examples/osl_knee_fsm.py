"""A four-state knee impedance controller written against the Open Source Leg SDK, walking kneecosim's virtual subject.

Run it in the OSL environment (``make osl``):

    .venv-osl/bin/python examples/osl_knee_fsm.py --cycles 10 --out results/osl_example

It is an ordinary SDK controller: an ``OpenSourceLeg``, a ``StateMachine`` of early/late stance and early/late swing
whose transitions read the load cell and the knee encoder, a ``SoftRealtimeLoop``, and per state an impedance
(``set_output_impedance``, ``set_output_position``). On a real leg the leg would be built from a ``DephyActuator``
and the OSL's sensors; here one line builds it from kneecosim's virtual leg (:func:`kneecosim_osl.virtual_leg.
virtual_osl`), served by ``kneecosim virtual-leg`` (started by this script unless ``--leg`` names a running one).
The impedances and the body weight come from the leg when it starts (``osl.knee.subject``, the server's INFO
packet), so the same script walks the 5-segment walker's subjects and the amputees of the 7-segment walker
(``--subject TF1``).

On a leg served by ``kneecosim tune --serve-leg ADDRESS`` (``--leg ADDRESS``) kneecosim's tuner tunes it: each
update's table arrives from the leg (``osl.knee.tuned_table``) and the states take it at the next tick, until the
trial ends and the leg stops the walk.

Writes ``knee_angles.csv`` (time [s], state, both knees [deg], the load cell [N]), ``summary.json`` and
``knee_profiles.png`` (the prosthesis knee against the intact knee over the normalised gait cycle).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from opensourceleg.actuators.base import CONTROL_MODES
from opensourceleg.control.fsm import State, StateMachine
from opensourceleg.robots.osl import OpenSourceLeg
from opensourceleg.utilities import SoftRealtimeLoop

from kneecosim_osl.virtual_leg import SubjectInfo, virtual_osl

ROOT = Path(__file__).resolve().parents[1]
FREQUENCY = 200  # Hz: the controller's loop and the actuator's update rate

# ------------- FSM PARAMETERS ---------------- #
# The impedance of each state, stiffness K [N·m/rad], damping B [N·m·s/rad], equilibrium θe [rad], is the subject's
# nominal: the served walker's intact knee's own impedances, so that the prosthesis can mirror it. The virtual leg
# tells it, with the body mass, when the session opens (`osl.knee.subject`), so this script holds no walker's
# numbers (on a real leg a clinician's starting values would stand there). Each state is one phase of that table.
STATE_PHASES = {"e_stance": "STF",  # STATE 1: EARLY STANCE (loading response, stance flexion)
                "l_stance": "STE",  # STATE 2: LATE STANCE (stance extension)
                "e_swing": "SWF",  # STATE 3: EARLY SWING (swing flexion)
                "l_swing": "SWE"}  # STATE 4: LATE SWING (swing extension)

# Transitions: the load cell reads the body's weight negative (compression), as an OSL's does. Its thresholds are
# fractions of the subject's body weight, so that one script serves a light and a heavy subject.
LOAD_ESWING = -0.035  # × body weight: above it (less compression) the foot is off the ground: swing begins
LOAD_ESTANCE = -0.08  # × body weight: below it the foot is loaded again: heel strike
KNEE_VELOCITY_EXTENDING = -0.1  # rad/s: the knee has begun to extend
MIN_TIME_IN_STATE = 0.05  # s


def create_fsm(subject: SubjectInfo) -> StateMachine:
    """The four states, each carrying its impedance from ``subject``'s nominal table, and the transitions between
    them (their criteria read the leg that `fsm.update(osl=...)` passes; the load thresholds scale with
    ``subject.body_weight`` [N])."""
    unloaded, loaded = LOAD_ESWING * subject.body_weight, LOAD_ESTANCE * subject.body_weight

    def extending(osl: OpenSourceLeg) -> bool:
        """Early to late stance, early to late swing: the knee extends (its flexion peak is past)."""
        return osl.knee.output_velocity < KNEE_VELOCITY_EXTENDING

    def toe_off(osl: OpenSourceLeg) -> bool:
        """Stance to early swing: the foot unloads (a stance that unloads before it extends goes straight there)."""
        return osl.loadcell.fz > unloaded

    def heel_strike(osl: OpenSourceLeg) -> bool:
        """Late swing to early stance: the foot loads."""
        return osl.loadcell.fz < loaded

    states = {}
    for name, phase in STATE_PHASES.items():
        k, b, theta = subject.nominal[phase]
        minimum = 0.0 if name == "l_stance" else MIN_TIME_IN_STATE
        states[name] = State(name, minimum_time_in_state=minimum, knee_k=k, knee_b=b, knee_theta=theta)
    e_stance, l_stance, e_swing, l_swing = states.values()
    fsm = StateMachine(states=list(states.values()), initial_state_name="e_stance")
    fsm.add_transition(e_stance, e_swing, "toe_off_early", criteria=toe_off)
    fsm.add_transition(e_stance, l_stance, "stance_extension", criteria=extending)
    fsm.add_transition(l_stance, e_swing, "toe_off", criteria=toe_off)
    fsm.add_transition(e_swing, l_swing, "swing_extension", criteria=extending)
    fsm.add_transition(l_swing, e_stance, "heel_strike", criteria=heel_strike)
    return fsm


def apply_table(fsm: StateMachine, table: dict[str, tuple[float, float, float]]) -> None:
    """Each state's impedance from ``table`` (phase → K [N·m/rad], B [N·m·s/rad], θe [rad]): a tuner's new values,
    from the next tick on."""
    for name, phase in STATE_PHASES.items():
        state = fsm.get_state_by_name(name)
        state.knee_k, state.knee_b, state.knee_theta = table[phase]


def start_leg_server(subject: str, python: Path, nominal: Path | None = None) -> tuple[subprocess.Popen, str]:
    """``kneecosim virtual-leg`` in kneecosim's own environment (``python``), on a free port: (process, address).
    ``nominal``: the impedance table its INFO sends instead of the walker's (a prosthesis fitted to the subject)."""
    if not python.is_file():
        raise SystemExit(f"osl_knee_fsm: kneecosim's environment is missing ({python}); run `make fmus` first, or "
                         "start `kneecosim virtual-leg --port P` yourself and pass --leg udp://127.0.0.1:P")
    fitted = ["--nominal-impedance", str(nominal)] if nominal is not None else []
    proc = subprocess.Popen([str(python), "-m", "kneecosim.cli", "virtual-leg", "--port", "0", "--subject", subject,
                             "--fmus", str(ROOT / "build" / "fmus"), *fitted], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    found = re.search(r"udp://[0-9.]+:\d+", line)
    if not found:
        proc.kill()
        raise SystemExit(f"osl_knee_fsm: kneecosim virtual-leg did not start (it said {line!r})")
    return proc, found.group(0)


def profiles(t: np.ndarray, angle: np.ndarray, strikes: list[float], n: int = 101) -> np.ndarray:
    """``angle`` resampled on ``n`` points of each cycle between consecutive heel strikes [s]: cycles × n."""
    rows = []
    for t0, t1 in zip(strikes[:-1], strikes[1:], strict=True):
        rows.append(np.interp(np.linspace(t0, t1, n), t, angle))
    return np.array(rows)


def heel_strikes(t: np.ndarray, fz: np.ndarray, threshold: float) -> list[float]:
    """Times [s] at which a load cell's reading falls through ``threshold`` [N] (the foot loads)."""
    loaded = fz < threshold
    return [float(t[i]) for i in np.flatnonzero(loaded[1:] & ~loaded[:-1]) + 1]


def knee_profiles(t: np.ndarray, knee: np.ndarray, intact: np.ndarray, fz: np.ndarray, intact_fz: np.ndarray,
                  threshold: float) -> dict[str, np.ndarray]:
    """Both knees [deg] over the normalised gait cycle, each from its own foot's heel strike (its load cell through
    ``threshold`` [N]): ``{"prosthesis": cycles × 101, "intact": ...}``, the complete cycles after the first (which
    starts from standing)."""
    return {side: profiles(t, angle, heel_strikes(t, load, threshold))[1:]
            for side, angle, load in (("prosthesis", knee, fz), ("intact", intact, intact_fz))}


def compare_profiles(p: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    """The prosthesis knee against the intact knee [deg]: cycles of each, their mean swing peaks, and the RMS and
    largest difference of their mean profiles over the cycle (None without a complete cycle of each)."""
    out: dict[str, float | int | None] = {"prosthesis_cycles": len(p["prosthesis"]), "intact_cycles": len(p["intact"])}
    if not (len(p["prosthesis"]) and len(p["intact"])):
        return out | dict.fromkeys(("knee_swing_peak_deg", "intact_swing_peak_deg", "profile_rms_deg",
                                    "profile_max_deg"))
    difference = p["prosthesis"].mean(axis=0) - p["intact"].mean(axis=0)
    return out | {"knee_swing_peak_deg": float(p["prosthesis"].max(axis=1).mean()),
                  "intact_swing_peak_deg": float(p["intact"].max(axis=1).mean()),
                  "profile_rms_deg": float(np.sqrt(np.mean(difference**2))),
                  "profile_max_deg": float(np.abs(difference).max())}


def write_figure(out: Path, p: dict[str, np.ndarray], subject: str) -> Path:
    """Both knees [deg] over the normalised gait cycle (mean ± SD of :func:`knee_profiles`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    pct = np.linspace(0, 100, 101)
    for label, side, color in (("prosthesis (OSL controller)", "prosthesis", "C0"), ("intact knee", "intact", "C1")):
        if len(p[side]):
            m, s = p[side].mean(axis=0), p[side].std(axis=0)
            ax.plot(pct, m, color=color, label=f"{label}, {len(p[side])} cycles")
            ax.fill_between(pct, m - s, m + s, color=color, alpha=0.25)
    ax.set_xlabel("gait cycle [%] (from each knee's own heel strike)")
    ax.set_ylabel("knee flexion [deg]")
    ax.legend()
    ax.set_title(f"Four-state OSL impedance controller on kneecosim's subject {subject}")
    fig.tight_layout()
    path = out / "knee_profiles.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=10, help="gait cycles to walk (default: %(default)s)")
    p.add_argument("--subject", default="nominal", help="kneecosim's virtual subject (default: %(default)s)")
    p.add_argument("--leg", help="a running `kneecosim virtual-leg` (udp://HOST:PORT); default: start one")
    p.add_argument("--nominal-impedance", type=Path, help="the started leg's table for the subject (kneecosim's "
                   "impedance JSON: a prosthesis fitted to it); default: the walker's nominal")
    p.add_argument("--realtime", action="store_true",
                   help="pace the loop to the wall clock (default: lock-step, as fast as the co-simulation)")
    p.add_argument("--kneecosim-python", type=Path, default=ROOT / ".venv" / "bin" / "python",
                   help="the Python of kneecosim's environment, to start the leg server (default: %(default)s)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "osl_example", help="output folder")
    args = p.parse_args(argv)
    if not 1 <= args.cycles <= 1000:
        p.error(f"--cycles {args.cycles} must be in 1..1000")

    server = None
    address = args.leg
    if address is None:
        server, address = start_leg_server(args.subject, args.kneecosim_python, args.nominal_impedance)
    try:
        # The one line that differs from a controller for the real leg, which would build its OpenSourceLeg from a
        # DephyActuator, the joint encoder and the load cell.
        osl = virtual_osl(address, frequency=FREQUENCY, realtime=args.realtime)
        clock = SoftRealtimeLoop(dt=1.0 / FREQUENCY, report=False)
        rows: list[tuple[float, str, float, float, float, float]] = []
        strikes, fallen, stopped, applied = 0, False, False, 0
        with osl:
            subject = osl.knee.subject  # the served walker's nominal impedances and the body mass (the leg's INFO)
            fsm = create_fsm(subject)
            osl.update()
            osl.knee.set_control_mode(mode=CONTROL_MODES.IMPEDANCE)
            fsm.start()
            for t in clock:
                osl.update()
                # A leg hosting kneecosim's tuner (`kneecosim tune --serve-leg`) sends its tables as it tunes
                if osl.knee.table_updates != applied:
                    apply_table(fsm, osl.knee.tuned_table)
                    applied = osl.knee.table_updates
                previous = fsm.current_state.name
                fsm.update(osl=osl)
                state = fsm.current_state
                osl.knee.set_output_impedance(k=state.knee_k, b=state.knee_b)
                osl.knee.set_output_position(value=state.knee_theta)
                rows.append((t, state.name, np.rad2deg(osl.knee.output_position),
                             np.rad2deg(osl.sensors["intact_knee"].position), osl.loadcell.fz,
                             osl.sensors["intact_loadcell"].fz))
                strikes += previous == "l_swing" and state.name == "e_stance"
                fallen, stopped = osl.knee.fallen, osl.knee.stopped  # stopped: the tuning trial has ended
                if fallen or stopped or strikes > args.cycles or t > 3.0 * args.cycles + 5.0:
                    clock.stop()
            fsm.stop()
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=10)

    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "knee_angles.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "state", "knee_deg", "intact_knee_deg", "loadcell_fz_n", "intact_loadcell_fz_n"])
        w.writerows(rows)
    data = np.array([(r[0], r[2], r[3], r[4], r[5]) for r in rows])
    p = knee_profiles(*data.T, threshold=LOAD_ESTANCE * subject.body_weight)
    figure = write_figure(args.out, p, args.subject)
    cycles = min(strikes, args.cycles)
    summary = {"subject": args.subject, "walker_segments": subject.walker_segments, "body_mass_kg": subject.body_mass,
               "nominal": subject.nominal, "cycles": cycles, "fallen": bool(fallen),
               "simulated_s": float(data[-1, 0]), "lock_step": not args.realtime,
               "knee_peak_deg": float(data[:, 1].max()), "intact_knee_peak_deg": float(data[:, 2].max()),
               "tables_applied": applied, "stopped_by_leg": bool(stopped), "last_table": osl.knee.tuned_table,
               **compare_profiles(p)}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"osl_knee_fsm: {cycles} gait cycles of subject {args.subject} in {summary['simulated_s']:.2f} s "
          f"({'fell' if fallen else 'no fall'}{f'; {applied} tables from the tuner' if applied else ''}"
          f"{'; the leg stopped the walk' if stopped else ''}); {figure}")
    return 1 if fallen or (cycles < args.cycles and not stopped) else 0


if __name__ == "__main__":
    sys.exit(main())
