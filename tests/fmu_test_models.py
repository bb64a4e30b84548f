"""Small ModelSpecs used only by the FMU pipeline's tests.

- :func:`oscillator_spec`: damped mass-spring oscillator ``m x'' + c x' + k x = F`` (SX, RK4); closed
  form known, and RK4 on a linear system is exactly a degree-4 Taylor polynomial of ``exp(A h)``.
- :func:`decay_spec`: ``x' = -x`` with the exact step ``x exp(-h)`` (MX, no inputs, no parameters), for
  the zero-size tables of the wrapper.
- :func:`blowup_spec`: a state squared every step, which overflows to ``inf`` at a predictable step,
  next to a state that stays put (optionally with a ``multistep`` that squares a group of steps at once).
- :func:`counter_spec`: a count that adds its input every step, with a ``multistep`` of 4 steps that
  flags negative increments as explicit (and then returns a wrong count, which the wrapper must discard).
"""

from __future__ import annotations

import casadi as ca

from kneecosim.fmus.spec import ModelSpec, Variable


def oscillator_spec(
    *,
    name: str = "osc",
    internal_step: float = 1e-3,
    stiffness: float = 39.47841760435743,
    version: str = "1",
    sources: tuple[str, ...] = (),
) -> ModelSpec:
    """Damped oscillator with input force ``F`` [N]; default stiffness gives 1 Hz at 1 kg."""
    inputs = (Variable("F", "input", "N", "external force on the mass", start=0.0, min=-1e4, max=1e4),)
    outputs = (
        Variable("position", "output", "m", "position of the mass"),
        Variable("velocity", "output", "m/s", "velocity of the mass"),
        Variable("spring_force", "output", "N", "force of the spring on the mass, -k x"),
    )
    parameters = (
        Variable("mass", "parameter", "kg", "moving mass", start=1.0, min=1e-3, max=1e3),
        Variable("stiffness", "parameter", "N/m", "spring rate", start=stiffness, min=0.0, max=1e6),
        Variable("damping", "parameter", "N·s/m", "viscous damping", start=0.4, min=0.0, max=1e4),
        Variable("position_0", "parameter", "m", "initial position", start=0.1, min=-10.0, max=10.0),
        Variable("velocity_0", "parameter", "m/s", "initial velocity", start=0.0, min=-100.0, max=100.0),
    )
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 5)
    h = ca.SX.sym("h")
    m, k, c = p[0], p[1], p[2]

    def f(z: ca.SX) -> ca.SX:
        return ca.vertcat(z[1], (u[0] - k * z[0] - c * z[1]) / m)

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ModelSpec(
        name=name,
        description="damped mass-spring oscillator (test model)",
        inputs=inputs,
        outputs=outputs,
        parameters=parameters,
        state_names=("x", "v"),
        init=ca.Function("init", [p], [ca.vertcat(p[3], p[4])]),
        step=ca.Function("step", [x, u, p, h], [x_next]),
        output=ca.Function("output", [x, u, p], [ca.vertcat(x[0], x[1], -k * x[0])]),
        internal_step=internal_step,
        version=version,
        sources=sources,
    )


def decay_spec(*, name: str = "decay") -> ModelSpec:
    """``x' = -x`` from ``x(0) = 1``, stepped exactly; MX functions; no inputs and no parameters."""
    x = ca.MX.sym("x", 1)
    u = ca.MX.sym("u", 0)
    p = ca.MX.sym("p", 0)
    h = ca.MX.sym("h")
    return ModelSpec(
        name=name,
        description="exponential decay (test model)",
        inputs=(),
        outputs=(Variable("level", "output", "1", "the decaying quantity"),),
        parameters=(),
        state_names=("level_state",),
        init=ca.Function("init", [p], [ca.MX(1.0)]),
        step=ca.Function("step", [x, u, p, h], [x * ca.exp(-h)]),
        output=ca.Function("output", [x, u, p], [x]),
        internal_step=1e-3,
    )


def blowup_spec(*, name: str = "blowup", multistep_substeps: int = 0) -> ModelSpec:
    """States ``calm`` (constant) and ``boom`` (squared every internal step, from ``boom_0 / init_scale``).

    ``multistep_substeps`` > 0 adds a ``multistep`` that squares that many times in one call (never flagged
    explicit): where it overflows the wrapper must still find, step by step, the substep that did."""
    parameters = (
        Variable("boom_0", "parameter", "1", "initial value of boom", start=2.0, min=0.0, max=1e300),
        Variable("init_scale", "parameter", "1", "divides boom_0 at initialization", start=1.0, min=0.0, max=1e3),
    )
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 0)
    p = ca.SX.sym("p", 2)
    h = ca.SX.sym("h")
    return ModelSpec(
        name=name,
        description="a state that overflows (test model)",
        inputs=(),
        outputs=(
            Variable("calm_out", "output", "1", "the calm state"),
            Variable("boom_out", "output", "1", "the exploding state"),
        ),
        parameters=parameters,
        state_names=("calm", "boom"),
        init=ca.Function("init", [p], [ca.vertcat(1.0, p[0] / p[1])]),
        step=ca.Function("step", [x, u, p, h], [ca.vertcat(x[0], x[1] * x[1])]),
        output=ca.Function("output", [x, u, p], [x]),
        internal_step=1e-3,
        multistep=_squarings(x, u, p, h, multistep_substeps) if multistep_substeps else None,
        multistep_substeps=multistep_substeps,
    )


def _squarings(x: ca.SX, u: ca.SX, p: ca.SX, h: ca.SX, n: int) -> ca.Function:
    boom = x[1]
    for _ in range(n):
        boom = boom * boom
    return ca.Function("multistep", [x, u, p, h], [ca.vertcat(x[0], boom), 0.0])


def counter_spec(*, name: str = "counter") -> ModelSpec:
    """``count`` adds ``increment`` every internal step (1 ms); ``multistep`` adds 4 increments at once, and
    flags a negative increment as explicit, returning 1000 too many (so a flagged result that were used
    would show)."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 0)
    h = ca.SX.sym("h")
    flagged = ca.if_else(u[0] < 0, 1.0, 0.0)
    return ModelSpec(
        name=name,
        description="a counter (test model)",
        inputs=(Variable("increment", "input", "1", "added every internal step", start=1.0, min=-10.0, max=10.0),),
        outputs=(Variable("count_out", "output", "1", "the count"),),
        parameters=(),
        state_names=("count",),
        init=ca.Function("init", [p], [ca.SX(0.0)]),
        step=ca.Function("step", [x, u, p, h], [x + u]),
        output=ca.Function("output", [x, u, p], [x]),
        internal_step=1e-3,
        multistep=ca.Function("multistep", [x, u, p, h], [x + 4 * u + 1000.0 * flagged, flagged]),
        multistep_substeps=4,
    )


def broken_factory() -> ModelSpec:
    """A registry target that fails, for the error path of ``build_all``."""
    raise RuntimeError("this model cannot be built (on purpose)")
