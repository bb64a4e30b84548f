"""The batch on either walker (``walker``, ``walker_feet``): the ``walker`` setting and the subject's declared
walker, what the trials and the workers get, ``config.json``, resuming folders written before the walker was
recorded, and one real short trial on walker_feet.

The synthetic trial function is module-level: worker processes import it by reference (see test_batch.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kneecosim.batch import IDENTITY_DEFAULTS, NOT_IDENTITY, resolve, run_batch, tuning_trial
from kneecosim.batch_config import CONFIG_KEYS, BatchConfig, TrialSpec, load_batch_config
from kneecosim.cosim.resumable import record_identity
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import load_subject
from kneecosim.prosthesis_system import walker_model, walkers
from kneecosim.trial import TrialResult, perturbed_impedance, summarize
from kneecosim.trial_store import CONFIG_FILE, STATUSES
from kneecosim.tuner.tuning import Policy, TuningConfig


def walker_echo_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """A converged trial of one update whose reason says the spec's walker and the FMU files the worker got."""
    import pandas as pd

    rows = [dict(k=0, phase=ph, peak_prosthesis_deg=20.0, peak_target_deg=20.0, duration_prosthesis_s=0.3,
                 duration_target_s=0.3, error_peak_deg=0.0, error_duration_pct=0.0, dK=0.0, dB=0.0, dtheta_e=0.0,
                 K=100.0, B=2.0, theta_e=5.0, cost=0.0) for ph in PHASES]
    files = ",".join(sorted(p.name for p in Path(fmu_dir).glob("*.fmu")))
    summary = summarize(pd.DataFrame(rows), spec.trial, spec.seed, "converged",
                        f"walker {spec.walker}; files {files}", 1, 3)
    return TrialResult(pd.DataFrame(rows), summary, [])


@pytest.fixture
def both_walkers(tmp_path: Path) -> Path:
    """A folder of stand-in FMUs of both walkers and the actuator (the synthetic trials only read their names)."""
    d = tmp_path / "fmus"
    d.mkdir()
    for name in ("walker.fmu", "walker_feet.fmu", "actuator.fmu"):
        (d / name).write_bytes(f"{name} bytes".encode())
    return d


# ---------------------------------------------------------------------------------------- the setting

def test_walker_key_in_a_config_file(tmp_path: Path) -> None:
    assert "walker" in CONFIG_KEYS
    path = tmp_path / "study.toml"
    path.write_text('walker = "walker_feet"\ntrials = 2\n')
    config = load_batch_config(path)
    assert config.walker == "walker_feet" and config.walker_name() == "walker_feet"
    path.write_text('walker = "feet"\n')
    with pytest.raises(ValueError) as exc:
        load_batch_config(path)
    text = str(exc.value)
    # the file, the key, its value and the allowed names
    assert str(path) in text and "walker = 'feet'" in text and all(w in text for w in walkers())
    json_path = tmp_path / "study.json"
    json_path.write_text(json.dumps({"walker": 3}))
    with pytest.raises(ValueError, match=r"walker = 3 must be one of walker, walker_feet"):
        load_batch_config(json_path)


def test_effective_walker_default_subject_and_given() -> None:
    assert BatchConfig().walker is None and BatchConfig().walker_name() == "walker"
    assert BatchConfig(subject="TF1").walker_name() == "walker_feet"  # the subject's declared walker
    assert BatchConfig(subject="AB1").walker_name() == "walker"
    assert BatchConfig(walker="walker_feet").walker_name() == "walker_feet"
    assert BatchConfig(subject="TF1", walker="walker_feet").walker_name() == "walker_feet"
    # the subject's parameters are read for its walker (TF1 is no subject of the 5-segment walker)
    assert dict(BatchConfig(subject="TF1").walker_values()) == load_subject("TF1", "walker_feet")
    assert dict(BatchConfig(subject="AB1").walker_values()) == load_subject("AB1")


@pytest.mark.parametrize(("subject", "walker", "declared"), [("TF1", "walker", "walker_feet"),
                                                              ("AB1", "walker_feet", "walker")])
def test_subject_of_another_walker_is_an_error(subject: str, walker: str, declared: str) -> None:
    with pytest.raises(ValueError) as exc:
        BatchConfig(subject=subject, walker=walker)
    text = str(exc.value)
    assert f"subject = {subject!r}" in text and f"walker = {walker!r}" in text and repr(declared) in text
    with pytest.raises(ValueError, match="is a subject of walker"):  # an override on a file's subject, too
        BatchConfig(subject=subject).with_overrides(walker=walker)


def test_trial_spec_draws_around_its_walker_nominal() -> None:
    base = dict(trial=0, seed=7, spread=0.2, tuning=TuningConfig(), policy_gains=np.zeros((4, 3, 2)).tolist(),
                walker_parameters=(), actuator="actuator.fmu")
    feet, five = TrialSpec(**base, walker="walker_feet"), TrialSpec(**base)
    assert five.walker == "walker"
    np.testing.assert_array_equal(feet.initial_impedance.values,
                                  perturbed_impedance(7, 0.2, base=walker_model("walker_feet").nominal).values)
    np.testing.assert_array_equal(five.initial_impedance.values,
                                  perturbed_impedance(7, 0.2, base=walker_model("walker").nominal).values)
    assert not np.allclose(feet.initial_impedance.values, five.initial_impedance.values)


# ---------------------------------------------------------------------------------------- resolve and record

def test_resolve_bundles_the_walker_fmu_and_records_it(both_walkers: Path) -> None:
    resolved = resolve(BatchConfig(trials=2, walker="walker_feet", fmu_dir=both_walkers))
    assert set(resolved.fmus.hashes()) == {"walker_feet.fmu", "actuator.fmu"}
    assert [s.walker for s in resolved.specs()] == ["walker_feet", "walker_feet"]
    assert resolved.record()["walker"] == "walker_feet"
    five = resolve(BatchConfig(trials=1, fmu_dir=both_walkers))
    assert set(five.fmus.hashes()) == {"walker.fmu", "actuator.fmu"} and five.record()["walker"] == "walker"
    for name in ("walker.fmu", "walker_feet.fmu"):  # an actuator must not take a walker FMU's name
        with pytest.raises(ValueError, match="must not be named like a walker FMU"):
            resolve(BatchConfig(fmu_dir=both_walkers, actuator=name))


def test_workers_get_the_walker_fmu_under_its_name(tmp_path: Path, both_walkers: Path) -> None:
    summary = run_batch(tmp_path / "out", BatchConfig(trials=2, walker="walker_feet", fmu_dir=both_walkers),
                        workers=2, trial_fn=walker_echo_trial, progress=False)
    assert list(summary["reason"]) == ["walker walker_feet; files actuator.fmu,walker_feet.fmu"] * 2
    assert json.loads((tmp_path / "out" / CONFIG_FILE).read_text())["walker"] == "walker_feet"


def test_a_folder_without_a_recorded_walker_resumes(tmp_path: Path, both_walkers: Path) -> None:
    out = tmp_path / "old"
    config = BatchConfig(trials=2, fmu_dir=both_walkers)
    run_batch(out, config, workers=1, trial_fn=walker_echo_trial, progress=False)
    # a folder as written before the walker was recorded: no "walker" key, and its trial files carry the
    # identity of that record
    record = json.loads((out / CONFIG_FILE).read_text())
    del record["walker"]
    (out / CONFIG_FILE).write_text(json.dumps(record))
    assert record_identity(record, NOT_IDENTITY) == record_identity(resolve(config).record(), NOT_IDENTITY,
                                                                    IDENTITY_DEFAULTS)
    before = {p.name: p.stat().st_mtime_ns for p in (out / "trials").glob("*.parquet")}
    summary = run_batch(out, dataclasses_replace(config, trials=3), workers=1, trial_fn=walker_echo_trial,
                        progress=False)
    assert len(summary) == 3
    after = {p.name: p.stat().st_mtime_ns for p in (out / "trials").glob("*.parquet")}
    assert {k: after[k] for k in before} == before  # the old trials are kept, not run again
    assert json.loads((out / CONFIG_FILE).read_text())["walker"] == "walker"
    # but it is the 5-segment walker's folder: a walker_feet batch there is refused, naming the walker
    record = json.loads((out / CONFIG_FILE).read_text())
    del record["walker"]
    (out / CONFIG_FILE).write_text(json.dumps(record))
    with pytest.raises(ValueError, match="walker: 'walker' on disk, 'walker_feet' now"):
        run_batch(out, dataclasses_replace(config, walker="walker_feet"), workers=1, trial_fn=walker_echo_trial,
                  progress=False)


def dataclasses_replace(config: BatchConfig, **changes) -> BatchConfig:
    import dataclasses

    return dataclasses.replace(config, **changes)


# ---------------------------------------------------------------------------------------- a nominal of its own

def nominal_echo_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """A converged one-update trial whose reason holds what the worker got: the draw and the nominal the trial's
    trust region is scaled by (:func:`kneecosim.batch.tuning_trial` hands it to ``run_trial``)."""
    result = walker_echo_trial(fmu_dir, spec)
    drawn = spec.initial_impedance.values.round(9).tolist()
    scale = None if spec.nominal_table is None else spec.nominal_table.values.round(9).tolist()
    result.summary["reason"] = json.dumps({"drawn": drawn, "scale": scale})
    return result


def test_a_nominal_table_of_its_own_moves_the_draw_and_the_trust_region_and_is_the_folders(
        tmp_path: Path, both_walkers: Path) -> None:
    """``nominal_impedance``: the ±spread draw and the tuner's scale are about that table, not the walker's nominal;
    ``config.json`` records it and a folder resumes only with the same table; one outside the safe bounds is
    refused, naming the entry; a batch without one records nothing new (its folder is as before)."""
    table_values = walker_model("walker_feet").nominal.values * np.array([1.5, 1.2, 1.0])
    from kneecosim.tuner.impedance import ImpedanceTable

    table = ImpedanceTable(table_values)
    table.save(tmp_path / "fitted.json")
    fitted = ImpedanceTable.load(tmp_path / "fitted.json")
    (tmp_path / "c.toml").write_text('walker = "walker_feet"\nnominal_impedance = "fitted.json"\ntrials = 2\n')
    config = load_batch_config(tmp_path / "c.toml", fmu_dir=both_walkers)
    assert config.nominal_impedance == tmp_path / "fitted.json"  # relative to the file, as every path there
    out = tmp_path / "out"
    summary = run_batch(out, config, workers=1, trial_fn=nominal_echo_trial, progress=False)
    for seed, reason in zip(summary["seed"], summary["reason"], strict=True):
        got = json.loads(reason)
        np.testing.assert_allclose(got["drawn"], perturbed_impedance(int(seed), 0.2, base=fitted).values, atol=1e-9)
        np.testing.assert_allclose(got["scale"], fitted.values, atol=1e-9)
    record = json.loads((out / CONFIG_FILE).read_text())
    np.testing.assert_array_equal(record["nominal_impedance"], fitted.values)
    other = table_values.copy()
    other[0, 0] *= 1.1
    ImpedanceTable(other).save(tmp_path / "fitted.json")
    with pytest.raises(ValueError, match="nominal_impedance"):
        run_batch(out, config, workers=1, trial_fn=nominal_echo_trial, progress=False)
    plain = resolve(BatchConfig(trials=1, walker="walker_feet", fmu_dir=both_walkers))
    assert "nominal_impedance" not in plain.record() and plain.specs()[0].nominal_table is None
    low = table_values.copy()
    low[2, 2] = np.radians(20.0)
    ImpedanceTable(low).save(tmp_path / "low.json")
    with pytest.raises(ValueError, match=r"nominal_impedance .*low.json is outside the safe bounds: theta_e of SWF"):
        resolve(BatchConfig(walker="walker_feet", fmu_dir=both_walkers, nominal_impedance=tmp_path / "low.json"))
    with pytest.raises(ValueError, match="nominal_impedance = 3 must be an impedance file path"):
        BatchConfig(nominal_impedance=3)


def test_a_safe_envelope_of_its_own_bounds_the_trials_tables_and_is_the_folders(tmp_path: Path, both_walkers: Path,
                                                                                 fmu_dir: Path) -> None:
    """``safe_envelope``: a what-if envelope file, taken beside the batch file; ``config.json`` records it (a batch
    without one records nothing new), a nominal table inside it but outside the FSM's envelope is accepted with it and
    refused without it, and the trial's controller and tuner keep the tables inside it instead of the FSM's: an SWF
    stiffness of 5 N·m/rad is applied as 5 with the wide envelope and clipped to the FSM's 10 without it."""
    import shutil

    from kneecosim.trial import run_trial
    from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable

    shutil.copy(Path(__file__).parents[1] / "docs" / "envelope-wide.json", tmp_path / "wide.json")
    wide = ImpedanceBounds.load(tmp_path / "wide.json")
    soft = walker_model("walker_feet").nominal.values.copy()
    soft[2, 0] = 5.0  # SWF's K: inside the wide envelope (2), below the FSM's (10)
    ImpedanceTable(soft).save(tmp_path / "soft.json")
    (tmp_path / "c.toml").write_text('walker = "walker_feet"\nsafe_envelope = "wide.json"\n'
                                     'nominal_impedance = "soft.json"\ntrials = 1\n')
    config = load_batch_config(tmp_path / "c.toml", fmu_dir=both_walkers)
    assert config.safe_envelope == tmp_path / "wide.json"
    resolved = resolve(config)
    record = resolved.record()
    np.testing.assert_array_equal(record["safe_envelope"]["lower"], wide.lower)
    np.testing.assert_array_equal(record["safe_envelope"]["upper"], wide.upper)
    bounds = resolved.specs()[0].bounds
    np.testing.assert_array_equal(bounds.lower, wide.lower)
    np.testing.assert_array_equal(bounds.upper, wide.upper)
    with pytest.raises(ValueError, match=r"nominal_impedance .*soft.json is outside the safe bounds: K of SWF"):
        resolve(BatchConfig(walker="walker_feet", fmu_dir=both_walkers, nominal_impedance=tmp_path / "soft.json"))
    plain = resolve(BatchConfig(trials=1, walker="walker_feet", fmu_dir=both_walkers))
    assert "safe_envelope" not in plain.record() and plain.specs()[0].bounds is DEFAULT_BOUNDS
    with pytest.raises(ValueError, match="safe_envelope = 3 must be an envelope file path"):
        BatchConfig(safe_envelope=3)
    tuning = TuningConfig(max_updates=1, window=1, required=1)
    applied = {}
    for name, b in (("wide", wide), ("fsm", DEFAULT_BOUNDS)):
        result = run_trial(fmu_dir, 0, policy=Policy.zero(), config=tuning, walker="walker_feet",
                           initial=ImpedanceTable(soft), bounds=b)
        rows = result.updates
        applied[name] = float(rows[(rows["k"] == 0) & (rows["phase"] == "SWF")]["K"].iloc[0])
    assert applied == {"wide": 5.0, "fsm": 10.0}


def test_the_trial_draws_and_scales_about_the_nominal_it_is_handed(tmp_path: Path, both_walkers: Path,
                                                                    monkeypatch) -> None:
    """The batch's trial function hands the spec's table to ``run_trial`` as its ``nominal``, and ``run_trial``
    draws the start (±20 %) and scales the tuner's exploration and trust region about it; without one, about the
    walker's nominal, as always."""
    import kneecosim.batch as batch_module
    import kneecosim.trial as trial_module
    from kneecosim.tuner.impedance import ImpedanceTable

    fitted = ImpedanceTable(walker_model("walker_feet").nominal.values * np.array([1.5, 1.2, 1.0]))
    handed: dict = {}
    real = trial_module.run_trial
    monkeypatch.setattr(batch_module, "run_trial", lambda *a, **k: handed.update(k) or real(*a, **k))

    class Seen(Exception):
        pass

    def tuner_spy(table, rule, cfg, rng, bounds=None):
        handed["start"], handed["scale"] = table, cfg.scale_table
        raise Seen

    monkeypatch.setattr(trial_module, "OnlineTuner", tuner_spy)
    fitted.save(tmp_path / "fitted.json")
    spec = resolve(BatchConfig(trials=1, walker="walker_feet", fmu_dir=both_walkers,
                               nominal_impedance=tmp_path / "fitted.json")).specs()[0]
    with pytest.raises(Seen):
        tuning_trial(both_walkers, spec)
    np.testing.assert_array_equal(handed["nominal"].values, spec.nominal_table.values)
    np.testing.assert_allclose(handed["scale"], spec.nominal_table.values)
    np.testing.assert_array_equal(handed["start"].values, spec.initial_impedance.values)
    with pytest.raises(Seen):
        real(both_walkers, 4, policy=Policy.zero(), walker="walker_feet")
    np.testing.assert_allclose(handed["scale"], walker_model("walker_feet").nominal.values)
    np.testing.assert_array_equal(handed["start"].values,
                                  perturbed_impedance(4, base=walker_model("walker_feet").nominal).values)


# ---------------------------------------------------------------------------------------- a real trial

def test_real_short_trial_on_walker_feet(fmu_dir: Path) -> None:
    """The paper's trial through the batch's trial function on the 7-segment walker: a few updates run."""
    config = BatchConfig(trials=1, walker="walker_feet", tuning=TuningConfig(max_updates=10, window=10),
                         fmu_dir=fmu_dir)
    spec = resolve(config).specs()[0]
    assert spec.walker == "walker_feet"
    result = tuning_trial(fmu_dir, spec)
    assert result.summary["status"] in STATUSES
    assert result.updates["k"].nunique() >= 3
    assert set(result.updates["phase"]) == set(PHASES)


# ---------------------------------------------------------------------------------------- the commands

@pytest.mark.parametrize("command", ["batch", "tune", "compare", "train-policy"])
def test_commands_take_walker(command: str) -> None:
    from kneecosim.cli import build_parser

    argv = [command, "--out", "x", "--walker", "walker_feet"]
    assert build_parser(argv).parse_args(argv).walker == "walker_feet"
    with pytest.raises(SystemExit):  # argparse names the choices
        build_parser(argv).parse_args([command, "--out", "x", "--walker", "feet"])


def test_comparison_batches_run_on_their_walker() -> None:
    from kneecosim.compare import ComparisonConfig

    config = ComparisonConfig(policy=None, tuners=("policy-iteration",), subjects=("TF1", "TF2"), seeds=1,
                              base=BatchConfig(walker="walker_feet"))
    assert {config.batch(s).walker_name() for s in config.subjects} == {"walker_feet"}
    # a subject's own walker without a given one; a subject of another walker than the given one is refused
    assert ComparisonConfig(policy=None, tuners=("policy-iteration",), subjects=("TF1",), seeds=1,
                            ).batch("TF1").walker_name() == "walker_feet"
    with pytest.raises(ValueError, match="is a subject of walker 'walker'"):
        ComparisonConfig(policy=None, tuners=("policy-iteration",), subjects=("AB1",), seeds=1,
                         base=BatchConfig(walker="walker_feet"))


def test_tuning_settings_newer_than_old_folders_are_left_out_at_their_old_value():
    import dataclasses

    from kneecosim.batch_config import TUNING_SINCE, recorded_tuning
    from kneecosim.tuner.tuning import TuningConfig

    defaults = {f.name: f.default for f in dataclasses.fields(TuningConfig)}
    assert all(defaults[k] == v for k, v in TUNING_SINCE.items())  # the value older folders ran with
    recorded = recorded_tuning(TuningConfig())
    assert set(recorded) == set(defaults) - set(TUNING_SINCE)
    changed = recorded_tuning(TuningConfig(target_window=5, required=5))
    assert changed["target_window"] == 5


def test_walk_takes_the_subjects_walker_and_refuses_another(fmu_dir, tmp_path, capsys):
    """``kneecosim walk --subject TF1`` walks the 7-segment walker (TF1 declares it); with ``--walker walker`` it is
    refused, naming both walkers; ``--walker walker_feet`` alone walks that walker's FMU defaults."""
    from kneecosim.cli import main

    assert main(["walk", "--subject", "TF1", "--cycles", "2", "--fmus", str(fmu_dir), "--out",
                 str(tmp_path / "tf1")]) == 0
    import pandas as pd

    # only the 7-segment walker has an intact ankle to record
    assert "walker.ankle_l" in pd.read_parquet(tmp_path / "tf1" / "timeseries.parquet").columns
    assert main(["walk", "--walker", "walker_feet", "--cycles", "2", "--fmus", str(fmu_dir), "--out",
                 str(tmp_path / "feet")]) == 0
    assert main(["walk", "--walker", "walker", "--subject", "TF1", "--cycles", "2", "--fmus", str(fmu_dir),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "walker_feet" in err and "walker='walker'" in err


@pytest.mark.parametrize("study", sorted((Path(__file__).parents[1] / "studies").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_every_study_file_loads_and_names_files_that_exist(study: Path) -> None:
    """The study files the docs give commands for are valid batch configurations, their paths taken beside the
    file (the walker with feet's names its subject file and its nominal table in docs/)."""
    config = load_batch_config(study)
    for path in (config.nominal_impedance, config.initial_impedance, config.policy):
        assert path is None or path.is_file(), path
    if study.stem == "feet_landing_2":
        from kneecosim.tuner.impedance import ImpedanceTable

        assert config.walker_name() == "walker_feet"
        searched = json.loads((study.parents[1] / "docs" / "gait-search-landing-2.json").read_text())
        assert {k: v for k, v in config.walker_values() if k in searched} == searched
        assert ImpedanceTable.load(config.nominal_impedance).values.shape == (4, 3)
