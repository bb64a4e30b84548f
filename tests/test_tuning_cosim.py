"""The tuner in the full co-simulation: walker, actuator and the prosthesis FSM-IC, one update per
prosthesis gait cycle, from a policy trained on a different virtual subject."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

from kneecosim import signals as S
from kneecosim.env import TuningEnv
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walker_model
from kneecosim.trial import SIGNALS, GaitCycles, perturbed_impedance, run_trial
from kneecosim.tuner.fsm import FSMThresholds
from kneecosim.tuner.impedance import DEFAULT_BOUNDS
from kneecosim.tuner.tuning import Policy, TuningConfig


@pytest.fixture(scope="module")
def policy(policy_file):
    return Policy.load(policy_file)


def test_a_trial_from_out_of_tolerance_errors_converges(fmu_dir, policy):
    result = run_trial(fmu_dir, seed=0, policy=policy)
    u = result.updates
    first = u[u.k == 0]
    # It starts out of tolerance (otherwise convergence would prove nothing) ...
    assert (first.error_peak_deg.abs() > 1.5).any() or (first.error_duration_pct.abs() > 2.0).any()
    # ... and converges: 8 of the last 10 updates within 1.5 deg and 2 % in every phase.
    assert result.summary["status"] == "converged", result.summary["reason"]
    last = u[u.k >= u.k.max() - 9]
    ok = last.groupby("k").apply(
        lambda d: bool((d.error_peak_deg.abs() <= 1.5).all() and (d.error_duration_pct.abs() <= 2.0).all()),
        include_groups=False)
    assert ok.sum() >= 8
    assert result.summary["updates_to_converge"] == u.k.max() + 1
    # Every applied impedance stayed inside the safe envelope.
    for ph_i, ph in enumerate(PHASES):
        d = u[u.phase == ph]
        lo, hi = DEFAULT_BOUNDS.lower[ph_i], DEFAULT_BOUNDS.upper[ph_i]
        assert (d.K >= lo[0] - 1e-9).all() and (d.K <= hi[0] + 1e-9).all()
        assert (np.radians(d.theta_e) >= lo[2] - 1e-9).all() and (np.radians(d.theta_e) <= hi[2] + 1e-9).all()


def test_same_seed_same_numbers(fmu_dir, policy):
    cfg = TuningConfig(max_updates=12)
    a = run_trial(fmu_dir, seed=3, policy=policy, config=cfg).updates
    b = run_trial(fmu_dir, seed=3, policy=policy, config=cfg).updates
    assert len(a) > 0
    pd.testing.assert_frame_equal(a, b, check_exact=True)  # NaN learning columns compare equal here


def test_cycle_window_is_bit_identical_to_masking_the_whole_history(fmu_dir, policy, monkeypatch):
    """next_cycle takes the recent samples with Recorder.since (views); the reference is the old
    algorithm, every column copied whole and masked by time, run here on the same trial."""
    from kneecosim.cosim.recorder import Recorder

    calls = []
    since = Recorder.since

    def counted(self, t_start):
        calls.append(len(self))
        return since(self, t_start)

    monkeypatch.setattr(Recorder, "since", counted)
    new = run_trial(fmu_dir, seed=3, policy=policy)
    assert len(calls) == new.summary["gait_cycles"] - 1  # once per cycle after the 2 warm-up strikes
    assert calls[-1] > 5 * calls[0]  # the history grew well beyond the window the tuner looks at

    def copy_and_mask(self, t_start):
        t = self.time
        keep = t >= t_start
        return {s: self.column(s)[keep] for s in self.signals} | {"time": t[keep]}

    monkeypatch.setattr(Recorder, "since", copy_and_mask)
    old = run_trial(fmu_dir, seed=3, policy=policy)
    assert new.summary["status"] == "converged" and len(new.updates) >= 40
    pd.testing.assert_frame_equal(new.updates, old.updates, check_exact=True)
    assert new.summary == old.summary
    assert [p["k"] for p in new.profiles] == [p["k"] for p in old.profiles]
    for p, q in zip(new.profiles, old.profiles, strict=True):
        np.testing.assert_array_equal(p["knee_r_deg"], q["knee_r_deg"])
        np.testing.assert_array_equal(p["knee_l_deg"], q["knee_l_deg"])


def _whole_window_pair(gc, t0: float, t1: float):
    """The oracle of GaitCycles.next_cycle's features: the cycle pair as it was computed before the FSM
    segmentations were narrowed to the samples that can change them: both knees segmented over the record's
    last 3.5 cycles by the first feature code (the phases refined over whole arrays, a mask per phase; the
    current code agrees with it there, given
    the phase as floats and a smoothing window too short to smooth: the validation's and the smoothing's
    general paths), every bilateral stride in them."""
    from feature_oracles import array_refine_phase, masked_prosthesis_features

    from kneecosim.trial import PROFILE_POINTS, CyclePair
    from kneecosim.tuner.features import pair_cycles, prosthesis_features
    from kneecosim.tuner.fsm import refine_phase
    from kneecosim.tuner.gait_events import bilateral_strides, stride_near
    from kneecosim.tuner.symmetry import symmetry_row

    col = gc.recorder.since(t0 - 2.5 * (t1 - t0) - 0.05)
    t, th = col["time"], gc.controller.thresholds

    def cycles(fsm: str, side: str):
        signals = col[f"{fsm}.phase"], col[f"walker.knee_{side}_u"], col[f"walker.grf_{side}_y"]
        phase = array_refine_phase(*signals, th, 10)
        np.testing.assert_array_equal(refine_phase(*signals, th, 10), phase)
        old = masked_prosthesis_features(t, col[f"walker.knee_{side}"], phase)
        assert prosthesis_features(t, col[f"walker.knee_{side}"], phase.astype(float), smoothing_s=1e-6) == old
        return old

    pros = [c for c in cycles("controller", "r") if abs(c.start_s - t0) < 0.02]
    pairs = pair_cycles(pros, cycles("intact_phase", "l"))
    if not pairs:
        return None
    p, i = pairs[0]
    grid = p.start_s + np.linspace(0.0, 1.0, PROFILE_POINTS) * p.duration_s
    strides = bilateral_strides(t, col["walker.grf_r_y"], col["walker.grf_l_y"], col["walker.foot_r_x"],
                                col["walker.foot_l_x"])
    return CyclePair(p, i, np.degrees(np.interp(grid, t, col["walker.knee_r"])),
                     np.degrees(np.interp(grid, t, col["walker.knee_l"])),
                     symmetry_row(stride_near(strides, p.start_s)))


def test_cycle_features_from_the_new_samples_are_those_of_the_whole_window(fmu_dir):
    """next_cycle segments each knee only over the samples that can change its features; on walks whose
    impedance changes every cycle (as in a trial) every pair is the whole window's, bit for bit."""
    from kneecosim.trial import GaitCycles, perturbed_impedance

    rng = np.random.default_rng(5)
    gc = GaitCycles(fmu_dir, perturbed_impedance(5))
    try:
        gc.warm_up()
        compared = 0
        for k in range(25):
            new = gc.next_cycle()
            old = _whole_window_pair(gc, gc._strikes[-2], gc._strikes[-1])
            assert (new is None) == (old is None), k
            if new is not None:
                assert new.prosthesis == old.prosthesis and new.intact == old.intact, k
                np.testing.assert_array_equal(new.knee_r_deg, old.knee_r_deg)
                np.testing.assert_array_equal(new.knee_l_deg, old.knee_l_deg)
                assert new.symmetry.keys() == old.symmetry.keys()
                assert all(a == b or (np.isnan(a) and np.isnan(b))
                           for a, b in zip(new.symmetry.values(), old.symmetry.values(), strict=True)), k
                compared += 1
            gc.apply(perturbed_impedance(int(rng.integers(1 << 30)), 0.1))
        assert compared >= 20 and np.isfinite(new.symmetry["sym_si_step_length"])
    finally:
        gc.close()


def test_gymnasium_environment_passes_check_env(fmu_dir):
    env = TuningEnv(fmu_dir, config=TuningConfig(max_updates=12))
    try:
        check_env(env, skip_render_check=True)
        obs, info = env.reset(seed=1)
        assert obs.shape == (4, 2) and np.all(np.isfinite(obs))
        obs2, reward, terminated, truncated, info = env.step(np.zeros((4, 3), dtype=np.float32))
        # The reward is minus the paper's cost of the observed state with a zero action.
        x = obs.astype(float)
        assert reward == pytest.approx(-float(np.sum(x ** 2)), rel=1e-5)
        assert np.allclose(info["impedance"], env.impedance.values)
    finally:
        env.close()


def test_an_agent_through_the_environment_is_the_same_trial_as_in_the_trial_loop(fmu_dir, policy):
    """A Gymnasium agent driven through ``reset``/``step`` and the same agent as a decision rule of
    :func:`run_trial` (what ``kneecosim compare`` runs) give the same trial, update for update."""
    import pandas as pd

    from kneecosim.trial import perturbed_impedance
    from kneecosim.tuner.agents import AgentRule, LinearAgent, agent_action

    agent = LinearAgent(policy)
    table = perturbed_impedance(4)
    cfg = TuningConfig(max_updates=25)
    loop = run_trial(fmu_dir, seed=4, config=cfg, initial=table, rule=lambda c, rng: AgentRule(agent))
    env = TuningEnv(fmu_dir, config=cfg)
    try:
        obs, info = env.reset(seed=0, options={"initial": table})
        done = truncated = False
        steps = 0
        while not (done or truncated):
            obs, reward, done, truncated, info = env.step(agent_action(agent, obs))
            steps += 1
    finally:
        env.close()
    episode = pd.DataFrame([r.__dict__ for r in info["records"]])
    pd.testing.assert_frame_equal(episode, loop.updates[episode.columns])  # the loop adds the gait symmetry
    assert np.isfinite(info["symmetry"]["sym_si_step_length"])
    assert info["status"] == loop.summary["status"] and steps == len(loop.updates) // 4
    assert done == (loop.summary["status"] != "failed" or "not converged" not in loop.summary["reason"])
    with pytest.raises(ValueError, match="options \\['subject'\\] are not known"):
        env.reset(options={"subject": "AB1"})


def test_the_environment_runs_on_the_walker_with_feet_as_the_trial_loop_does(fmu_dir):
    """``TuningEnv(walker="walker_feet")``: the draw about that walker's nominal, its trust region, and the same
    first updates as :func:`run_trial` on that walker with the same agent (zero actions: the policy's path alone)."""
    import pandas as pd

    from kneecosim.prosthesis_system import walker_model
    from kneecosim.trial import perturbed_impedance
    from kneecosim.tuner.agents import AgentRule, LinearAgent
    from kneecosim.tuner.tuning import Policy

    nominal = walker_model("walker_feet").nominal
    table = perturbed_impedance(2, base=nominal)
    cfg = TuningConfig(max_updates=10)
    agent = LinearAgent(Policy(np.zeros((4, 3, 2))))
    loop = run_trial(fmu_dir, seed=2, config=cfg, initial=table, rule=lambda c, rng: AgentRule(agent),
                     walker="walker_feet")
    env = TuningEnv(fmu_dir, config=cfg, walker="walker_feet")
    try:
        assert np.allclose(np.array(env.config.scale_table), nominal.values)
        obs, info = env.reset(seed=0, options={"initial": table})
        for _ in range(3):
            obs, reward, done, truncated, info = env.step(np.zeros((4, 3), dtype=np.float32))
            if done or truncated:
                break
    finally:
        env.close()
    episode = pd.DataFrame([r.__dict__ for r in info["records"]])
    pd.testing.assert_frame_equal(episode, loop.updates[episode.columns].iloc[:len(episode)])
    with pytest.raises(ValueError, match="walker = 'feet' is not a walker FMU"):
        TuningEnv(fmu_dir, walker="feet")


def _warm_up_record(fmu_dir, table, **options) -> dict[str, np.ndarray]:
    gc = GaitCycles(fmu_dir, table, **options)
    try:
        if "thresholds" in options:
            th = options["thresholds"]
            assert gc.controller.thresholds == th and gc.system.component(S.INTACT_PHASE).thresholds == th
        gc.warm_up(3)  # a trial's first three heel strikes: its warm-up and first cycle, before any update
        return gc.record()
    finally:
        gc.close()


def test_a_trials_thresholds_reach_both_fsms_and_its_extra_signals_are_recorded(fmu_dir, tmp_path):
    th = FSMThresholds(grf_on=90.0, load_swing=60.0)
    extra = (S.HIP_R, S.ACTUATOR_SATURATED)
    table = perturbed_impedance(0, base=walker_model("walker").nominal)
    warm = _warm_up_record(fmu_dir, table, thresholds=th, extra_signals=extra)
    default = _warm_up_record(fmu_dir, table)
    assert set(warm) == {"time", *SIGNALS, *extra} and set(default) == {"time", *SIGNALS}
    n = min(warm["time"].size, default["time"].size)
    for fsm in (S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE):  # the thresholds change where both FSMs switch
        assert not np.array_equal(warm[fsm][:n], default[fsm][:n]), fsm
    result = run_trial(fmu_dir, 0, policy=Policy.zero(), config=TuningConfig(window=2, required=2, max_updates=2),
                       initial=table, thresholds=th, extra_signals=extra)
    rec = result.record
    assert set(rec) == set(warm) and rec["time"].size > warm["time"].size
    for k, v in warm.items():  # the trial's own warm-up is that walk: the same FSMs, the same samples
        np.testing.assert_array_equal(rec[k][:v.size], v, err_msg=k)
    # without extra signals no record is kept; with them, a trial that cannot be set up hands back an empty one
    missing = tmp_path / "no-fmus"
    assert run_trial(missing, 0, policy=Policy.zero()).record is None
    failed = run_trial(missing, 0, policy=Policy.zero(), extra_signals=extra)
    assert failed.summary["status"] == "errored" and failed.record == {}


def test_settle_cycles_walk_unmeasured_cycles_before_each_update_in_the_loop_and_the_environment(fmu_dir, policy):
    """``settle_cycles``: each update walks that many cycles on its new table before the measured one, in the trial
    loop and in the Gymnasium environment alike (the same updates); the errors are then another cycle's, and 0 is
    the plain loop; a negative count is named."""
    from kneecosim.tuner.agents import AgentRule, LinearAgent, agent_action

    table = perturbed_impedance(4)
    plain = run_trial(fmu_dir, seed=4, config=TuningConfig(max_updates=10), initial=table, policy=policy)
    settled = run_trial(fmu_dir, seed=4, config=TuningConfig(max_updates=10, settle_cycles=1), initial=table,
                        policy=policy)
    n = len(settled.updates) // 4
    assert settled.summary["gait_cycles"] == plain.summary["gait_cycles"] + n  # one more cycle per update
    first = lambda r: r.updates[r.updates["k"] == 0]["error_duration_pct"].to_numpy()  # noqa: E731
    assert not np.array_equal(first(plain), first(settled))  # the first update measures the next cycle
    agent = LinearAgent(policy)
    cfg = TuningConfig(max_updates=10, settle_cycles=1)
    loop = run_trial(fmu_dir, seed=4, config=cfg, initial=table, rule=lambda c, rng: AgentRule(agent))
    env = TuningEnv(fmu_dir, config=cfg)
    try:
        obs, info = env.reset(seed=0, options={"initial": table})
        done = truncated = False
        while not (done or truncated):
            obs, _, done, truncated, info = env.step(agent_action(agent, obs))
    finally:
        env.close()
    episode = pd.DataFrame([r.__dict__ for r in info["records"]])
    pd.testing.assert_frame_equal(episode, loop.updates[episode.columns])
    with pytest.raises(ValueError, match="settle_cycles = -1"):
        TuningConfig(settle_cycles=-1)
