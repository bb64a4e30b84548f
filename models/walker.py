"""The walker FMU's model: the body of ``walker.osim`` plus the human controller, as a ModelSpec; and
``walker_feet.fmu``'s (:func:`fmu_spec_feet`), the 7-segment body of ``walker_feet.osim`` with its human.

State ``x = [q; q̇; controller state; fallen]``: the free coordinates and speeds of the body (order of
``WalkerBody.coordinate_names``), each leg's FSM phase and time in phase (see
:mod:`kneecosim.models.human_controller`), and a latch that turns 1 when the pelvis drops below
``fallen_height`` and stays 1.

Integration: semi-implicit (symplectic) Euler, ``q̇ ← q̇ + h·q̈(q, q̇, τ)``, ``q ← q + h·q̇``, at the
internal step :data:`INTERNAL_STEP`. The controller is evaluated at every internal step (a human's
reflexes are continuous on the master's 1 ms scale), its torques held over that step. The 7-segment
walker's internal step :data:`FEET_INTERNAL_STEP` is the same 0.2 ms, its human likewise evaluated once
per step; its body is integrated by :data:`FEET_SCHEME`, semi-implicit Euler with the velocity-dependent
forces (the light foot's stiff friction and contact damping) linearly implicit
(docs/walker-feet-integration.md).

Contract (``docs/architecture.md``, "FMU contracts"): input ``prosthesis_knee_torque`` [N·m] acts on
``knee_r``; outputs every coordinate of the ``.osim`` by name with speeds ``<name>_u``,
``grf_r_x, grf_r_y, grf_l_x, grf_l_y`` [N], ``fallen``; parameters the initial state (``<coordinate>_0``,
``<coordinate>_u_0``),
``human_control`` (1: the built-in human drives both hips and the left knee; 0: the bare body, those
torques zero) and every human-controller parameter.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from kneecosim.fmus.spec import ModelSpec, Variable
from kneecosim.models.build_walker_osim import FEET_OSIM_PATH
from kneecosim.models.human_controller import (
    CONTROLLER_STATE_NAMES,
    FEET_PARAMETERS,
    FEET_STATE_NAMES,
    PARAMETERS,
    LegSignals,
    Param,
    controller_step,
    controller_step_feet,
)
from kneecosim.models.multibody import GRF_NAMES, WALKER_OSIM, BodyEquations, load_walker, velocity_implicit_euler

INTERNAL_STEP = 2e-4
"""Internal integration step [s] (see models/README.md, integration study)."""

FEET_OSIM = FEET_OSIM_PATH
FEET_INTERNAL_STEP = 2e-4
"""Internal step of the 7-segment walker [s]: the FMU's ``step`` and the human controller's period (its
torques held over the step; docs/walker-feet-integration.md)."""
FEET_BODY_SUBSTEPS = 1
"""Body steps of :data:`FEET_SCHEME` per internal step: one, the light foot's stiff contact damping being
implicit in it (docs/walker-feet-integration.md)."""
FEET_SCHEMES = ("semi_implicit_euler", "velocity_implicit_euler")
FEET_SCHEME = "velocity_implicit_euler"
"""The 7-segment body's fixed-step scheme (:func:`~kneecosim.models.multibody.velocity_implicit_euler`)."""

# A state on the nominal gait's limit cycle: the prosthesis (right) heel strike, taken after 40 cycles
# of the nominal gait with the nominal prosthesis (``kneecosim.tools.gait_search.limit_cycle_start``); the left
# leg trails in STE. Regenerate it whenever the human controller's defaults or the body change.
_DEFAULT_START: dict[str, float] = {
    "pelvis_tx_0": 0.0,
    "pelvis_ty_0": 0.870567,
    "hip_r_0": 0.412074,
    "hip_l_0": -0.0969887,
    "knee_r_0": 0.096967,
    "knee_l_0": 0.35853,
    "pelvis_tx_u_0": 1.24526,
    "pelvis_ty_u_0": -0.3264,
    "hip_r_u_0": -1.13425,
    "hip_l_u_0": -1.69926,
    "knee_r_u_0": -0.575732,
    "knee_l_u_0": -0.522282,
    "human_phase_r_0": 0.0,
    "human_phase_l_0": 1.0,
}

_UNIT = {"rotational": "rad", "translational": "m"}


# The 7-segment walker's start: the nominal human's state at the prosthesis heel strike after 30 cycles with the
# actuator FMU in the loop, from the previous default start (``python -m kneecosim.tools.gait_search limit-cycle
# --walker walker_feet --actuator``, which also gives the intact clock's ``track_t_strike_0``); the left leg trails
# in STE. Regenerate it when the human's defaults or the body change.
_FEET_DEFAULT_START: dict[str, float] = {
    "pelvis_tx_0": 0.0,
    "pelvis_ty_0": 0.866091,
    "pelvis_tilt_0": -0.163243,
    "hip_r_0": 0.601498,
    "hip_l_0": -0.230319,
    "knee_r_0": 0.0428098,
    "knee_l_0": 0.320433,
    "ankle_r_0": -0.0113374,
    "ankle_l_0": -0.0442248,
    "pelvis_tx_u_0": 1.71997,
    "pelvis_ty_u_0": -0.408524,
    "pelvis_tilt_u_0": 0.218872,
    "hip_r_u_0": -0.0356493,
    "hip_l_u_0": 0.359954,
    "knee_r_u_0": 0.963699,
    "knee_l_u_0": 4.09923,
    "ankle_r_u_0": -1.19995,
    "ankle_l_u_0": -2.1703,
    "human_phase_r_0": 0.0,
    "human_phase_l_0": 1.0,
}


_FEET_CONTROLS = "the hips, the left knee, both ankles (the right one a passive foot)"


def _start_values(eq: BodyEquations, default_start: dict[str, float] = _DEFAULT_START) -> dict[str, float]:
    b = eq.body
    start = {f"{n}_0": v for n, v in zip(b.coordinate_names, b.default_values, strict=True)}
    start |= {f"{n}_u_0": v for n, v in zip(b.coordinate_names, b.default_speeds, strict=True)}
    start |= {"human_phase_r_0": 3.0, "human_phase_l_0": 1.0}
    start |= default_start
    return start


PROSTHESIS_SIDE_BODIES = ("femur_r", "tibia_r", "calcn_r")
"""The 7-segment walker's right thigh, shank and foot: a residual thigh in its socket and a prosthesis in an
amputee subject (``models/subjects``), whose masses, mass centres and inertias are a fraction of the intact
segments' (a 40 % residual limb's Izz is a tenth of a thigh's); their parameters range over 0.05–2 times
the file's value, every other body parameter over 0.5–1.5 times (anthropometry)."""


def _body_parameter(name: str, default: float, osim_name: str = "walker.osim", wide: bool = False) -> Variable:
    """An anthropometric (or treadmill) parameter of the body, with its unit, meaning and a sane range
    (``wide``: a prosthesis-side body's, :data:`PROSTHESIS_SIDE_BODIES`)."""
    if name == "treadmill_speed":
        return Variable(name, "parameter", "m/s", "treadmill belt speed: the floor under the contact spheres "
                        "moves backward at it (0: overground)", default, 0.0, 3.0)
    for suffix, unit, what in (("_mass", "kg", "mass of body"), ("_Izz", "kg.m2", "moment of inertia about "
                               "the mass centre of body"), ("_com_y", "m", "mass-centre offset along the segment "
                               "of body"), ("_com_x", "m", "mass-centre offset across the segment of body"),
                               ("_parent_y", "m", "offset along the parent segment of joint"),
                               ("_child_y", "m", "offset along the child segment of joint"),
                               ("_radius", "m", "radius of contact sphere"), ("_y", "m",
                               "centre offset along the segment of contact sphere"),
                               ("_x", "m", "centre offset across the segment of contact sphere")):
        if name.endswith(suffix):
            owner = name[: -len(suffix)]
            lo, hi = sorted((0.05 * default, 2.0 * default) if wide else (0.5 * default, 1.5 * default))
            return Variable(name, "parameter", unit, f"{what} {owner} (anthropometry; default: {osim_name})",
                            default, lo, hi)
    raise ValueError(f"body parameter {name!r} has no known kind")


def parameter_variables(eq: BodyEquations, human: tuple[Param, ...] = PARAMETERS,
                        default_start: dict[str, float] = _DEFAULT_START,
                        control_what: str = "the hips and the left knee") -> tuple[Variable, ...]:
    """The FMU parameters, in value-reference order after inputs and outputs: start state, switches,
    the human's parameters ``human`` and the body's."""
    b = eq.body
    start = _start_values(eq, default_start)
    out: list[Variable] = []
    for n, motion in zip(b.coordinate_names, b.coordinate_motion, strict=True):
        unit = _UNIT[motion]
        out.append(Variable(f"{n}_0", "parameter", unit, f"initial value of {n}", start[f"{n}_0"]))
        speed = f"initial speed of {n}" + (" relative to the floor (the treadmill belt)" if n == "pelvis_tx" else "")
        out.append(Variable(f"{n}_u_0", "parameter", f"{unit}/s", speed, start[f"{n}_u_0"]))
    for side in ("r", "l"):
        out.append(Variable(f"human_phase_{side}_0", "parameter", "1",
                            f"initial FSM phase of the human's {side} leg (0 STF, 1 STE, 2 SWF, 3 SWE)",
                            start[f"human_phase_{side}_0"], 0.0, 3.0))
    out.append(Variable("human_control", "parameter", "1",
                        f"1: the human drives {control_what}; 0: bare body", 1.0, 0.0, 1.0))
    out.append(Variable("fallen_height", "parameter", "m",
                        "pelvis height below which the walker has fallen", 0.6, 0.0, 2.0))
    for p in human:
        out.append(Variable(p.name, "parameter", p.unit, p.description, p.default, p.min, p.max))
    osim_name = Path(eq.body.osim_path).name
    feet = Path(eq.body.osim_path).resolve() == Path(FEET_OSIM).resolve()
    for name, default in zip(eq.parameter_names, eq.parameter_defaults, strict=True):
        wide = feet and name.startswith(tuple(f"{b}_" for b in PROSTHESIS_SIDE_BODIES))
        out.append(_body_parameter(name, default, osim_name, wide))
    return tuple(out)


def feet_parameter_variables() -> tuple[Variable, ...]:
    """``walker_feet.fmu``'s parameters (:func:`parameter_variables` of the 7-segment body and human),
    without building its equations' step."""
    return parameter_variables(load_walker(FEET_OSIM, parametric=True), FEET_PARAMETERS, _FEET_DEFAULT_START,
                               _FEET_CONTROLS)


def output_variables(eq: BodyEquations) -> tuple[Variable, ...]:
    b = eq.body
    motion = dict(zip(b.coordinate_names, b.coordinate_motion, strict=True))
    out: list[Variable] = []
    for n in b.all_coordinate_names:
        unit = _UNIT[motion.get(n, "rotational")]
        out.append(Variable(n, "output", unit, f"coordinate {n}"))
    for n in b.all_coordinate_names:
        unit = _UNIT[motion.get(n, "rotational")]
        out.append(Variable(f"{n}_u", "output", f"{unit}/s", f"speed of {n}"))
    for n in GRF_NAMES:
        side, axis = n[4], n[6]
        out.append(Variable(n, "output", "N", f"ground force on the {side} foot, {axis} component"))
    out.append(Variable("foot_r_x", "output", "m", "horizontal position of the right foot's contact sphere"))
    out.append(Variable("foot_l_x", "output", "m", "horizontal position of the left foot's contact sphere"))
    out.append(Variable("human_phase_r", "output", "1", "FSM phase of the human's right leg (0..3)"))
    out.append(Variable("human_phase_l", "output", "1", "FSM phase of the human's left leg (0..3)"))
    out.append(Variable("fallen", "output", "1", "1 once the pelvis dropped below fallen_height"))
    out.append(Variable("stance_peak_r", "output", "rad", "the right knee's last stance-flexion (STF) peak"))
    out.append(Variable("stance_peak_l", "output", "rad", "the left (intact) knee's last stance-flexion peak"))
    out.append(Variable("adapt_theta_e", "output", "rad",
                        "the co-adaptation's current offset of the intact knee's STF equilibrium angle"))
    out.append(Variable("intact_strides", "output", "1", "intact (left) heel strikes since the start"))
    return tuple(out)


FEET_OUTPUTS = (
    Variable("intact_period", "output", "s", "the intact leg's last stride duration (its clock's period with "
             "track_adapt = 1)"),
    Variable("hip_r_timing", "output", "rad", "the residual hip's adapted late-swing target offset"),
    Variable("thigh_phase", "output", "1", "the intact thigh's phase since its heel strike (the pattern's phase "
             "with track_thigh = 1)"),
)
"""The 7-segment walker's outputs after :func:`output_variables`: its human's timing states."""


def _foot_x(eq: BodyEquations, q: ca.SX, qd: ca.SX, body: ca.SX) -> tuple[ca.SX, ca.SX]:
    centre, _ = eq.spheres(q, qd, body)
    sides = eq.body.sphere_sides
    # With several spheres per foot the foot's position is their mean: the placement reference.
    r = [centre[i, 0] for i, s in enumerate(sides) if s == "r"]
    left = [centre[i, 0] for i, s in enumerate(sides) if s == "l"]
    return sum(r) / len(r), sum(left) / len(left)


def fmu_spec() -> ModelSpec:
    """The walker as an FMU model (see the module docstring)."""
    return _walker_spec(feet=False)


def fmu_spec_feet(internal_step: float = FEET_INTERNAL_STEP, body_substeps: int = FEET_BODY_SUBSTEPS,
                  scheme: str = FEET_SCHEME) -> ModelSpec:
    """The 7-segment walker (``walker_feet.osim``) as an FMU model: the same contract, with the ankles'
    coordinates among the outputs, the trunk-balancing human with ankles
    (:func:`~kneecosim.models.human_controller.controller_step_feet`) and the internal step
    :data:`FEET_INTERNAL_STEP`. The prosthetic foot's spring-damper is part of that human's expression (off
    with ``human_control = 0``: the bare body has no joint torques at all).

    One internal step ``h`` [s] evaluates the human once (its FSM and torques, sampled at ``h``) and
    integrates the body with ``body_substeps`` steps of ``scheme`` (one of :data:`FEET_SCHEMES`) of
    ``h / body_substeps``, the torques held. The arguments exist for the integration study and the cost
    benchmark (``benchmarks/walker_feet_cost.py``); the FMU is built with the defaults."""
    if scheme not in FEET_SCHEMES:
        raise ValueError(f"body scheme {scheme!r} is not one of {FEET_SCHEMES}")
    if body_substeps < 1:
        raise ValueError(f"body_substeps must be at least 1; got {body_substeps}")
    return _walker_spec(feet=True, feet_step=(internal_step, body_substeps, scheme))


def _walker_spec(feet: bool, feet_step: tuple[float, int, str] | None = None) -> ModelSpec:
    if feet and feet_step is None:
        feet_step = (FEET_INTERNAL_STEP, FEET_BODY_SUBSTEPS, FEET_SCHEME)
    osim = FEET_OSIM if feet else WALKER_OSIM
    eq = load_walker(osim, parametric=True)
    b = eq.body
    n = b.n_q
    inputs = (Variable("prosthesis_knee_torque", "input", "N.m",
                       "torque the prosthesis applies to knee_r, flexion positive", 0.0, -500.0, 500.0),)
    outputs = output_variables(eq) + (FEET_OUTPUTS if feet else ())
    if feet:
        params = parameter_variables(eq, FEET_PARAMETERS, _FEET_DEFAULT_START, _FEET_CONTROLS)
    else:
        params = parameter_variables(eq)
    pnames = [v.name for v in params]

    cnames = CONTROLLER_STATE_NAMES + (FEET_STATE_NAMES if feet else ())
    x = ca.SX.sym("x", 2 * n + len(cnames) + 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", len(params))
    h = ca.SX.sym("h")
    pd = {name: p[i] for i, name in enumerate(pnames)}
    q, qd = x[:n], x[n:2 * n]
    cstate = x[2 * n:2 * n + len(cnames)]
    fallen = x[-1]

    body = ca.vertcat(*[pd[name] for name in eq.parameter_names])
    grf = eq.grf(q, qd, body)
    foot_r_x, foot_l_x = _foot_x(eq, q, qd, body)
    i = b.index

    def leg(side: str, grf_y: ca.SX, foot_x: ca.SX) -> LegSignals:
        ankle = dict(ankle=q[i(f"ankle_{side}")], ankle_u=qd[i(f"ankle_{side}")]) if feet else {}
        return LegSignals(hip=q[i(f"hip_{side}")], hip_u=qd[i(f"hip_{side}")], knee=q[i(f"knee_{side}")],
                          knee_u=qd[i(f"knee_{side}")], grf_y=grf_y, foot_x=foot_x, **ankle)

    right, left = leg("r", grf[1], foot_r_x), leg("l", grf[3], foot_l_x)
    pelvis_x, pelvis_u = q[i("pelvis_tx")], qd[i("pelvis_tx")]
    on = pd["human_control"]
    if feet:
        c_next, tau_h = controller_step_feet(cstate, right, left, q[i("pelvis_tilt")], qd[i("pelvis_tilt")],
                                             pelvis_x, pelvis_u, pd, h)
        by_act = {"hip_r": on * tau_h[0], "hip_l": on * tau_h[1], "knee_l": on * tau_h[2], "knee_r": u[0],
                  "ankle_l": on * tau_h[3], "ankle_r": on * tau_h[4]}
    else:
        c_next, tau_h = controller_step(cstate, right, left, pelvis_x, pelvis_u, pd, h)
        by_act = {"hip_r": on * tau_h[0], "hip_l": on * tau_h[1], "knee_l": on * tau_h[2], "knee_r": u[0]}
    tau = ca.vertcat(*[by_act[a] for a in b.actuator_names])
    if feet_step is None:
        qdd = eq.qdd(q, qd, tau, body)
        qd1 = qd + h * qdd
        q1 = q + h * qd1
        fallen1 = ca.fmax(fallen, ca.if_else(q1[i("pelvis_ty")] < pd["fallen_height"], 1, 0))
    else:
        internal_step, body_substeps, scheme = feet_step
        implicit = velocity_implicit_euler(eq) if scheme == "velocity_implicit_euler" else None
        hb = h / body_substeps
        q1, qd1, fallen1 = q, qd, fallen
        for _ in range(body_substeps):  # the human's torques held; the fall latch checked at every body step
            if implicit is None:
                qd1 = qd1 + hb * eq.qdd(q1, qd1, tau, body)
                q1 = q1 + hb * qd1
            else:
                q1, qd1 = implicit(q1, qd1, tau, body, hb)
            fallen1 = ca.fmax(fallen1, ca.if_else(q1[i("pelvis_ty")] < pd["fallen_height"], 1, 0))
    x_next = ca.cse(ca.vertcat(q1, qd1, c_next, fallen1))
    step = ca.Function("step", [x, u, p, h], [x_next])

    # The start is given relative to the floor, so a treadmill walk starts on the same limit cycle
    # (Galilean invariance: only the pelvis's lab speed differs, by the belt speed).
    speed0 = {c: pd[f"{c}_u_0"] for c in b.coordinate_names}
    speed0["pelvis_tx"] = speed0["pelvis_tx"] - pd["treadmill_speed"]
    earlier = pd["track_t_strike_0"] if feet else 1
    x0 = ca.vertcat(
        *[pd[f"{c}_0"] for c in b.coordinate_names],
        *[speed0[c] for c in b.coordinate_names],
        pd["human_phase_r_0"], pd["human_phase_l_0"], 0, 0,
        # The leg that starts in stance struck most recently; the other has been down longer (the
        # 7-segment human's start sets how long: its intact leg's clock starts there).
        ca.if_else(pd["human_phase_r_0"] <= pd["human_phase_l_0"], 0, earlier),
        ca.if_else(pd["human_phase_r_0"] <= pd["human_phase_l_0"], earlier, 0),
        # stride noise: generator seeded, no offsets before the first intact heel strike
        pd["noise_seed"], 0, 0, 0, 0,
        # stance-flexion peaks (running, last) and the adaptation start at zero
        0, 0, 0, 0, 0, 0,
        # the 7-segment human's timing: the intact clock's own period, no residual-hip offset yet
        # and the thigh's phase where the intact clock starts
        *((pd["track_period"], 0, ca.fmin(pd["track_t_strike_0"] / pd["track_period"], 1)) if feet else ()),
        0,
    )
    init = ca.Function("init", [p], [x0])

    locked = dict(b.locked)
    coord = {c: (locked[c] if c in locked else q[i(c)]) for c in b.all_coordinate_names}
    speed = {c: (0 if c in locked else qd[i(c)]) for c in b.all_coordinate_names}
    y = [coord[c] for c in b.all_coordinate_names] + [speed[c] for c in b.all_coordinate_names]
    c = {name: cstate[k] for k, name in enumerate(cnames)}
    y += [grf[k] for k in range(4)] + [foot_r_x, foot_l_x, cstate[0], cstate[1], fallen]
    y += [c["last_peak_r"], c["last_peak_l"], c["adapt_theta_e"], c["strides"]]
    if feet:
        y += [c[name] for name in FEET_STATE_NAMES]
    output = ca.Function("output", [x, u, p], [ca.cse(ca.vertcat(*y))])

    state_names = tuple(b.coordinate_names) + tuple(f"{c}_u" for c in b.coordinate_names) + cnames + ("fallen",)
    sources = (str(osim), __file__, str(WALKER_OSIM.with_name("human_controller.py")),
               str(WALKER_OSIM.with_name("multibody.py")), str(WALKER_OSIM.with_name("osim.py")))
    if feet_step is not None:
        return ModelSpec(
            name="walker_feet",
            description="7-segment planar biped with feet (models/walker_feet.osim), a powered-knee prosthesis "
                        "with a passive foot on the right, and the human's trunk-balancing FSM controller",
            inputs=inputs, outputs=outputs, parameters=params, state_names=state_names,
            init=init, step=step, output=output, internal_step=feet_step[0], version="1", sources=sources)
    return ModelSpec(
        name="walker",
        description="5-segment planar biped (models/walker.osim) with the human's FSM impedance controller",
        inputs=inputs, outputs=outputs, parameters=params, state_names=state_names,
        init=init, step=step, output=output, internal_step=INTERNAL_STEP, version="1",
        sources=sources,
    )
