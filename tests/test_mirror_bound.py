"""The mirror bound (kneecosim/tools/mirror_bound.py): its box maps onto the tables it says, falls score as
failures, and a real fixed-impedance walk on the 7-segment walker gives the errors the tuner itself sees."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kneecosim.prosthesis_system import walker_model
from kneecosim.tools.mirror_bound import FACTOR, THETA_SPAN_DEG, table_at
from kneecosim.tools.mirror_errors import MirrorErrors, mirror_errors, score, strike_phase
from kneecosim.trial import GaitCycles
from kneecosim.tuner.impedance import DEFAULT_BOUNDS

TOL = np.array([1.5, 2.0])


def test_box_centre_is_the_nominal_and_corners_are_the_stated_range():
    nominal = walker_model("walker").nominal
    assert np.array_equal(table_at(np.full(12, 0.5), nominal).values, nominal.values)
    hi = table_at(np.ones(12), nominal).values
    expect = np.column_stack([nominal.values[:, :2] * FACTOR, nominal.values[:, 2] + np.radians(THETA_SPAN_DEG)])
    assert np.allclose(hi, np.clip(expect, DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper))
    # the corners outside the FSM's safe envelope are clipped into it
    lo = table_at(np.zeros(12), nominal).values
    assert (lo >= DEFAULT_BOUNDS.lower - 1e-12).all() and (hi <= DEFAULT_BOUNDS.upper + 1e-12).all()
    # a wider box (--factor, --theta-span) scales the same way
    wide = table_at(np.ones(12), nominal, factor=4.0, theta_span_deg=15.0).values
    expect = np.column_stack([nominal.values[:, :2] * 4.0, nominal.values[:, 2] + np.radians(15.0)])
    assert np.allclose(wide, np.clip(expect, DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper))
    assert not np.allclose(wide, hi)


def test_params_argument_reads_json_or_a_file_drops_notes_and_names_bad_input(tmp_path):
    from kneecosim.tools.parameters import nominal_for, nominal_from_params, parse_parameters

    assert parse_parameters('{"trunk_lean": -0.1, "_cost": 3}') == {"trunk_lean": -0.1}
    f = tmp_path / "gait.json"
    f.write_text('{"knee_l_K_STF": 700.0, "_cost": 1.5}')
    assert parse_parameters(f"@{f}") == {"knee_l_K_STF": 700.0}
    with pytest.raises(ValueError, match="--params '\\[1\\]' must be a JSON object"):
        parse_parameters("[1]")
    with pytest.raises(ValueError, match="is not a JSON object"):
        parse_parameters("{trunk")
    # the nominal table is the intact knee's rows: the walker's own without parameters, the changed row with them
    assert np.array_equal(nominal_for("walker_feet", {}).values, walker_model("walker_feet").nominal.values)
    changed = nominal_for("walker_feet", {"knee_l_K_STF": 700.0}).values
    assert changed[0, 0] == 700.0 and np.array_equal(changed[1:], nominal_from_params({}, feet=True).values[1:])


def test_score_counts_falls_and_short_walks_as_failures():
    assert score(MirrorErrors(None, 0), TOL) == 1e3
    assert score(MirrorErrors(np.zeros((4, 2)), 2), TOL) == 1e3
    e = np.tile([1.5, 2.0], (4, 1))
    assert score(MirrorErrors(e, 4), TOL) == pytest.approx(1.0)


def test_strike_phase_is_where_the_prosthesis_strikes_in_the_intact_stride():
    """Intact strikes every 1.2 s from 0.1 s, prosthesis strikes 0.66 s after each (55 %), loads as square waves:
    the mean phase is 0.55; strikes without a whole intact stride around them do not count."""
    t = np.arange(0, 6.0, 1e-3)

    def load(first: float) -> np.ndarray:
        phase = np.mod(t - first, 1.2)
        return np.where((t >= first) & (phase < 0.7), 700.0, 0.0)

    record = {"time": t, "walker.grf_l_y": load(0.1), "walker.grf_r_y": load(0.76)}
    assert strike_phase(record) == pytest.approx(0.55, abs=2e-3)
    # a prosthesis strike before the first intact one, or no intact stride at all: nothing to place
    assert np.isnan(strike_phase({"time": t, "walker.grf_l_y": np.zeros_like(t), "walker.grf_r_y": load(0.76)}))


def test_double_supports_are_each_strike_to_the_other_legs_next_toe_off_as_the_fsms_see_them():
    """Intact stance 0.1–0.8 s of every 1.2 s, prosthesis stance from 0.76 s for 0.6 s (each FSM STF for its first
    0.1 s, STE to the toe-off, then SWF and SWE): the intact leg leaves 0.04 s after each prosthesis strike, the
    prosthesis 0.06 s after each intact one; the first intact strike, with the prosthesis not yet in stance, has no
    double support and does not count."""
    from kneecosim.tools.mirror_errors import double_supports

    t = np.arange(0, 6.0, 1e-3)

    def phase(first: float, stance: float) -> np.ndarray:
        u = np.mod(t - first, 1.2)
        ph = np.select([u < 0.1, u < stance, u < stance + 0.2], [0.0, 1.0, 2.0], 3.0)
        return np.where(t >= first, ph, 3.0)

    record = {"time": t, "intact_phase.phase": phase(0.1, 0.7), "controller.phase": phase(0.76, 0.6)}
    after_prosthesis, after_intact = double_supports(record)
    assert after_prosthesis == pytest.approx(0.04, abs=2e-3)
    assert after_intact == pytest.approx(0.06, abs=2e-3)
    assert np.isnan(double_supports({"time": t, "intact_phase.phase": np.full_like(t, 3.0),
                                     "controller.phase": phase(0.76, 0.6)})[0])


def test_nominal_walk_on_the_feet_walker_gives_the_tuners_errors(fmu_dir):
    nominal = walker_model("walker_feet").nominal
    e = mirror_errors(fmu_dir, nominal, "walker_feet", cycles=3)
    assert e.mean is not None and e.cycles == 3
    # the same features through the tuner's own loop: the third cycle after its warm-up
    gc = GaitCycles(fmu_dir, nominal, walker="walker_feet")
    try:
        gc.warm_up()
        pairs = [gc.next_cycle() for _ in range(3)]
    finally:
        gc.close()
    per = [np.column_stack([np.subtract(p.prosthesis.peak_deg, p.intact.peak_deg),
                            np.subtract(p.prosthesis.phase_duration_s, p.intact.phase_duration_s)
                            / p.intact.duration_s * 100.0]) for p in pairs]
    assert np.allclose(e.mean, np.mean(per, axis=0))
    # the measured finding (docs/walker-feet-study.md): the nominal's STF is short and its SWE long
    assert e.mean[0, 1] < -TOL[1] and e.mean[3, 1] > TOL[1]


def test_unit_of_is_the_box_point_of_a_table_and_clips_what_is_outside():
    from kneecosim.tools.mirror_bound import unit_of

    nominal = walker_model("walker_feet").nominal
    x = np.linspace(0.2, 0.8, 12)
    table = table_at(x, nominal, 3.0, 12.0)
    inside = table.values == np.clip(table.values, DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper)
    assert inside.all()  # the round trip holds where the safe bounds did not clip
    np.testing.assert_allclose(unit_of(table, nominal, 3.0, 12.0), x, atol=1e-12)
    far = table_at(np.ones(12), nominal, 9.0, 40.0)  # beyond a ×3, ±12° box: its corner
    assert np.all(unit_of(far, nominal, 3.0, 12.0) <= 1.0) and np.all(unit_of(far, nominal, 3.0, 12.0) >= 0.0)


def test_mirror_table_names_a_bad_setting_before_walking(tmp_path):
    from kneecosim.tools.mirror_table import main

    start = tmp_path / "t.json"
    walker_model("walker_feet").nominal.save(start)
    with pytest.raises(ValueError, match=r"--robust -1 must be an integer in \[0, 100\]"):
        main(["--start", str(start), "--robust", "-1"])
    with pytest.raises(ValueError, match="--factor 0.5 must be a finite number >= 1"):
        main(["--start", str(start), "--factor", "0.5"])


def test_trial_probe_gives_the_joint_learner_the_policy_files_prior_only_when_asked(tmp_path, monkeypatch):
    """``trial_probe outcomes --tuner joint-learner --prior``: the rule is made with the policy file's joint prior
    (a prior trained on the walker with feet, not the 5-segment one's); without ``--prior`` with none; ``--prior``
    with the zero policy is refused, naming the option."""
    from kneecosim.tools import trial_probe
    from kneecosim.tuner.joint_learner import PRIOR_KEY
    from kneecosim.tuner.tuning import Policy

    J, sd = np.arange(96.0).reshape(8, 12) / 100, np.full((8, 12), 0.2)
    policy = tmp_path / "p.json"
    Policy.zero().save(policy, reference={PRIOR_KEY: {"sensitivity": J.tolist(), "sd": sd.tolist()}})
    given: list[object] = []

    def spy(name, pol, dhdp_networks=None, joint_prior=None):
        given.append(joint_prior)
        raise RuntimeError("stop before walking")

    monkeypatch.setattr(trial_probe, "rule_factory", spy)
    for extra in (["--prior"], []):
        with pytest.raises(RuntimeError, match="stop before walking"):
            trial_probe.main(["outcomes", "--seeds", "0", "--tuner", "joint-learner", "--policy", str(policy), *extra])
    np.testing.assert_array_equal(given[0][0], J)
    np.testing.assert_array_equal(given[0][1], sd)
    assert given[1] is None
    with pytest.raises(SystemExit, match="--prior needs a policy file"):
        trial_probe.main(["outcomes", "--seeds", "0", "--tuner", "joint-learner", "--policy", "zero", "--prior"])


def test_controllability_reads_a_policy_files_prior_and_names_a_file_without_one(tmp_path, capsys):
    """``python -m kneecosim.tools.controllability --policy FILE``: the joint prior's weighted singular values and the
    optimal gain's closed loop, as :func:`kneecosim.tuner.reference.controllability` gives them for that J."""
    from kneecosim.tools import controllability
    from kneecosim.tuner.joint_learner import PRIOR_KEY
    from kneecosim.tuner.reference import controllability as reference
    from kneecosim.tuner.tuning import Policy, TuningConfig

    J = np.random.default_rng(4).normal(size=(8, 12)) * np.tile([0.002, 0.2, 0.5], 4)
    with_prior, without = tmp_path / "p.json", tmp_path / "q.json"
    Policy.zero().save(with_prior, reference={PRIOR_KEY: {"sensitivity": J.tolist(), "sd": np.ones((8, 12)).tolist()}})
    Policy.zero().save(without)
    controllability.main(["--policy", str(with_prior)])
    out = capsys.readouterr().out
    cfg = TuningConfig()
    c = reference(J, cfg.Rx, cfg.Ru, cfg.gamma)
    assert f"halve: {c.halving_updates():.1f}" in out
    assert np.array2string(c.contraction, precision=3, suppress_small=True) in out
    with pytest.raises(SystemExit, match="holds no joint prior"):
        controllability.main(["--policy", str(without)])


def test_mirror_table_refuses_a_negative_controllability_weight(tmp_path):
    from kneecosim.tools.mirror_table import main

    start = tmp_path / "t.json"
    walker_model("walker_feet").nominal.save(start)
    with pytest.raises(ValueError, match=r"--controllability -1(\.0)? must be a finite number >= 0"):
        main(["--start", str(start), "--controllability", "-1"])


def test_halving_trial_lengths_is_the_optimal_gains_slowest_mode_and_caps_what_no_gain_moves(monkeypatch):
    """The searches' controllability term: the slowest controllable mode's halving time in trial lengths, as
    :func:`kneecosim.tuner.reference.controllability` gives it for the measured J; a table about which a walk falls,
    a J with a walk of no whole cycle and a mode slower than the cap all cost :data:`HALVING_CAP`."""
    from kneecosim.tools import controllability as tool
    from kneecosim.tuner.reference import controllability as reference
    from kneecosim.tuner.tuning import TuningConfig

    cfg = TuningConfig()
    J = np.random.default_rng(5).normal(size=(8, 12)) * np.tile([0.002, 0.2, 0.5], 4)
    measured: dict[str, object] = {}

    def fake(fmu_dir, table, walker, params=None, workers=1, executor=None):
        measured.update(walker=walker, params=params)
        return measured["J"]() if callable(measured["J"]) else measured["J"]

    monkeypatch.setattr(tool, "errors_sensitivity", fake)
    table = walker_model("walker_feet").nominal
    measured["J"] = J
    expected = reference(J, cfg.Rx, cfg.Ru, cfg.gamma).halving_updates() / cfg.max_updates
    assert expected < tool.HALVING_CAP
    got = tool.halving_trial_lengths(Path("."), table, "walker_feet", {"x": 1.0})
    assert got == pytest.approx(expected, rel=1e-12) and measured == {"J": J, "walker": "walker_feet",
                                                                      "params": {"x": 1.0}}
    weak = J.copy()
    weak[:, :] *= 1e-4  # every mode barely moves: slower than the cap
    measured["J"] = weak
    assert tool.halving_trial_lengths(Path("."), table, "walker_feet") == tool.HALVING_CAP
    measured["J"] = np.full((8, 12), np.nan)
    assert tool.halving_trial_lengths(Path("."), table, "walker_feet") == tool.HALVING_CAP

    def falls():
        raise RuntimeError("the walker fell at t = 3.2 s")

    measured["J"] = falls
    assert tool.halving_trial_lengths(Path("."), table, "walker_feet") == tool.HALVING_CAP


def test_exploration_effect_is_the_exploration_sd_through_j_in_tolerances():
    """One action moving one error: that error's SD is the action's exploration SD times its sensitivity over the
    error's tolerance; K's SD is a fraction of the table's own K (the walker's scale), θe's is in degrees."""
    from kneecosim.tools.controllability import exploration_effect
    from kneecosim.tuner.impedance import ImpedanceTable
    from kneecosim.tuner.tuning import TuningConfig

    cfg = TuningConfig()
    table = ImpedanceTable(np.array([[800.0, 20.0, 0.1], [600.0, 15.0, 0.2], [15.0, 1.0, 0.6], [70.0, 6.0, 0.0]]))
    J = np.zeros((8, 12))
    J[2, 6] = 0.01  # STE's peak [deg] per N·m/rad of SWF's K
    J[7, 11] = 0.5  # SWE's duration [%] per degree of SWE's θe
    J[7, 10] = 0.2  # ... and per N·m·s/rad of SWE's B
    effect = exploration_effect(J, table, cfg)
    assert effect[2] == pytest.approx(0.01 * cfg.exploration[0] * 15.0 / cfg.tol_peak_deg)
    assert effect[7] == pytest.approx(np.hypot(0.5 * cfg.exploration[2], 0.2 * cfg.exploration[1] * 6.0)
                                      / cfg.tol_duration_pct)
    assert np.count_nonzero(effect) == 2


def test_gait_search_takes_its_mirror_weights_only_with_mirror_and_in_range(tmp_path):
    from kneecosim.tools.gait_search import main

    with pytest.raises(SystemExit, match="--controllability goes with --mirror"):
        main(["search", "--walker", "walker_feet", "--controllability", "1", "--out", str(tmp_path / "x.json")])
    with pytest.raises(ValueError, match=r"--controllability -1(\.0)? must be a finite number >= 0"):
        main(["search", "--walker", "walker_feet", "--mirror", "--controllability", "-1",
              "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit, match="--normative-weight goes with --mirror"):
        main(["search", "--walker", "walker_feet", "--normative-weight", "2", "--out", str(tmp_path / "x.json")])
    with pytest.raises(ValueError, match=r"--normative-weight 0(\.0)? must be a positive number"):
        main(["search", "--walker", "walker_feet", "--mirror", "--normative-weight", "0",
              "--out", str(tmp_path / "x.json")])


def test_params_subject_prefix_reads_a_walker_feet_subject():
    """``--params subject:TF2``: the tools walk an amputee subject's parameters without a JSON copy of them (the
    fitted TF2 table's search, docs/osl.md); an unknown subject is named."""
    from kneecosim.models.subjects import load_subject
    from kneecosim.tools.parameters import parse_parameters

    assert parse_parameters("subject:TF2") == load_subject("TF2", "walker_feet")
    with pytest.raises(ValueError, match="no virtual subject 'nobody'"):
        parse_parameters("subject:nobody")


def test_a_what_if_envelope_reaches_the_box_and_the_controller_and_bad_files_are_named(tmp_path, fmu_dir):
    """``mirror_bound --bounds FILE``: the box is clipped to that envelope, not the FSM's, and so is every table the
    walk's controller applies (GaitCycles' ``bounds``); a file without both tables, or with a lower bound above its
    upper, is named."""
    import json

    from kneecosim.tuner.impedance import ImpedanceBounds, ImpedanceTable

    path = Path(__file__).parents[1] / "docs" / "envelope-wide.json"
    wide = ImpedanceBounds.load(path)
    assert wide.lower[2, 0] == 2.0 and wide.upper[0, 1] == 80.0 and wide.lower[2, 2] == pytest.approx(np.radians(15))
    nominal = walker_model("walker_feet").nominal
    corner = table_at(np.zeros(12), nominal, 4.0, 15.0, wide)  # every entry at its box's low end
    assert corner.values[2, 0] < DEFAULT_BOUNDS.lower[2, 0]  # below the FSM's 10 N·m/rad, inside the wide envelope
    assert (corner.values >= wide.lower - 1e-12).all()
    gc = GaitCycles(fmu_dir, corner, walker="walker_feet", bounds=wide)
    try:
        assert isinstance(gc.controller.bounds, ImpedanceBounds) and gc.controller.bounds is wide
        np.testing.assert_array_equal(gc.controller.impedance.values, corner.values)  # not clipped to the FSM's
    finally:
        gc.close()
    (tmp_path / "one.json").write_text(json.dumps({"lower": nominal.to_json()}))
    with pytest.raises(ValueError, match=r"bounds file .*one.json: expected the keys \['lower', 'upper'\]"):
        ImpedanceBounds.load(tmp_path / "one.json")
    high = ImpedanceTable(nominal.values * 2)
    (tmp_path / "swap.json").write_text(json.dumps({"lower": high.to_json(), "upper": nominal.to_json()}))
    with pytest.raises(ValueError, match="bounds file .*swap.json: impedance bounds: a lower bound is above"):
        ImpedanceBounds.load(tmp_path / "swap.json")


def test_step_response_shows_the_own_phase_peak_at_once_and_the_durations_a_few_cycles_later(fmu_dir):
    """``tools.step_response`` on the 5-segment walker: SWE's damping × 1.5 moves SWE's own peak within the first
    cycle, while STE's duration answers only from the second and settles by the fourth (docs/learning.md §8)."""
    from kneecosim.models.subjects import load_subject
    from kneecosim.tools.step_response import parse_entry, step_response
    from kneecosim.tuner.impedance import ImpedanceTable

    with pytest.raises(ValueError, match=r"--entry 'SWE\.C' must be PHASE\.COLUMN"):
        parse_entry("SWE.C")
    assert parse_entry("SWE.B") == (3, 1)
    table = walker_model("walker").nominal
    values = table.values.copy()
    values[3, 1] *= 1.5
    r = step_response(fmu_dir, table, ImpedanceTable(values), "walker", load_subject("nominal", "walker"), before=4,
                      after=5)
    assert r.shape == (5, 8)
    assert r[0, 6] > 5.0 and abs(r[0, 3]) < 0.5  # SWE's peak at once; STE's duration not yet
    assert r[3, 3] < -3.0 and abs(r[4, 3] - r[3, 3]) < 0.5  # STE's duration later, and settled


def test_the_landing_cost_orders_walks_by_their_durations_however_far_out_and_below_a_fall():
    """The gait search's ``--landing`` term: small errors cost their weighted squares (to the saturation's first
    order), larger ones more the further out, and every walk less than a fall, so that a search far from the
    target still sees which way the durations improve."""
    from kneecosim.tools.gait_search import DURATION_SLACK_PCT, DURATION_WEIGHT, LANDING_FALL, landing_cost

    def walk(swe_pct: float) -> MirrorErrors:
        mean = np.zeros((4, 2))
        mean[3, 1] = swe_pct
        return MirrorErrors(mean, 8, (1.2, 1.2))

    small = landing_cost(walk(DURATION_SLACK_PCT + 0.5))
    raw = DURATION_WEIGHT * 0.25
    assert small == pytest.approx(raw * LANDING_FALL / (raw + LANDING_FALL)) and small < raw
    costs = [landing_cost(walk(v)) for v in (2.0, 4.0, 6.0, 8.0, 12.0)]
    assert all(a < b < LANDING_FALL for a, b in zip(costs, costs[1:], strict=False)), costs
    assert landing_cost(MirrorErrors(None, 0)) == LANDING_FALL


def test_the_keel_gait_steps_symmetrically_and_its_stored_table_mirrors_it(fmu_dir):
    """``docs/gait-search-keel.json`` (docs/walker-feet-study.md, "The thigh's phase by continuation, and a progressive
    keel"): on its intact rows the prosthesis strikes within 3 % of half the intact stride and its stance flexion is
    no longer 4 % short; with ``docs/mirror-table-keel.json``, every error is inside the tuner's tolerances over the
    4 cycles ``mirror_bound`` scored it on."""
    from kneecosim.tools.parameters import nominal_for, parse_parameters
    from kneecosim.tuner.impedance import ImpedanceTable

    docs = Path(__file__).resolve().parents[1] / "docs"
    params = parse_parameters(f"@{docs / 'gait-search-keel.json'}", "walker_feet")
    rows = mirror_errors(fmu_dir, nominal_for("walker_feet", params), "walker_feet", cycles=4, walker_parameters=params)
    assert rows.mean is not None and abs(rows.strike_phase - 0.5) < 0.03, rows.strike_phase
    assert rows.mean[0, 1] > -3.0 and np.abs(rows.mean[:, 1]).max() < 3.0, rows.mean
    table = ImpedanceTable.load(docs / "mirror-table-keel.json")
    e = mirror_errors(fmu_dir, table, "walker_feet", cycles=4, walker_parameters=params)
    assert e.mean is not None and (np.abs(e.mean) <= TOL).all(), e.mean


def test_the_foot_is_searched_with_the_table_and_the_human_walks_what_is_scored(fmu_dir, tmp_path):
    """``mirror_bound --foot``: the search's start is the gait's own foot (the unit box maps it back to its values), the
    result names the foot's parameters inside their ranges and writes ``--params`` with that foot beside ``--out``; the
    normative cost it reports is the intact leg's on a walk of that table and foot (an independent walk agrees)."""
    import json

    from kneecosim.models.human_controller import FEET_PARAMETERS
    from kneecosim.tools.gait_search import FEET_RECORD, GaitRunner, normative_cost
    from kneecosim.tools.mirror_bound import foot_space, main
    from kneecosim.tools.parameters import nominal_for, parse_parameters

    gait = Path(__file__).resolve().parents[1] / "docs" / "gait-search-keel.json"
    out = tmp_path / "mb.json"
    main(["--params", f"@{gait}", "--foot", "--normative-weight", "1", "--iterations", "1", "--popsize", "2",
          "--fmu-dir", str(fmu_dir), "--out", str(out)])
    result = json.loads(out.read_text())
    space = foot_space()
    params = parse_parameters(f"@{gait}", "walker_feet")
    assert set(result["nominal"]["foot"]) == set(space)
    defaults = {p.name: p.default for p in FEET_PARAMETERS}
    for k, v in result["nominal"]["foot"].items():  # the start is the gait's foot (the human's default where unset)
        assert v == pytest.approx(params.get(k, defaults[k]), abs=1e-9), k
    best = result["best"]
    assert all(lo <= best["foot"][k] <= hi for k, (lo, hi) in space.items()), best["foot"]
    written = json.loads(out.with_suffix(".parameters.json").read_text())
    assert written == best["parameters"] == params | best["foot"]
    runner = GaitRunner(fmu_dir, actuator=True, walker="walker_feet", build=False)
    walk = runner.run(params, nominal_for("walker_feet", params), cycles=10_000, t_max=15.0, record=FEET_RECORD)
    assert result["nominal"]["normative_cost"] == pytest.approx(normative_cost(walk, 15.0)[0], rel=1e-12)
    runner.close()


def test_foot_and_normative_weight_are_refused_off_the_walker_with_feet():
    from kneecosim.tools.mirror_bound import main

    with pytest.raises(SystemExit, match="--foot is for --walker walker_feet"):
        main(["--walker", "walker", "--foot", "--iterations", "0"])
    with pytest.raises(SystemExit, match="--normative-weight is for --walker walker_feet"):
        main(["--walker", "walker", "--normative-weight", "1", "--iterations", "0"])


def test_param_settings_override_the_params_file_and_bad_ones_are_named(tmp_path):
    """``--param NAME=VALUE`` (the tools' one-lever changes) parses to a finite SI value, names what is wrong
    otherwise, and sets over ``--params``: ``trial_probe fixed`` walks the overridden value (the FMU refuses an
    out-of-range one, naming it)."""
    import argparse

    from kneecosim.tools.parameters import parameter_setting
    from kneecosim.tools.trial_probe import main

    assert parameter_setting(" ankle_r_parent_y = -0.44") == ("ankle_r_parent_y", -0.44)
    for bad in ("ankle_r_parent_y", "=1", "k=abc", "k=nan", "k=inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected NAME=VALUE"):
            parameter_setting(bad)
    with pytest.raises(Exception, match="prosthesis_ankle_K"):
        main(["fixed", "--param", "prosthesis_ankle_K=-5"])


def test_gait_search_takes_a_table_only_where_it_walks_one():
    from kneecosim.tools.gait_search import main

    table = Path(__file__).resolve().parents[1] / "docs" / "mirror-table-keel.json"
    with pytest.raises(SystemExit, match="--nominal is for the normative and walk modes, not search"):
        main(["search", "--walker", "walker_feet", "--nominal", str(table), "--iterations", "0"])
    with pytest.raises(SystemExit, match="--pushoff is for --walker walker_feet"):
        main(["search", "--walker", "walker", "--pushoff", "1", "--iterations", "0"])
    with pytest.raises(ValueError, match="--pushoff -1.0 must be a finite number >= 0"):
        main(["search", "--walker", "walker_feet", "--pushoff", "-1", "--iterations", "0"])
