"""The benchmark's tuners by name, each a :data:`kneecosim.tuner.tuning.RuleFactory` for
:func:`kneecosim.trial.run_trial`.

- ``policy-iteration``: the paper's online approximate policy iteration from the transferred policy;
- ``dhdp``: direct heuristic dynamic programming (:mod:`kneecosim.tuner.dhdp`) from networks pretrained on the
  training subject (:mod:`kneecosim.dhdp_training`; the fair counterpart of the transferred policy);
- ``dhdp-scratch``: dHDP from random networks (the papers' start);
- ``hand-tuning``: a clinician's proportional rules (:mod:`kneecosim.tuner.hand_tuning`);
- ``linear-agent``: the transferred policy frozen, as a Gymnasium agent (:mod:`kneecosim.tuner.agents`);
- ``agent:MODULE:ATTR``: a user's Gymnasium agent (an object with ``predict`` or a callable).

A tuner is named by a string so that a trial specification stays plain data that worker processes
can receive and rebuild.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from kneecosim.tuner.agents import AgentRule, LinearAgent, load_agent
from kneecosim.tuner.dhdp import DHDPNetworks, DHDPRule
from kneecosim.tuner.hand_tuning import HandTuningRule
from kneecosim.tuner.tuning import DecisionRule, Policy, PolicyIterationRule, RuleFactory, TuningConfig

BUILT_IN = ("policy-iteration", "dhdp", "dhdp-scratch", "hand-tuning", "linear-agent")
NEEDS_NETWORKS = ("dhdp",)
"""The tuners that start from pretrained dHDP networks (:class:`kneecosim.tuner.dhdp.DHDPNetworks`)."""
AGENT_PREFIX = "agent:"


def check_tuner_name(name: str) -> str:
    """``name`` if it names a tuner, else a :class:`ValueError` listing the names allowed."""
    if isinstance(name, str) and (name in BUILT_IN or (name.startswith(AGENT_PREFIX) and name.count(":") == 2)):
        return name
    raise ValueError(f"tuner {name!r} is not known; tuners are {', '.join(BUILT_IN)} "
                     f"or {AGENT_PREFIX}MODULE:ATTR (a Gymnasium agent)")


def _policy_iteration(policy: Policy, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return PolicyIterationRule(policy, config, rng)


def _linear_agent(policy: Policy, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return AgentRule(LinearAgent(policy))


def _user_agent(ref: str, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return AgentRule(load_agent(ref))


def _dhdp_scratch(config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return DHDPRule(config, rng)


def _dhdp_pretrained(networks: DHDPNetworks, config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return DHDPRule(config, rng, networks=networks)


def _hand_tuning(config: TuningConfig, rng: np.random.Generator) -> DecisionRule:
    return HandTuningRule(config)


def rule_factory(name: str, policy: Policy, dhdp_networks: DHDPNetworks | None = None) -> RuleFactory:
    """The factory of tuner ``name``; ``policy`` is the transferred initial policy (used by
    ``policy-iteration`` and ``linear-agent``), ``dhdp_networks`` the pretrained networks (needed by
    ``dhdp``)."""
    check_tuner_name(name)
    if name == "policy-iteration":
        return partial(_policy_iteration, policy)
    if name == "linear-agent":
        return partial(_linear_agent, policy)
    if name == "dhdp":
        if dhdp_networks is None:
            raise ValueError("tuner 'dhdp' starts from pretrained networks, and none were given "
                             "(kneecosim compare --dhdp-networks FILE; `dhdp-scratch` starts from random ones)")
        return partial(_dhdp_pretrained, dhdp_networks)
    if name == "dhdp-scratch":
        return _dhdp_scratch
    if name == "hand-tuning":
        return _hand_tuning
    ref = name[len(AGENT_PREFIX):]
    load_agent(ref)  # fail now, naming the agent, rather than in every trial
    return partial(_user_agent, ref)
