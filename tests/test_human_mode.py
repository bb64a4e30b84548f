"""The human-experiment mode: the treadmill and subject settings, the goniometer-measured intact
features against the simulation's own (in the full co-simulation), the Fig. 4 helpers, and
``kneecosim tune --mode human`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneecosim.cli import main
from kneecosim.cosim.goniometer import GoniometerSettings
from kneecosim.human_mode import (
    DEFAULT_SPEED_M_S,
    HUMAN_TUNING,
    GoniometerIntact,
    HumanProtocol,
    subject_speed,
    treadmill_parameters,
)
from kneecosim.models.phases import PHASES
from kneecosim.report_human import error_table, profile_blocks
from kneecosim.trial import GaitCycles, TrialResult, knee_cycles
from kneecosim.trial_store import read_trial, trial_path
from kneecosim.tuner.impedance import nominal_impedance
from kneecosim.tuner.tuning import Policy


def test_the_protocol_is_the_papers():
    p = HumanProtocol()
    t = p.tuning
    assert (t.tol_peak_deg, t.tol_duration_pct, t.required, t.window, t.cycles_per_update) == (2.0, 3.0, 8, 10, 4)
    assert p.goniometer.sample_rate_hz == 100.0 and p.treadmill_speed == DEFAULT_SPEED_M_S
    with pytest.raises(ValueError, match=r"treadmill speed = -0.5 must be a finite number >= 0"):
        HumanProtocol(treadmill_speed=-0.5)
    with pytest.raises(ValueError, match=r"smoothing_s = 1.0 must be a number in \[0, 0.2\]"):
        HumanProtocol(smoothing_s=1.0)


def test_treadmill_speed_is_a_walker_parameter_only_where_the_fmu_has_one():
    assert treadmill_parameters(0.65, {"treadmill_speed", "v_target"}) == {"treadmill_speed": 0.65}
    assert treadmill_parameters(0.0, {"treadmill_speed"}) == {"treadmill_speed": 0.0}
    assert treadmill_parameters(0.0, {"v_target"}) == {}  # overground needs no moving ground
    with pytest.raises(ValueError, match=r"treadmill speed 0.7 m/s asked of a walker FMU without a 'treadmill_speed'"):
        treadmill_parameters(0.7, {"v_target"})


def test_subject_speed_defaults_and_unknown_subjects():
    assert subject_speed("nominal") == DEFAULT_SPEED_M_S
    with pytest.raises(ValueError, match=r"no virtual subject 'AB9'"):
        subject_speed("AB9")


def _intact_both_ways(fmu_dir: Path, settings: GoniometerSettings, cycles: int = 10):
    """The intact knee's cycles of one walk, from the simulation's FSM observer on the true angle and
    from the goniometer with the intact foot's load, matched by heel strike."""
    gi = GoniometerIntact(settings)
    gc = GaitCycles(fmu_dir, nominal_impedance(), intact=gi)
    try:
        gc.warm_up()
        for _ in range(cycles):
            gc.next_cycle()
        rec = gc.recorder
        col = {s: rec.column(s) for s in gc.signals} | {"time": rec.time}
        sim, human = knee_cycles(col, gc.controller.thresholds)[1], gi.cycles(col)
    finally:
        gc.close()
    pairs = [(s, h) for s in sim for h in human if abs(h.start_s - s.start_s) < 0.01]
    assert len(pairs) >= cycles - 1, f"only {len(pairs)} of {len(sim)} intact cycles matched"
    dp = np.array([np.subtract(h.peak_deg, s.peak_deg) for s, h in pairs])
    dd = np.array([np.subtract(h.phase_duration_s, s.phase_duration_s) / s.duration_s * 100 for s, h in pairs])
    return dp, dd


def test_human_features_agree_with_the_simulations_within_the_goniometers_error(fmu_dir):
    # An ideal goniometer: only the 100 Hz sampling differs from the 1 kHz truth. A peak is missed by
    # at most the curvature over half a sample, and each phase boundary moves by at most one sample
    # (10 ms, 0.9 % of the 1.1 s cycle).
    dp, dd = _intact_both_ways(fmu_dir, GoniometerSettings(noise_sd_deg=0.0, offset_deg=0.0))
    assert np.abs(dp).max() < 0.2 and np.abs(dd).max() < 1.0
    # The default goniometer (offset 1°, noise 0.5°): each feature angle is off by the offset plus the
    # noise of the sample at the extremum (a maximum picks the highest of the noisy samples near the
    # peak, a minimum the lowest: within 3 SD); durations stay well within the 3 % tolerance.
    g = GoniometerSettings()
    dp, dd = _intact_both_ways(fmu_dir, g)
    assert np.abs(dp - g.offset_deg).max() < 3 * g.noise_sd_deg
    bias = dp.mean(axis=0) - g.offset_deg
    assert np.all(bias[[0, 2]] > 0) and np.all(bias[[1, 3]] < 0)  # max features biased up, min down
    assert np.abs(bias).max() < 2 * g.noise_sd_deg
    assert np.abs(dd).max() < HUMAN_TUNING.tol_duration_pct and np.abs(dd.mean(axis=0)).max() < 1.0


def test_profiles_are_averaged_in_blocks_of_ten_updates():
    profiles = [{"k": k, "knee_r_deg": np.full(3, float(k)), "knee_l_deg": np.full(3, -float(k))} for k in range(23)]
    blocks = profile_blocks(profiles[::-1])  # order does not matter
    assert [b[0] for b in blocks] == [(0, 9), (10, 19), (20, 22)]
    assert np.allclose(blocks[0][1], 4.5) and np.allclose(blocks[1][2], -14.5) and np.allclose(blocks[2][1], 21.0)
    with pytest.raises(ValueError, match="profile block = 0"):
        profile_blocks(profiles, 0)


def test_error_table_first_and_last_updates():
    rows = [{"k": k, "phase": ph, "error_peak_deg": 10.0 - k if ph == "STE" else 0.5, "error_duration_pct": 1.0}
            for k in range(25) for ph in PHASES]
    table = error_table(pd.DataFrame(rows)).set_index(["phase", "error"])
    ste = table.loc[("STE", "peak [deg]")]
    assert ste["k=0"] == 10.0 and ste["mean first 10"] == pytest.approx(5.5)
    assert ste["mean last 10"] == pytest.approx(np.mean(10.0 - np.arange(15, 25)))
    assert ste["RMSE last 10"] == pytest.approx(np.sqrt(np.mean((10.0 - np.arange(15, 25)) ** 2)))
    assert table.loc[("SWF", "duration [%]"), "RMSE first 10"] == pytest.approx(1.0)


def test_tune_human_mode_end_to_end(fmu_dir, tmp_path, capsys):
    policy = tmp_path / "policy.json"
    Policy(np.zeros((4, 3, 2))).save(policy)
    out = tmp_path / "human"
    code = main(["tune", "--mode", "human", "--subject", "nominal", "--treadmill-speed", "0", "--seed", "2",
                 "--max-updates", "10", "--policy", str(policy), "--fmus", str(fmu_dir), "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    result: TrialResult = read_trial(trial_path(out, 0))
    assert result.summary["status"] in ("converged", "failed"), result.summary["reason"]
    updates = result.updates
    n = updates["k"].nunique()
    assert 1 <= n <= 10 and len(updates) == 4 * n
    # One update per 4 gait cycles (after the 2 warm-up strikes), a profile at every update.
    assert result.summary["gait_cycles"] >= 4 * n
    assert [p["k"] for p in result.profiles] == list(range(n))
    config = json.loads((out / "config.json").read_text())
    assert config["tuning"]["tol_peak_deg"] == 2.0 and config["tuning"]["cycles_per_update"] == 4
    protocol = json.loads((out / "human_protocol.json").read_text())
    assert protocol["subject"] == "nominal" and protocol["treadmill_speed"] == 0.0
    assert protocol["goniometer"]["sample_rate_hz"] == 100.0
    assert (out / "fig_human.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "human_report.md").read_text()
    assert "| STE | peak [deg] |" in report and "fig_human.png" in report
    assert "human mode, subject nominal, treadmill 0 m/s" in text


def test_tune_rejects_a_bad_mode_and_an_unknown_subject(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tune", "--mode", "lab", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "invalid choice: 'lab'" in capsys.readouterr().err
    assert main(["tune", "--mode", "human", "--subject", "AB9", "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "no virtual subject 'AB9'" in err and "nominal" in err
    assert not (tmp_path / "y").exists()
    assert main(["tune", "--treadmill-speed", "0.7", "--out", str(tmp_path / "z")]) == 2
    assert "--treadmill-speed and --max-updates belong to --mode human" in capsys.readouterr().err
