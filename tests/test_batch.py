"""The batch machinery (kneecosim/batch.py, batch_config.py, trial_store.py, cosim/executors.py) with fast
synthetic trials, and once with
the real co-simulation trial end to end.

The synthetic trial functions are module-level functions of this file: worker processes import them
by reference. That works because pytest puts ``tests/`` on ``sys.path`` (``rootdir/tests`` has no
``__init__.py``: the "prepend" import mode) and both the local pool and Dask's local workers are
started with ``spawn``, which hands the parent's ``sys.path`` to the child. Side channels to the test
(call log, kill marker) are files named by environment variables, which spawned workers inherit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneecosim.batch import run_batch
from kneecosim.batch_config import BatchConfig, TrialSpec, load_batch_config
from kneecosim.cli import cli_batch
from kneecosim.cosim.executors import SchedulerUnreachable
from kneecosim.files import LOCK_FILE
from kneecosim.models.phases import PHASES
from kneecosim.trial import TrialResult, summarize
from kneecosim.trial_store import SUMMARY_COLUMNS, TRIAL_COLUMNS, read_trial, trial_path

CALLS_ENV = "KNEECOSIM_TEST_CALLS"
MARKER_ENV = "KNEECOSIM_TEST_MARKER"


# ---------------------------------------------------------------------------------------- synthetic trials

def fake_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """:func:`synthetic_result`, each call logged to the file named by ``$KNEECOSIM_TEST_CALLS``."""
    if os.environ.get(CALLS_ENV):
        with open(os.environ[CALLS_ENV], "a") as fh:
            fh.write(f"{spec.trial}\n")
    return synthetic_result(fmu_dir, spec)


def synthetic_result(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """A deterministic trial from the seed: errors decaying over 12–16 updates; seeds ≡ 3 (mod 4) fail.
    The reason carries the hash of the walker FMU the worker saw (proof that the bytes arrived)."""
    rng = np.random.default_rng(spec.seed)
    n = 12 + spec.seed % 5
    rows = []
    for k in range(n):
        for ph in PHASES:
            e = 3.0 * np.exp(-k / 4) + rng.normal(0, 0.3)
            rows.append(dict(k=k, phase=ph, peak_prosthesis_deg=20 + e, peak_target_deg=20.0,
                             duration_prosthesis_s=0.3 + e / 100, duration_target_s=0.3, error_peak_deg=e,
                             error_duration_pct=e / 2, dK=1.0, dB=0.1, dtheta_e=0.5, K=100.0 + k, B=2.0,
                             theta_e=5.0, cost=e * e))
    df = pd.DataFrame(rows)
    walker = hashlib.sha256((Path(fmu_dir) / "walker.fmu").read_bytes()).hexdigest()[:12]
    failed = spec.seed % 4 == 3
    summary = summarize(df, spec.trial, spec.seed, "failed" if failed else "converged", f"synthetic, walker {walker}",
                        None if failed else n, n + 2)
    grid = np.linspace(0, 2 * np.pi, 101)
    profiles = [{"k": k, "knee_r_deg": 30 * np.sin(grid) + k, "knee_l_deg": 30 * np.sin(grid)} for k in range(0, n, 5)]
    return TrialResult(df, summary, profiles)


def echo_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """fake_trial, its reason telling what reached the worker: a policy gain, the subject, the actuator."""
    result = fake_trial(fmu_dir, spec)
    actuator = (Path(fmu_dir) / spec.actuator).read_bytes().decode()
    reason = (f"gain {spec.policy.gains[2, 1, 0]}; subject {dict(spec.walker_parameters)}; actuator {actuator}"
              f"; actuator parameters {dict(spec.actuator_parameters)}")
    return TrialResult(result.updates, {**result.summary, "reason": reason}, result.profiles)


def raising_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Trial 1 raises; trial 2 returns a table without the contract's columns; others as fake_trial."""
    if spec.trial == 1:
        raise RuntimeError("boom in trial 1")
    result = fake_trial(fmu_dir, spec)
    if spec.trial == 2:
        return TrialResult(result.updates.drop(columns=["cost"]), result.summary, result.profiles)
    return result


def killing_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Trial 1 kills its own worker process the first time (a marker file remembers)."""
    marker = Path(os.environ[MARKER_ENV])
    if spec.trial == 1 and not marker.exists():
        marker.write_text("killed once")
        os.kill(os.getpid(), signal.SIGKILL)
    return fake_trial(fmu_dir, spec)


def interrupted_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Trial 2 is interrupted (Ctrl-C) the first time (a marker file remembers); others as fake_trial."""
    marker = Path(os.environ[MARKER_ENV])
    if spec.trial == 2 and not marker.exists():
        marker.write_text("interrupted once")
        raise KeyboardInterrupt
    return fake_trial(fmu_dir, spec)


def where_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """fake_trial, its reason telling the process it ran in and the FMU folder it was given."""
    result = fake_trial(fmu_dir, spec)
    return TrialResult(result.updates, {**result.summary, "reason": f"{os.getpid()} {fmu_dir}"}, result.profiles)


def always_killing_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Trial 1 kills its worker process every time."""
    if spec.trial == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return fake_trial(fmu_dir, spec)


# ---------------------------------------------------------------------------------------- fixtures

@pytest.fixture
def fake_fmus(tmp_path: Path) -> Path:
    d = tmp_path / "fmus"
    d.mkdir()
    (d / "walker.fmu").write_bytes(b"walker bytes")
    (d / "actuator.fmu").write_bytes(b"actuator bytes")
    return d


@pytest.fixture
def calls(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "calls.txt"
    monkeypatch.setenv(CALLS_ENV, str(path))
    return path


def count_calls(path: Path) -> list[int]:
    return sorted(int(x) for x in path.read_text().split()) if path.exists() else []


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` with its bytes and modification time (to prove nothing was written), but the
    lock file, which names the last process that took the folder (``kneecosim.files.locked_folder``)."""
    files = (p for p in folder.rglob("*") if p.is_file() and p.name != LOCK_FILE)
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns) for p in files}


def direct(fmus: Path, config: BatchConfig, trial: int) -> TrialResult:
    """What the synthetic trial gives for trial ``trial`` of ``config`` when called here, without the machinery."""
    spec = TrialSpec(trial, config.seed + trial, config.spread, config.tuning, (), (), "actuator.fmu")
    return synthetic_result(fmus, spec)


# ---------------------------------------------------------------------------------------- the contract

def test_batch_writes_the_folder_contract(tmp_path: Path, fake_fmus: Path, calls: Path) -> None:
    config = BatchConfig(trials=4, seed=5, fmu_dir=fake_fmus)
    out = tmp_path / "batch"
    summary = run_batch(out, config, workers=2, trial_fn=fake_trial, progress=False)

    assert list(summary.columns) == list(SUMMARY_COLUMNS)
    on_disk = pd.read_parquet(out / "summary.parquet")
    pd.testing.assert_frame_equal(on_disk, summary)
    assert summary["trial"].tolist() == [0, 1, 2, 3]
    assert summary["seed"].tolist() == [5, 6, 7, 8]  # trial i has seed config.seed + i
    assert summary["status"].tolist() == ["converged", "converged", "failed", "converged"]  # seed 7 ≡ 3 mod 4
    assert str(summary["updates_to_converge"].dtype) == "Int64" and pd.isna(summary["updates_to_converge"][2])
    walker_sha = hashlib.sha256((fake_fmus / "walker.fmu").read_bytes()).hexdigest()
    assert all(r.endswith(walker_sha[:12]) for r in summary["reason"])  # the worker ran on these FMU bytes

    cfg = json.loads((out / "config.json").read_text())
    assert cfg["trials"] == 4 and cfg["seed"] == 5 and cfg["spread"] == 0.2
    assert cfg["fmu_sha256"]["walker.fmu"] == walker_sha
    assert cfg["tuning"]["tol_peak_deg"] == 1.5 and cfg["policy_gains"]["STF"] == [[0.0, 0.0]] * 3

    for i in range(4):
        stored = read_trial(trial_path(out, i))
        expected = direct(fake_fmus, config, i)
        assert list(stored.updates.columns) == list(TRIAL_COLUMNS)
        pd.testing.assert_frame_equal(stored.updates[expected.updates.columns], expected.updates, check_dtype=False)
        # a trial function without learning columns gets the defaults of a rule that does not learn
        assert stored.updates["gain_K_dP"].isna().all() and not stored.updates["improved"].any()
        assert stored.summary["seed"] == 5 + i
        for key in ("rmse_peak_initial_STF", "rmse_duration_final_SWE"):
            assert stored.summary[key] == pytest.approx(expected.summary[key], rel=1e-12)
            assert summary.loc[i, key] == pytest.approx(expected.summary[key], rel=1e-12)
        assert [p["k"] for p in stored.profiles] == [p["k"] for p in expected.profiles]
        np.testing.assert_allclose(stored.profiles[-1]["knee_r_deg"], expected.profiles[-1]["knee_r_deg"])
    assert count_calls(calls) == [0, 1, 2, 3]


def test_rerun_skips_finished_trials_and_extends(tmp_path: Path, fake_fmus: Path, calls: Path) -> None:
    out = tmp_path / "batch"
    first = run_batch(out, BatchConfig(trials=3, fmu_dir=fake_fmus), workers=1, trial_fn=fake_trial, progress=False)
    assert count_calls(calls) == [0, 1, 2]
    again = run_batch(out, BatchConfig(trials=3, fmu_dir=fake_fmus), workers=1, trial_fn=fake_trial, progress=False)
    assert count_calls(calls) == [0, 1, 2]  # nothing ran again
    pd.testing.assert_frame_equal(again, first)
    more = run_batch(out, BatchConfig(trials=4, fmu_dir=fake_fmus), workers=1, trial_fn=fake_trial, progress=False)
    assert count_calls(calls) == [0, 1, 2, 3]  # only the new trial
    assert len(more) == 4 and json.loads((out / "config.json").read_text())["trials"] == 4
    pd.testing.assert_frame_equal(more.iloc[:3], first)


def test_corrupt_trial_file_is_reported_and_recomputed(tmp_path: Path, fake_fmus: Path, calls: Path,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    out = tmp_path / "batch"
    config = BatchConfig(trials=3, fmu_dir=fake_fmus)
    first = run_batch(out, config, workers=1, trial_fn=fake_trial, progress=False)
    bad = trial_path(out, 1)
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])  # a truncated file (a disk that filled up, a copy cut short)
    with caplog.at_level(logging.WARNING, logger="kneecosim.batch"):
        again = run_batch(out, config, workers=1, trial_fn=fake_trial, progress=False)
    assert "trial_0001.parquet" in caplog.text and "recomputing trial 1" in caplog.text
    assert count_calls(calls) == [0, 1, 1, 2]  # trial 1 ran a second time, nothing else
    assert bad.with_name(bad.name + ".corrupt").read_bytes() == data[: len(data) // 2]  # kept, not lost
    expected = direct(fake_fmus, config, 1).updates
    pd.testing.assert_frame_equal(read_trial(bad).updates[expected.columns], expected, check_dtype=False)
    pd.testing.assert_frame_equal(again, first)


def test_raising_or_invalid_trial_is_errored_and_batch_completes(tmp_path: Path, fake_fmus: Path) -> None:
    out = tmp_path / "batch"
    summary = run_batch(out, BatchConfig(trials=4, fmu_dir=fake_fmus), workers=2, trial_fn=raising_trial,
                        progress=False)
    assert summary["status"].tolist() == ["converged", "errored", "errored", "failed"]
    assert "Traceback" in summary["reason"][1] and "RuntimeError: boom in trial 1" in summary["reason"][1]
    assert "invalid result" in summary["reason"][2] and "'cost'" in summary["reason"][2]
    errored = read_trial(trial_path(out, 1))
    assert list(errored.updates.columns) == list(TRIAL_COLUMNS) and errored.updates.empty
    assert np.isnan(summary.loc[1, "rmse_peak_initial_STF"]) and summary.loc[1, "gait_cycles"] == 0
    assert not np.isnan(summary.loc[0, "rmse_peak_initial_STF"])


def test_worker_killed_once_mid_batch_still_completes(tmp_path: Path, fake_fmus: Path, calls: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MARKER_ENV, str(tmp_path / "killed"))
    out = tmp_path / "batch"
    config = BatchConfig(trials=4, fmu_dir=fake_fmus)
    summary = run_batch(out, config, workers=2, trial_fn=killing_trial, progress=False)
    assert (tmp_path / "killed").exists()  # the worker really was killed
    assert count_calls(calls).count(1) == 1  # the call that killed its worker never logged; the rerun did
    assert summary["status"].tolist() == ["converged", "converged", "converged", "failed"]
    for i in range(4):
        assert summary.loc[i, "rmse_peak_final_STE"] == pytest.approx(
            direct(fake_fmus, config, i).summary["rmse_peak_final_STE"], rel=1e-12)


def test_batch_interrupted_halfway_leaves_the_summary_of_the_finished_trials(
        tmp_path: Path, fake_fmus: Path, calls: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MARKER_ENV, str(tmp_path / "interrupted"))
    out = tmp_path / "batch"
    config = BatchConfig(trials=5, fmu_dir=fake_fmus)
    with pytest.raises(KeyboardInterrupt):  # one worker: trials 0 and 1 finish, then Ctrl-C in trial 2
        run_batch(out, config, workers=1, trial_fn=interrupted_trial, progress=False)
    partial = pd.read_parquet(out / "summary.parquet")
    assert list(partial.columns) == list(SUMMARY_COLUMNS)
    assert partial["trial"].tolist() == [0, 1] and count_calls(calls)[:2] == [0, 1]
    assert sorted(p.name for p in out.iterdir()) == [".kneecosim.lock", "config.json", "summary.parquet",
                                                     "trials"]  # no temp file (the lock file is the folder's)
    for i in (0, 1):
        assert partial.loc[i, "rmse_peak_final_STE"] == pytest.approx(
            direct(fake_fmus, config, i).summary["rmse_peak_final_STE"], rel=1e-12)
    # resuming runs only what had not finished, and the summary is then complete and as a clean run's
    calls.unlink()  # (the worker may have started trial 3 before it was stopped: that one did not finish)
    summary = run_batch(out, config, workers=1, trial_fn=interrupted_trial, progress=False)
    assert count_calls(calls) == [2, 3, 4]
    clean = run_batch(tmp_path / "clean", config, workers=1, trial_fn=fake_trial, progress=False)
    pd.testing.assert_frame_equal(summary, clean)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "summary.parquet"), clean)


def test_trial_that_always_kills_its_worker_is_errored(tmp_path: Path, fake_fmus: Path) -> None:
    summary = run_batch(tmp_path / "batch", BatchConfig(trials=2, fmu_dir=fake_fmus), workers=2,
                        trial_fn=always_killing_trial, progress=False)
    assert summary["status"].tolist() == ["converged", "errored"]
    assert "worker process died" in summary["reason"][1]


def test_one_worker_runs_the_trials_in_this_process_on_a_snapshot_of_the_fmus(tmp_path: Path,
                                                                              fake_fmus: Path) -> None:
    summary = run_batch(tmp_path / "b", BatchConfig(trials=3, fmu_dir=fake_fmus), workers=1, trial_fn=where_trial,
                        progress=False)
    pids, folders = zip(*(reason.split(" ", 1) for reason in summary["reason"]), strict=True)
    assert set(pids) == {str(os.getpid())}  # no process started for one worker
    # ... yet on a snapshot of the FMUs, as a pool's workers are: a rebuild during the batch cannot reach it
    assert len(set(folders)) == 1 and Path(folders[0]) != fake_fmus and not Path(folders[0]).exists()


def test_policy_subject_and_actuator_reach_the_trial(tmp_path: Path, fake_fmus: Path) -> None:
    from kneecosim.tuner.tuning import Policy

    gains = np.zeros((4, 3, 2))
    gains[2, 1, 0] = -0.25
    Policy(gains).save(tmp_path / "policy.json")
    (tmp_path / "other_actuator.fmu").write_bytes(b"the other actuator")
    path = tmp_path / "study.toml"
    path.write_text(f'trials = 2\npolicy = "policy.json"\nactuator = "{tmp_path / "other_actuator.fmu"}"\n'
                    f'fmu_dir = "fmus"\n[walker_parameters]\nmass_scale = 1.1\n'
                    '[actuator_parameters]\nrotor_inertia = 0\n')
    summary = run_batch(tmp_path / "batch", load_batch_config(path), workers=1, trial_fn=echo_trial, progress=False)
    assert summary["reason"].tolist() == ["gain -0.25; subject {'mass_scale': 1.1}; actuator the other actuator"
                                          "; actuator parameters {'rotor_inertia': 0.0}"] * 2
    cfg = json.loads((tmp_path / "batch" / "config.json").read_text())
    assert cfg["policy_gains"]["SWF"][1] == [-0.25, 0.0] and cfg["walker_parameters"] == {"mass_scale": 1.1}
    assert cfg["actuator_parameters"] == {"rotor_inertia": 0.0}
    assert cfg["actuator"] == "other_actuator.fmu" and set(cfg["fmu_sha256"]) == {"walker.fmu", "other_actuator.fmu"}


def test_local_and_dask_agree_trial_for_trial(tmp_path: Path, fake_fmus: Path) -> None:
    from distributed import LocalCluster

    config = BatchConfig(trials=3, seed=11, fmu_dir=fake_fmus)
    # the local side on one worker, in this process: a pool's agreement with the trial run directly is the folder
    # contract's test, and its two spawned workers would only add their start here
    local = run_batch(tmp_path / "local", config, workers=1, trial_fn=fake_trial, progress=False)
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster:
        dask = run_batch(tmp_path / "dask", config, scheduler=cluster.scheduler_address, trial_fn=fake_trial,
                         progress=False)
    pd.testing.assert_frame_equal(dask, local)
    for i in range(3):
        a, b = read_trial(trial_path(tmp_path / "local", i)), read_trial(trial_path(tmp_path / "dask", i))
        pd.testing.assert_frame_equal(a.updates, b.updates)
        assert [p["k"] for p in a.profiles] == [p["k"] for p in b.profiles]


def test_summary_rmse_takes_first_and_last_updates_by_k_whatever_the_row_order() -> None:
    # 25 updates; every phase's error grows with k, so the first 10 and the last 10 differ clearly
    rows = [dict(k=k, phase=ph, error_peak_deg=0.5 * k + j, error_duration_pct=-0.2 * k - j)
            for k in range(25) for j, ph in enumerate(PHASES)]
    ordered = pd.DataFrame(rows)
    shuffled = ordered.sample(frac=1.0, random_state=7).reset_index(drop=True)
    assert not shuffled["k"].is_monotonic_increasing  # really out of order
    before = shuffled.copy()
    row = summarize(shuffled, 0, 0, "converged", "", 25, 27)
    pd.testing.assert_frame_equal(shuffled, before)  # the caller's frame is left as it was
    for j, ph in enumerate(PHASES):
        first, last = np.arange(10), np.arange(15, 25)
        assert row[f"rmse_peak_initial_{ph}"] == pytest.approx(np.sqrt(np.mean((0.5 * first + j) ** 2)), rel=1e-15)
        assert row[f"rmse_peak_final_{ph}"] == pytest.approx(np.sqrt(np.mean((0.5 * last + j) ** 2)), rel=1e-15)
        assert row[f"rmse_duration_initial_{ph}"] == pytest.approx(
            np.sqrt(np.mean((0.2 * first + j) ** 2)), rel=1e-15)
        assert row[f"rmse_duration_final_{ph}"] == pytest.approx(np.sqrt(np.mean((0.2 * last + j) ** 2)), rel=1e-15)
    assert row == summarize(ordered, 0, 0, "converged", "", 25, 27)
    # empty: NaN, as before
    empty = summarize(pd.DataFrame(), 1, 1, "errored", "boom", None, 0)
    assert np.isnan(empty["rmse_peak_initial_STF"]) and np.isnan(empty["rmse_duration_final_SWE"])


# ---------------------------------------------------------------------------------------- bad input

def test_config_file_with_unknown_keys_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "study.toml"
    path.write_text('trails = 30\nseed = 1\n')
    with pytest.raises(ValueError, match=r"unknown keys \['trails'\].*allowed keys: trials, seed"):
        load_batch_config(path)
    path.write_text('trials = 3\n[tuning]\ntol_peak_deg = 2.0\ntolerance = 1\n')
    with pytest.raises(ValueError, match=r"unknown keys in tuning \['tolerance'\].*tol_peak_deg"):
        load_batch_config(path)
    path.with_suffix(".json").write_text(json.dumps({"trials": 5, "policy": "p.json", "tuning": {"Rx": [1, 2]}}))
    config = load_batch_config(path.with_suffix(".json"), seed=4, trials=None)
    assert (config.trials, config.seed, config.tuning.Rx) == (5, 4, (1, 2))
    assert config.policy == tmp_path / "p.json"  # relative to the file


@pytest.mark.parametrize("trials", [0, -3, 2.5, True])
def test_non_positive_trial_count_is_refused(trials) -> None:
    with pytest.raises(ValueError, match=rf"trials = {trials!r} must be an integer in \[1, 10000\]"):
        BatchConfig(trials=trials)
    with pytest.raises(ValueError, match="trials"):
        load_batch_config(None, trials=trials)


def test_bad_workers_and_scheduler_addresses_are_refused(tmp_path: Path, fake_fmus: Path) -> None:
    config = BatchConfig(trials=1, fmu_dir=fake_fmus)
    with pytest.raises(ValueError, match=r"workers = 0 must be a positive integer"):
        run_batch(tmp_path / "b", config, workers=0, trial_fn=fake_trial, progress=False)
    with pytest.raises(ValueError, match=r"scheduler address 'localhost:8786' must look like tcp://host:port"):
        run_batch(tmp_path / "b", config, scheduler="localhost:8786", trial_fn=fake_trial, progress=False)
    with pytest.raises(ValueError, match=r"cannot be sent to worker processes"):
        run_batch(tmp_path / "b", config, trial_fn=lambda d, s: fake_trial(d, s), progress=False)
    with pytest.raises(FileNotFoundError, match=r"FMU actuator.fmu not found at .*nowhere"):
        run_batch(tmp_path / "b", BatchConfig(trials=1, fmu_dir=tmp_path / "nowhere"), trial_fn=fake_trial)
    assert not (tmp_path / "b").exists()


def test_unreachable_scheduler_or_other_config_writes_nothing(tmp_path: Path, fake_fmus: Path) -> None:
    out = tmp_path / "batch"
    run_batch(out, BatchConfig(trials=2, fmu_dir=fake_fmus), workers=1, trial_fn=fake_trial, progress=False)
    trial_path(out, 1).unlink()  # an unfinished batch: a run would write trial 1
    before = snapshot(out)

    args = argparse.Namespace(config=None, trials=2, seed=None, policy=None, fmus=str(fake_fmus), out=str(out),
                              workers=None, scheduler="tcp://127.0.0.1:1", quiet=True)
    with pytest.raises(SchedulerUnreachable, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:1"):
        cli_batch(args, trial_fn=fake_trial)
    assert isinstance(SchedulerUnreachable("x"), RuntimeError)  # the CLI turns it into exit code 2
    assert snapshot(out) == before

    with pytest.raises(ValueError, match=r"different configuration \(seed: 0 on disk, 1 now"):
        run_batch(out, BatchConfig(trials=2, seed=1, fmu_dir=fake_fmus), trial_fn=fake_trial, progress=False)
    (fake_fmus / "walker.fmu").write_bytes(b"a rebuilt walker")
    with pytest.raises(ValueError, match=r"different configuration \(fmu_sha256"):
        run_batch(out, BatchConfig(trials=2, fmu_dir=fake_fmus), trial_fn=fake_trial, progress=False)
    assert snapshot(out) == before


# ---------------------------------------------------------------------------------------- end to end

def test_real_trials_end_to_end(tmp_path: Path, fmu_dir: Path) -> None:
    """Two real co-simulation trials through the default trial function: whatever their status, the
    folder holds the contract's files, and the report is written from it."""
    from kneecosim.report import FIGURES, write_report

    out = tmp_path / "real"
    summary = run_batch(out, BatchConfig(trials=2, seed=7, fmu_dir=fmu_dir), workers=2, progress=False)
    assert list(summary.columns) == list(SUMMARY_COLUMNS)
    assert summary["seed"].tolist() == [7, 8]
    assert set(summary["status"]) <= {"converged", "failed", "errored"}
    assert all(isinstance(r, str) and r for r in summary["reason"])  # a real trial always says why it ended
    for i in range(2):
        stored = read_trial(trial_path(out, i))
        assert list(stored.updates.columns) == list(TRIAL_COLUMNS)
        assert stored.summary["status"] == summary.loc[i, "status"]
        assert len(stored.updates) % 4 == 0  # one row per phase and update
    report = write_report(out)
    assert report.is_file() and all((out / f).stat().st_size > 1000 for f in FIGURES.values())


def test_a_batch_walks_a_virtual_subject_and_its_own_parameters_win():
    from kneecosim.batch_config import BatchConfig
    from kneecosim.models.subjects import load_subject

    ab1 = load_subject("AB1")
    config = BatchConfig(subject="AB1", walker_parameters={"v_target": 1.0})
    walker = dict(config.walker_values())
    assert walker == ab1 | {"v_target": 1.0}
    # Another subject given later (a command-line override) is not mixed with the first one's values.
    other = config.with_overrides(subject="AB2")
    assert dict(other.walker_values()) == load_subject("AB2") | {"v_target": 1.0}
    assert dict(BatchConfig().walker_values()) == {}
    with pytest.raises(ValueError, match="no virtual subject 'AB9'"):
        BatchConfig(subject="AB9")
    with pytest.raises(ValueError, match="subject = 3 must be a subject name"):
        BatchConfig(subject=3)
