"""Virtual subjects (issue 7): anthropometry by dynamic similarity, stride noise, co-adaptation, treadmill.

Each subject walks 200 cycles at the nominal prosthesis; without its adaptation the intact knee stays
within its stride-to-stride noise over those 200 cycles (the moving target comes from the law, not from
drift in the simulation); with it, AB1's intact stance flexion rises and AB2's falls; a treadmill walk is
the overground walk seen from the belt (Galilean invariance), and the human keeps its place on the belt.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.models import subjects
from kneecosim.models.human_controller import PARAMETERS
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import read_subject, similarity_factor, subject_names, unit_dimension
from kneecosim.tuner.features import heel_strike_times
from kneecosim.walk import walk, walker_mass

DEFAULTS = {p.name: p.default for p in PARAMETERS}
SETTLE = 10  # cycles of start-up transient left out of the statistics


def intact(gait, what: str = "peak", phase: str = "STF") -> np.ndarray:
    col = f"intact_{what}_{phase}_deg" if what == "peak" else f"intact_duration_{phase}_s"
    return gait[col].to_numpy()[SETTLE:]


# --------------------------------------------------------------------------- files and scaling


@pytest.mark.parametrize("unit, dim", [
    ("N.m/rad", (1, 2, -2)), ("N.m.s/rad", (1, 2, -1)), ("N.m/(m/s)", (1, 1, -1)), ("rad/(m/s)", (0, -1, 1)),
    ("kg.m2", (1, 2, 0)), ("1/stride", (0, 0, 0)), ("m/s", (0, 1, -1)), ("N", (1, 1, -2)), ("1/s", (0, 0, -1)),
])
def test_unit_dimensions(unit, dim):
    assert unit_dimension(unit) == dim


def test_unknown_unit_is_an_error_naming_it():
    with pytest.raises(ValueError, match="furlong"):
        unit_dimension("furlong/s")


def test_dynamic_similarity_keeps_froude_number_and_body_weight_ratios():
    fm, fh = 1.2, 1.1
    # speed² / (g L) is invariant, and so is a torque per (m g L) and a time per √(L/g).
    assert similarity_factor("m/s", fm, fh) ** 2 / fh == pytest.approx(1.0)
    assert similarity_factor("N.m", fm, fh) / (fm * fh) == pytest.approx(1.0)
    assert similarity_factor("s", fm, fh) == pytest.approx(math.sqrt(fh))
    assert similarity_factor("rad", fm, fh) == 1.0


def test_subject_files_and_their_anthropometry():
    names = subject_names()
    assert {"nominal", "AB1", "AB2", "transfer"} <= set(names)
    assert "transfer" not in subjects.tuning_subjects()
    assert read_subject("nominal").parameters == {}
    ab1 = read_subject("AB1")
    assert ab1.description and ab1.adapts and ab1.parameters["adapt_sign"] == 1.0
    assert read_subject("AB2").parameters["adapt_sign"] == -1.0
    assert not read_subject("nominal").adapts
    # The body comes from Winter's table at the subject's size, the controller from similarity.
    assert walker_mass(dict(ab1.parameters)) == pytest.approx(ab1.mass, abs=1e-3)
    fm, fh = ab1.mass / 73.0, ab1.height / 1.75
    p = ab1.parameters
    assert p["knee_l_K_STF"] == pytest.approx(DEFAULTS["knee_l_K_STF"] * fm * fh)
    assert p["knee_l_B_SWF"] == pytest.approx(DEFAULTS["knee_l_B_SWF"] * fm * fh**1.5)
    assert p["knee_l_theta_e_STF"] == pytest.approx(DEFAULTS["knee_l_theta_e_STF"])
    assert p["v_target"] == pytest.approx(DEFAULTS["v_target"] * math.sqrt(fh))
    assert p["grf_on"] == pytest.approx(DEFAULTS["grf_on"] * fm)
    assert p["knee_r_parent_y"] == pytest.approx(-0.245 * ab1.height, abs=1e-4)  # thigh: (0.530-0.285) H


@pytest.mark.parametrize("text, match", [
    ('speed = 1.0\nheight = 2.0', "unknown keys"),
    ('speed = 1.0\n[parameters]\nknee_l_K_STFF = 1.0', "not walker FMU parameters"),
    ('speed = 1.0\n[parameters]\nadapt_sign = 3.0', r"adapt_sign = 3.0 must be a number in \[-1.0, 1.0\]"),
    ('speed = "fast"', "speed = 'fast'"),
    ('speed = 1.0\n[anthropometry]\nmass = 300.0', r"anthropometry.mass = 300.0 must be a number in \[30.0, 150.0\]"),
    ('speed = 1.0\n[anthropometry]\nwaist = 1.0', "anthropometry keys"),
])
def test_bad_subject_files_are_clear_errors(tmp_path, monkeypatch, text, match):
    monkeypatch.setattr(subjects, "SUBJECT_DIR", tmp_path)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ValueError, match=match):
        read_subject("bad")
    with pytest.raises(ValueError, match="no virtual subject 'nobody'; subjects are \\['bad'\\]"):
        read_subject("nobody")


# --------------------------------------------------------------------------- walking


@pytest.fixture(scope="module")
def walks(fmu_dir):
    """200 cycles of every subject at the nominal prosthesis, and of AB1 with its adaptation off."""
    out = {name: walk(fmu_dir, cycles=200, walker_parameters=dict(read_subject(name).parameters))
           for name in subject_names()}
    frozen = dict(read_subject("AB1").parameters) | {"adapt_rate": 0.0}
    out["AB1-frozen"] = walk(fmu_dir, cycles=200, walker_parameters=frozen)
    return out


@pytest.mark.acceptance
@pytest.mark.parametrize("name", ["nominal", "AB1", "AB2", "transfer"])
def test_every_subject_walks_200_cycles_at_its_speed(walks, name):
    w, subject = walks[name], read_subject(name)
    assert w.fallen_at is None
    assert len(w.gait) >= 200
    speed = w.gait["speed_mps"].to_numpy()[SETTLE:]
    assert abs(speed.mean() - subject.speed) < 0.03, f"{name}: {speed.mean():.3f} m/s, file says {subject.speed}"
    for side in ("prosthesis", "intact"):
        stf, ste, swf, swe = (w.gait[f"{side}_peak_{ph}_deg"].to_numpy()[SETTLE:] for ph in PHASES)
        assert np.all(np.isfinite(stf + ste + swf + swe))
        assert np.all((stf > 5) & (stf < 30)) and np.all((swf > 40) & (swf < 70)), name
        assert np.all(ste < stf) and np.all(swe < swf)
    print(f"\n{name}: {speed.mean():.3f} m/s, peak foot force {w.gait['peak_grf_bw'].max():.2f} BW")
    assert w.gait["peak_grf_bw"].to_numpy()[SETTLE:].max() < 3.2


@pytest.mark.acceptance
def test_stride_noise_gives_human_variability(walks):
    """The noisy subjects vary from stride to stride as healthy adults do (knee peaks ~1–2° SD, stride
    time a few %), the noise-free nominal subject does not vary at all."""
    quiet = intact(walks["nominal"].gait)
    noisy = intact(walks["AB1-frozen"].gait)
    assert quiet.std() < 0.1
    assert 0.8 < noisy.std() < 2.5
    cv = walks["AB1-frozen"].gait["duration_s"].to_numpy()[SETTLE:]
    assert 0.003 < cv.std() / cv.mean() < 0.05


@pytest.mark.acceptance
def test_without_adaptation_the_intact_knee_stays_within_its_stride_noise(walks):
    """Adaptation off: over 200 cycles the intact knee's features do not drift: the means of the first and
    the last 60 cycles agree within 3 standard errors of their difference, for every phase's peak and
    duration, and the intact profile's STF equilibrium offset stays exactly 0."""
    g = walks["AB1-frozen"].gait
    for ph in PHASES:
        for what in ("peak", "duration"):
            x = intact(g, what, ph)
            first, last = x[:60], x[-60:]
            se = math.sqrt(first.var(ddof=1) / first.size + last.var(ddof=1) / last.size)
            assert abs(last.mean() - first.mean()) <= 3 * se + 1e-9, (ph, what, first.mean(), last.mean(), se)
    assert np.all(walks["AB1-frozen"].timeseries["walker.adapt_theta_e"].to_numpy() == 0.0)


def intact_profiles(ts, points: int = 101) -> np.ndarray:
    """The intact knee over each of its gait cycles (heel strike to heel strike of the left foot) [deg]."""
    t = ts["time"].to_numpy()
    strikes = heel_strike_times(t, ts["walker.grf_l_y"].to_numpy(), DEFAULTS["grf_on"])
    knee = np.degrees(ts["walker.knee_l"].to_numpy())
    grid = np.linspace(0.0, 1.0, points)
    return np.array([np.interp(a + grid * (b - a), t, knee) for a, b in zip(strikes[:-1], strikes[1:], strict=True)])


@pytest.mark.acceptance
def test_without_adaptation_the_whole_intact_profile_stays_within_its_noise(walks):
    """Point by point over the gait cycle, the mean intact profile of the last 60 cycles equals that of
    the first 60 (after the start-up) within 4 standard errors; with the adaptation on, AB1's differs."""
    for name, drifts in (("AB1-frozen", False), ("AB1", True)):
        prof = intact_profiles(walks[name].timeseries)[SETTLE:]
        assert prof.shape[0] >= 180
        first, last = prof[:60], prof[-60:]
        se = np.sqrt(first.var(axis=0, ddof=1) / 60 + last.var(axis=0, ddof=1) / 60)
        z = np.abs(last.mean(axis=0) - first.mean(axis=0)) / np.maximum(se, 1e-9)
        print(f"\n{name}: largest profile change {z.max():.1f} standard errors "
              f"({np.abs(last.mean(axis=0) - first.mean(axis=0)).max():.2f} deg)")
        assert (z.max() > 4.0) == drifts


@pytest.mark.acceptance
def test_adaptation_moves_the_intact_stance_flexion_in_the_subjects_direction(walks):
    """AB1's intact stance flexion grows, AB2's shrinks, by several degrees, and the adapted offset stays
    within its stated size."""
    for name, sign in (("AB1", 1.0), ("AB2", -1.0)):
        x = intact(walks[name].gait)
        change = x[-20:].mean() - x[:20].mean()
        offset = walks[name].timeseries["walker.adapt_theta_e"].to_numpy()
        size = read_subject(name).parameters["adapt_max"]
        print(f"\n{name}: intact STF peak {x[:20].mean():.1f} -> {x[-20:].mean():.1f} deg; "
              f"theta_e offset {np.degrees(offset[-1]):.2f} deg")
        assert sign * change > 2.0
        assert np.all(sign * offset >= 0.0) and np.all(np.abs(offset) <= size + 1e-12)
        assert abs(offset[-1]) > 0.5 * size


def test_stride_noise_is_reproducible_from_its_seed(fmu_dir):
    p = dict(read_subject("AB2").parameters) | {"adapt_rate": 0.0}
    a = walk(fmu_dir, cycles=8, walker_parameters=p).timeseries["walker.knee_l"].to_numpy()
    b = walk(fmu_dir, cycles=8, walker_parameters=p).timeseries["walker.knee_l"].to_numpy()
    c = walk(fmu_dir, cycles=8, walker_parameters=p | {"noise_seed": 99.0}).timeseries["walker.knee_l"].to_numpy()
    n = min(a.size, c.size)
    assert np.array_equal(a, b)
    assert np.abs(a[:n] - c[:n]).max() > np.radians(0.5)


# --------------------------------------------------------------------------- treadmill


def test_treadmill_walk_is_the_overground_walk_seen_from_the_belt(fmu_dir):
    """Galilean invariance: with the place-keeping off, a walk on a belt at 1 m/s is the overground walk
    moved back by 1 m/s, to rounding: the moving floor of the contact model is exact."""
    ground = walk(fmu_dir, cycles=4).timeseries
    belt = walk(fmu_dir, cycles=4, walker_parameters={"treadmill_speed": 1.0,
                                                      "treadmill_position_gain": 0.0}).timeseries
    n = min(len(ground), len(belt))
    t = ground["time"].to_numpy()[:n]
    x_ground = ground["walker.pelvis_tx"].to_numpy()[:n]
    x_belt = belt["walker.pelvis_tx"].to_numpy()[:n] + 1.0 * t
    assert np.abs(x_ground - x_belt).max() < 1e-9
    for c in ("walker.knee_r", "walker.knee_l", "walker.grf_r_y", "walker.grf_l_x"):
        scale = max(1.0, np.abs(ground[c].to_numpy()).max())
        assert np.abs(ground[c].to_numpy()[:n] - belt[c].to_numpy()[:n]).max() < 1e-9 * scale, c
    # And it is not trivially so: the pelvis does move 1 m/s less in the lab.
    assert abs((x_ground[-1] - x_ground[0]) - (belt["walker.pelvis_tx"].iloc[n - 1] - belt["walker.pelvis_tx"].iloc[0])
               - 1.0 * (t[-1] - t[0])) < 1e-6


# 100-cycle walks (the place kept over a long walk): the acceptance tier; make test walks the treadmill in
# test_treadmill_walk_is_the_overground_walk_seen_from_the_belt and test_kneecosim_walk_a_subject_on_a_treadmill
@pytest.mark.acceptance
@pytest.mark.parametrize("name", ["AB1", "AB2"])
def test_on_a_treadmill_at_its_speed_the_subject_keeps_its_place(fmu_dir, name):
    s = read_subject(name)
    w = walk(fmu_dir, cycles=100, walker_parameters=dict(s.parameters) | {"treadmill_speed": s.speed})
    assert w.fallen_at is None
    x = w.timeseries["walker.pelvis_tx"].to_numpy()
    assert np.abs(x).max() < 0.5  # a treadmill is about 1.5 m long
    speed = w.gait["speed_mps"].to_numpy()[SETTLE:]
    assert abs(speed.mean() - s.speed) < 0.03  # over the belt


def test_kneecosim_walk_a_subject_on_a_treadmill(fmu_dir, tmp_path, capsys):
    from kneecosim.cli import main

    out = tmp_path / "walk"
    assert main(["walk", "--subject", "AB2", "--treadmill-speed", "0.98", "--cycles", "12", "--fmus", str(fmu_dir),
                 "--out", str(out)]) == 0
    import pandas as pd

    gait = pd.read_parquet(out / "gait.parquet")
    assert len(gait) >= 12
    assert abs(gait["speed_mps"].iloc[SETTLE:].mean() - 0.98) < 0.05  # over the belt
    ts = pd.read_parquet(out / "timeseries.parquet")
    assert np.abs(ts["walker.pelvis_tx"]).max() < 0.5  # in the lab: kept its place on the belt
    assert main(["walk", "--subject", "nobody", "--cycles", "2", "--fmus", str(fmu_dir), "--out", str(out)]) == 2
    assert "no virtual subject 'nobody'" in capsys.readouterr().err
