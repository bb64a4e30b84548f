"""The dHDP training session: it walks only the training subject, freezes the actor during the critic's
warm-up, and its networks make the pretrained dHDP converge on the nominal subject; ``kneecosim compare
--tuners dhdp`` runs from a networks file and refuses to resume from other networks."""

from __future__ import annotations

import numpy as np
import pandas as pd

import kneecosim.dhdp_training as training
from kneecosim.cli import main
from kneecosim.compare import NETWORKS_FILE, RESULT_FILE, tuner_folder
from kneecosim.models.subjects import load_subject, tuning_subjects
from kneecosim.trial import run_trial
from kneecosim.tuner.dhdp import DHDPNetworks
from kneecosim.tuner.tuners import rule_factory
from kneecosim.tuner.tuning import Policy, TuningConfig


def test_pretraining_walks_only_the_training_subject_and_warms_the_critic_up_first(fmu_dir, policy_file, monkeypatch,
                                                                                    tmp_path):
    walked, real = [], training.run_trial

    def spy(*args, **kwargs):
        walked.append(dict(kwargs["walker_parameters"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(training, "run_trial", spy)
    # the session's trials with the networks each started from and ended with: the warm-up is checked on the
    # session's own critic-only trial, not on a second run of it (the same cloned networks, seed and settings: a
    # behaviour cloning and a trial more, half of this test's time)
    session_trials, real_session_trial = [], training.session_trial

    def session_spy(fmu_dir, networks, seed, tuning, dhdp=None, spread=0.2):
        result, after = real_session_trial(fmu_dir, networks, seed, tuning, dhdp, spread)
        session_trials.append((networks, dhdp, result, after))
        return result, after

    monkeypatch.setattr(training, "session_trial", session_spy)
    policy = Policy.load(policy_file)
    tuning = TuningConfig(max_updates=12)
    out = tmp_path / "dhdp.json"
    nets = training.pretrain_dhdp(fmu_dir, out, policy, tuning=tuning, progress=None,
                                  session=training.PretrainingConfig(critic_trials=1, trials=1))
    transfer = load_subject("transfer")
    assert len(walked) == 2 and all(w == transfer for w in walked)
    assert all(load_subject(s) != transfer for s in tuning_subjects())  # nominal, AB1, AB2 differ from it
    assert nets.trained_on == "transfer" and nets.session["subject"] == "transfer"
    assert [t["actor_frozen"] for t in nets.session["log"]] == [True, False]
    assert nets.config == training.PRETRAINED_CONFIG
    assert DHDPNetworks.load(out).session["policy_gains"] == policy.gains.tolist()
    assert training.networks_match_policy(out, policy)
    assert not training.networks_match_policy(out, Policy(policy.gains * 1.01))
    # A critic-only trial (the session's warm-up) changes the critics and leaves the cloned actors as they were.
    assert len(session_trials) == 2
    start, frozen, result, warm = session_trials[0]
    assert frozen == training.replace(training.PRETRAINED_CONFIG, actor_iterations=0)
    assert start.session["behaviour_cloning_worst_error"] is not None  # the actors cloned from the policy
    assert len(result.updates) and walked[0] == transfer
    for i in range(4):
        assert all(np.array_equal(warm.actors[i][k], start.actors[i][k]) for k in start.actors[i])
    assert any(not np.array_equal(warm.critics[i]["W1"], start.critics[i]["W1"]) for i in range(4))


def test_pretrained_dhdp_converges_on_the_nominal_subject(fmu_dir, policy_file, dhdp_networks_file):
    nets, policy, cfg = DHDPNetworks.load(dhdp_networks_file), Policy.load(policy_file), TuningConfig()
    results = [run_trial(fmu_dir, seed, config=cfg, rule=rule_factory("dhdp", policy, nets)) for seed in (0, 1)]
    done = [r.summary["updates_to_converge"] for r in results if r.summary["status"] == "converged"]
    assert done and max(done) <= cfg.max_updates, [r.summary["reason"] for r in results]


def test_compare_runs_pretrained_dhdp_from_a_file_and_refuses_other_networks(fmu_dir, policy_file,
                                                                             dhdp_networks_file, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "--out", str(out), "--seeds", "1", "--subjects", "nominal", "--workers", "1",
            "--policy", str(policy_file), "--fmus", str(fmu_dir), "--quiet", "--tuners", "dhdp",
            "--dhdp-networks", str(dhdp_networks_file)]
    assert main(argv) == 0
    df = pd.read_parquet(out / RESULT_FILE)
    assert df.tuner.tolist() == ["dhdp"] and len(df) == 1
    kept = DHDPNetworks.load(tuner_folder(out, "dhdp", "nominal").parent / NETWORKS_FILE)
    assert np.array_equal(kept.actors[2]["W2"], DHDPNetworks.load(dhdp_networks_file).actors[2]["W2"])
    other = DHDPNetworks.load(dhdp_networks_file)
    other.critics[0]["b2"][0] += 1.0
    other.save(tmp_path / "other.json")
    assert main(argv[:-1] + [str(tmp_path / "other.json")]) == 2
    assert "started from other dHDP networks" in capsys.readouterr().err
    # Networks trained on a subject that is compared are refused before any trial.
    from dataclasses import replace

    replace(other, trained_on="nominal").save(tmp_path / "leak.json")
    assert main(argv[:2] + [str(tmp_path / "x")] + argv[3:-1] + [str(tmp_path / "leak.json")]) == 2
    assert "trained on subject 'nominal', which is compared" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
