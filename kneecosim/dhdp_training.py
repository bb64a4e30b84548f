"""The training session of dHDP on the training subject: its networks' fair start.

Policy iteration starts every evaluation trial from a policy learnt in a training session on another
subject (:func:`kneecosim.training.train_policy`, ``models/subjects/transfer.toml``). dHDP gets the same
privilege here, on the same subject and only on it:

1. **Actor by behaviour cloning** of that transferred policy (:func:`kneecosim.tuner.dhdp.behaviour_clone`): per
   phase the actor reproduces ``trust_region(gain · x)`` on a grid of states, so dHDP starts from the
   same knowledge of the task the policy-iteration tuner starts from (no further privilege: the
   policy came from the training subject).
2. **Critic warm-up**, ``critic_trials`` tuning trials on the training subject with the actor frozen:
   the critic learns the value of the cloned actor before the actor follows the critic's gradient (a
   random critic would otherwise pull the cloned actor anywhere at the first update).
3. **Online refinement**, ``trials`` more trials on the training subject with both networks learning
   online exactly as in an evaluation trial; the networks are carried from trial to trial.

The networks after the last trial are saved (:meth:`kneecosim.tuner.dhdp.DHDPNetworks.save`). Wen et al. 2020
(IEEE Trans. Cybern. 50(6)) report that dHDP tuned faster when a previously learnt ADP controller was
transferred to a new session, which steps 2-3 are; they transferred within one subject, here across
subjects as for policy iteration. Behaviour cloning (step 1) is this project's addition: the dHDP
papers start from random weights and need ~300 gait cycles, beyond the benchmark's 80-update limit.

The session's walker is always :func:`kneecosim.models.subjects.training_subject`: there is no argument that
could make it one of the evaluation subjects.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.models.subjects import TRAINING_SUBJECT, training_subject
from kneecosim.trial import TrialResult, run_trial
from kneecosim.tuner.dhdp import DHDPConfig, DHDPNetworks, DHDPRule, behaviour_clone, init_params
from kneecosim.tuner.tuning import N_ACTION, N_STATE, Policy, TuningConfig

PRETRAINED_CONFIG = DHDPConfig(hidden=12, alpha=0.8, lr_actor=0.003, lr_critic=0.01, state_scale=(10.0, 10.0))
"""The dHDP settings of the pretrained tuner, selected on the training subject only by
``benchmarks/dhdp_selection.py`` (table: ``docs/dhdp-selection.md``). Each candidate ran this
module's session (4 critic-only + 6 online trials, seeds 20 000+) and was scored on 8 held-out
trials of the training subject (seeds 21 000+). Stage 1 (α 0.8, state scale 10): lr_actor 0.001 /
0.003 × lr_critic 0.01 / 0.05 × hidden 6 / 12 gave 8/8 converged in 14.2 to 19.1 mean updates except
(0.001, 0.01, 6): 6/8, 32.2 and (0.003, 0.01, 6): 0/8; best (0.003, 0.01, 12): 8/8 in 14.2. Stage 2
around it: α 0.95 6/8 (39.8), state scale 5 8/8 (14.2, a tie: the first kept), 20 7/8 (22.5). An
earlier look (same subject) found the from-scratch rate lr_actor 0.05 destroying the cloned actor
within a trial (0/6), which is why the grid starts at 0.001. The other settings are
:class:`kneecosim.tuner.dhdp.DHDPConfig`'s defaults (5 gradient steps per network and update). The selection's
sessions ran 6 online trials, the default session (:class:`PretrainingConfig`) runs 8."""


@dataclass(frozen=True)
class PretrainingConfig:
    """Settings of the dHDP training session (trials on the training subject)."""

    critic_trials: int = 4
    """Trials with the actor frozen (critic warm-up)."""
    trials: int = 8
    """Trials with both networks learning online."""
    seed: int = 20_000
    """Seed of the session's first trial (trial ``j`` uses ``seed + j``; the evaluation uses 0 to 9 and
    the policy's training session 10 000 onwards)."""
    spread: float = 0.2
    """Initial impedances within ± this fraction of nominal, as in the evaluation."""

    def __post_init__(self) -> None:
        for name in ("critic_trials", "trials", "seed"):
            check_int(f"dHDP pretraining {name}", getattr(self, name), 0)
        check_number("dHDP pretraining spread", self.spread, 0.0, 1.0, high_open=True)


def initial_networks(policy: Policy, tuning: TuningConfig, dhdp: DHDPConfig,
                     rng: np.random.Generator) -> DHDPNetworks:
    """Step 1: actors cloned from ``policy``, critics random (``dhdp.init_scale``)."""
    actors, worst = behaviour_clone(policy, tuning, dhdp, rng)
    critics = tuple(init_params(N_STATE + N_ACTION, dhdp.hidden, 1, dhdp.init_scale, rng) for _ in actors)
    return DHDPNetworks(dhdp, tuple(tuning.max_step), tuple(actors), critics, TRAINING_SUBJECT,
                        {"behaviour_cloning_worst_error": worst})


def session_trial(fmu_dir: Path, networks: DHDPNetworks, seed: int, tuning: TuningConfig,
                  dhdp: DHDPConfig | None = None, spread: float = 0.2) -> tuple[TrialResult, DHDPNetworks]:
    """One tuning trial on the training subject from ``networks`` (settings ``dhdp``, default theirs);
    the trial's result and the networks it ended with."""
    from kneecosim.trial import perturbed_impedance

    rules: list[DHDPRule] = []

    def factory(config: TuningConfig, rng: np.random.Generator) -> DHDPRule:
        rules.append(DHDPRule(config, rng, dhdp, networks))
        return rules[-1]

    result = run_trial(fmu_dir, seed, config=tuning, rule=factory, walker_parameters=training_subject(),
                       initial=perturbed_impedance(seed, spread))
    if not rules:  # the co-simulation failed before the rule was made: nothing learnt
        return result, networks
    rule = rules[-1]
    return result, replace(rule.networks(TRAINING_SUBJECT, networks.session), config=networks.config)


def pretrain_dhdp(fmu_dir: Path, out: Path | None, policy: Policy, *, tuning: TuningConfig | None = None,
                  dhdp: DHDPConfig = PRETRAINED_CONFIG, session: PretrainingConfig | None = None,
                  progress=print) -> DHDPNetworks:
    """The training session (module docstring) from the transferred ``policy``; saves to ``out`` (unless None)."""
    tuning = tuning or TuningConfig()
    session = session or PretrainingConfig()
    rng = np.random.default_rng(session.seed)
    networks = initial_networks(policy, tuning, dhdp, rng)
    frozen = replace(dhdp, actor_iterations=0)
    log = []
    for j in range(session.critic_trials + session.trials):
        warm = j < session.critic_trials
        result, networks = session_trial(fmu_dir, networks, session.seed + j, tuning, frozen if warm else dhdp,
                                         session.spread)
        s = result.summary
        log.append({"seed": int(s["seed"]), "actor_frozen": warm, "status": s["status"],
                    "updates_to_converge": s["updates_to_converge"]})
        if progress is not None:
            progress(f"dHDP session trial {j} ({'critic only' if warm else 'actor and critic'}): {s['status']}"
                     + (f" in {s['updates_to_converge']} updates" if s["status"] == "converged" else ""))
    networks = replace(networks, session={**networks.session, "subject": TRAINING_SUBJECT,
                                          "critic_trials": session.critic_trials, "trials": session.trials,
                                          "seed": session.seed, "log": log,
                                          "policy_gains": policy.gains.tolist()})
    if out is not None:
        networks.save(out)
    return networks


def networks_match_policy(path: Path, policy: Policy) -> bool:
    """Whether the networks file ``path`` was pretrained from ``policy`` (its session records the gains)."""
    gains = DHDPNetworks.load(path).session.get("policy_gains")
    return gains is not None and np.array_equal(np.array(gains, dtype=float), policy.gains)
