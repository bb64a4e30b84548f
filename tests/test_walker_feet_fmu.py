"""The 7-segment walker FMU (walker_feet.fmu): its contract, its bare body against the equations, and the
human's control laws (models/human_controller.py, controller_step_feet) evaluated on chosen signals."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from fmpy import read_model_description
from test_walker_fmu import H, knee_torques, run_master
from test_walker_model import feet_drop_start

from kneecosim.models.human_controller import (
    CONTROLLER_STATE_NAMES,
    FEET_PARAMETERS,
    FEET_STATE_NAMES,
    PARAMETERS,
    LegSignals,
    controller_step_feet,
)
from kneecosim.models.multibody import load_walker, velocity_implicit_euler
from kneecosim.models.walker import FEET_BODY_SUBSTEPS, FEET_INTERNAL_STEP, FEET_OSIM, FEET_SCHEME

DURATION = 0.3
N = round(DURATION / H)


@pytest.fixture(scope="module")
def feet_fmu(fmu_dir: Path) -> Path:
    return fmu_dir / "walker_feet.fmu"


def test_contract_has_every_coordinate_and_the_human_parameters(feet_fmu: Path):
    md = read_model_description(str(feet_fmu))
    var = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["prosthesis_knee_torque"]
    b = load_walker(FEET_OSIM).body
    assert "pelvis_tilt" in b.coordinate_names and b.locked == ()
    for c in b.coordinate_names:
        unit = "m" if c in ("pelvis_tx", "pelvis_ty") else "rad"
        assert (var[c].causality, var[c].unit) == ("output", unit)
        assert (var[f"{c}_u"].causality, var[f"{c}_u"].unit) == ("output", f"{unit}/s")
        assert var[f"{c}_0"].causality == var[f"{c}_u_0"].causality == "parameter"
    for name in ("grf_r_x", "grf_r_y", "grf_l_x", "grf_l_y", "foot_r_x", "foot_l_x", "human_phase_r",
                 "human_phase_l", "fallen", "stance_peak_r", "stance_peak_l", "adapt_theta_e", "intact_strides"):
        assert var[name].causality == "output", name
    for p in FEET_PARAMETERS:
        assert var[p.name].causality == "parameter" and var[p.name].unit == p.unit, p.name
        assert (float(var[p.name].min), float(var[p.name].max)) == (p.min, p.max), p.name
    # The 5-segment human's stance hip law is replaced by the trunk balance; the rest is shared.
    assert "hip_stance_K" not in var and "trunk_K" in var
    assert {p.name for p in PARAMETERS} - {p.name for p in FEET_PARAMETERS} == {
        "hip_stance_K", "hip_stance_B", "hip_stance_theta_e", "k_speed"}


def test_bare_body_equals_the_velocity_implicit_euler_step(feet_fmu: Path):
    """With the human off the FMU integrates the parametric equations by semi-implicit Euler with the
    velocity-dependent forces linearly implicit (``multibody.velocity_implicit_euler``) at 0.2 ms (5 steps
    per 1 ms), the prosthesis torque on knee_r only."""
    eq = load_walker(FEET_OSIM, parametric=True)
    b = eq.body
    x0 = feet_drop_start(load_walker(FEET_OSIM))
    knee = knee_torques(N)
    params = {"human_control": 0.0} | {f"{c}_0": float(x0[i]) for i, c in enumerate(b.coordinate_names)}
    params |= {f"{c}_u_0": float(x0[b.n_q + i]) for i, c in enumerate(b.coordinate_names)}
    out = run_master(feet_fmu, params, knee)
    got = np.column_stack([out[c] for c in b.coordinate_names] + [out[f"{c}_u"] for c in b.coordinate_names])

    assert FEET_BODY_SUBSTEPS == 1 and FEET_SCHEME == "velocity_implicit_euler"
    n_sub = round(H / FEET_INTERNAL_STEP)
    h = H / n_sub
    x = ca.SX.sym("x", 2 * b.n_q)
    torque = ca.SX.sym("torque")
    body = ca.SX.sym("b", len(eq.parameter_names))
    tau = ca.vertcat(*[torque if a == "knee_r" else 0 for a in b.actuator_names])
    step = velocity_implicit_euler(eq)
    xk = x
    for _ in range(n_sub):
        xk = ca.vertcat(*step(xk[: b.n_q], xk[b.n_q :], tau, body, h))
    run = ca.Function("comm", [x, torque, body], [xk]).mapaccum("run", N)
    xs = run(x0, knee.reshape(1, -1), ca.repmat(ca.DM(eq.parameter_defaults), 1, N))
    ref = np.vstack([x0, np.asarray(xs).T])
    err = np.abs(got - ref).max()
    print(f"\nbare walker_feet.fmu vs velocity-implicit Euler at {h * 1e3:g} ms over {DURATION} s: "
          f"max |dx| = {err:.1e}")
    assert n_sub == 5 and err <= 1e-9
    moved = np.abs(ref - ref[0]).max(axis=0)
    assert moved[b.index("ankle_r")] > 0.05 and moved[b.index("pelvis_tilt")] > 0.01
    assert out["grf_r_y"].max() > 700.0  # the right heel strikes


# --------------------------------------------------------------------------- the human's laws


# Each law is tested alone: the defaults with the normative tracking law, the ankle rocker, the single-stance
# push-off and the knee's pre-swing shift switched off (their own tests switch each on).
DEFAULTS = {p.name: p.default for p in FEET_PARAMETERS} | {
    "treadmill_speed": 0.0, "knee_l_track": 0.0, "ankle_l_track": 0.0, "hip_l_track": 0.0, "ankle_df_K": 0.0,
    "ankle_pushoff_t_on": 5.0, "knee_l_preswing_theta_shift": 0.0}


def _leg(hip=0.0, hip_u=0.0, knee=0.0, knee_u=0.0, grf=0.0, foot_x=0.0, ankle=0.0, ankle_u=0.0) -> LegSignals:
    return LegSignals(hip=hip, hip_u=hip_u, knee=knee, knee_u=knee_u, grf_y=grf, foot_x=foot_x, ankle=ankle,
                      ankle_u=ankle_u)


def _step(phase_r: float, phase_l: float, right: LegSignals, left: LegSignals, trunk: float = 0.0,
          trunk_u: float = 0.0, since_strike: tuple[float, float] = (0.0, 0.5), state: dict | None = None,
          **over: float) -> tuple[dict[str, float], np.ndarray]:
    """The controller's next state (by name) and [hip_r, hip_l, knee_l, ankle_l, ankle_r] [N·m] after one 0.2 ms
    step from the given phases (each long enough in its phase that no knee-motion transition is blocked);
    ``state`` overrides other states."""
    p = DEFAULTS | over
    x = dict.fromkeys(CONTROLLER_STATE_NAMES, 0.0) | {
        "phase_r": phase_r, "phase_l": phase_l, "t_phase_r": 0.2, "t_phase_l": 0.2,
        "t_strike_r": since_strike[0], "t_strike_l": since_strike[1], "rng": 1.0,
        "intact_period": p["track_period"], "hip_r_timing": 0.0, "thigh_phase": 0.0} | (state or {})
    names = CONTROLLER_STATE_NAMES + FEET_STATE_NAMES
    nxt, tau = controller_step_feet(ca.DM([x[n] for n in names]), right, left, trunk, trunk_u, 0.0, 1.0, p, 2e-4)
    return dict(zip(names, np.asarray(ca.DM(nxt)).ravel(), strict=True)), np.asarray(ca.DM(tau)).ravel()


def _torques(phase_r: float, phase_l: float, right: LegSignals, left: LegSignals, trunk: float = 0.0,
             trunk_u: float = 0.0, since_strike: tuple[float, float] = (0.0, 0.5), **over: float) -> np.ndarray:
    """[hip_r, hip_l, knee_l, ankle_l, ankle_r] [N·m] after one 0.2 ms step (:func:`_step`)."""
    return _step(phase_r, phase_l, right, left, trunk, trunk_u, since_strike, **over)[1]


def test_single_stance_hip_holds_the_trunk_and_cancels_the_swing_hip():
    """Left in single stance (STE), right swinging (SWE): the stance hip applies the trunk PD minus the
    swing hip's torque, so the net torque the hips put on the trunk is the balance law."""
    p = DEFAULTS
    trunk, trunk_u = -0.2, 0.3
    right = _leg(hip=0.1, hip_u=1.0, knee=0.3)
    left = _leg(hip=0.0, grf=700.0, foot_x=-0.1)
    tau = _torques(3, 1, right, left, trunk, trunk_u, since_strike=(0.5, 0.3))
    balance = p["trunk_K"] * (trunk - p["trunk_lean"]) + p["trunk_B"] * trunk_u
    assert tau[1] == pytest.approx(balance - tau[0], rel=1e-12)  # −(τ_r + τ_l) on the trunk = −balance
    # the swing hip servos the thigh's absolute angle (trunk + hip) towards its target
    target = p["hip_swing_theta_d0"] + p["c_d"] * 0.1 + p["c_v"] * (1.0 - p["v_target"])
    assert tau[0] == pytest.approx(-(p["hip_swing_K"] * (trunk + 0.1 - target) + p["hip_swing_B"] * (trunk_u + 1.0)))
    # leaning too far forward makes the stance hip extend (negative), pitching the trunk back
    assert _torques(3, 1, right, left, -0.4, 0.0, since_strike=(0.5, 0.3))[1] < tau[1]


def test_double_support_shares_the_trunk_by_load_and_the_trailing_leg_pushes_off():
    """Right just struck (STF), left trailing (STE, struck earlier): the right hip holds the trunk against
    the left's pre-swing torque, the left ankle switches to its push-off spring, the left knee's STE
    stiffness is scaled down."""
    p = DEFAULTS
    right = _leg(hip=0.3, grf=400.0, foot_x=0.3)
    left = _leg(hip=-0.2, grf=400.0, foot_x=-0.3, ankle=0.1, knee=0.1)
    tau = _torques(0, 1, right, left, since_strike=(0.01, 0.6))
    pre = -(p["hip_preswing_K"] * (-0.2 - p["hip_preswing_theta"]))
    assert tau[1] == pytest.approx(pre)
    assert tau[0] == pytest.approx(p["trunk_K"] * (0.0 - p["trunk_lean"]) - pre)
    assert tau[3] == pytest.approx(-p["ankle_pushoff_K"] * (0.1 - p["ankle_pushoff_theta_e"]))
    ke = p["knee_l_K_STE"] * p["knee_l_preswing_K_scale"]
    assert tau[2] == pytest.approx(-ke * (0.1 - p["knee_l_theta_e_STE"]))
    # both legs in stance and neither trailing (a start): the balance is shared by vertical load
    t2 = _torques(1, 1, _leg(grf=300.0), _leg(grf=100.0), since_strike=(0.2, 0.2))
    balance = p["trunk_K"] * (0.0 - p["trunk_lean"])
    assert (t2[0], t2[1]) == (pytest.approx(0.75 * balance), pytest.approx(0.25 * balance))


def test_intact_ankle_stiffens_through_stance_and_dorsiflexes_in_swing():
    p = DEFAULTS
    right = _leg(grf=0.0)
    a = p["ankle_stance_theta_e"] + 0.1  # 0.1 rad dorsiflexed from the stance equilibrium
    early = _torques(3, 0, right, _leg(grf=700.0, ankle=a), since_strike=(0.5, 0.0))[3]
    late = _torques(3, 1, right, _leg(grf=700.0, ankle=a), since_strike=(0.5, 1.0))[3]
    assert early == pytest.approx(-p["ankle_stance_K0"] * 0.1, rel=5e-3)
    assert late == pytest.approx(-p["ankle_stance_K1"] * 0.1)
    assert p["ankle_stance_K1"] > p["ankle_stance_K0"]
    assert late < early < 0  # plantarflexor torque resisting the dorsiflexion, growing through stance
    swing = _torques(1, 3, _leg(grf=700.0), _leg(ankle=-0.2), since_strike=(0.1, 0.5))[3]
    assert swing == pytest.approx(-p["ankle_swing_K"] * (-0.2 - p["ankle_swing_theta_e"])) and swing > 0


def test_intact_ankle_rocker_stiffens_with_dorsiflexion():
    """Late stance (stiffness risen): beyond ankle_df_theta the quasi-stiffness grows by ankle_df_K."""
    p = DEFAULTS | {"ankle_df_K": 800.0, "ankle_df_theta": 0.05, "ankle_pushoff_t_on": 5.0, "ankle_torque_max": 500.0}
    right = _leg(grf=0.0)

    def tau(a: float) -> float:
        return _torques(3, 1, right, _leg(grf=700.0, ankle=a), since_strike=(0.5, 1.0), **p)[3]

    below, above = 0.04, 0.15
    assert tau(below) == pytest.approx(-p["ankle_stance_K1"] * (below - p["ankle_stance_theta_e"]))
    assert tau(above) == pytest.approx(-p["ankle_stance_K1"] * (above - p["ankle_stance_theta_e"])
                                       - 800.0 * (above - 0.05))
    # the slope (quasi-stiffness) beyond the break is K1 + ankle_df_K
    assert (tau(0.2) - tau(0.15)) / 0.05 == pytest.approx(-(p["ankle_stance_K1"] + 800.0))


def test_single_stance_push_off_ramps_in_after_its_trigger_time_and_flexes_the_knee():
    """Left in single stance (STE), right swinging: the push-off activation is 0 before ankle_pushoff_t_on,
    ramps over ankle_pushoff_t_ramp and blends the ankle's stance law into the push-off spring; the knee's
    STE spring softens and its equilibrium moves by knee_l_preswing_theta_shift with it."""
    over = {"ankle_pushoff_t_on": 0.4, "ankle_pushoff_t_ramp": 0.1, "knee_l_preswing_theta_shift": 0.5,
            "ankle_df_K": 0.0, "ankle_torque_max": 500.0, "knee_torque_max": 500.0}
    p = DEFAULTS | over
    right = _leg(grf=0.0)
    a, k = 0.1, 0.2
    stance = -p["ankle_stance_K1"] * (a - p["ankle_stance_theta_e"])
    push = -p["ankle_pushoff_K"] * (a - p["ankle_pushoff_theta_e"])
    for t in (0.3, 0.45, 0.6):
        act = min(1.0, max(0.0, (t + 2e-4 - 0.4) / 0.1))  # the step moves the stance timer on by h first
        tau = _torques(3, 1, right, _leg(grf=700.0, ankle=a, knee=k), since_strike=(0.5, t), **over)
        assert tau[3] == pytest.approx((1 - act) * stance + act * push, rel=1e-9), t
        ke = p["knee_l_K_STE"] * (1 + act * (p["knee_l_preswing_K_scale"] - 1))
        assert tau[2] == pytest.approx(-ke * (k - p["knee_l_theta_e_STE"] - act * 0.5), rel=1e-9), t
    assert 0 < min(1.0, (0.45 + 2e-4 - 0.4) / 0.1) < 1  # the middle one is on the ramp


def test_normative_expressions_are_the_normative_splines_and_their_derivatives():
    """The tracking law's closed-form curves (12 harmonics) against the splines of models/normative_gait.py:
    within 0.15° (angles) and 0.01 N·m/kg (moments); the derivative against the spline's own."""
    from kneecosim.models.human_controller import normative_expr
    from kneecosim.models.normative_gait import _periodic_spline, curve_points

    phi = ca.SX.sym("phi")
    grid = np.linspace(0.0, 1.0, 501)
    for name, tol in (("knee", 0.15), ("ankle", 0.15), ("knee_moment", 0.01), ("ankle_moment", 0.01)):
        y, dy = normative_expr(name, phi)
        f = ca.Function("f", [phi], [y, dy])
        got, dgot = (np.asarray(v).ravel() for v in f(grid.reshape(1, -1)))
        spline = _periodic_spline(curve_points(name))
        scale = math.pi / 180.0 if "moment" not in name else 1.0
        assert np.abs(got / scale - spline(100.0 * grid)).max() < tol, name
        # d/dφ of the spline in %: ×100; the derivative's error is larger (the harmonics' ripple), so
        # compare against its range
        ref_d = 100.0 * spline(100.0 * grid, 1)
        assert np.abs(dgot / scale - ref_d).max() < 0.05 * np.abs(ref_d).max(), name


def test_tracking_law_plays_the_normative_curves_on_the_intact_clock():
    """knee_l_track = ankle_l_track = 1: the intact knee and ankle follow PD about the normative curves at the
    clock phase φ = t_strike / track_period, plus the normative moments fed forward (the ankle's only in
    stance); half weights blend the tracking law with the phase laws."""
    from kneecosim.models.human_controller import normative_expr

    over = {"knee_l_track": 1.0, "ankle_l_track": 1.0, "knee_track_ff": 70.0, "ankle_track_ff": 70.0,
            "track_period": 1.2, "knee_torque_max": 500.0, "ankle_torque_max": 500.0}
    p = DEFAULTS | over
    phi_s = ca.SX.sym("phi")
    curves = {n: ca.Function(n, [phi_s], list(normative_expr(n, phi_s)))
              for n in ("knee", "ankle", "knee_moment", "ankle_moment")}

    def expected(joint: str, phase_stance: bool, t: float, angle: float, speed: float) -> float:
        phi = min((t + 2e-4) / 1.2, 1.0)  # the step moves the clock on by h first
        ref, dref = (float(v) for v in curves[joint](phi))
        k = p[f"{joint}_track_K_{'stance' if phase_stance else 'swing'}"]
        tau = k * (ref - angle) + p[f"{joint}_track_B"] * (dref / 1.2 - speed)
        moment = float(curves[f"{joint}_moment"](phi)[0])
        return tau - (70.0 * moment if joint == "knee" or phase_stance else 0.0)

    right = _leg(grf=0.0)
    for t, phase_l, grf in ((0.15, 0, 700.0), (0.5, 1, 700.0), (0.9, 2, 0.0), (1.3, 3, 0.0)):
        left = _leg(grf=grf, knee=0.2, knee_u=0.5, ankle=0.05, ankle_u=-0.3)
        tau = _torques(3 if phase_l <= 1 else 1, phase_l, right if phase_l <= 1 else _leg(grf=700.0), left,
                       since_strike=(0.5, t), **over)
        stance = phase_l <= 1
        assert tau[2] == pytest.approx(expected("knee", stance, t, 0.2, 0.5), rel=1e-9), t
        assert tau[3] == pytest.approx(expected("ankle", stance, t, 0.05, -0.3), rel=1e-9), t
    # the stance ankle's feedforward is the plantarflexor moment, over 1.3 N·m/kg at ~46 % of the cycle, and the
    # knee's the extensor moment of loading response (~14 %)
    assert float(curves["ankle_moment"](0.46)[0]) > 1.3 and float(curves["knee_moment"](0.14)[0]) > 0.4
    # half weight: the mean of the phase law and the tracking law
    left = _leg(grf=700.0, knee=0.2, ankle=0.05)
    full = _torques(3, 1, right, left, since_strike=(0.5, 0.5), **over)
    off = _torques(3, 1, right, left, since_strike=(0.5, 0.5), **(over | {"knee_l_track": 0.0, "ankle_l_track": 0.0}))
    half = _torques(3, 1, right, left, since_strike=(0.5, 0.5), **(over | {"knee_l_track": 0.5, "ankle_l_track": 0.5}))
    assert half[2:4] == pytest.approx(0.5 * (full[2:4] + off[2:4]), rel=1e-12)


def test_prosthetic_foot_is_a_passive_spring_damper_in_every_phase():
    p = DEFAULTS
    k, b = p["prosthesis_ankle_K"], p["prosthesis_ankle_B"]
    assert k == pytest.approx(6.0 * 180.0 / math.pi)  # 6 N·m/deg
    for phase in (0, 1, 2, 3):
        tau = _torques(phase, 1, _leg(ankle=0.15, ankle_u=-0.5, grf=500.0 if phase <= 1 else 0.0),
                       _leg(grf=500.0))[4]
        assert tau == pytest.approx(-(k * (0.15 - p["prosthesis_ankle_theta_e"]) + b * -0.5))


def test_prosthetic_heel_adds_stiffness_in_plantarflexion_only():
    """The heel's cushion acts past the foot's neutral angle in plantarflexion, never in dorsiflexion."""
    p = DEFAULTS
    k, b = p["prosthesis_ankle_K"], p["prosthesis_ankle_B"]
    for ankle in (-0.12, 0.1):
        leg = _leg(ankle=ankle, ankle_u=0.4, grf=500.0)
        plain = _torques(0, 1, leg, _leg(grf=500.0))[4]
        heel = _torques(0, 1, leg, _leg(grf=500.0), prosthesis_heel_K=800.0)[4]
        assert plain == pytest.approx(-(k * ankle + b * 0.4))
        assert heel - plain == pytest.approx(800.0 * 0.12 if ankle < 0 else 0.0, abs=1e-12)


def test_residual_hip_offsets_move_only_the_prosthesis_sides_swing_target():
    """``hip_r_swing_offset`` moves the right swing hip's target in SWF and SWE, ``hip_r_swe_offset`` in SWE only;
    the intact (left) hip is untouched."""
    K = DEFAULTS["hip_swing_K"]
    left = _leg(grf=700.0)
    for phase_r, whole, late in ((2, 0.05, 0.0), (3, 0.05, 0.05)):
        # near each phase's target, so that the torque stays below its limit
        right = _leg(hip=1.1 if phase_r == 2 else 0.45, knee=0.6 if phase_r == 2 else 0.2,
                     knee_u=1.0 if phase_r == 2 else -1.0)
        base = _torques(phase_r, 1, right, left, since_strike=(0.4, 0.3))
        moved = _torques(phase_r, 1, right, left, since_strike=(0.4, 0.3), hip_r_swing_offset=0.05,
                         hip_r_swe_offset=0.05)
        # a higher target flexes the swing hip by K per radian; the stance hip cancels it on the trunk
        assert moved[0] - base[0] == pytest.approx(K * (whole + late), rel=1e-9), phase_r
        assert moved[0] + moved[1] == pytest.approx(base[0] + base[1], rel=1e-9)


def test_residual_hip_pulloff_stiffens_only_the_trailing_prosthesis_sides_pre_swing():
    """``hip_r_pulloff_K`` adds to the right leg's pre-swing servo when it trails; the left's is unchanged."""
    p = DEFAULTS
    k = 120.0
    # right trailing (struck earlier), left just struck
    right, left = _leg(hip=-0.2, grf=400.0, foot_x=-0.3), _leg(hip=0.3, grf=400.0, foot_x=0.3)
    base = _torques(1, 0, right, left, since_strike=(0.6, 0.01))
    pulled = _torques(1, 0, right, left, since_strike=(0.6, 0.01), hip_r_pulloff_K=k)
    assert pulled[0] - base[0] == pytest.approx(-k * (-0.2 - p["hip_preswing_theta"]))
    # left trailing: the pull-off is the prosthesis side's own
    right, left = _leg(hip=0.3, grf=400.0, foot_x=0.3), _leg(hip=-0.2, grf=400.0, foot_x=-0.3)
    assert _torques(0, 1, right, left, since_strike=(0.01, 0.6), hip_r_pulloff_K=k)[1] == \
        pytest.approx(_torques(0, 1, right, left, since_strike=(0.01, 0.6))[1])


def test_intact_period_is_the_last_whole_stride_and_the_clock_follows_it_by_track_adapt():
    """At an intact heel strike the stride just ended becomes ``intact_period``, once a whole stride has been seen
    (the first is partial: it began before the start); ``track_adapt`` moves the clock's period towards it."""
    swinging, striking = _leg(knee=0.05, knee_u=-1.0), _leg(grf=700.0, knee=0.05)
    first, _ = _step(0, 3, _leg(grf=700.0), striking, since_strike=(0.3, 1.1), state={"strides": 0})
    assert first["t_strike_l"] == 0.0 and first["intact_period"] == DEFAULTS["track_period"]
    later, _ = _step(0, 3, _leg(grf=700.0), striking, since_strike=(0.3, 1.1), state={"strides": 3})
    assert later["intact_period"] == pytest.approx(1.1 + 2e-4)
    assert _step(1, 3, _leg(grf=700.0), swinging, since_strike=(0.3, 1.1))[0]["intact_period"] == \
        DEFAULTS["track_period"]
    # the clock: the same knee tracking torque (without its damping) at t on a period P as at t·T/P on the period T
    over = {"knee_l_track": 1.0, "track_adapt": 1.0, "track_period": 1.2, "knee_track_B": 0.0}  # B·dref/period differs
    left = _leg(grf=700.0, knee=0.2)
    slow = _step(3, 1, _leg(), left, since_strike=(0.4, 0.5), state={"intact_period": 1.5}, **over)[1]
    same = _step(3, 1, _leg(), left, since_strike=(0.4, 0.5 * 1.2 / 1.5 + 2e-4 * (1.2 / 1.5 - 1)),
                 **(over | {"track_adapt": 0.0}))[1]
    assert slow[2] == pytest.approx(same[2], rel=1e-6, abs=1e-6)


def test_residual_hip_timing_adapts_at_prosthesis_heel_strikes_against_the_step_timing_error():
    """At a prosthesis heel strike ``hip_r_timing`` moves by −timing_rate·(t_l/period − timing_target), t_l the
    time since the intact heel strike, within ±timing_max; it acts on the right swing target in SWE only."""
    over = {"timing_rate": 0.5, "timing_target": 0.5}
    period = DEFAULTS["track_period"]
    late = 0.6 * period  # the prosthesis strikes at 60 % of the intact stride: too late
    nxt, _ = _step(3, 1, _leg(grf=700.0), _leg(grf=700.0), since_strike=(0.5, late), **over)
    assert nxt["t_strike_r"] == 0.0
    assert nxt["hip_r_timing"] == pytest.approx(-0.5 * ((late + 2e-4) / period - 0.5))
    clipped, _ = _step(3, 1, _leg(grf=700.0), _leg(grf=700.0), since_strike=(0.5, late),
                       state={"hip_r_timing": -0.14}, **over)
    assert clipped["hip_r_timing"] == pytest.approx(-DEFAULTS["timing_max"])
    # no strike: unchanged; rate 0 (the default): never moves
    assert _step(3, 1, _leg(), _leg(grf=700.0), since_strike=(0.5, late), state={"hip_r_timing": 0.05},
                 **over)[0]["hip_r_timing"] == 0.05
    assert _step(3, 1, _leg(grf=700.0), _leg(grf=700.0), since_strike=(0.5, late))[0]["hip_r_timing"] == 0.0
    # in SWE the offset moves the right swing target (K per radian); the stance hip cancels it on the trunk
    right = _leg(hip=0.45, knee=0.2, knee_u=-1.0)
    base = _torques(3, 1, right, _leg(grf=700.0), since_strike=(0.4, 0.3))
    moved = _step(3, 1, right, _leg(grf=700.0), since_strike=(0.4, 0.3), state={"hip_r_timing": 0.03})[1]
    assert moved[0] - base[0] == pytest.approx(DEFAULTS["hip_swing_K"] * 0.03, rel=1e-9)


def test_bare_body_on_a_treadmill_is_the_overground_walk_moved_back(feet_fmu: Path):
    """The treadmill is ported: the belt moves the floor under all four spheres, the start speed is relative
    to it, so the bare body on a 1.2 m/s belt is the overground run shifted back by 1.2 m/s · t."""
    b = load_walker(FEET_OSIM).body
    x0 = feet_drop_start(load_walker(FEET_OSIM))
    knee = knee_torques(N)
    params = {"human_control": 0.0} | {f"{c}_0": float(x0[i]) for i, c in enumerate(b.coordinate_names)}
    params |= {f"{c}_u_0": float(x0[b.n_q + i]) for i, c in enumerate(b.coordinate_names)}
    ground = run_master(feet_fmu, params, knee)
    belt = run_master(feet_fmu, params | {"treadmill_speed": 1.2}, knee)
    t = np.arange(N + 1) * H
    np.testing.assert_allclose(belt["pelvis_tx"], ground["pelvis_tx"] - 1.2 * t, rtol=0, atol=1e-9)
    for c in b.coordinate_names:
        if c != "pelvis_tx":
            np.testing.assert_allclose(belt[c], ground[c], rtol=0, atol=1e-9, err_msg=c)
    np.testing.assert_allclose(belt["grf_r_y"], ground["grf_r_y"], rtol=0, atol=1e-6)


# --------------------------------------------------------------------------- walking


def test_nominal_human_walks_and_its_noise_and_adaptation_are_ported(fmu_dir: Path):
    """From the FMU's default start the nominal 7-segment human walks with the nominal prosthesis; the
    stride noise changes the walk and a seed reproduces it bit for bit; the co-adaptation moves the intact
    knee's STF equilibrium angle once per intact stride (the 5-segment human's code, shared)."""
    from kneecosim.tools.gait_search import GaitRunner, nominal_from_params

    # with the actuator FMU, as the study walks (the defaults' gait was searched with it)
    runner = GaitRunner(fmu_dir, walker="walker_feet", build=False, actuator=True)
    record = ("knee_l", "adapt_theta_e", "intact_strides")
    try:
        nominal = nominal_from_params({}, feet=True)
        plain = runner.run({}, nominal, cycles=20, record=record)
        noise = {"noise_seed": 7.0, "noise_knee_theta_e": 0.01, "noise_hip_swing": 0.005, "noise_v_target": 0.01}
        noisy = runner.run(noise, nominal, cycles=20, record=record)
        again = runner.run(noise, nominal, cycles=20, record=record)
        adapt = {"adapt_rate": 0.3, "adapt_sign": 1.0, "adapt_max": 0.05}
        adapted = runner.run(adapt, nominal, cycles=20, record=record)
    finally:
        runner.close()
    for trial in (plain, noisy, adapted):
        assert not trial.fallen and trial.cycles == 20
    assert np.all(plain.signals["adapt_theta_e"] == 0.0)
    n = min(len(plain.time), len(noisy.time))
    assert np.abs(plain.signals["knee_l"][:n] - noisy.signals["knee_l"][:n]).max() > 0.01
    np.testing.assert_array_equal(noisy.signals["knee_l"], again.signals["knee_l"])
    strides = adapted.signals["intact_strides"][-1]
    assert strides >= 18
    assert 0.0 < adapted.signals["adapt_theta_e"][-1] <= 0.05


def test_the_thighs_phase_waits_for_the_other_foot_at_thigh_wait_and_runs_on_after_its_strike():
    """``thigh_wait`` caps the thigh's phase until the prosthesis foot has struck in this intact stride (its time
    since strike below the intact leg's), then the cap rises at the clock's rate from there; at 1 (the default) it
    never binds."""
    period = DEFAULTS["track_period"]
    state = {"thigh_phase": 0.58}  # latched past the wait; the intact leg in stance since 0.7 s
    left = _leg(grf=700.0, knee=0.2)
    free, _ = _step(3, 1, _leg(), left, since_strike=(0.9, 0.7), state=state)  # the prosthesis not down yet
    assert free["thigh_phase"] >= 0.58
    held, _ = _step(3, 1, _leg(), left, since_strike=(0.9, 0.7), state=state, thigh_wait=0.5)
    assert held["thigh_phase"] == pytest.approx(0.5, abs=1e-12)
    struck, _ = _step(0, 1, _leg(grf=300.0), left, since_strike=(0.03, 0.7), state=state, thigh_wait=0.5)
    assert struck["thigh_phase"] == pytest.approx(0.5 + (0.03 + 2e-4) / period, abs=1e-9)


def test_track_thigh_plays_the_pattern_on_the_thighs_phase_instead_of_the_clock():
    """With ``track_thigh`` = 1 the intact knee's tracking torque is the clock's torque at the thigh's phase: the
    same torque as the clock gives at the time since the heel strike that is that phase; with 0 the thigh's phase
    is kept (a state) but moves nothing."""
    over = {"knee_l_track": 1.0, "knee_track_B": 0.0, "hip_l_track": 0.0}
    left = _leg(grf=700.0, knee=0.2)
    period = DEFAULTS["track_period"]
    # mid-stance, thigh phase latched at 0.30; the clock says 0.5 s/period ≈ 0.41
    state = {"thigh_phase": 0.30}
    nxt, clock = _step(3, 1, _leg(), left, since_strike=(0.4, 0.5), state=state, **over)
    assert 0.30 <= nxt["thigh_phase"] <= 0.30 + 2 * 2e-4 / period + 1e-12  # it advanced, at most at twice the clock
    _, thigh = _step(3, 1, _leg(), left, since_strike=(0.4, 0.5), state=state, **(over | {"track_thigh": 1.0}))
    _, at_phase = _step(3, 1, _leg(), left, since_strike=(0.4, nxt["thigh_phase"] * period - 2e-4), state=state,
                        **over)
    assert thigh[2] == pytest.approx(at_phase[2], rel=1e-6, abs=1e-6)
    assert abs(thigh[2] - clock[2]) > 1.0  # the two phases give different torques here
