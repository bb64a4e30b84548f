"""The ``kneecosim`` command line with synthetic trials, for the tests of issue 23 (``tests/test_stopping.py``):
the real CLI, its real worker processes and signals, but trials that take the time the test asks for instead of
a real trial's.

    python -c "import sys; sys.path.insert(0, TESTS); import synthetic_cli; sys.exit(synthetic_cli.main())" batch ...

The trial functions are module-level (worker processes import them by reference from this module, which they
find on the ``sys.path`` a spawned worker inherits). Their side channels are environment variables:
``$KNEECOSIM_SYNTH_CALLS`` (a file: one line per trial started, its number), ``$KNEECOSIM_SYNTH_SLOW`` (seconds a
trial other than trial 0 sleeps; unset: none), ``$KNEECOSIM_SYNTH_PAUSE`` (seconds every trial sleeps),
``$KNEECOSIM_SYNTH_GATE`` (:data:`GATE_ENV`), ``$KNEECOSIM_SYNTH_HELD`` (:data:`HELD_ENV`).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pandas as pd

from kneecosim.batch_config import TrialSpec
from kneecosim.trial import TrialResult, summarize

CALLS_ENV, SLOW_ENV, PAUSE_ENV = "KNEECOSIM_SYNTH_CALLS", "KNEECOSIM_SYNTH_SLOW", "KNEECOSIM_SYNTH_PAUSE"
GATE_ENV = "KNEECOSIM_SYNTH_GATE"
"""A file: trials other than trial 0 wait until it exists (for at most :data:`GATE_TIMEOUT_S`, then raise), so that a
test holds a command busy exactly as long as it needs to instead of for a guessed time."""
GATE_TIMEOUT_S = 60.0
HELD_ENV = "KNEECOSIM_SYNTH_HELD"
"""Set: the trials ran on a bench (a hardware record) on which this fraction of the steps were held replies."""


def _result(spec: TrialSpec) -> TrialResult:
    rows = [dict(k=k, phase=ph, peak_prosthesis_deg=20.0, peak_target_deg=20.0, duration_prosthesis_s=0.3,
                 duration_target_s=0.3, error_peak_deg=1.0 / (k + 1), error_duration_pct=0.5, dK=0.0, dB=0.0,
                 dtheta_e=0.0, K=100.0, B=2.0, theta_e=5.0, cost=1.0)
            for k in range(12) for ph in ("STF", "STE", "SWF", "SWE")]
    df = pd.DataFrame(rows)
    hardware = None
    if os.environ.get(HELD_ENV):
        from kneecosim.cosim.hardware import link_warnings

        sent = 10_000
        hardware = {"counters": {"sent": sent, "held_steps": round(float(os.environ[HELD_ENV]) * sent)},
                    "faulted": False, "fault_reason": None, "fault_time": None,
                    "pacer": {"steps": sent, "overruns": 0, "overrun_rate": 0.0, "max_lateness_s": 0.0}}
        hardware["degraded"] = link_warnings(hardware)
    return TrialResult(df, summarize(df, spec.trial, spec.seed, "converged", "synthetic", 12, 14), [],
                       hardware=hardware)


def synthetic_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Converged; trial 0 at once, the others after ``$KNEECOSIM_SYNTH_SLOW`` seconds and once the gate file is there
    (each start logged)."""
    if os.environ.get(CALLS_ENV):
        with open(os.environ[CALLS_ENV], "a") as fh:
            fh.write(f"{spec.trial}\n")
    time.sleep(float(os.environ.get(PAUSE_ENV) or 0))
    if spec.trial > 0:
        time.sleep(float(os.environ.get(SLOW_ENV) or 0))
        if os.environ.get(GATE_ENV):
            deadline = time.monotonic() + GATE_TIMEOUT_S
            while not Path(os.environ[GATE_ENV]).exists():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"gate {os.environ[GATE_ENV]} not opened within {GATE_TIMEOUT_S:g} s")
                time.sleep(0.01)
    return _result(spec)


def synthetic_comparison_trial(tuner: str, fmu_dir: Path, spec: TrialSpec, **kwargs: object) -> TrialResult:
    """:func:`synthetic_trial` in the place of :func:`kneecosim.compare.comparison_trial`."""
    return synthetic_trial(fmu_dir, spec)


def main(argv: list[str] | None = None) -> int:
    """``kneecosim`` with the synthetic trials in the place of the real ones (batch, tune, compare)."""
    import kneecosim.batch
    import kneecosim.cli
    import kneecosim.compare

    kneecosim.batch.tuning_trial = synthetic_trial
    kneecosim.batch.verbose_tuning_trial = synthetic_trial
    kneecosim.compare.comparison_trial = synthetic_comparison_trial
    return kneecosim.cli.main(sys.argv[1:] if argv is None else argv)
