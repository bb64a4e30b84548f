"""The wrapper's ``kneecosim_step`` (SetReal + DoStep + GetReal in one foreign call) against the three calls.

Oracle: the three standard FMI calls on another instance of the same FMU file (the same C computation),
and an FMU built from the same wrapper with the extension cut out (what a third-party FMU looks like to
:class:`kneecosim.cosim.fmu_component.FMUComponent`). Every comparison is bit for bit.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from fmu_test_models import blowup_spec, oscillator_spec

import kneecosim.cosim.master as master
import kneecosim.fmus.build as fb
from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.recorder import Recorder
from kneecosim.prosthesis_system import build_prosthesis_system
from kneecosim.tuner.fsm import ProsthesisController
from kneecosim.walk import RECORDED

H = 1e-3


def knee_torques(n: int) -> np.ndarray:
    """A swing plus a square wave [N·m]: every step gets a different input."""
    k = np.arange(n)
    return 30.0 * np.sin(2 * np.pi * 2.0 * k * H) + np.where((k // 20) % 2 == 0, 10.0, -10.0)


def three_calls(c: FMUComponent, u: np.ndarray | None, t: float, h: float) -> np.ndarray:
    if u is not None:
        c.set_inputs(u)
    c.step(t, h)
    return c.get_outputs()


@pytest.fixture(scope="module")
def walker_fmu(fmu_dir: Path) -> Path:
    return fmu_dir / "walker.fmu"


@pytest.fixture(scope="module")
def test_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fused")
    return {s.name: fb.build(s, out).path for s in (oscillator_spec(), blowup_spec())}


@pytest.fixture(scope="module")
def without_extension(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The oscillator FMU built without ``kneecosim_step`` (the wrapper compiled with
    ``-DKNEECOSIM_NO_FUSED_STEP``; otherwise the same)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(fb, "CFLAGS", (*fb.CFLAGS, "-DKNEECOSIM_NO_FUSED_STEP"))
    try:
        return fb.build(oscillator_spec(), tmp_path_factory.mktemp("plain")).path
    finally:
        mp.undo()


def test_fused_step_is_bit_identical_to_the_three_calls_on_the_walker(walker_fmu: Path) -> None:
    knee = knee_torques(1500)
    fused, plain = FMUComponent(walker_fmu, "walker"), FMUComponent(walker_fmu, "walker")
    try:
        for c in (fused, plain):
            c.setup(0.0, {"human_control": 0.0})
        assert fused.has_fused_step
        ya, yb = [plain.get_outputs().copy()], [fused.get_outputs().copy()]
        for k, tau in enumerate(knee):
            u = np.array([tau])
            ya.append(three_calls(plain, u, k * H, H).copy())
            # every other step through the shared input buffer, the rest from a fresh array
            if k % 2:
                fused.input_buffer[0] = tau
                u = fused.input_buffer
            y = fused.step_io(u, k * H, H)
            assert y is fused.get_outputs()  # the same view as get_outputs returns
            yb.append(y.copy())
            if k % 100 == 99:  # a step without setting inputs keeps the last ones
                ya.append(three_calls(plain, None, (k + 0.5) * H, H / 2).copy())
                yb.append(fused.step_io(None, (k + 0.5) * H, H / 2).copy())
        a, b = np.array(ya), np.array(yb)
        assert np.array_equal(a, b)
        assert np.all(np.isfinite(a)) and not np.array_equal(a[1], a[-1])
        assert fused.time == plain.time
    finally:
        fused.close()
        plain.close()


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_an_execution_through_step_io_equals_one_through_the_three_calls(fmu_dir: Path, algorithm: str,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The prosthesis system (two FMUs, two Python controllers): the master's fused plan (every component
    through its step_io: the FMUs' one foreign call, the controllers' one Python call) against its
    three-call plan, every recorded signal at every step."""

    def run() -> tuple[np.ndarray, list[bool], list[bool]]:
        system = build_prosthesis_system(fmu_dir, ProsthesisController("controller"))
        with system:
            ex = Execution(system, algorithm=algorithm)
            rec = Recorder(RECORDED)
            ex.add_observer(rec)
            ex.initialize()
            ex.run_until(0.6)
            fused = [s.step_io is not None for s in ex._slots]
            kinds = [isinstance(m.component, FMUComponent | ProsthesisController) for m in system.members]
            return rec.to_dataframe().to_numpy(), fused, kinds

    got, fused, kinds = run()
    assert fused == kinds and all(fused)  # the FMUs and the controllers step through step_io
    monkeypatch.setattr(master, "_step_io_of", lambda comp: None)
    ref, fused, _ = run()
    assert not any(fused)
    assert got.shape == ref.shape and got.shape[0] == 601
    assert np.array_equal(got, ref)


def test_a_wrapped_method_keeps_the_master_on_the_three_calls(test_fmus: dict[str, Path]) -> None:
    """A logger wrapped around ``step`` on the instance would be bypassed by ``step_io``: not used then."""
    c = FMUComponent(test_fmus["osc"], "osc")
    assert master._step_io_of(c) == c.step_io
    seen: list[tuple[float, float]] = []
    inner = c.step
    c.step = lambda t, h: (seen.append((t, h)), inner(t, h))[1]
    assert master._step_io_of(c) is None
    c.close()


def error_of(call: Callable[[], object]) -> str:
    with pytest.raises(ComponentError) as err:
        call()
    return str(err.value)


@pytest.mark.parametrize("bad, why", [(math.nan, "not finite"), (math.inf, "not finite"),
                                      (1e4, "outside the allowed range")])
def test_bad_inputs_are_reported_by_step_io_as_by_set_inputs(walker_fmu: Path, bad: float, why: str) -> None:
    fused, plain = FMUComponent(walker_fmu, "walker"), FMUComponent(walker_fmu, "walker")
    try:
        for c in (fused, plain):
            c.setup(0.0, {"human_control": 0.0})
        three_calls(plain, np.array([10.0]), 0.0, H)
        fused.step_io(np.array([10.0]), 0.0, H)
        msg_plain = error_of(lambda: plain.set_inputs(np.array([bad])))
        msg_fused = error_of(lambda: fused.step_io(np.array([bad]), H, H))
        assert msg_fused == msg_plain
        assert "fmi2SetReal returned Error at t = 0.001 s" in msg_fused
        assert "'prosthesis_knee_torque'" in msg_fused and why in msg_fused, msg_fused
        # the value was not applied and nothing stepped; after the fmi2Error both refuse to step alike
        # (the standard: only reset or free may follow), until a reset
        assert fused.time == plain.time == H
        refused_plain = error_of(lambda: three_calls(plain, None, H, H))
        refused_fused = error_of(lambda: fused.step_io(None, H, H))
        assert "refused" in refused_plain and "refused" in refused_fused, (refused_plain, refused_fused)
    finally:
        fused.close()
        plain.close()


def test_a_failing_step_is_reported_by_step_io_as_by_step(test_fmus: dict[str, Path]) -> None:
    """boom = 2 squared every millisecond overflows in the 10th step; afterwards SetReal is refused too."""
    fused, plain = FMUComponent(test_fmus["blowup"], "b"), FMUComponent(test_fmus["blowup"], "b")
    osc_fused, osc_plain = FMUComponent(test_fmus["osc"], "o"), FMUComponent(test_fmus["osc"], "o")
    try:
        for c in (fused, plain):
            c.setup(0.0, {})
        for k in range(9):
            assert np.array_equal(fused.step_io(None, k * H, H), three_calls(plain, None, k * H, H))
        msg_plain = error_of(lambda: plain.step(9 * H, H))
        msg_fused = error_of(lambda: fused.step_io(None, 9 * H, H))
        assert msg_fused == msg_plain and "fmi2DoStep returned Error at t = 0.009 s" in msg_fused
        assert "state 'boom' became inf" in msg_fused, msg_fused
        assert fused.time == plain.time == 9 * H
        assert error_of(lambda: fused.step_io(None, 10 * H, H)) == error_of(lambda: plain.step(10 * H, H))
        # an instance that refuses inputs (here: terminated behind the component's back): reported as
        # fmi2SetReal's error, and nothing steps
        for c in (osc_fused, osc_plain):
            c.setup(0.0, {})
            c._fmi("fmi2Terminate")(c._c)
        msg_plain = error_of(lambda: osc_plain.set_inputs(np.array([1.0])))
        msg_fused = error_of(lambda: osc_fused.step_io(np.array([1.0]), 0.0, H))
        assert msg_fused == msg_plain and "fmi2SetReal returned Error" in msg_fused
        assert "not allowed in mode terminated" in msg_fused
        assert osc_fused.time == osc_plain.time == 0.0
    finally:
        for c in (fused, plain, osc_fused, osc_plain):
            c.close()


def test_step_io_before_setup_and_after_close_is_refused(test_fmus: dict[str, Path]) -> None:
    c = FMUComponent(test_fmus["osc"], "osc")
    assert not c.has_fused_step
    with pytest.raises(ComponentError, match="not set up"):
        c.step_io(np.array([1.0]), 0.0, H)
    c.setup(0.0, {})
    assert c.has_fused_step
    c.step_io(np.array([1.0]), 0.0, H)
    c.close()
    assert not c.has_fused_step
    with pytest.raises(ComponentError, match="closed"):
        c.step_io(np.array([1.0]), H, H)


def test_an_fmu_without_the_extension_steps_through_the_three_calls(without_extension: Path,
                                                                     test_fmus: dict[str, Path]) -> None:
    assert validate_fmu(str(without_extension)) == []
    plain, fused = FMUComponent(without_extension, "osc"), FMUComponent(test_fmus["osc"], "osc")
    try:
        for c in (plain, fused):
            c.setup(0.0, {})
        assert fused.has_fused_step and not plain.has_fused_step
        assert plain._fused_step is None
        for k in range(300):
            u = np.array([50.0 * math.sin(0.05 * k)])
            assert np.array_equal(plain.step_io(u, k * H, H), fused.step_io(u, k * H, H))
        assert plain.time == fused.time == 300 * H
        assert error_of(lambda: plain.step_io(np.array([math.nan]), 0.3, H)) == \
            error_of(lambda: fused.step_io(np.array([math.nan]), 0.3, H))
    finally:
        plain.close()
        fused.close()


@pytest.mark.parametrize("failed_call, function", [(1, "fmi2SetReal"), (2, "fmi2DoStep"), (3, "fmi2GetReal")])
def test_a_warning_from_one_of_the_fused_calls_is_handled_as_the_three_calls_handle_it(
        test_fmus: dict[str, Path], failed_call: int, function: str) -> None:
    """Our FMUs never warn, so the C side is stood in for: the calls kneecosim_step makes up to and
    including call ``failed_call``, which then reports fmi2Warning (what an FMU warning there returns)."""
    for allow in (True, False):
        fused = FMUComponent(test_fmus["osc"], "osc", allow_warnings=allow)
        plain = FMUComponent(test_fmus["osc"], "osc", allow_warnings=allow)
        try:
            for c in (fused, plain):
                c.setup(0.0, {})
            y0 = plain.get_outputs().copy()
            calls: list[int] = []

            def warning_from(c: object, vr_in: object, n_in: object, u: object, t: object, h: object,
                             vr_out: object, n_out: object, y: object, failed: ctypes.Array,
                             f: FMUComponent = fused, calls: list[int] = calls) -> int:
                calls.append(1)
                assert f._set_real(c, vr_in, n_in, u) == 0
                if failed_call >= 2:
                    assert f._do_step(c, t, h, f._true_c) == 0
                if failed_call >= 3:
                    assert f._get_real(c, vr_out, n_out, y) == 0
                failed[0] = failed_call
                return 1

            fused._fused_step = warning_from
            u = np.array([3.0])
            if allow:
                y = fused.step_io(u, 0.0, H)
                assert calls == [1]
                assert np.array_equal(y, three_calls(plain, u, 0.0, H)) and fused.time == plain.time == H
                assert not np.array_equal(y, y0)  # it stepped
            else:
                msg = error_of(lambda c=fused, u=u: c.step_io(u, 0.0, H))
                assert f"{function} returned Warning" in msg, msg
        finally:
            fused.close()
            plain.close()
