"""The benchmark's tuners by name: a registry of :data:`TunerFactory` functions, each of which makes the
:data:`kneecosim.tuner.tuning.RuleFactory` that :func:`kneecosim.trial.run_trial` takes.

The built-ins register here, as any other tuner does (:func:`register_tuner`):

- ``policy-iteration``: the paper's online approximate policy iteration from the transferred policy
  (:class:`kneecosim.tuner.rules.PolicyIterationRule`);
- ``dhdp``: direct heuristic dynamic programming (:mod:`kneecosim.tuner.dhdp`) from networks pretrained on the
  training subject (:mod:`kneecosim.dhdp_training`; the fair counterpart of the transferred policy);
- ``dhdp-scratch``: dHDP from random networks (the papers' start);
- ``hand-tuning``: a clinician's proportional rules (:mod:`kneecosim.tuner.hand_tuning`);
- ``linear-agent``: the transferred policy frozen, as a Gymnasium agent (:mod:`kneecosim.tuner.agents`);
- ``joint-learner``: one model of all four phases learned online (:mod:`kneecosim.tuner.joint_learner`), from the
  policy file's joint prior if it has one (not in a comparison's default: ``--tuners ...,joint-learner``);

and ``agent:MODULE:ATTR`` names a user's Gymnasium agent (an object with ``predict`` or a callable) without
registering it. :func:`tuners` lists what is registered (``kneecosim compare --help`` prints it).

A tuner is named by a string so that a trial specification stays plain data that worker processes
can receive and rebuild: a tuner registered outside this module must be registered on import of a module
the workers import too (its factory a module-level function), or the comparison run with ``--workers 1``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from kneecosim.tuner.agents import AgentRule, LinearAgent, load_agent
from kneecosim.tuner.dhdp import DHDPNetworks, DHDPRule
from kneecosim.tuner.hand_tuning import HandTuningRule
from kneecosim.tuner.joint_learner import joint_learner_rule
from kneecosim.tuner.rules import PolicyIterationRule
from kneecosim.tuner.tuning import DecisionRule, Policy, RuleFactory, TuningConfig


@dataclass(frozen=True)
class TunerStart:
    """What a tuner may start from: ``policy``, the transferred initial policy (gains (4, 3, 2), see
    :class:`~kneecosim.tuner.tuning.Policy`; zero gains without transfer), ``dhdp_networks``, the
    pretrained dHDP networks (None unless given; a tuner registered with ``needs_networks`` always gets them), and
    ``joint_prior``, the policy file's prior of the joint model (``(J, sd)``, 8 × 12 each, as
    :func:`kneecosim.tuner.joint_learner.joint_prior_from_extras` reads it; None: the file has none)."""

    policy: Policy
    dhdp_networks: DHDPNetworks | None = None
    joint_prior: tuple | None = None


TunerFactory = Callable[[TunerStart, TuningConfig, np.random.Generator], DecisionRule]
"""``factory(start, config, rng) -> DecisionRule``: a tuner's rule for one trial, from what it starts from
(:class:`TunerStart`), the trial's tuning settings and its generator (``rng``, shared with nothing else)."""


@dataclass(frozen=True)
class Tuner:
    """A registered tuner: its ``name`` (as ``kneecosim compare --tuners`` takes it), its factory, a one-line
    ``description``, whether it needs pretrained dHDP networks, and whether it starts from a policy file's joint
    prior (``reference.joint_prior``; :attr:`TunerStart.joint_prior`)."""

    name: str
    factory: TunerFactory
    description: str
    needs_networks: bool = False
    uses_joint_prior: bool = False


_TUNERS: dict[str, Tuner] = {}
AGENT_PREFIX = "agent:"


def register_tuner(name: str, factory: TunerFactory, description: str, *, needs_networks: bool = False,
                   uses_joint_prior: bool = False, replace: bool = False) -> Tuner:
    """Register tuner ``name`` (lower case, digits and ``-``; not ``agent:...``), made by ``factory``
    (:data:`TunerFactory`) and described in one line by ``description``; ``needs_networks``: it starts from
    pretrained dHDP networks (a comparison then requires ``--dhdp-networks``); ``uses_joint_prior``: it starts from
    the policy file's joint prior (only such a tuner's batches read and record it). A name already registered is a
    :class:`ValueError` unless ``replace``. Returns the entry."""
    if not (isinstance(name, str) and name and all(c.isalnum() or c == "-" for c in name) and name == name.lower()):
        raise ValueError(f"tuner name {name!r} must be lower-case letters, digits and '-'")
    if not callable(factory):
        raise ValueError(f"tuner {name!r}: factory {factory!r} must be callable (start, config, rng) -> DecisionRule")
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"tuner {name!r} needs a one-line description")
    if name in _TUNERS and not replace:
        raise ValueError(f"tuner {name!r} is already registered (replace=True to replace it)")
    entry = Tuner(name, factory, description.strip(), bool(needs_networks), bool(uses_joint_prior))
    _TUNERS[name] = entry
    return entry


def unregister_tuner(name: str) -> None:
    """Remove tuner ``name`` from the registry (tests that register a toy one)."""
    _TUNERS.pop(name, None)


def tuners() -> dict[str, Tuner]:
    """The registered tuners by name, in registration order (the built-ins first)."""
    return dict(_TUNERS)


def tuners_help() -> str:
    """The registered tuners as ``name (description)``, comma-separated, and the agent form: for ``--help``."""
    listed = "; ".join(f"{t.name} ({t.description})" for t in _TUNERS.values())
    return f"{listed}; or {AGENT_PREFIX}MODULE:ATTR (a Gymnasium agent)"


def needs_networks(name: str) -> bool:
    """Whether tuner ``name`` starts from pretrained dHDP networks (:class:`kneecosim.tuner.dhdp.DHDPNetworks`)."""
    entry = _TUNERS.get(name)
    return entry is not None and entry.needs_networks


def uses_joint_prior(name: str) -> bool:
    """Whether tuner ``name`` starts from the policy file's joint prior (registered with ``uses_joint_prior``);
    every other tuner's trials neither take nor record it, so a policy file that gains a prior runs their batches
    exactly as before."""
    entry = _TUNERS.get(name)
    return entry is not None and entry.uses_joint_prior


def check_tuner_name(name: str) -> str:
    """``name`` if it names a tuner, else a :class:`ValueError` listing the names allowed."""
    if isinstance(name, str) and (name in _TUNERS or (name.startswith(AGENT_PREFIX) and name.count(":") == 2)):
        return name
    raise ValueError(f"tuner {name!r} is not known; tuners are {', '.join(_TUNERS)} "
                     f"or {AGENT_PREFIX}MODULE:ATTR (a Gymnasium agent)")


def rule_factory(name: str, policy: Policy, dhdp_networks: DHDPNetworks | None = None,
                 joint_prior: tuple | None = None) -> RuleFactory:
    """The factory of tuner ``name``; ``policy`` is the transferred initial policy (used by
    ``policy-iteration`` and ``linear-agent``), ``dhdp_networks`` the pretrained networks (needed by
    ``dhdp``), ``joint_prior`` the joint model's prior (used by ``joint-learner``; :class:`TunerStart`)."""
    check_tuner_name(name)
    if name.startswith(AGENT_PREFIX):
        ref = name[len(AGENT_PREFIX):]
        load_agent(ref)  # fail now, naming the agent, rather than in every trial
        return partial(_user_agent, ref)
    entry = _TUNERS[name]
    if entry.needs_networks and dhdp_networks is None:
        raise ValueError(f"tuner {name!r} starts from pretrained networks, and none were given "
                         "(kneecosim compare --dhdp-networks FILE; `dhdp-scratch` starts from random ones)")
    return partial(entry.factory, TunerStart(policy, dhdp_networks, joint_prior))


def _policy_iteration(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return PolicyIterationRule(start.policy, config, rng)


def _linear_agent(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return AgentRule(LinearAgent(start.policy))


def _user_agent(ref: str, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return AgentRule(load_agent(ref))


def _dhdp_scratch(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return DHDPRule(config, rng)


def _dhdp_pretrained(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return DHDPRule(config, rng, networks=start.dhdp_networks)


def _hand_tuning(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return HandTuningRule(config)


def _joint_learner(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return joint_learner_rule(config, rng, start.joint_prior)


register_tuner("policy-iteration", _policy_iteration, "the paper's online policy iteration from the transferred policy")
register_tuner("dhdp", _dhdp_pretrained, "dHDP from networks pretrained on the training subject", needs_networks=True)
register_tuner("dhdp-scratch", _dhdp_scratch, "dHDP from random networks")
register_tuner("hand-tuning", _hand_tuning, "a clinician's proportional rules")
register_tuner("linear-agent", _linear_agent, "the transferred policy frozen, as a Gymnasium agent")

BUILT_IN = tuple(_TUNERS)
"""The tuners of a comparison's default (``kneecosim compare`` without ``--tuners``): the paper's and its baselines."""

register_tuner("joint-learner", _joint_learner, "one model of all four phases learned online, cautious, exploring "
               "what it does not know (from the policy file's joint prior, if any)", uses_joint_prior=True)
