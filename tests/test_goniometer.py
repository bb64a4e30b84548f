"""The goniometer component against closed-form expectations: its sample rate and zero-order hold in
the co-simulation master, the mean (offset) and SD (noise) of its error, its resolution, its seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.cosim.goniometer import Goniometer, GoniometerSettings, samples
from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System

BASE = 1e-3


def _record(settings: GoniometerSettings, angle, t_end: float) -> dict[str, np.ndarray]:
    """The goniometer on a 1 kHz source ``angle(t)`` [rad], recorded at every base step."""
    system = System(BASE)
    # The goniometer before its source, as before the walker in the trial's system: it samples the
    # source's output at the start of its step, angle(t).
    system.add(Goniometer("gonio", settings), step=settings.period_s)
    system.add(FunctionComponent("source", lambda t, h, u: [angle(t + h)], inputs=(), outputs=("angle",),
                                 output_start=(angle(0.0),)))
    system.connect("source.angle -> gonio.true_angle")
    rec = Recorder(["source.angle", "gonio.angle", "gonio.sample_time"], capacity=int(t_end / BASE) + 2)
    ex = Execution(system)
    ex.add_observer(rec)
    ex.initialize()
    ex.run_until(t_end)
    return {"time": rec.time, **{s: rec.column(s) for s in rec.signals}}


def test_samples_at_the_sample_rate_and_holds_between_them():
    settings = GoniometerSettings(sample_rate_hz=100.0, noise_sd_deg=0.0, offset_deg=0.0)
    wave = lambda t: 0.5 * math.sin(2 * math.pi * 1.3 * t)  # noqa: E731
    rec = _record(settings, wave, 1.0)
    t, y = samples(rec["gonio.sample_time"], rec["gonio.angle"])
    assert np.allclose(np.diff(t), 0.01, atol=1e-12) and t[0] == pytest.approx(0.0)
    assert t.size == 100
    # Without errors each sample is the true angle at its own time ...
    assert np.allclose(y, [wave(ti) for ti in t], atol=1e-12)
    # ... and it is held until the next sample (zero-order hold): 10 equal 1 kHz rows per sample.
    held = rec["gonio.angle"][1:]
    assert np.all(held.reshape(-1, 10) == held.reshape(-1, 10)[:, :1])


def test_noise_sd_offset_mean_and_quantization():
    n = 20_000
    g = Goniometer(settings=GoniometerSettings(noise_sd_deg=0.8, offset_deg=1.5, seed=3))
    g.setup(0.0, {})
    err = np.degrees([g.measure(math.radians(20.0)) for _ in range(n)]) - 20.0
    # Mean within 4 standard errors of the offset; SD within 4 standard errors (SD/sqrt(2n)) of the noise.
    assert abs(err.mean() - 1.5) < 4 * 0.8 / math.sqrt(n)
    assert abs(err.std(ddof=1) - 0.8) < 4 * 0.8 / math.sqrt(2 * n)
    q = Goniometer(settings=GoniometerSettings(noise_sd_deg=0.3, offset_deg=0.0, quantization_deg=0.25))
    q.setup(0.0, {})
    deg = np.degrees([q.measure(math.radians(10.1)) for _ in range(2000)])
    assert np.allclose(deg / 0.25, np.round(deg / 0.25), atol=1e-9)
    assert abs(deg.mean() - 10.1) < 0.05  # quantization of a noisy signal is unbiased on average


def test_same_seed_same_samples_and_setup_restarts_the_noise():
    def draw(seed: int) -> list[float]:
        g = Goniometer(settings=GoniometerSettings(seed=seed))
        g.setup(0.0, {})
        first = [g.measure(0.1) for _ in range(5)]
        g.setup(0.0, {})
        assert [g.measure(0.1) for _ in range(5)] == first
        return first

    assert draw(4) == draw(4) and draw(4) != draw(5)


@pytest.mark.parametrize("field, value, allowed", [
    ("sample_rate_hz", 0.0, "(0, 10000]"), ("noise_sd_deg", -0.1, ">= 0"), ("offset_deg", float("nan"), "finite"),
    ("quantization_deg", 20.0, "[0, 10]"), ("seed", -1, ">= 0"), ("offset_deg", 45.0, "[-30, 30] deg"),
])
def test_bad_settings_are_errors_naming_the_setting(field, value, allowed):
    with pytest.raises(ValueError, match=rf"goniometer {field} = .*{allowed.replace('(', '.').replace('[', '.')}"):
        GoniometerSettings(**{field: value})
