"""Co-adaptation under tuning (issue 7): in the human-experiment mode (treadmill, goniometer, 4 cycles per
update, 2° and 3 %), AB1's intact stance flexion rises and AB2's falls while the tuner still converges;
a subject without the adaptation law keeps its intact stance flexion.

The intact knee's stance-flexion peak is read from the goniometer profiles the trial keeps at every
update (the first 30 % of the intact cycle), i.e. as the tuner sees it.
"""

from __future__ import annotations

import numpy as np
import pytest

from kneecosim.cli import main
from kneecosim.trial_store import read_trial, trial_path
from kneecosim.tuner.tuning import Policy

RISE_DEG = 2.0
"""The stated size of the co-adaptation: the intact stance-flexion peak moves by at least this much [deg]
between the first 3 and the last 5 updates (measured: AB1 +2.3 to +4.7°, AB2 −5.1 to −6.3° on seeds 0–4)."""


pytestmark = pytest.mark.acceptance


SLOW_POLICY = 0.3
"""Factor on the transferred gains: the trained policy mirrors the knee within about 10 updates, before
the human has adapted much; a tuner this much slower (as the paper's, about 20 updates) lets the
co-adaptation play out while it converges."""


@pytest.fixture(scope="module")
def human_trials(fmu_dir, policy_file, tmp_path_factory):
    out = {}
    slow = tmp_path_factory.mktemp("policy") / "slow.json"
    Policy(Policy.load(policy_file).gains * SLOW_POLICY).save(slow)
    for subject in ("AB1", "AB2", "nominal"):
        folder = tmp_path_factory.mktemp(f"human-{subject}")
        code = main(["tune", "--mode", "human", "--subject", subject, "--seed", "0", "--policy", str(slow),
                     "--fmus", str(fmu_dir), "--out", str(folder)])
        assert code == 0
        out[subject] = read_trial(trial_path(folder, 0))
    return out


def stance_flexion_change(result) -> tuple[float, float, float]:
    peaks = np.array([np.max(p["knee_l_deg"][:30]) for p in result.profiles])
    return float(peaks[:3].mean()), float(peaks[-5:].mean()), float(peaks[-5:].mean() - peaks[:3].mean())


@pytest.mark.parametrize("subject, sign", [("AB1", 1.0), ("AB2", -1.0)])
def test_the_intact_knee_co_adapts_while_the_tuner_converges(human_trials, subject, sign):
    r = human_trials[subject]
    assert r.summary["status"] == "converged", r.summary["reason"]
    u = r.updates
    ste = u[u.phase == "STE"].error_peak_deg.to_numpy()
    # The paper's start (STE peak error about 10°) and its end (about 0°).
    assert ste[0] > 5.0 and abs(ste[-10:].mean()) < 1.5
    first, last, change = stance_flexion_change(r)
    print(f"\n{subject}: converged after {r.summary['updates_to_converge']} updates; STE peak error "
          f"{ste[0]:.1f} -> {ste[-10:].mean():.2f} deg; intact STF peak {first:.1f} -> {last:.1f} deg")
    assert sign * change >= RISE_DEG
    # The prosthesis followed the moving target: its STF peak ends within the tolerance of the intact one.
    stf = u[u.phase == "STF"].error_peak_deg.to_numpy()
    assert abs(stf[-10:].mean()) <= 2.0


def test_without_the_adaptation_law_the_intact_stance_flexion_holds(human_trials):
    r = human_trials["nominal"]
    assert r.summary["status"] == "converged", r.summary["reason"]
    _, _, change = stance_flexion_change(r)
    assert abs(change) < 1.0
