"""The training session's joint prior (issue 20, items 3-4): ``reference.joint_prior`` written from the session's own
central differences with an SD per entry (``kneecosim/joint_prior.py``), read by the tuner ``joint-learner``; and
``kneecosim train-policy --subject``. docs/learning.md §7.1, "The prior the training session writes"."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneecosim.cli import main, training_session_subject
from kneecosim.joint_prior import SensitivityMeasurement, joint_prior_record, pooled_cycle_sd
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import load_subject, training_subject
from kneecosim.prosthesis_system import walker_model
from kneecosim.training import estimate_sensitivity, measure_sensitivity, sensitivity_tables, walk_features
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.tuner.joint_learner import PRIOR_KEY, JointLearnerSettings, cautious_gain, joint_prior_from_extras
from kneecosim.tuner.joint_model import gaussian_prior
from kneecosim.tuner.tuning import GAIN_COLUMNS, Policy, TuningConfig

BASE = walker_model("walker").nominal


def _actions(table: ImpedanceTable) -> np.ndarray:
    """The table's offset from :data:`BASE` in action units (12,): K, B as they are, θe in degrees."""
    d = table.values - BASE.values
    d[:, 2] = np.degrees(d[:, 2])
    return d.reshape(12)


def test_the_prior_is_the_full_J_phase_major_and_its_diagonal_blocks_are_the_per_phase_J():
    """A linear plant with a known 8 × 12 sensitivity: the record's J is it, rows [ΔP, ΔD] phase-major and columns
    [ΔK, ΔB, Δθe] phase-major, and its diagonal blocks are what the per-phase model (policy iteration) uses."""
    A = np.random.default_rng(1).normal(size=(8, 12)) * np.tile([0.002, 0.2, 0.5], 4)
    measurement = measure_sensitivity(lambda t: (A @ _actions(t)).reshape(4, 2), BASE)
    record = joint_prior_record(measurement)
    J = np.array(record["sensitivity"])
    np.testing.assert_allclose(J, A, rtol=1e-9, atol=1e-12)
    per_phase = estimate_sensitivity(lambda t: (A @ _actions(t)).reshape(4, 2), BASE)
    for p in range(4):
        np.testing.assert_array_equal(J[2 * p:2 * p + 2, 3 * p:3 * p + 3], per_phase[p])
    sd = np.array(record["sd"])
    # a linear, noiseless plant: nothing but the floor, 10 % of each entry (1 % of its row's largest near 0)
    assert sd.shape == (8, 12) and np.isfinite(sd).all() and (sd > 0).all()
    floor = 0.1 * np.maximum(np.abs(A), 0.01 * np.abs(A).max(axis=1, keepdims=True))
    np.testing.assert_allclose(sd, floor, rtol=1e-6)


def test_a_table_at_its_bounds_gets_one_sided_differences_with_the_true_slope():
    """The walker with feet's mirroring tables sit at the safe envelope's edges (STF's and STE's B at 40 N·m·s/rad,
    SWF's θe 1.4° above its 30°). The controller clips every table to the bounds, so a plant that sees the clipped
    table (as the walks do) must still give its own slope: the step stops at the bound and its half-span is what
    is left. A full step there would halve the measured slope."""
    A = np.random.default_rng(3).normal(size=(8, 12)) * np.tile([0.002, 0.2, 0.5], 4)
    values = BASE.values.copy()
    values[0, 1] = values[1, 1] = DEFAULT_BOUNDS.upper[0, 1]  # at the upper bound
    values[2, 2] = DEFAULT_BOUNDS.lower[2, 2] + np.radians(0.4)  # closer to the lower bound than one step
    base = ImpedanceTable(values)

    def plant(t: ImpedanceTable) -> np.ndarray:
        d = t.clipped(DEFAULT_BOUNDS).values - base.values
        d[:, 2] = np.degrees(d[:, 2])
        return (A @ d.reshape(12)).reshape(4, 2)

    tables, steps = sensitivity_tables(base)
    assert all(not t.violations(DEFAULT_BOUNDS) for t in tables)
    assert steps[0, 1] == pytest.approx(0.05 * 40) and steps[2, 2] == pytest.approx((1.5 + 0.4) / 2)
    J = np.array(joint_prior_record(measure_sensitivity(plant, base))["sensitivity"])
    np.testing.assert_allclose(J, A, rtol=1e-9, atol=1e-12)
    # inside the bounds the steps are the fixed ones, to the bit (the 5-segment walker's numbers unchanged)
    _, inside = sensitivity_tables(BASE)
    np.testing.assert_array_equal(inside[:, 2], 1.5)
    np.testing.assert_array_equal(inside[:, :2], 0.1 * np.abs(BASE.values[:, :2]))
    pinned = ImpedanceBounds(DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper.copy())
    pinned.upper[3, 0] = pinned.lower[3, 0] = BASE.values[3, 0]
    with pytest.raises(ValueError, match=r"SWE\.K = .*no room for a difference within its bounds"):
        sensitivity_tables(BASE, pinned)


def test_the_sd_grows_with_the_cycle_noise_and_with_the_bend_of_a_column():
    """The noise term is the pooled cycle SD over the step; a curved response to one action widens only that
    action's column (the forward and backward differences disagree there)."""
    tables, steps = sensitivity_tables(BASE)
    h = steps.reshape(12)
    rng = np.random.default_rng(2)
    noise = 0.3
    walks = [rng.normal(0.0, noise, size=(40, 4, 2)) for _ in tables]  # J = 0, cycles of SD 0.3
    m = SensitivityMeasurement.from_walks(walks, steps)
    np.testing.assert_allclose(m.cycle_sd, noise, rtol=0.1)
    sd = m.sensitivity_sd()
    np.testing.assert_allclose(sd, np.hypot(m.cycle_sd.reshape(8)[:, None] / h, sd_bend(m)), rtol=1e-12)
    assert (sd >= 0.9 * noise / h).all()

    c = 7  # SWF's B (phase-major: phase 2, action 1)
    bend = np.zeros((len(tables), 4, 2))
    bend[2 * c] = bend[2 * c + 1] = 1.0  # the same rise up and down: a pure curvature, no slope
    curved = SensitivityMeasurement.from_walks([np.full((3, 4, 2), b) for b in bend], steps)
    np.testing.assert_allclose(curved.sensitivity(), 0.0, atol=1e-12)
    sd = curved.sensitivity_sd()
    np.testing.assert_allclose(sd[:, c], 1.0 / h[c])
    assert (np.delete(sd, c, axis=1) < 1e-9).all() and (sd > 0).all()


def sd_bend(m: SensitivityMeasurement) -> np.ndarray:
    """The bend term of :meth:`SensitivityMeasurement.sensitivity_sd` recomputed (8, 12)."""
    mid = ((m.plus + m.minus) / 2).reshape(12, 8)
    return np.abs(mid - np.median(mid, axis=0)).T / m.steps.reshape(12)


def test_pooled_cycle_sd_and_malformed_measurements_are_refused():
    walks = [np.array([[[0.0, 1.0]] * 4, [[2.0, 1.0]] * 4]), np.array([[[5.0, 3.0]] * 4])]
    np.testing.assert_allclose(pooled_cycle_sd(walks)[:, 0], np.sqrt(2.0))  # one degree of freedom: (1² + 1²)/1
    np.testing.assert_allclose(pooled_cycle_sd(walks)[:, 1], 0.0)
    _, steps = sensitivity_tables(BASE)
    with pytest.raises(ValueError, match="needs 24 walks, got 3"):
        SensitivityMeasurement.from_walks(walks + walks[:1], steps)
    with pytest.raises(ValueError, match=r"steps must be > 0"):
        SensitivityMeasurement(np.zeros((12, 4, 2)), np.zeros((12, 4, 2)), -steps, np.zeros((4, 2)))


@pytest.fixture(scope="module")
def trained(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-round training session on the training subject through the command line, in this process (one worker:
    the file is the same for any number, ``test_map_jobs``; the session's pool is tested by the policy fixture's
    training, on every core, and ``test_stopping``)."""
    out = tmp_path_factory.mktemp("prior") / "policy.json"
    assert main(["train-policy", "--fmus", str(fmu_dir), "--out", str(out), "--rounds", "1", "--trials", "1",
                 "--workers", "1"]) == 0
    return out


def test_the_trained_file_holds_the_errors_joint_prior_beside_the_unchanged_per_phase_J(trained: Path,
                                                                                        fmu_dir: Path):
    """The prior is the J of the errors (prosthesis − intact, the learner's state) measured by the same walks as the
    per-phase J of the prosthesis features that policy iteration keeps; the SD is finite and > 0."""
    extras = Policy.extras(trained)
    assert extras["training"]["subject"] == "transfer" and extras["training"]["walker"] == "walker"
    prior = extras["reference"][PRIOR_KEY]
    J, sd = np.array(prior["sensitivity"]), np.array(prior["sd"])
    assert J.shape == sd.shape == (8, 12) and np.isfinite(J).all() and np.isfinite(sd).all() and (sd > 0).all()
    # measured again in this process (the walks' numbers are the same on any number of workers)
    errors = measure_sensitivity(walk_features(fmu_dir, 6, training_subject(), against_intact=True))
    np.testing.assert_array_equal(J, errors.sensitivity().reshape(8, 12))
    np.testing.assert_array_equal(sd, errors.sensitivity_sd())
    features = measure_sensitivity(walk_features(fmu_dir, 6, training_subject())).sensitivity()
    np.testing.assert_array_equal(np.array(extras["reference"]["sensitivity"]),
                                  np.array([features[p, :, p, :] for p in range(4)]))
    # the strong entries of the walker are known to 10-30 %: STF's peak by its θe, SWF's by its θe
    assert sd[0, 2] < 0.3 * abs(J[0, 2]) and sd[4, 7] < 0.5 * abs(J[4, 7])
    assert joint_prior_from_extras(extras) is not None


def test_the_joint_learner_starts_from_the_trained_prior(trained: Path, fmu_dir: Path, tmp_path: Path):
    """``kneecosim batch --tuner joint-learner --policy FILE``: the batch records the file's prior, and the gain the
    learner acts on before its first update is the cautious gain of that prior, not of no prior; a policy-iteration
    batch of the same file neither takes nor records it."""
    out = tmp_path / "jl"
    assert main(["batch", "--tuner", "joint-learner", "--policy", str(trained), "--trials", "1", "--fmus",
                 str(fmu_dir), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    J, sd = joint_prior_from_extras(Policy.extras(trained))
    record = json.loads((out / "config.json").read_text())
    np.testing.assert_array_equal(np.array(record["joint_prior"]), np.array([J, sd]))
    updates = pd.read_parquet(out / "trials" / "trial_0000.parquet")
    first = updates[updates["k"] == updates["k"].min()].set_index("phase")
    cfg = TuningConfig()
    Q, R = np.kron(np.eye(4), np.diag(cfg.Rx)), np.kron(np.eye(4), np.diag(cfg.Ru))
    noise = np.tile(JointLearnerSettings().noise_sd, 4)
    G = cautious_gain(gaussian_prior(J, sd, noise), Q, R, cfg.gamma)
    for p, ph in enumerate(PHASES):
        np.testing.assert_allclose(first.loc[ph, list(GAIN_COLUMNS)].to_numpy(dtype=float),
                                   G[3 * p:3 * p + 3, 2 * p:2 * p + 2].reshape(-1), rtol=1e-9, atol=1e-12)
    assert np.abs(G).max() > 1e-3  # a prior-less learner's first gain is ~0: the check above tells them apart

    pi = tmp_path / "pi"
    assert main(["batch", "--policy", str(trained), "--trials", "1", "--fmus", str(fmu_dir), "--out", str(pi),
                 "--quiet", "--workers", "1"]) == 0
    assert "joint_prior" not in json.loads((pi / "config.json").read_text())


def test_train_policy_subject_resolves_names_files_and_walkers(tmp_path: Path):
    assert training_session_subject(None, None) == ("transfer", "walker", training_subject())
    assert training_session_subject(None, "walker_feet") == (None, "walker_feet", {})
    assert training_session_subject("AB1", None) == ("AB1", "walker", load_subject("AB1"))
    name, walker, params = training_session_subject("TF1", None)  # a subject of the 7-segment walker
    assert (name, walker, params) == ("TF1", "walker_feet", load_subject("TF1", "walker_feet"))
    path = tmp_path / "mine.toml"
    path.write_text('description = "a test subject"\nspeed = 1.0\n\n[parameters]\nv_target = 1.1\n')
    assert training_session_subject(str(path), None) == (str(path), "walker", load_subject(str(path)))
    with pytest.raises(ValueError, match=r"no virtual subject 'nobody'; subjects are \[.*'transfer'.*\]"):
        training_session_subject("nobody", None)
    with pytest.raises(ValueError, match="TF1.*walker_feet"):
        training_session_subject("TF1", "walker")


def test_train_policy_subject_names_an_unknown_one_on_the_command_line(tmp_path: Path, capsys):
    out = tmp_path / "p.json"
    assert main(["train-policy", "--subject", "nobody", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no virtual subject 'nobody'" in err and "'AB1'" in err and "'transfer'" in err
    assert not out.exists()


def test_train_policy_refuses_a_nominal_table_outside_the_safe_bounds(tmp_path: Path, capsys):
    values = BASE.values.copy()
    values[2, 2] = np.radians(20.0)  # SWF's θe below its 30°
    ImpedanceTable(values).save(tmp_path / "low.json")
    out = tmp_path / "p.json"
    assert main(["train-policy", "--nominal", str(tmp_path / "low.json"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nominal table is outside the safe bounds" in err and "theta_e of SWF = 20°" in err
    assert not out.exists()


@pytest.mark.acceptance  # 24 walks of the walker with feet twice: the session's and the check's
def test_train_policy_about_a_table_of_ones_own_takes_its_sensitivities_there(fmu_dir: Path, tmp_path: Path):
    """``--nominal TABLE``: the session's central differences are about that table (here one at the envelope's
    edges, so the bounded steps are used), and the file records it."""
    source = Path(__file__).parents[1] / "docs" / "mirror-table-landing-2-moving.json"
    (tmp_path / "t.json").write_text(source.read_text())
    table = ImpedanceTable.load(tmp_path / "t.json")
    out = tmp_path / "feet.json"
    subject = str(source.parent / "subject-landing-2.toml")  # the gait that table mirrors (the defaults' falls on it)
    assert main(["train-policy", "--subject", subject, "--nominal", str(tmp_path / "t.json"), "--fmus",
                 str(fmu_dir), "--out", str(out), "--rounds", "1", "--trials", "1", "--workers", "2"]) == 0
    extras = Policy.extras(out)
    assert extras["training"]["walker"] == "walker_feet"
    np.testing.assert_allclose(ImpedanceTable.from_json(extras["training"]["nominal"]).values, table.values,
                               rtol=1e-12)
    gait = load_subject(subject, "walker_feet")
    features = measure_sensitivity(walk_features(fmu_dir, 6, gait, walker="walker_feet"), table,
                                   workers=2).sensitivity()
    np.testing.assert_array_equal(np.array(extras["reference"]["sensitivity"]),
                                  np.array([features[p, :, p, :] for p in range(4)]))


@pytest.mark.acceptance  # a training session on AB1 and AB1's J measured again: two sets of 24 walks
def test_train_policy_on_another_subject_records_it(fmu_dir: Path, tmp_path: Path):
    """``--subject AB1``: the session walks AB1 (its J is not the training subject's) and the file says so."""
    out = tmp_path / "ab1.json"
    assert main(["train-policy", "--subject", "AB1", "--fmus", str(fmu_dir), "--out", str(out), "--rounds", "1",
                 "--trials", "1", "--workers", "2"]) == 0
    extras = Policy.extras(out)
    assert extras["training"]["subject"] == "AB1" and extras["training"]["walker"] == "walker"
    features = measure_sensitivity(walk_features(fmu_dir, 6, load_subject("AB1")), workers=2).sensitivity()
    np.testing.assert_array_equal(np.array(extras["reference"]["sensitivity"]),
                                  np.array([features[p, :, p, :] for p in range(4)]))


def test_a_comparison_gives_the_prior_to_the_joint_learner_only(trained: Path, fmu_dir: Path, tmp_path: Path):
    """``kneecosim compare``: the joint learner's folder records the policy file's prior, policy iteration's not."""
    out = tmp_path / "cmp"
    assert main(["compare", "--tuners", "policy-iteration,joint-learner", "--subjects", "AB1", "--seeds", "1",
                 "--policy", str(trained), "--fmus", str(fmu_dir), "--out", str(out), "--workers", "1"]) == 0
    jl = json.loads((out / "trials" / "joint-learner" / "AB1" / "config.json").read_text())
    pi = json.loads((out / "trials" / "policy-iteration" / "AB1" / "config.json").read_text())
    assert jl["tuner"] == "joint-learner" and np.array(jl["joint_prior"]).shape == (2, 8, 12)
    assert "joint_prior" not in pi and "tuner" not in pi


@pytest.mark.parametrize(("search", "subject_file", "added"),
                         [("gait-search-landing-2.json", "subject-landing-2.toml", {}),
                          ("gait-search-keel.json", "subject-keel.toml", {}),
                          ("gait-search-pushoff-normative.json", "subject-pushoff-timing.toml", {"timing_rate": 0.5})])
def test_the_searched_gaits_subject_file_holds_the_search_result_exactly(search, subject_file, added):
    """``docs/subject-landing-2.toml`` (and the other subject files of searched gaits) is how the command line trains
    on, and a batch runs, a searched gait (``train-policy --subject``, ``studies/feet_*.toml``); the tools read the same
    gait from the search's JSON (``--params @...``, ``--param`` for ``added``). The two must be one gait: every value of
    the search is the subject's, bit for bit, the subject's own additions are exactly ``added``, and every other
    parameter is the FMU's default."""
    from kneecosim.models.subjects import _fmu_parameters, read_subject

    docs = Path(__file__).parents[1] / "docs"
    searched = json.loads((docs / search).read_text())
    subject = read_subject(str(docs / subject_file), "walker_feet").parameters
    assert not set(added) & set(searched)
    assert {k: subject[k] for k in searched} == searched
    defaults = _fmu_parameters("walker_feet")
    assert {k: v for k, v in subject.items() if k not in searched and v != defaults[k].start} == added
