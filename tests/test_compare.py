"""The benchmark of tuners: one rule interface for every tuner, the Gymnasium-agent adapter, the
excursion measure, and ``kneecosim compare`` end to end on a small set (outputs, resume, and policy
iteration converging in fewer updates than hand tuning)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_tuning import LinearPlant, _gauss_newton_policy, _perturbed, _run, pi_tuner

from kneecosim.cli import main
from kneecosim.compare import PLOT_FILE, RESULT_FILE, TABLE_FILE, censored_updates, tuner_folder, worst_excursion
from kneecosim.dhdp_training import PRETRAINED_CONFIG, initial_networks
from kneecosim.first_last import per_update_means
from kneecosim.models.phases import PHASES
from kneecosim.trial_store import LEARNING_DEFAULTS, read_trial, trial_path
from kneecosim.tuner.agents import AgentRule, LinearAgent, load_agent
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, nominal_impedance
from kneecosim.tuner.spaces import ACTION_HIGH
from kneecosim.tuner.tuners import BUILT_IN, needs_networks, rule_factory
from kneecosim.tuner.tuning import GAIN_COLUMNS, OnlineTuner, TuningConfig


def test_the_frozen_policy_as_a_gymnasium_agent_matches_policy_iteration_without_learning():
    policy, cfg = _gauss_newton_policy(), TuningConfig(learn=False)
    a = _run(pi_tuner(_perturbed(3), policy, cfg), LinearPlant())
    b = _run(OnlineTuner(_perturbed(3), config=cfg, rule=AgentRule(LinearAgent(policy))), LinearPlant())
    assert a.status.state == b.status.state == "converged"
    ra, rb = pd.DataFrame([r.__dict__ for r in a.records]), pd.DataFrame([r.__dict__ for r in b.records])
    learning = list(LEARNING_DEFAULTS)  # the agent has no gain of its own to report
    pd.testing.assert_frame_equal(ra.drop(columns=learning), rb.drop(columns=learning), atol=1e-4)  # float32
    assert rb[learning[:-3]].isna().all().all() and not rb["improved"].any()
    # frozen policy iteration reports the gain it acts with, unchanged, and never an improvement
    for i, ph in enumerate(PHASES):
        g = ra.loc[ra.phase == ph, list(GAIN_COLUMNS)].to_numpy()
        np.testing.assert_array_equal(g, np.tile(policy.gains[i].ravel(), (len(g), 1)))
    assert not ra["improved"].any()


@pytest.mark.parametrize("name", BUILT_IN + ("agent:compare_agents:zero_agent",))
def test_every_tuner_runs_in_the_same_loop_within_trust_region_and_bounds(name):
    cfg = TuningConfig(max_updates=20)
    networks = (initial_networks(_gauss_newton_policy(), cfg, PRETRAINED_CONFIG, np.random.default_rng(0))
                if needs_networks(name) else None)
    factory = rule_factory(name, _gauss_newton_policy(), networks)
    tuner = _run(OnlineTuner(_perturbed(1), config=cfg, rule=factory(cfg, np.random.default_rng(0)),
                             rng=np.random.default_rng(0)), LinearPlant(noise_deg=0.3))
    rows = pd.DataFrame([r.__dict__ for r in tuner.records])
    assert tuner.status.state in ("converged", "failed") and len(rows) == 4 * tuner.k
    nominal = nominal_impedance().values
    for i, ph in enumerate(PHASES):
        d = rows[rows.phase == ph]
        assert (d.dK.abs() <= 0.1 * nominal[i, 0] + 1e-9).all() and (d.dtheta_e.abs() <= 2.0 + 1e-9).all()
        assert ((d.K + d.dK) >= DEFAULT_BOUNDS.lower[i, 0] - 1e-9).all()


def test_bad_tuner_or_agent_names_are_clear_errors():
    with pytest.raises(ValueError, match="tuner 'pi' is not known; tuners are policy-iteration, dhdp"):
        rule_factory("pi", _gauss_newton_policy())
    with pytest.raises(ValueError, match="cannot import module 'no_such_module'"):
        load_agent("no_such_module:agent")
    with pytest.raises(ValueError, match="must be given as module:attr"):
        load_agent("compare_agents")
    rule = AgentRule(lambda obs: np.zeros(5))
    with pytest.raises(ValueError, match="shape \\(5,\\)"):
        rule.decide(0, np.zeros((4, 2)), None, None)


def test_agent_actions_are_clipped_to_the_environment_action_space():
    rule = AgentRule(lambda obs: np.full((4, 3), 1e6))
    np.testing.assert_array_equal(rule.decide(0, np.zeros((4, 2)), None, None), np.tile(ACTION_HIGH, (4, 1)))


def test_worst_excursion_is_relative_to_the_safe_range_over_applied_tables():
    nominal = nominal_impedance().values
    rows = []
    for k in range(3):
        for i, ph in enumerate(PHASES):
            dK = 13.0 if (ph == "SWF" and k == 1) else 0.0
            rows.append({"k": k, "phase": ph, "K": nominal[i, 0], "B": nominal[i, 1],
                         "theta_e": np.degrees(nominal[i, 2]), "dK": dK, "dB": 0.0, "dtheta_e": 0.0})
    value, where = worst_excursion(pd.DataFrame(rows))
    span = DEFAULT_BOUNDS.upper[2, 0] - DEFAULT_BOUNDS.lower[2, 0]
    assert value == pytest.approx(100 * 13.0 / span) and where == "SWF K"
    assert np.isnan(worst_excursion(pd.DataFrame(columns=rows[0].keys()))[0])


def test_censored_updates_count_a_failure_as_max_updates():
    d = pd.DataFrame({"updates_to_converge": pd.array([12, None, 20], dtype="Int64")})
    assert censored_updates(d, 80).tolist() == [12.0, 80.0, 20.0]


@pytest.mark.acceptance
def test_kneecosim_compare_end_to_end_and_resumes(fmu_dir, policy_file, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "--out", str(out), "--seeds", "4", "--subjects", "nominal", "--workers", "2",
            "--policy", str(policy_file), "--fmus", str(fmu_dir), "--quiet",
            "--tuners", "policy-iteration,hand-tuning,dhdp-scratch", "--agent", "compare_agents:zero_agent"]
    assert main(argv) == 0
    for name in (RESULT_FILE, TABLE_FILE, PLOT_FILE):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    df = pd.read_parquet(out / RESULT_FILE)
    tuners = ["policy-iteration", "hand-tuning", "dhdp-scratch", "agent:compare_agents:zero_agent"]
    assert df.tuner.unique().tolist() == tuners and len(df) == 4 * 4
    assert sorted(df.seed.unique()) == [0, 1, 2, 3]
    # Every tuner starts every trial from the same table: the first update's rows agree.
    first = {}
    for t in tuners:
        u = read_trial(trial_path(tuner_folder(out, t, "nominal"), 0)).updates
        first[t] = u[u.k == 0][["K", "B", "theta_e"]].to_numpy()
    for t in tuners[1:]:
        np.testing.assert_allclose(first[t], first[tuners[0]])
    by = {t: d for t, d in df.groupby("tuner")}
    pi, hand = by["policy-iteration"], by["hand-tuning"]
    assert (pi.status == "converged").sum() >= 3
    # Policy iteration beats hand tuning on updates to converge: over the whole set (a trial that
    # does not converge counts as max_updates) and on the trials both converge.
    assert censored_updates(pi, 80).mean() < censored_updates(hand, 80).mean()
    both = pi.set_index("seed").updates_to_converge.notna() & hand.set_index("seed").updates_to_converge.notna()
    seeds = both[both].index
    assert pi.set_index("seed").loc[seeds, "updates_to_converge"].mean() <= \
        hand.set_index("seed").loc[seeds, "updates_to_converge"].mean()
    table = (out / TABLE_FILE).read_text()
    assert f"| policy-iteration | {(pi.status == 'converged').sum()}/4" in table
    assert "| agent:compare_agents:zero_agent |" in table
    # The agent that never changes anything cannot converge from an out-of-tolerance start (nor fewer
    # than the 10 updates of the window); the excursion column is filled for every trial.
    assert df.worst_excursion_pct.notna().all()
    # Each trial's final gait symmetry is in its row and, per tuner, in the table.
    assert df["final_sym_si_step_length"].notna().all() and df["final_sym_ratio_stance_time"].between(0.7, 1.3).all()
    mine = read_trial(trial_path(tuner_folder(out, "policy-iteration", df.subject.iloc[0]), 0))
    assert df.set_index(["tuner", "seed"]).loc[("policy-iteration", 0), "final_sym_si_step_length"] == \
        pytest.approx(per_update_means(mine.updates, "sym_si_step_length")[1])
    assert "## Gait symmetry at the end of tuning" in table
    assert "| policy-iteration | Robinson SI [%] |" in table
    zero = by["agent:compare_agents:zero_agent"]
    assert (zero.status != "converged").all() or (zero.updates_to_converge == 10).all()
    # A second run finds every trial on disk and runs none again.
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("trials/*/*/trials/*.parquet")}
    assert len(stamps) == 16
    assert main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("trials/*/*/trials/*.parquet")} == stamps
    pd.testing.assert_frame_equal(pd.read_parquet(out / RESULT_FILE), df)
    assert "policy-iteration" in capsys.readouterr().out


def test_compare_rejects_a_bad_tuner_before_running(tmp_path, policy_file, capsys):
    code = main(["compare", "--out", str(tmp_path / "x"), "--tuners", "nope", "--policy", str(policy_file)])
    assert code == 2
    assert "tuner 'nope' is not known" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_kneecosim_compare_in_the_human_protocol(fmu_dir, policy_file, tmp_path):
    """``--mode human``: the co-adapting subject on a treadmill at its speed, 4 cycles per update, 2° and
    3 %, the goniometer's profile features, the human mode's start (STE θe 20°), for every tuner alike."""
    from kneecosim.models.subjects import read_subject
    from kneecosim.trial_store import read_batch_config, read_trial, trial_path

    out = tmp_path / "human"
    argv = ["compare", "--out", str(out), "--seeds", "1", "--subjects", "AB1", "--workers", "1", "--mode", "human",
            "--policy", str(policy_file), "--fmus", str(fmu_dir), "--quiet", "--tuners", "policy-iteration,hand-tuning"]
    assert main(argv) == 0
    table = (out / TABLE_FILE).read_text()
    assert "Protocol: human (one update per 4 gait cycle(s), tolerance 2° and 3 % for 8 of 10 updates" in table
    for tuner in ("policy-iteration", "hand-tuning"):
        folder = tuner_folder(out, tuner, "AB1")
        record = read_batch_config(folder)
        assert record["walker_parameters"]["treadmill_speed"] == read_subject("AB1").speed
        r = read_trial(trial_path(folder, 0))
        first = r.updates[r.updates.k == 0].set_index("phase")
        assert first.loc["STE", "theta_e"] == pytest.approx(20.0)
        n = int(r.updates.k.max()) + 1
        assert r.summary["gait_cycles"] >= 4 * n  # four cycles per update (plus the warm-up)
        assert len(r.profiles) == n  # the human mode keeps both knees' profiles at every update
    pi = pd.read_parquet(out / RESULT_FILE).set_index("tuner").loc["policy-iteration"]
    assert pi.status == "converged", pi.reason
