"""The human inside the walker, as CasADi expressions compiled into the walker FMU: FSM impedance control of the
intact knee and both hips, speed regulation and foot placement, stride noise and the co-adaptation law.

Every number is an FMU parameter (:data:`PARAMETERS`), so a virtual subject is a parameter set. The control
laws and where their defaults come from: ``docs/human-controller.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from kneecosim.models.phases import PHASES


@dataclass(frozen=True)
class Param:
    """One human-controller parameter: an FMU parameter of the walker."""

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str


def _knee_rows() -> list[Param]:
    # Intact-knee impedances per phase (K [N·m/rad], B [N·m·s/rad], θe [deg]), from kneecosim.tools.gait_search;
    # they are also the prosthesis's nominal table, and ±20 % of each stays inside kneecosim.tuner.impedance's
    # DEFAULT_BOUNDS (STE's θe was rounded down to 12.4° for that). STF: a stiff spring about 17°
    # (weight acceptance), STE: stiff about 12°, SWF: a soft, well-damped pull towards 52° (the swing
    # flexion is mostly the thigh's doing), SWE: a damped spring that straightens the knee for heel strike.
    nominal = {"STF": (900.0, 11.1, 16.7), "STE": (700.0, 7.08, 12.4),
               "SWF": (100.0, 9.84, 52.4), "SWE": (90.4, 12.5, 2.2)}
    rows: list[Param] = []
    for ph, (k, b, th) in nominal.items():
        rows += [
            Param(f"knee_l_K_{ph}", k, 0.0, 2000.0, "N.m/rad", f"intact knee stiffness in {ph}"),
            Param(f"knee_l_B_{ph}", b, 0.0, 200.0, "N.m.s/rad", f"intact knee damping in {ph}"),
            Param(f"knee_l_theta_e_{ph}", th * 3.141592653589793 / 180.0, -0.2, 2.0, "rad",
                  f"intact knee equilibrium angle in {ph}"),
        ]
    return rows


PARAMETERS: tuple[Param, ...] = (
    Param("grf_on", 60.0, 1.0, 1000.0, "N", "vertical foot force above which a foot counts as loaded (heel strike)"),
    Param("grf_off", 25.0, 0.0, 1000.0, "N", "vertical foot force below which a loaded foot counts as unloaded"),
    Param("knee_vel_threshold", 0.1, 0.0, 5.0, "rad/s",
          "knee extension speed that ends STF and SWF (the flexion peak has passed)"),
    Param("t_min_phase", 0.05, 0.0, 0.5, "s", "shortest time in a phase before a knee-motion transition"),
    *_knee_rows(),
    Param("hip_stance_K", 267.0, 0.0, 2000.0, "N.m/rad", "stance hip stiffness"),
    Param("hip_stance_B", 136.0, 0.0, 500.0, "N.m.s/rad", "stance hip damping"),
    Param("hip_stance_theta_e", -0.302, -2.0, 1.0, "rad", "stance hip equilibrium angle (extension: negative)"),
    Param("hip_preswing_K", 113.0, 0.0, 2000.0, "N.m/rad", "trailing (pre-swing) hip stiffness in double support"),
    Param("hip_preswing_B", 24.3, 0.0, 500.0, "N.m.s/rad", "trailing (pre-swing) hip damping in double support"),
    Param("hip_preswing_theta", -0.0791, -1.0, 1.5, "rad", "trailing (pre-swing) hip equilibrium angle"),
    Param("hip_swing_K", 347.0, 0.0, 3000.0, "N.m/rad", "swing hip servo stiffness"),
    Param("hip_swing_B", 25.5, 0.0, 500.0, "N.m.s/rad", "swing hip servo damping"),
    Param("hip_swing_theta_d0", 0.482, -0.5, 1.5, "rad", "swing hip target at zero placement feedback"),
    Param("hip_swf_offset", 0.665, -1.0, 1.5, "rad", "added to the swing hip target in SWF (early swing)"),
    Param("c_d", 0.0, -5.0, 5.0, "rad/m", "foot placement gain on the pelvis distance ahead of the stance foot"),
    Param("c_v", 0.0, -5.0, 5.0, "rad/(m/s)", "foot placement gain on the pelvis speed error"),
    Param("v_target", 1.19, 0.0, 3.0, "m/s", "pelvis speed the stance hip and the placement regulate "
          "towards (instantaneous; the mean over a cycle is lower, the body slows in mid-stance)"),
    Param("k_speed", 281.0, 0.0, 1000.0, "N.m/(m/s)", "single-stance hip extension torque per m/s of speed "
          "shortfall (explicit speed regulation)"),
    Param("hip_torque_max", 150.0, 1.0, 500.0, "N.m", "hip torque magnitude limit (muscle strength)"),
    Param("knee_torque_max", 150.0, 1.0, 500.0, "N.m", "intact knee torque magnitude limit"),
    # Stride-to-stride variability: fresh Gaussian offsets of the human's targets at every intact heel strike.
    Param("noise_seed", 1.0, 1.0, 2147483646.0, "1",
          "seed of the stride noise generator (an integer; Park-Miller minimal standard generator)"),
    Param("noise_knee_theta_e", 0.0, 0.0, 0.2, "rad",
          "standard deviation of the intact knee's STF and SWF equilibrium angles, drawn per stride"),
    Param("noise_hip_swing", 0.0, 0.0, 0.2, "rad", "standard deviation of the swing hip target, drawn per stride"),
    Param("noise_v_target", 0.0, 0.0, 0.5, "m/s", "standard deviation of the speed target, drawn per stride"),
    # Co-adaptation: the intact knee's stance-flexion equilibrium drifts while the prosthesis feels asymmetric.
    Param("adapt_rate", 0.0, 0.0, 1.0, "1/stride",
          "fraction of the remaining way to the adapted stance-flexion set point taken per stride at full drive"),
    Param("adapt_sign", 0.0, -1.0, 1.0, "1",
          "direction of the adaptation: +1 the intact stance flexion grows (AB1-like), -1 it shrinks (AB2-like)"),
    Param("adapt_max", 0.0, 0.0, 0.3, "rad", "largest change of the intact knee's STF equilibrium angle"),
    Param("adapt_asymmetry_ref", 0.035, 1e-4, 1.0, "rad",
          "stance-flexion peak asymmetry (prosthesis minus intact) at which the adaptation drive is full"),
    # Treadmill (the belt speed ``treadmill_speed`` is a body parameter of kneecosim.models.multibody: the contact
    # model's floor moves backward at it; the human regulates its speed relative to the belt).
    Param("treadmill_position_gain", 0.3, 0.0, 5.0, "1/s",
          "on a treadmill, speed-target increase per metre the pelvis is behind its start position"),
)

PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)
CONTROLLER_STATE_NAMES = ("phase_r", "phase_l", "t_phase_r", "t_phase_l", "t_strike_r", "t_strike_l",
                          "rng", "noise_knee_stf", "noise_knee_swf", "noise_hip", "noise_v",
                          "peak_r", "peak_l", "last_peak_r", "last_peak_l", "adapt_theta_e", "strides")
"""Discrete states: each leg's phase (0..3, as a float), the time it has spent in it [s] and the time
since its last heel strike [s]; the stride noise generator's state and the current stride's offsets
[rad, rad, rad, m/s]; each knee's running and last stance-flexion peak [rad]; the adapted offset of
the intact knee's STF equilibrium angle [rad]; and the number of intact heel strikes."""
N_CONTROLLER_STATES = len(CONTROLLER_STATE_NAMES)


@dataclass(frozen=True)
class LegSignals:
    """What one leg's controller senses (CasADi expressions): joint angles [rad], speeds [rad/s],
    the foot's vertical ground force [N] and its horizontal position [m]."""

    hip: ca.SX
    hip_u: ca.SX
    knee: ca.SX
    knee_u: ca.SX
    grf_y: ca.SX
    foot_x: ca.SX
    ankle: ca.SX | None = None
    """Dorsiflexion-positive ankle angle [rad] (the 7-segment walker only)."""
    ankle_u: ca.SX | None = None


def _sat(v: ca.SX, limit: ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(v, -limit), limit)


def _next_phase(phase, t_phase, leg: LegSignals, p) -> tuple[ca.SX, ca.SX]:
    """One leg's FSM transition, evaluated once per internal step: the prosthesis FSM's rules
    (:mod:`kneecosim.tuner.fsm`), so the intact knee's phases mean what the prosthesis's do."""
    loaded = leg.grf_y > p["grf_on"]
    unloaded = leg.grf_y < p["grf_off"]
    extending = ca.logic_and(leg.knee_u < -p["knee_vel_threshold"], t_phase > p["t_min_phase"])
    new = ca.if_else(
        phase == 0,
        ca.if_else(ca.logic_or(unloaded, extending), 1, 0),
        ca.if_else(
            phase == 1,
            ca.if_else(unloaded, 2, 1),
            ca.if_else(
                phase == 2,
                ca.if_else(extending, 3, 2),
                ca.if_else(ca.logic_and(loaded, t_phase > p["t_min_phase"]), 0, 3),
            ),
        ),
    )
    return new, new == phase


def _knee_impedance(phase, knee, knee_u, p, theta_e_offset: dict[str, ca.SX]) -> ca.SX:
    """τ = −[K(θ−θe) + Bω] with the row of the current phase (intact knee); ``theta_e_offset`` adds the
    stride noise and the adaptation to a phase's θe [rad]."""
    tau = 0
    for i, ph in enumerate(PHASES):
        theta_e = p[f"knee_l_theta_e_{ph}"] + theta_e_offset.get(ph, 0)
        row = -(p[f"knee_l_K_{ph}"] * (knee - theta_e) + p[f"knee_l_B_{ph}"] * knee_u)
        tau = tau + ca.if_else(phase == i, row, 0)
    return _sat(tau, p["knee_torque_max"])


def _hip_torque(phase, trailing, leg: LegSignals, stance_foot_x, pelvis_x, speed_err, hip_offset, p) -> ca.SX:
    """Hip torque [N·m] of one leg: stance push, pre-swing (trailing leg in double support), or swing servo.
    ``speed_err`` is the speed over the ground surface minus its target [m/s]."""
    in_stance = phase <= 1
    stance = (
        -(p["hip_stance_K"] * (leg.hip - p["hip_stance_theta_e"]) + p["hip_stance_B"] * leg.hip_u)
        # slower than wanted (speed_err < 0) → more extension (negative) torque, which drives the body
        # forward over the pinned stance foot
        + p["k_speed"] * speed_err
    )
    # A trailing leg still on the ground must not push its foot down (a hip flexion torque on a stiff
    # leg loads the foot): a weak servo lets the body's motion over the leading leg unload it.
    preswing = -(p["hip_preswing_K"] * (leg.hip - p["hip_preswing_theta"]) + p["hip_preswing_B"] * leg.hip_u)
    theta_d = p["hip_swing_theta_d0"] + hip_offset + p["c_d"] * (pelvis_x - stance_foot_x) + p["c_v"] * speed_err
    theta_d = theta_d + ca.if_else(phase == 2, p["hip_swf_offset"], 0)
    swing = -(p["hip_swing_K"] * (leg.hip - theta_d) + p["hip_swing_B"] * leg.hip_u)
    tau = ca.if_else(in_stance, ca.if_else(trailing, preswing, stance), swing)
    return _sat(tau, p["hip_torque_max"])


_LCG_A, _LCG_M = 16807.0, 2147483647.0
"""Park and Miller's minimal standard generator, s ← 16807·s mod (2³¹ − 1): every product stays below
2⁴⁶, so double arithmetic (CasADi's, and the generated C's ``fmod``) is exact and the noise is
reproducible bit for bit from ``noise_seed``."""


def _lcg(s: ca.SX) -> ca.SX:
    return ca.fmod(_LCG_A * s, _LCG_M)


def _gaussians(s: ca.SX, n: int) -> tuple[ca.SX, list[ca.SX]]:
    """``n`` (even) standard normal numbers from the generator state ``s`` by Box–Muller; the new state."""
    out: list[ca.SX] = []
    for _ in range(n // 2):
        s1 = _lcg(s)
        s = _lcg(s1)
        u1, u2 = s1 / _LCG_M, s / _LCG_M  # in (0, 1): the state is never 0
        r = ca.sqrt(-2.0 * ca.log(u1))
        out += [r * ca.cos(2.0 * ca.pi * u2), r * ca.sin(2.0 * ca.pi * u2)]
    return s, out


def adaptation_step(offset, asymmetry, p) -> ca.SX:
    """The co-adaptation law, once per intact stride: the offset of the intact knee's STF equilibrium
    angle [rad] moves towards the subject's adapted set point ``adapt_sign·adapt_max`` at a rate
    ``adapt_rate·min(1, |asymmetry|/adapt_asymmetry_ref)``, ``asymmetry`` being the last prosthesis
    stance-flexion peak minus the intact one [rad]. The human adapts while the prosthesis feels
    different from its own knee and settles once it mirrors it; the direction and the size of the
    adaptation are the subject's (AB1: towards more stance flexion; AB2: less)."""
    drive = p["adapt_rate"] * ca.fmin(1.0, ca.fabs(asymmetry) / p["adapt_asymmetry_ref"])
    return offset + drive * (p["adapt_sign"] * p["adapt_max"] - offset)


@dataclass(frozen=True)
class _Events:
    """What both walkers' controllers share in one internal step: the new phases, timers, peaks, noise,
    adaptation, the speed error and each leg's placement reference and trailing flag."""

    new_r: ca.SX
    new_l: ca.SX
    speed_err: ca.SX
    foot_ref_r: ca.SX
    foot_ref_l: ca.SX
    trail_r: ca.SX
    trail_l: ca.SX
    ts_r: ca.SX
    ts_l: ca.SX
    noise_hip: ca.SX
    knee_offsets: dict
    state: tuple


def _events(cstate: ca.SX, right: LegSignals, left: LegSignals, pelvis_x: ca.SX, pelvis_u: ca.SX,
            p: dict[str, ca.SX], h) -> _Events:
    (phase_r, phase_l, t_r, t_l, ts_r, ts_l, rng, n_kstf, n_kswf, n_hip, n_v,
     peak_r, peak_l, last_r, last_l, adapt, strides) = (cstate[i] for i in range(N_CONTROLLER_STATES))
    new_r, same_r = _next_phase(phase_r, t_r, right, p)
    new_l, same_l = _next_phase(phase_l, t_l, left, p)
    t_r_next = ca.if_else(same_r, t_r + h, 0)
    t_l_next = ca.if_else(same_l, t_l + h, 0)
    strike_l = ca.logic_and(new_l == 0, phase_l != 0)
    ts_r_next = ca.if_else(ca.logic_and(new_r == 0, phase_r != 0), 0, ts_r + h)
    ts_l_next = ca.if_else(strike_l, 0, ts_l + h)

    # Stance-flexion peaks: a running maximum over each leg's STF, latched when STF ends.
    def peaks(new, phase, knee, running, last):
        enter = ca.logic_and(new == 0, phase != 0)
        run = ca.if_else(enter, knee, ca.if_else(new == 0, ca.fmax(running, knee), running))
        latched = ca.if_else(ca.logic_and(phase == 0, new != 0), run, last)
        return run, latched

    peak_r_next, last_r_next = peaks(new_r, phase_r, right.knee, peak_r, last_r)
    peak_l_next, last_l_next = peaks(new_l, phase_l, left.knee, peak_l, last_l)
    # Once per intact stride (its heel strike): new target noise, one step of the adaptation law.
    rng_drawn, z = _gaussians(rng, 4)
    rng_next = ca.if_else(strike_l, rng_drawn, rng)
    noise_next = [ca.if_else(strike_l, sd * zi, old) for sd, zi, old in zip(
        (p["noise_knee_theta_e"], p["noise_knee_theta_e"], p["noise_hip_swing"], p["noise_v_target"]), z,
        (n_kstf, n_kswf, n_hip, n_v), strict=True)]
    adapt_next = ca.if_else(strike_l, adaptation_step(adapt, last_r_next - last_l_next, p), adapt)
    strides_next = strides + ca.if_else(strike_l, 1, 0)
    n_kstf1, n_kswf1, n_hip1, n_v1 = noise_next

    # On a treadmill the human senses its speed over the belt, and keeps its place on it by asking for
    # more speed the further behind its start it is (the start is x = 0).
    belt = p["treadmill_speed"]
    keep_place = ca.if_else(belt > 0, -p["treadmill_position_gain"] * pelvis_x, 0)
    speed_err = (pelvis_u + belt) - (p["v_target"] + n_v1 + keep_place)
    # The stance foot for placement is the other leg's; when both or neither are in stance the
    # more forward foot is the reference, which is the one the body is about to pass.
    foot_ref_for_r = ca.if_else(new_l <= 1, left.foot_x, ca.fmax(left.foot_x, right.foot_x))
    foot_ref_for_l = ca.if_else(new_r <= 1, right.foot_x, ca.fmax(left.foot_x, right.foot_x))
    # Double support: the leg whose foot struck earlier trails (pre-swing) once the other is loaded.
    both = ca.logic_and(new_r <= 1, new_l <= 1)
    trail_r = ca.logic_and(both, ts_r_next > ts_l_next)
    trail_l = ca.logic_and(both, ts_l_next > ts_r_next)
    nxt = (new_r, new_l, t_r_next, t_l_next, ts_r_next, ts_l_next, rng_next, *noise_next,
           peak_r_next, peak_l_next, last_r_next, last_l_next, adapt_next, strides_next)
    return _Events(new_r, new_l, speed_err, foot_ref_for_r, foot_ref_for_l, trail_r, trail_l, ts_r_next,
                   ts_l_next, n_hip1, {"STF": n_kstf1 + adapt_next, "SWF": n_kswf1}, nxt)


def controller_step(
    cstate: ca.SX, right: LegSignals, left: LegSignals, pelvis_x: ca.SX, pelvis_u: ca.SX, p: dict[str, ca.SX], h
) -> tuple[ca.SX, ca.SX]:
    """Advance the controller's discrete state by ``h`` [s] and return ``(next_state, torques)``.

    ``torques`` is ``[hip_r, hip_l, knee_l]`` [N·m], flexion positive. The phases are updated first
    and the torques use the new phases, so a transition acts within the same internal step.
    ``pelvis_x``, ``pelvis_u`` are the pelvis's position and speed in the lab [m, m/s].
    """
    ev = _events(cstate, right, left, pelvis_x, pelvis_u, p, h)
    tau_hip_r = _hip_torque(ev.new_r, ev.trail_r, right, ev.foot_ref_r, pelvis_x, ev.speed_err, ev.noise_hip, p)
    tau_hip_l = _hip_torque(ev.new_l, ev.trail_l, left, ev.foot_ref_l, pelvis_x, ev.speed_err, ev.noise_hip, p)
    tau_knee_l = _knee_impedance(ev.new_l, left.knee, left.knee_u, p, ev.knee_offsets)
    return ca.vertcat(*ev.state), ca.vertcat(tau_hip_r, tau_hip_l, tau_knee_l)


# --------------------------------------------------------------------------- the 7-segment walker's human

_DEG = 3.141592653589793 / 180.0

FEET_EXTRA_PARAMETERS: tuple[Param, ...] = (
    # Trunk balance at the stance hip(s) (Geyer & Herr 2010; Song & Geyer 2015).
    Param("trunk_K", 524.9476555315237, 0.0, 5000.0, "N.m/rad", "stance hip stiffness on the trunk's pitch error"),
    Param("trunk_B", 109.37174703263692, 0.0, 1000.0, "N.m.s/rad", "stance hip damping on the trunk's pitch rate"),
    Param("trunk_lean", -0.14547546612141657, -0.5, 0.5, "rad",
          "trunk pitch the stance hips hold (pelvis_tilt; negative = forward lean)"),
    # The intact knee in late stance.
    Param("knee_l_preswing_K_scale", 0.4902314822030718, 0.0, 1.0, "1",
          "factor on the intact knee's STE stiffness while its leg trails in double support (pre-swing)"),
    Param("knee_l_preswing_theta_shift", 0.04020762621087464, -0.5, 1.0, "rad",
          "added to the intact knee's STE equilibrium angle while the ankle pushes off (pre-swing flexion)"),
    # Intact ankle (left), dorsiflexion positive.
    Param("ankle_stance_K0", 402.68039546881636, 0.0, 3000.0, "N.m/rad", "intact ankle stiffness at heel strike"),
    Param("ankle_stance_K1", 582.3420354781451, 0.0, 3000.0, "N.m/rad", "intact ankle stiffness from mid-stance on"),
    Param("ankle_stance_t_rise", 0.18663689249031418,
          0.01, 2.0, "s", "time after heel strike over which the stiffness rises"),
    Param("ankle_stance_B", 18.928126166207985, 0.0, 100.0, "N.m.s/rad", "intact ankle damping in stance"),
    Param("ankle_stance_theta_e", -0.2, -0.5, 0.5, "rad", "intact ankle equilibrium angle in stance"),
    # The ankle rocker: a quasi-stiffness that rises with dorsiflexion (piecewise linear in the angle).
    Param("ankle_df_K", 97.37031803639759, 0.0, 3000.0, "N.m/rad",
          "intact ankle stiffness added in stance beyond the dorsiflexion break angle ankle_df_theta"),
    Param("ankle_df_theta", 0.027433534921961676,
          -0.5, 0.5, "rad", "dorsiflexion beyond which ankle_df_K adds (ankle rocker)"),
    # Push-off triggered in single stance (a heel-off proxy), not only by the other foot's heel strike.
    Param("ankle_pushoff_t_on", 0.8, 0.0, 5.0, "s",
          "time after heel strike at which the push-off starts even before double support (5 s: never)"),
    Param("ankle_pushoff_t_ramp", 0.12577392041620458, 0.001, 1.0, "s", "time over which that push-off ramps in"),
    Param("ankle_pushoff_K", 383.31396263415155, 0.0, 3000.0, "N.m/rad",
          "intact ankle push-off stiffness while its leg trails in double support"),
    Param("ankle_pushoff_theta_e", -0.27572271782263136,
          -1.0, 0.5, "rad", "intact ankle push-off equilibrium (plantarflexed)"),
    Param("ankle_swing_K", 177.51696778746444, 0.0, 1000.0, "N.m/rad", "intact ankle stiffness in swing"),
    Param("ankle_swing_B", 1.0, 0.0, 50.0, "N.m.s/rad", "intact ankle damping in swing"),
    Param("ankle_swing_theta_e", 0.07255815494532081,
          -0.5, 0.5, "rad", "intact ankle swing target (dorsiflexed: foot clearance)"),
    Param("ankle_torque_max", 200.0, 1.0, 500.0, "N.m", "intact ankle torque magnitude limit"),
    # Normative tracking of the intact knee and ankle on a clock (docs/human-controller.md): blended into
    # the phase laws above by knee_l_track, ankle_l_track and hip_l_track (0: the phase laws alone).
    Param("track_period", 1.2142811244018255, 0.5, 2.0, "s", "the intact leg's clock: the gait cycle the normative "
          "curves are played over, restarted at each intact heel strike"),
    Param("track_wait", 1.0, 0.3, 1.0, "1", "the fraction of its cycle where the intact leg's clock waits until "
          "the other foot has struck (1: it never waits)"),
    Param("track_t_strike_0", 0.674, 0.0, 2.0, "s", "at the start, the time since the heel strike of the leg "
          "that struck first (where its clock starts)"),
    Param("knee_l_track", 0.8, 0.0, 1.0, "1", "weight of the normative tracking law in the intact knee's torque"),
    Param("knee_track_K_stance", 946.9798492165809, 0.0, 3000.0, "N.m/rad", "intact knee tracking stiffness in stance"),
    Param("knee_track_K_swing", 47.500890823549625, 0.0, 1000.0, "N.m/rad", "intact knee tracking stiffness in swing"),
    Param("knee_track_B", 18.06058608748003, 0.0, 200.0, "N.m.s/rad", "intact knee tracking damping"),
    Param("knee_track_ff", 41.11750421324844, 0.0, 200.0, "kg",
          "body mass the normative knee moment [N.m/kg] is fed forward for (0: no feedforward)"),
    Param("hip_l_track", 0.15, 0.0, 1.0, "1", "weight of the normative tracking law in the intact hip's swing servo"),
    Param("ankle_l_track", 0.75, 0.0, 1.0, "1", "weight of the normative tracking law in the intact ankle's torque"),
    Param("ankle_track_K_stance", 673.4777125463514,
          0.0, 3000.0, "N.m/rad", "intact ankle tracking stiffness in stance"),
    Param("ankle_track_K_swing", 110.97139658835877,
          0.0, 1000.0, "N.m/rad", "intact ankle tracking stiffness in swing"),
    Param("ankle_track_B", 7.225587019873003, 0.0, 200.0, "N.m.s/rad", "intact ankle tracking damping"),
    Param("ankle_track_ff", 100.0, 0.0, 200.0, "kg",
          "body mass the normative ankle moment [N.m/kg] is fed forward for in stance (0: no feedforward)"),
    # The prosthetic foot (right ankle): a passive energy-storing foot.
    Param("prosthesis_ankle_K", 6.0 / _DEG, 0.0, 3000.0, "N.m/rad",
          "prosthetic foot quasi-stiffness about the ankle (6 N.m/deg)"),
    Param("prosthesis_ankle_B", 3.0, 0.0, 100.0, "N.m.s/rad", "prosthetic foot damping about the ankle"),
    Param("prosthesis_ankle_theta_e", 0.0, -0.5, 0.5, "rad", "prosthetic foot neutral angle"),
    # The prosthesis side's hip: a transfemoral residual limb's hip muscles are weaker (atrophy, shorter lever).
    Param("hip_r_strength", 1.0, 0.1, 1.0, "1",
          "prosthesis-side (right) hip torque limit as a fraction of hip_torque_max (residual-limb weakness)"),
    # The residual hip's own swing strategy and the prosthetic foot's heel (docs/walker-feet-study.md, the landing).
    Param("hip_r_swing_offset", 0.0, -0.5, 0.5, "rad",
          "added to the prosthesis side's (right) swing hip target in SWF and SWE (its own placement)"),
    Param("hip_r_swe_offset", 0.0, -0.5, 0.5, "rad",
          "added to the prosthesis side's swing hip target in SWE only (late-swing retraction of the residual limb)"),
    Param("prosthesis_heel_K", 0.0, 0.0, 3000.0, "N.m/rad",
          "prosthetic foot stiffness added in plantarflexion past its neutral angle (the heel's cushion)"),
    Param("prosthesis_keel_K", 0.0, 0.0, 3000.0, "N.m/rad",
          "prosthetic foot stiffness added in dorsiflexion past prosthesis_keel_theta (a progressive keel)"),
    Param("prosthesis_keel_theta", 0.1, -0.2, 0.5, "rad",
          "dorsiflexion beyond which prosthesis_keel_K adds (where the keel's roll-over stiffens)"),
    Param("hip_r_pulloff_K", 0.0, 0.0, 1000.0, "N.m/rad",
          "stiffness added to the prosthesis side's pre-swing hip servo (the residual hip flexors' pull-off)"),
    # The human's own timing adapts (docs/human-controller.md, "Timing that adapts"); 0: fixed, as before.
    Param("track_adapt", 0.0, 0.0, 1.0, "1", "how far the intact clock's period follows the intact leg's last "
          "stride (0: track_period always; 1: the last stride's duration)"),
    Param("timing_rate", 0.0, 0.0, 2.0, "rad",
          "residual hip's late-swing target change per prosthesis heel strike per unit of step-timing error"),
    Param("timing_target", 0.5, 0.3, 0.7, "1",
          "where in the intact leg's stride the residual hip aims the prosthesis heel strike (0.5: symmetric)"),
    Param("timing_max", 0.15, 0.0, 0.5, "rad", "largest offset the timing adaptation gives the residual hip"),
    Param("track_anchor", 0.0, 0.0, 1.0, "1", "weight of the intact clock anchored to the prosthesis heel strike "
          "(0: its own clock only; 1: pre-swing and swing last (1 − timing_target) of its period from that strike)"),
    # A phase variable from the intact thigh's own motion instead of a clock (docs/human-controller.md, "The thigh's
    # phase"); 0: the clock alone, as before.
    Param("track_thigh", 0.0, 0.0, 1.0, "1", "weight of the intact thigh's phase variable in the intact leg's "
          "pattern phase (0: the clock only; 1: the thigh's phase portrait only)"),
    Param("thigh_phase_centre", 0.0, -0.5, 0.5, "rad", "added to the normative thigh curve's mid-range angle: the "
          "centre of the phase portrait"),
    Param("thigh_phase_scale", 1.0, 0.2, 5.0, "1", "multiplies the normative thigh curve's angle range over its "
          "angular-velocity range: the portrait's velocity scale"),
    Param("thigh_phase_rate_min", 0.5, 0.0, 1.0, "1", "the thigh's phase advances at least this many times the "
          "intact clock's rate"),
    Param("thigh_phase_rate_max", 2.0, 1.0, 10.0, "1", "the thigh's phase advances at most this many times the "
          "intact clock's rate"),
    Param("thigh_wait", 1.0, 0.3, 1.0, "1", "the fraction of its cycle where the intact thigh's phase waits until "
          "the other foot has struck, as track_wait holds the clock (1: it never waits)"),
)

FEET_STATE_NAMES = ("intact_period", "hip_r_timing", "thigh_phase")
"""The 7-segment human's discrete states after :data:`CONTROLLER_STATE_NAMES`: the intact leg's last stride
duration [s], the residual hip's adapted late-swing target offset [rad] and the intact thigh's phase since its
heel strike [fraction of the cycle]."""

_FEET_DEFAULTS = {
    # The normative gait search's result (kneecosim.tools.gait_search --walker walker_feet --track --actuator,
    # docs/gait-search.md) at full precision, as are the defaults of FEET_EXTRA_PARAMETERS it searched (rounded to 4
    # digits, 28 of 30 perturbed prostheses fall: the gait is that sensitive, docs/gait-search.md); the swing and
    # pre-swing hip servos act on the thigh's absolute angle in the 7-segment walker.
    "hip_preswing_K": 0.0, "hip_preswing_B": 40.0, "hip_preswing_theta": 0.3978383825835636,
    "hip_swing_K": 269.69810385246984, "hip_swing_B": 50.84796235541097, "hip_swing_theta_d0": 0.47489131812571683,
    "hip_swf_offset": 0.6889506696634946, "c_d": 0.0, "c_v": 0.20139713155002992, "v_target": 1.412154519091561,
    "knee_l_K_STF": 798.2315117004747, "knee_l_B_STF": 19.702420315991443, "knee_l_theta_e_STF": 0.14538621802123283,
    "knee_l_K_STE": 675.2541454041979, "knee_l_B_STE": 16.316360174875562, "knee_l_theta_e_STE": 0.2150013423503601,
    "knee_l_K_SWF": 14.36172666683244, "knee_l_B_SWF": 1.015257205098867, "knee_l_theta_e_SWF": 0.66,
    "knee_l_K_SWE": 70.5586591041635, "knee_l_B_SWE": 6.572910875323226, "knee_l_theta_e_SWE": -0.01914327111888639,
    # not searched: the trunk balance adds to the stance hip's load
    "hip_torque_max": 250.0,
}

FEET_PARAMETERS: tuple[Param, ...] = tuple(
    Param(p.name, _FEET_DEFAULTS.get(p.name, p.default), p.min, p.max, p.unit, p.description)
    for p in PARAMETERS if p.name not in ("hip_stance_K", "hip_stance_B", "hip_stance_theta_e", "k_speed")
) + FEET_EXTRA_PARAMETERS
"""The 7-segment walker's human: the 5-segment one's parameters without its stance hip law (the trunk
balance replaces it), with the swing hip's defaults for absolute thigh angles, and the trunk, ankle and
prosthetic-foot parameters."""


def _servo(angle, speed, target, k, b) -> ca.SX:
    return -(k * (angle - target) + b * speed)


def pushoff_activation(trailing, t_stance, p) -> ca.SX:
    """The intact leg's push-off activation in stance, 0..1: full while the leg trails in double support
    (the other foot has struck), and ramping in from ``ankle_pushoff_t_on`` after its own heel strike over
    ``ankle_pushoff_t_ramp`` (the heel-off of single stance, by its timing)."""
    ramp = ca.fmin(1.0, ca.fmax(0.0, (t_stance - p["ankle_pushoff_t_on"]) / p["ankle_pushoff_t_ramp"]))
    return ca.if_else(trailing, 1.0, ramp)


def _intact_ankle(phase, push_on, t_stance, leg: LegSignals, p) -> ca.SX:
    """Intact ankle torque [N·m], dorsiflexion positive. In stance a spring whose stiffness rises from
    heel strike to mid-stance (heel rocker: a soft spring the foot plantarflexes against to foot-flat;
    then the plantarflexors resist the shank's forward rotation ever harder), plus ``ankle_df_K`` beyond
    the dorsiflexion ``ankle_df_theta`` (ankle rocker: a quasi-stiffness rising with dorsiflexion); blended
    by the push-off activation ``push_on`` (:func:`pushoff_activation`) into a push-off spring towards a
    plantarflexed angle; in swing a servo that holds the foot dorsiflexed for clearance."""
    rise = ca.fmin(1.0, t_stance / p["ankle_stance_t_rise"])
    k_stance = p["ankle_stance_K0"] + (p["ankle_stance_K1"] - p["ankle_stance_K0"]) * rise
    stance = (_servo(leg.ankle, leg.ankle_u, p["ankle_stance_theta_e"], k_stance, p["ankle_stance_B"])
              - p["ankle_df_K"] * ca.fmax(0.0, leg.ankle - p["ankle_df_theta"]))
    push = _servo(leg.ankle, leg.ankle_u, p["ankle_pushoff_theta_e"], p["ankle_pushoff_K"], p["ankle_stance_B"])
    swing = _servo(leg.ankle, leg.ankle_u, p["ankle_swing_theta_e"], p["ankle_swing_K"], p["ankle_swing_B"])
    tau = ca.if_else(phase <= 1, (1 - push_on) * stance + push_on * push, swing)
    return _sat(tau, p["ankle_torque_max"])


_HARMONICS = 12
"""Fourier harmonics of the normative curves the tracking law plays (within 0.12° and 0.005 N·m/kg of
their splines)."""


def normative_expr(name: str, phi: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The normative curve ``name`` (:func:`kneecosim.models.normative_gait.curve_points`) at the cycle
    phase ``phi`` ∈ [0, 1] and its derivative in ``phi``, in the curve's units (degrees become rad)."""
    from kneecosim.models.normative_gait import fourier_series

    a0, a, b = fourier_series(name, _HARMONICS)
    scale = _DEG if name in ("hip", "knee", "ankle") else 1.0
    y, dy = a0, 0
    for k, (ak, bk) in enumerate(zip(a, b, strict=True), start=1):
        w = 2 * ca.pi * k
        y = y + ak * ca.cos(w * phi) + bk * ca.sin(w * phi)
        dy = dy + w * (bk * ca.cos(w * phi) - ak * ca.sin(w * phi))
    return scale * y, scale * dy


def _window(phi, start: float, end: float) -> ca.SX:
    """A smooth bump, sin² over ``start`` < φ < ``end``, 0 elsewhere."""
    inside = ca.logic_and(phi > start, phi < end)
    return ca.if_else(inside, ca.sin(ca.pi * (phi - start) / (end - start)) ** 2, 0)


def _intact_clock(ts_l, ts_r, p, period=None) -> ca.SX:
    """The intact leg's gait phase φ in [0, 1]: its time since its own heel strike over ``track_period``, waiting at
    ``track_wait`` until the prosthesis foot has struck (``ts_r`` < ``ts_l``: the right leg struck since), then
    running on from there (``track_wait`` + ``ts_r``/period when that is the later). People's pre-swing and
    push-off happen in double support; a clock that ran on would flex the intact knee under a body whose other
    foot is still in the air (docs/walker-feet-study.md, mechanism 2). Continuous in time: at the other heel strike
    the cap is ``track_wait``, which φ has reached only if it waited there."""
    period = p["track_period"] if period is None else period
    own = ts_l / period
    cap = ca.if_else(ts_r < ts_l, p["track_wait"] + ts_r / period, p["track_wait"])
    return ca.fmin(ca.fmin(own, cap), 1.0)


def _anchored_clock(ts_l, ts_r, p, period) -> tuple[ca.SX, ca.SX]:
    """The intact clock :func:`_intact_clock` blended by ``track_anchor`` with one whose second part is anchored to
    the prosthesis heel strike: from there it runs from its value at that strike to 1 over
    ``(1 − timing_target)·period``, so the intact leg's pre-swing and swing last what the other half of a symmetric
    stride would, whenever the prosthesis struck (a clock reset by the other foot's contact, as the phase resetting
    of pattern-generator models). Returns φ and the period its rate corresponds to [s] (``period`` while
    ``track_anchor`` = 0)."""
    phi_wait = _intact_clock(ts_l, ts_r, p, period)
    struck = ts_r < ts_l
    phi_hs = ca.fmin((ts_l - ts_r) / period, 1.0)
    rest = (1 - p["timing_target"]) * period
    anchored = ca.if_else(struck, phi_hs + (1 - phi_hs) * ca.fmin(ts_r / rest, 1.0), ca.fmin(ts_l / period, 1.0))
    rate_anchored = ca.if_else(struck, ca.if_else(ts_r < rest, (1 - phi_hs) / rest, 0),
                               ca.if_else(ts_l < period, 1 / period, 0))
    a = p["track_anchor"]
    phi = (1 - a) * phi_wait + a * anchored
    rate = (1 - a) / period + a * rate_anchored
    return phi, ca.if_else(a == 0, period, 1 / ca.fmax(rate, 1e-3))


_PORTRAIT_KNOTS = 40


@lru_cache(maxsize=1)
def thigh_portrait() -> tuple[float, float, float, tuple[float, ...], tuple[float, ...]]:
    """The normative thigh curve's phase portrait (the thigh's absolute angle θ against its rate dθ/dφ over one
    cycle, ``models/normative_gait.py``'s hip curve as :func:`normative_expr` plays it): ``(centre [rad], scale
    [cycle], angle at heel strike [rad], s, φ)``.

    The portrait angle ``ψ = atan2(−scale·dθ/dφ, θ − centre)`` turns once per stride (a walking thigh's rate in
    rad/s is dθ/dφ over the stride's period, :func:`_thigh_phase` multiplies it back); ``s = (ψ − ψ_hs)/2π``
    (mod 1) is 0 at heel strike. It is not the cycle fraction φ (near heel strike and after the thigh's peak the
    thigh barely moves), so φ(s) is the normative cycle's own, piecewise linear through the knots ``(s, φ)`` at
    :data:`_PORTRAIT_KNOTS` equal steps of φ, with ``s`` made monotone first (the late-swing retraction turns ψ
    back by a few mrad)."""
    import numpy as np

    n = 4000
    phi = np.arange(n + 1) / n
    th, dth = (np.asarray(v).ravel() for v in normative_expr("hip", ca.DM(phi)))
    centre = float((th.max() + th.min()) / 2)
    scale = float((th.max() - th.min()) / (dth.max() - dth.min()))
    psi = np.unwrap(np.arctan2(-scale * dth, th - centre))
    s_of_phi = np.maximum.accumulate((psi - psi[0]) / (2 * np.pi))
    s_of_phi /= s_of_phi[-1]  # one turn per cycle
    knots = np.linspace(0, n, _PORTRAIT_KNOTS + 1).astype(int)
    return centre, scale, float(psi[0]), tuple(map(float, s_of_phi[knots])), tuple(map(float, phi[knots]))


def _thigh_phase(latched, ts_l, thigh, thigh_u, p, h, period) -> ca.SX:
    """The intact thigh's phase since its heel strike [0, 1]: :func:`thigh_portrait`'s φ(s) of its measured angle
    and rate, held from going back (a stride's phase only advances) and from a jump of more than half a cycle
    (at a heel strike that comes before the portrait's own wrap, the last stride's end is not the new stride's),
    advancing at least ``thigh_phase_rate_min`` and at most ``thigh_phase_rate_max`` times the clock's rate
    1/``period``: from the thigh's peak in late swing to early stance the thigh barely moves and the portrait
    barely turns (15 % of the normative cycle in 1 % of its turn), so there the phase moves on time, and a small
    retraction cannot leap to the cycle's end."""
    centre, scale, psi_hs, s_knots, phi_knots = thigh_portrait()
    # the portrait's rate axis is per cycle: the thigh's rate [rad/s] times the clock's period
    psi = ca.atan2(-scale * period * p["thigh_phase_scale"] * thigh_u, thigh - centre - p["thigh_phase_centre"])
    s = ca.fmod(psi - psi_hs + 4 * ca.pi, 2 * ca.pi) / (2 * ca.pi)
    # piecewise linear through the knots: a sum of ramps, each adding its segment's change of slope
    phi, slope = phi_knots[0], 0.0
    for i in range(len(s_knots) - 1):
        ds = s_knots[i + 1] - s_knots[i]
        new = (phi_knots[i + 1] - phi_knots[i]) / ds if ds > 1e-9 else 0.0
        phi = phi + (new - slope) * ca.fmax(s - s_knots[i], 0)
        slope = new
    start = ca.if_else(ts_l == 0, 0, latched)  # the heel strike restarts the stride's phase
    phi = ca.fmin(ca.fmax(phi, 0), 1)
    phi = ca.if_else(phi > start + 0.5, start, phi)
    lowest = ca.fmin(start + h * p["thigh_phase_rate_min"] / period, 1)
    return ca.fmin(ca.fmax(phi, lowest), start + h * p["thigh_phase_rate_max"] / period)


def _tracking(phi, stance, angle, speed, offset, p, joint: str, period=None) -> ca.SX:
    """Tracking torque [N·m] of an intact joint (``joint``: knee or ankle) towards its normative curve
    played on the clock: PD about the curve (its stance or swing stiffness) plus the normative moment fed
    forward (the knee's always, the ankle's in stance only: a swinging foot carries no load)."""
    ref, dref = normative_expr(joint, phi)
    k = ca.if_else(stance, p[f"{joint}_track_K_stance"], p[f"{joint}_track_K_swing"])
    period = p["track_period"] if period is None else period
    pd = k * (ref + offset - angle) + p[f"{joint}_track_B"] * (dref / period - speed)
    moment, _ = normative_expr(f"{joint}_moment", phi)
    # Winter's moments are extensor (knee) and plantarflexor (ankle) positive: both oppose the walker's
    # positive flexion and dorsiflexion.
    ff = -p[f"{joint}_track_ff"] * moment
    return pd + (ff if joint == "knee" else ca.if_else(stance, ff, 0))


def controller_step_feet(
    cstate: ca.SX, right: LegSignals, left: LegSignals, trunk: ca.SX, trunk_u: ca.SX, pelvis_x: ca.SX,
    pelvis_u: ca.SX, p: dict[str, ca.SX], h
) -> tuple[ca.SX, ca.SX]:
    """The 7-segment walker's human: ``(next_state, [hip_r, hip_l, knee_l, ankle_l, ankle_r])`` [N·m].

    The FSM, stride noise, adaptation, speed error and placement references are the 5-segment human's
    (:func:`controller_step`). ``trunk``, ``trunk_u``: the trunk's absolute pitch (``pelvis_tilt``,
    positive backward) [rad] and its rate [rad/s]; the legs' ``hip`` is relative to the trunk.

    - Swing hip (SWF, SWE): a PD servo of the thigh's absolute angle (trunk + hip) to
      ``θd = θd0 + noise + c_d·d + c_v·(v − v_target)`` (+ ``hip_swf_offset`` in SWF).
    - Trailing leg in double support: a weak pre-swing servo of the thigh's absolute angle.
    - The other stance leg(s) hold the trunk: ``τ = K_t(φ − φ_lean) + B_t φ̇`` minus the torques the
      swing and pre-swing hips put on the trunk, shared by vertical load when both hold it.
    - Intact knee: the 4-phase impedance; while the ankle pushes off (activation ``a``,
      :func:`pushoff_activation`) its STE stiffness is scaled by ``1 + a·(knee_l_preswing_K_scale − 1)`` and
      its STE equilibrium moved by ``a·knee_l_preswing_theta_shift`` (the knee gives way to push-off and
      flexes before toe-off).
    - Intact ankle: :func:`_intact_ankle`. Prosthetic ankle: a passive spring-damper (stiffer in plantarflexion by
      ``prosthesis_heel_K``, and in dorsiflexion past ``prosthesis_keel_theta`` by ``prosthesis_keel_K``).
    - ``cstate`` ends with :data:`FEET_STATE_NAMES`: the intact clock's period follows the last stride by
      ``track_adapt``, and the residual hip's late-swing target adapts to the step timing by ``timing_rate``
      (docs/human-controller.md, "Timing that adapts").
    """
    ev = _events(cstate, right, left, pelvis_x, pelvis_u, p, h)
    intact_period, hip_r_timing, thigh_phase = (cstate[N_CONTROLLER_STATES + k] for k in range(3))
    # Timing that adapts: at an intact heel strike (its timer restarts) the stride just ended is the new period,
    # once a whole stride has been seen; at a prosthesis heel strike the residual hip moves its late-swing target
    # against the step-timing error, where in the intact stride that strike came against timing_target.
    strike_l, strike_r = ev.ts_l == 0, ev.ts_r == 0
    whole = cstate[CONTROLLER_STATE_NAMES.index("strides")] >= 1
    period_next = ca.if_else(ca.logic_and(strike_l, whole), cstate[CONTROLLER_STATE_NAMES.index("t_strike_l")] + h,
                             intact_period)
    timing_error = ev.ts_l / intact_period - p["timing_target"]
    timing_next = ca.if_else(strike_r, ca.fmin(ca.fmax(hip_r_timing - p["timing_rate"] * timing_error,
                                                       -p["timing_max"]), p["timing_max"]), hip_r_timing)
    period = p["track_period"] + p["track_adapt"] * (period_next - p["track_period"])
    phi, period = _anchored_clock(ev.ts_l, ev.ts_r, p, period)
    # The thigh's phase replaces the clock by track_thigh; the tracking's velocity references keep the clock's rate
    # (the thigh's phase rate would need its acceleration).
    thigh_next = _thigh_phase(thigh_phase, ev.ts_l, trunk + left.hip, trunk_u + left.hip_u, p, h, period)
    # The thigh's phase waits for the other foot as the clock does (thigh_wait, track_wait's cap): the pattern's
    # pre-swing and push-off then come in double support, not under a body whose prosthesis is still in the air.
    thigh_next = ca.fmin(thigh_next, ca.if_else(ev.ts_r < ev.ts_l, p["thigh_wait"] + ev.ts_r / period, p["thigh_wait"]))
    phi = ca.if_else(p["track_thigh"] == 0, phi, (1 - p["track_thigh"]) * phi + p["track_thigh"] * thigh_next)
    torques, holds = [], []
    for new, trail, leg, ref in ((ev.new_r, ev.trail_r, right, ev.foot_ref_r),
                                 (ev.new_l, ev.trail_l, left, ev.foot_ref_l)):
        thigh, thigh_u = trunk + leg.hip, trunk_u + leg.hip_u
        placement = ev.noise_hip + p["c_d"] * (pelvis_x - ref) + p["c_v"] * ev.speed_err
        theta_d = p["hip_swing_theta_d0"] + placement + ca.if_else(new == 2, p["hip_swf_offset"], 0)
        if leg is right:
            theta_d = theta_d + p["hip_r_swing_offset"] + ca.if_else(new == 3, p["hip_r_swe_offset"] + timing_next, 0)
        swing = _servo(thigh, thigh_u, theta_d, p["hip_swing_K"], p["hip_swing_B"])
        if leg is left:
            # The intact hip may play the normative hip curve on its clock, as the thigh's absolute angle:
            # people's pelvis pitches a few degrees only, so the published hip angle is nearly the thigh's.
            hip_ref, dhip_ref = normative_expr("hip", phi)
            track = -(p["hip_swing_K"] * (thigh - hip_ref - placement)
                      + p["hip_swing_B"] * (thigh_u - dhip_ref / period))
            swing = (1 - p["hip_l_track"]) * swing + p["hip_l_track"] * track
        k_pre = p["hip_preswing_K"] + (p["hip_r_pulloff_K"] if leg is right else 0)
        pre = _servo(thigh, thigh_u, p["hip_preswing_theta"], k_pre, p["hip_preswing_B"])
        hold = ca.logic_and(new <= 1, ca.logic_not(trail))
        torques.append(ca.if_else(new <= 1, pre, swing))
        holds.append(hold)
    # The torque on the trunk that the holding leg(s) must add: the balance law minus what the other hips
    # apply (a hip torque τ on the thigh puts −τ on the trunk).
    balance = p["trunk_K"] * (trunk - p["trunk_lean"]) + p["trunk_B"] * trunk_u
    hip_max_r = p["hip_r_strength"] * p["hip_torque_max"]  # the residual limb's weaker hip
    free_r, free_l = _sat(torques[0], hip_max_r), _sat(torques[1], p["hip_torque_max"])
    others = ca.if_else(holds[0], 0, free_r) + ca.if_else(holds[1], 0, free_l)
    load_r, load_l = ca.fmax(right.grf_y, 0), ca.fmax(left.grf_y, 0)
    both = ca.logic_and(holds[0], holds[1])
    share_r = ca.if_else(both, load_r / ca.fmax(load_r + load_l, 1.0), 1)
    share_l = ca.if_else(both, load_l / ca.fmax(load_r + load_l, 1.0), 1)
    tau_hip_r = ca.if_else(holds[0], _sat(share_r * (balance - others), hip_max_r), free_r)
    tau_hip_l = ca.if_else(holds[1], _sat(share_l * (balance - others), p["hip_torque_max"]), free_l)

    # Pre-swing: while the ankle pushes off the intact knee's STE spring softens and its equilibrium flexes.
    push_l = pushoff_activation(ev.trail_l, ev.ts_l, p)
    k_ste = p["knee_l_K_STE"] * (1 + push_l * (p["knee_l_preswing_K_scale"] - 1))
    p_knee = dict(p) | {"knee_l_K_STE": k_ste}
    offsets = ev.knee_offsets | {"STE": push_l * p["knee_l_preswing_theta_shift"]}
    tau_knee_l = _knee_impedance(ev.new_l, left.knee, left.knee_u, p_knee, offsets)
    tau_ankle_l = _intact_ankle(ev.new_l, push_l, ev.ts_l, left, p)
    # Normative tracking on the intact leg's clock; the stride noise and the co-adaptation offsets move the
    # curve's stance-flexion hump (STF) and its swing peak (SWF), as they move those phases' θe above.
    stance_l = ev.new_l <= 1
    knee_offset = (ev.knee_offsets["STF"] * _window(phi, 0.0, 0.4)
                   + ev.knee_offsets["SWF"] * _window(phi, 0.5, 0.95))
    track_knee = _tracking(phi, stance_l, left.knee, left.knee_u, knee_offset, p, "knee", period)
    track_ankle = _tracking(phi, stance_l, left.ankle, left.ankle_u, 0, p, "ankle", period)
    tau_knee_l = _sat((1 - p["knee_l_track"]) * tau_knee_l + p["knee_l_track"] * track_knee, p["knee_torque_max"])
    tau_ankle_l = _sat((1 - p["ankle_l_track"]) * tau_ankle_l + p["ankle_l_track"] * track_ankle,
                       p["ankle_torque_max"])
    tau_ankle_r = (_servo(right.ankle, right.ankle_u, p["prosthesis_ankle_theta_e"], p["prosthesis_ankle_K"],
                          p["prosthesis_ankle_B"])
                   - p["prosthesis_heel_K"] * ca.fmin(0.0, right.ankle - p["prosthesis_ankle_theta_e"])
                   - p["prosthesis_keel_K"] * ca.fmax(0.0, right.ankle - p["prosthesis_keel_theta"]))
    return (ca.vertcat(*ev.state, period_next, timing_next, thigh_next),
            ca.vertcat(tau_hip_r, tau_hip_l, tau_knee_l, tau_ankle_l, tau_ankle_r))
