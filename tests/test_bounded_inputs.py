"""Bounded inputs, broken FMUs and the smaller items of issue 23 (cases 3, 6 and 7), at the command line."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pandas as pd
import pytest
from cli_processes import (
    kneecosim,
    last_line,
    run,
    run_in_process,
    stop_and_check_tree,
    synthetic,
    synthetic_in_process,
)
from synthetic_cli import CALLS_ENV

# ---------------------------------------------------------------------------------------- case 3: bounded inputs

BOUNDED = [
    (["batch", "--trials", "999999999999"], "--trials 999999999999 must be an integer in [1, 10000]"),
    (["batch", "--seed", "99999999999999999999"], "--seed 99999999999999999999 must be an integer in [0, 4294967295]"),
    (["batch", "--seed", "4294967290", "--trials", "10"],
     "--seed 4294967290 with --trials 10: the last trial's seed 4294967299 is above numpy's seed range "
     "[0, 4294967295]: the first seed must be at most 4294967286"),
    (["batch", "--workers", "0"], "--workers 0 must be an integer in [1, 256]"),
    (["tune", "--seed", "-1"], "--seed -1 must be an integer in [0, 4294967295]"),
    (["tune", "--mode", "human", "--max-updates", "0"], "--max-updates 0 must be an integer in [1, 10000]"),
    (["compare", "--seeds", "100000"], "--seeds 100000 must be an integer in [1, 10000]"),
    (["walk", "--cycles", "1000000"], "--cycles 1000000 must be an integer in [1, 1000]"),
    (["train-policy", "--rounds", "0"], "--rounds 0 must be an integer in [1, 100]"),
    (["train-policy", "--workers", "100000"], "--workers 100000 must be an integer in [1, 256]"),
    (["hil-emulator", "--port", "70000"], "--port 70000 must be an integer in [0, 65535]"),
]


# ``make test`` refuses a count, a seed and a seed with its trials (one per kind of bound); ``make check`` all.
FIRST_OF_EACH_KIND = 3


@pytest.mark.parametrize("cases", [
    pytest.param(BOUNDED[:FIRST_OF_EACH_KIND], id="one-of-each-kind"),
    pytest.param(BOUNDED[FIRST_OF_EACH_KIND:], marks=pytest.mark.acceptance, id="every-command"),
])
@pytest.mark.timeout(120)
def test_3_every_count_and_seed_is_bounded_at_the_command_line_before_any_work(tmp_path, cases):
    for argv, message in cases:
        out = [] if argv[0] == "hil-emulator" else ["--out", "o.json" if argv[0] == "train-policy" else "o"]
        t0 = time.monotonic()
        proc = kneecosim(*argv, *out, cwd=tmp_path)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 2, (argv, stderr)
        assert last_line(stderr) == f"kneecosim {argv[0]}: error: {message}"
        assert len(stderr.strip().splitlines()) == 1, stderr
        assert time.monotonic() - t0 < 30  # refused, not worked on
        assert not [p.name for p in tmp_path.iterdir()], argv  # no folder, no policy, no build/


def test_3_a_configuration_files_seed_is_bounded_naming_the_file_and_the_key(tmp_path):
    (tmp_path / "big.json").write_text(json.dumps({"seed": 2**32 - 3, "trials": 5}))
    proc = kneecosim("batch", "--config", "big.json", "--policy", "zero", "--out", "o", cwd=tmp_path)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2 and last_line(stderr) == (
        "kneecosim batch: error: batch config file big.json seed = 4294967293 with trials = 5: the last trial's seed "
        "4294967297 is above numpy's seed range [0, 4294967295]: the first seed must be at most 4294967291"), stderr
    assert not (tmp_path / "o").exists()

# ---------------------------------------------------------------------------------------- case 6: broken FMUs

def erroring_trial(fmu_dir: Path, spec) -> None:
    raise RuntimeError("the walker FMU is broken")


@pytest.mark.timeout(120)
def test_6_broken_fmus_are_named_before_any_work_and_a_folder_they_made_is_resumed(fmu_dir, tmp_path):
    import shutil

    from kneecosim.batch import run_batch
    from kneecosim.batch_config import BatchConfig

    broken = tmp_path / "build" / "fmus"  # the default --fmus of a command run in tmp_path
    broken.mkdir(parents=True)
    shutil.copy(fmu_dir / "actuator.fmu", broken)
    (broken / "walker.fmu").write_bytes((fmu_dir / "walker.fmu").read_bytes()[:5000])  # truncated
    message = f"FMU {str(broken / 'walker.fmu')!r} is not a zip archive (an FMU is a zip file)"  # the user's file
    for argv in (["tune", "--policy", "zero", "--out", "o"],
                 ["compare", "--tuners", "policy-iteration", "--subjects", "AB1", "--policy", "zero", "--out", "o"],
                 ["train-policy", "--out", "o.json"],
                 ["batch", "--out", "o"]):  # the default policy: its training session is not started either
        # batch in a subprocess (the exit code, nothing else on stderr); the others in this process, as each
        # subprocess would pay 1-1.5 s of imports before it reached the check (cli_processes.run_in_process)
        code, _, stderr = (run if argv[0] == "batch" else run_in_process)(*argv, cwd=tmp_path)
        assert code == 2 and last_line(stderr) == f"kneecosim {argv[0]}: error: {message}", stderr
        assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
            "build", "build/fmus", "build/fmus/actuator.fmu", "build/fmus/walker.fmu"], argv

    # a folder made with the broken FMUs before they were checked (every trial errored) is taken with the fixed
    # ones: none of its trials is a result, so nothing is mixed
    made = run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=broken), workers=1, trial_fn=erroring_trial,
                     progress=False)
    assert made["status"].tolist() == ["errored", "errored"]
    proc = synthetic("batch", "--trials", "2", "--workers", "1", "--policy", "zero", "--quiet", "--fmus",
                     str(fmu_dir), "--out", "b", cwd=tmp_path)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "was made with other FMUs, and none of its 2 trials has a result" in stderr
    assert pd.read_parquet(tmp_path / "b" / "summary.parquet")["status"].tolist() == ["converged", "converged"]
    # once it holds results, other FMUs are another configuration again
    with pytest.raises(ValueError, match=r"holds a batch with a different configuration \(fmu_sha256"):
        run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=broken), workers=1, trial_fn=erroring_trial,
                  progress=False)

# ---------------------------------------------------------------------------------------- case 7: smaller

def test_7_policy_files_are_checked_for_their_version_and_labels(tmp_path):
    from kneecosim.tuner.tuning import Policy

    gains = {ph: [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]] for ph in ("STF", "STE", "SWF", "SWE")}
    for extra, message in (({"version": 0}, r"version 0 is not one this kneecosim reads \(it reads version 1\)"),
                           ({"version": 2}, "version 2 is not one this kneecosim reads"),
                           ({}, "version None is not one"),
                           ({"version": 1, "state": ["dD_pct", "dP_deg"]},
                            r"state = \['dD_pct', 'dP_deg'\] must be \['dP_deg', 'dD_pct'\] \(the gains' columns\)"),
                           ({"version": 1, "action": ["dB", "dK", "dtheta_e_deg"]},
                            r"action = .* \(the gains' rows\)")):
        path = tmp_path / "p.json"
        path.write_text(json.dumps({"format": "kneecosim-policy", "gains": gains, **extra}))
        with pytest.raises(ValueError, match=f"policy file {path}: {message}"):
            Policy.load(path)
    Policy.zero().save(path)
    assert Policy.load(path).gains.shape == (4, 3, 2)  # what save writes, load reads


@pytest.mark.timeout(120)
def test_7_errors_name_the_file_and_the_thing_as_it_is(fmu_dir, tmp_path):
    # the first case in a subprocess (the exit code, nothing else on stderr), the others in this process: the same
    # path after the imports that a subprocess pays each time (cli_processes.run_in_process)
    for i, (key, value, message) in enumerate((
            ("trials", 0, "trials = 0 must be an integer in [1, 10000]"),
            ("spread", 2, "spread = 2 must be a number in [0, 1)"),
            ("compensation", "yes", "compensation = 'yes' must be true or false"),
            ("walker_parameters", 5, "walker_parameters = 5 must map names to numbers"))):
        (tmp_path / "c.json").write_text(json.dumps({key: value}))
        code, _, stderr = (run if i == 0 else run_in_process)("batch", "--config", "c.json", "--policy", "zero",
                                                              "--out", "b", cwd=tmp_path)
        assert code == 2 and last_line(stderr) == f"kneecosim batch: error: batch config file c.json {message}", stderr
    (tmp_path / "d").mkdir()
    code, _, stderr = run_in_process("batch", "--policy", "d", "--fmus", str(fmu_dir), "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == "kneecosim batch: error: policy file d is a folder, not a file"
    code, _, stderr = run_in_process("walk", "--subject", "d", "--out", "w", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == ("kneecosim walk: error: --subject d is a folder; a subject is a name "
                                               "of models/subjects or a subject file (.toml)")
    # a read-only target is refused before the training session, not after it
    code, _, stderr = run_in_process("train-policy", "--fmus", str(fmu_dir), "--out", "/proc/p.json", cwd=tmp_path)
    assert code == 2 and "cannot write into folder of the policy file /proc" in last_line(stderr), stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "d"]


@pytest.mark.timeout(60)
def test_7_the_emulator_takes_localhost_as_the_adapter_does(fmu_dir, tmp_path):
    proc = kneecosim("hil-emulator", "--host", "localhost", "--port", "0", "--fmu", str(fmu_dir / "actuator.fmu"),
                     cwd=tmp_path)
    line = proc.stdout.readline()
    code, _, stderr = stop_and_check_tree(proc)
    assert "udp://127.0.0.1:" in line and code == 143, (line, stderr)


@pytest.mark.timeout(120)
def test_7_no_device_at_all_is_exit_1_for_walk_and_tune(fmu_dir, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # a port where nothing answers
        silent.bind(("127.0.0.1", 0))
        address = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        walked = run("walk", "--cycles", "1", "--actuator", address, "--fmus", str(fmu_dir), "--out", "w",
                     cwd=tmp_path)
        # tune in this process: the walk's subprocess above is the exit code a shell sees; a second start would
        # only add its 1-1.5 s of imports (cli_processes.run_in_process)
        tuned = run_in_process("tune", "--actuator", address, "--policy", "zero", "--fmus", str(fmu_dir), "--out",
                               "t", cwd=tmp_path)
    assert walked[0] == 1 and "kneecosim walk: error: HILAdapter 'actuator': no WELCOME from" in last_line(walked[2])
    assert tuned[0] == 1, tuned[2]
    assert "kneecosim tune: error: trial faulted: hardware fault at set-up: HILAdapter 'actuator': no WELCOME" in \
        last_line(tuned[2])


@pytest.mark.timeout(60)
def test_7_a_report_of_an_all_errored_batch_prints_no_library_warnings(fmu_dir, tmp_path):
    from kneecosim.batch import run_batch
    from kneecosim.batch_config import BatchConfig

    run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=fmu_dir), workers=1, trial_fn=erroring_trial,
              progress=False)
    code, _, stderr = run("report", "b", cwd=tmp_path)
    assert code == 0 and stderr.strip().splitlines() == [
        "kneecosim report: warning: Unfinished batch: 0 of its 2 trials have a result (2 faulted or errored); the "
        "numbers below cover only the trials in the summary. Run `kneecosim batch` on this folder again to finish "
        "it."], stderr


@pytest.mark.timeout(60)
def test_7_no_policy_is_trained_into_another_folder(fmu_dir, tmp_path):
    code, _, stderr = run("batch", "--trials", "1", "--fmus", str(fmu_dir), "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == (
        f"kneecosim batch: error: no policy at build/policy.json (relative to this folder) for the FMUs in {fmu_dir}: "
        f"pass --policy FILE or --policy zero, or train one with `kneecosim train-policy --fmus {fmu_dir} --out "
        "FILE`"), stderr
    assert not [p.name for p in tmp_path.iterdir()]  # no build/, no batch folder


@pytest.mark.timeout(90)
def test_7_tune_and_batch_defaults_are_one_configuration(fmu_dir, tmp_path, monkeypatch):
    """``tune``'s default subject ``nominal`` and ``batch``'s default (no subject) are the same walker: either
    command resumes the other's folder, and nothing finished is recomputed. (The commands run in this process: what
    is tested is the folder, and three command-line starts were half of this test's time.)"""
    calls = tmp_path / "calls"
    common = ["--policy", "zero", "--fmus", str(fmu_dir), "--out", "d"]
    for argv in (["batch", "--trials", "1", "--workers", "1", "--quiet", *common], ["tune", *common],
                 ["batch", "--trials", "2", "--workers", "1", "--quiet", *common]):
        code, _, stderr = synthetic_in_process(*argv, cwd=tmp_path, monkeypatch=monkeypatch,
                                               env={CALLS_ENV: str(calls)})
        assert code == 0, (argv, stderr)
    assert calls.read_text().split() == ["0", "1"]  # trial 0 once, then only trial 1

# ---------------------------------------------------------------------------------------- walk's inputs

@pytest.mark.timeout(60)
def test_walk_checks_its_inputs_before_making_its_folder_and_leaves_no_stale_record(fmu_dir, tmp_path):
    (tmp_path / "bad.json").write_text("{")
    broken = tmp_path / "fmus"
    broken.mkdir()
    (broken / "walker.fmu").write_bytes((fmu_dir / "walker.fmu").read_bytes()[:5000])
    for i, (argv, fragment) in enumerate(((["--impedance", "bad.json"], "bad.json"),
                                          (["--subject", "nobody"], "nobody"),
                                          (["--fmus", "fmus"], "walker.fmu"))):
        # the first in a subprocess (the exit code, nothing else on stderr), the others in this process: the same
        # path after the imports a subprocess pays each time (cli_processes.run_in_process)
        code, _, stderr = (run if i == 0 else run_in_process)("walk", "--cycles", "1", *argv, "--out", "w",
                                                              cwd=tmp_path)
        assert code == 2 and fragment in last_line(stderr), stderr
        assert not (tmp_path / "w").exists(), argv
    # a plain walk into an earlier hardware walk's folder: its hardware.json is not this walk's
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "hardware.json").write_text('{"faulted": true}')
    code, _, stderr = run_in_process("walk", "--cycles", "1", "--fmus", str(fmu_dir), "--out", "w", cwd=tmp_path)
    assert code == 0, stderr
    assert not (tmp_path / "w" / "hardware.json").exists()
