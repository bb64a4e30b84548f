"""The how-tos of ``docs/architecture.md`` ("How to add a tuner, a subject, an actuator or a hardware adapter"),
each done with a toy one: a tuner registered and run through a trial, a subject file walked, an actuator FMU
registered, built and listed, a component source registered and walked with, and a hardware adapter registered
(:func:`kneecosim.cosim.hardware.register_hardware`) and walked with through the command line."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from kneecosim import signals as S
from kneecosim.cli import main
from kneecosim.cosim import system as system_module
from kneecosim.cosim.hardware import (
    HardwareAdapter,
    hardware_schemes,
    is_hardware,
    is_paced,
    register_hardware,
    unregister_hardware,
)
from kneecosim.cosim.python_component import FunctionComponent, PythonComponent
from kneecosim.cosim.system import register_source, source_kinds
from kneecosim.fmu_models import (
    actuators,
    build_fmus,
    lazy_spec,
    models,
    register_actuator,
    register_walker,
    unregister_model,
)
from kneecosim.models import actuator as actuator_model
from kneecosim.models.subjects import read_subject
from kneecosim.trial import run_trial
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.tuners import (
    BUILT_IN,
    TunerStart,
    check_tuner_name,
    register_tuner,
    rule_factory,
    tuners,
    unregister_tuner,
)
from kneecosim.tuner.tuning import Policy, Transition, TuningConfig


class _StiffenRule:
    """A toy decision rule: each update, 1 N·m/rad more stiffness in every phase where the knee bends too far
    (ΔP > 0), nothing else."""

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        u = np.zeros((4, 3))
        u[:, 0] = np.where(x[:, 0] > 0, 1.0, 0.0)
        return u


def _stiffen(start: TunerStart, config: TuningConfig, rng: np.random.Generator) -> _StiffenRule:
    return _StiffenRule()


def test_a_toy_tuner_registered_is_listed_and_runs_a_trial(fmu_dir, capsys):
    register_tuner("toy-stiffen", _stiffen, "one N·m/rad stiffer where the knee bends too far")
    try:
        assert list(tuners())[:len(BUILT_IN)] == list(BUILT_IN) and "toy-stiffen" in tuners()
        assert check_tuner_name("toy-stiffen") == "toy-stiffen"
        with pytest.raises(ValueError, match="already registered"):
            register_tuner("toy-stiffen", _stiffen, "again")
        with pytest.raises(SystemExit):
            main(["compare", "--help"])
        # argparse wraps the help, also at hyphens
        assert "toy-stiffen (one N·m/rad stiffer" in " ".join(capsys.readouterr().out.split()).replace("- ", "-")
        cfg = TuningConfig(window=2, required=2, max_updates=3)
        result = run_trial(fmu_dir, seed=0, config=cfg, rule=rule_factory("toy-stiffen", Policy.zero()))
        assert result.summary["status"] in ("converged", "failed"), result.summary
        assert 1 <= result.updates["k"].nunique() <= 3
        d = result.updates
        np.testing.assert_array_equal(d["dK"], np.where(d["error_peak_deg"] > 0, 1.0, 0.0))
        assert d["dB"].eq(0).all() and d["dtheta_e"].eq(0).all()
    finally:
        unregister_tuner("toy-stiffen")
    with pytest.raises(ValueError, match="tuner 'toy-stiffen' is not known"):
        check_tuner_name("toy-stiffen")
    # a tuner of one's own may start from the policy file's joint prior, as the joint learner does
    from kneecosim.tuner.tuners import uses_joint_prior

    register_tuner("toy-prior", _stiffen, "a toy that takes the joint prior", uses_joint_prior=True)
    try:
        assert uses_joint_prior("toy-prior") and uses_joint_prior("joint-learner")
        assert not uses_joint_prior("policy-iteration") and not uses_joint_prior("toy-stiffen")
    finally:
        unregister_tuner("toy-prior")


def test_a_toy_subject_file_is_read_and_walked(fmu_dir, tmp_path):
    path = tmp_path / "toy.toml"
    path.write_text('description = "A toy subject: the nominal walker with a little stride noise at the knee."\n'
                    "speed = 1.0\n\n[parameters]\nnoise_knee_theta_e = 0.01\n")
    subject = read_subject(str(path))
    assert subject.parameters["noise_knee_theta_e"] == 0.01 and subject.speed == 1.0
    out = tmp_path / "walk"
    assert main(["walk", "--subject", str(path), "--cycles", "3", "--fmus", str(fmu_dir), "--out", str(out)]) == 0
    assert len(pd.read_parquet(out / "gait.parquet")) >= 3


def test_a_toy_actuator_registered_is_listed_and_built(tmp_path, capsys):
    def toy_spec():  # the actuator's model under a new name: the FMU of another actuator
        return dataclasses.replace(actuator_model.fmu_spec(), name="toy_actuator")

    register_actuator("toy_actuator", toy_spec, "the bundled actuator under another name")
    try:
        assert "toy_actuator" in actuators() and models()["toy_actuator"].kind == "actuator"
        for command in ("build", "walk"):
            with pytest.raises(SystemExit):
                main([command, "--help"])
        helps = " ".join(capsys.readouterr().out.split())
        assert "toy_actuator (actuator: the bundled actuator" in helps  # build --model
        assert "actuator.fmu, toy_actuator.fmu" in helps  # walk --actuator
        path = build_fmus(tmp_path, ["toy_actuator"])["toy_actuator"]
        assert path == tmp_path / "toy_actuator.fmu" and path.is_file()
        with pytest.raises(ValueError, match="already registered"):
            register_actuator("toy_actuator", toy_spec, "again")
    finally:
        unregister_model("toy_actuator")
    assert "toy_actuator" not in models()


def _toy_losses(actuator_parameters=None):
    """A toy actuator's losses: 2 kg·m² of reflected inertia and 0.5 N·m of friction, whatever the angle."""
    import casadi as ca

    th, w = ca.SX.sym("theta"), ca.SX.sym("omega")
    return ca.Function("losses", [th, w], [2.0 + 0 * th, 0.5 + 0 * w])


def test_a_toy_actuator_brings_what_its_controller_knows_of_it(fmu_dir, tmp_path, monkeypatch):
    """An actuator's registration names its losses and command range; the trial's controller takes them from it,
    so a new actuator FMU touches no controller code. Without losses its compensation is off; an FMU not
    registered (or hardware) is taken for the bundled actuator."""
    import shutil
    import sys
    import types

    from kneecosim.fmu_models import actuator_model as knows_of
    from kneecosim.trial import GaitCycles
    from kneecosim.tuner.fsm import ProsthesisController, bundled_actuator
    from kneecosim.tuner.impedance import nominal_impedance

    toy = types.ModuleType("toy_actuator_model")
    toy.losses, toy.LIMIT = _toy_losses, 300.0
    monkeypatch.setitem(sys.modules, "toy_actuator_model", toy)
    spec = lambda: dataclasses.replace(actuator_model.fmu_spec(), name="toy_actuator")  # noqa: E731
    register_actuator("toy_actuator", spec, "a toy", losses="toy_actuator_model:losses",
                      command_limit="toy_actuator_model:LIMIT")
    register_actuator("toy_plain", spec, "a toy with nothing to compensate")
    try:
        model = knows_of("toy_actuator.fmu")
        assert model.command_limit == 300.0 and model.losses is _toy_losses
        comp = ProsthesisController(actuator=model).compensation
        assert comp is not None and comp.torque(0.1, 1.0, 0.01) == 0.5  # no acceleration estimate yet: friction
        assert comp.torque(0.1, 1.2, 0.01) == pytest.approx(2.0 * 0.5 * 20.0 + 0.5)  # filter gain 0.5 of 20 rad/s²
        plain = knows_of("toy_plain")
        assert plain.losses is None and plain.command_limit == bundled_actuator().command_limit
        assert ProsthesisController(actuator=plain).compensation is None
        assert knows_of("my_own.fmu") == bundled_actuator() and knows_of("udp://127.0.0.1:1") == bundled_actuator()
        # the trial's controller: built with the toy actuator's FMU and what its registration says of it
        shutil.copy(fmu_dir / "walker.fmu", tmp_path / "walker.fmu")
        build_fmus(tmp_path, ["toy_actuator"])
        gc = GaitCycles(tmp_path, nominal_impedance(), actuator="toy_actuator.fmu")
        try:
            assert gc.controller._command_limit == 300.0
            assert gc.controller.compensation is not None and gc.controller.compensation.torque(0.0, 0.0, 0.01) == 0.5
        finally:
            gc.close()
    finally:
        unregister_model("toy_actuator")
        unregister_model("toy_plain")


def test_a_toy_walker_registered_is_a_walker_everywhere(capsys, tmp_path, monkeypatch):
    from kneecosim.batch_config import BatchConfig
    from kneecosim.models.phases import SWE
    from kneecosim.prosthesis_system import check_walker, walker_model, walkers

    register_walker("toy_walker", lazy_spec("kneecosim.models.walker:fmu_spec"), "the 5-segment walker renamed",
                    osim="kneecosim.models.multibody:WALKER_OSIM", human="kneecosim.models.human_controller:PARAMETERS",
                    initial_phase=SWE, segments=5)
    try:
        assert walkers() == ("walker", "walker_feet", "toy_walker") and check_walker("toy_walker") == "toy_walker"
        toy, walker = walker_model("toy_walker"), walker_model("walker")
        assert toy.fmu == "toy_walker.fmu" and toy.osim == walker.osim and (toy.initial_phase, toy.segments) == (SWE, 5)
        np.testing.assert_array_equal(toy.nominal.values, walker.nominal.values)
        assert BatchConfig(walker="toy_walker").walker_name() == "toy_walker"
        with pytest.raises(SystemExit):
            main(["walk", "--help"])
        assert "toy_walker" in capsys.readouterr().out  # --walker's choices
    finally:
        unregister_model("toy_walker")
    assert "toy_walker" not in walkers()
    # a walker whose prosthesis's nominal is a table of its own, not the intact knee's rows
    table = ImpedanceTable(walker_model("walker").nominal.values * [[0.5, 2.0, 1.0]])
    path = tmp_path / "toy_prosthesis.json"
    table.save(path)
    monkeypatch.setattr("kneecosim.models.multibody.TOY_PROSTHESIS", path, raising=False)
    register_walker("toy_walker", lazy_spec("kneecosim.models.walker:fmu_spec"), "the 5-segment walker renamed",
                    osim="kneecosim.models.multibody:WALKER_OSIM", human="kneecosim.models.human_controller:PARAMETERS",
                    initial_phase=SWE, segments=5, prosthesis="kneecosim.models.multibody:TOY_PROSTHESIS")
    try:
        np.testing.assert_array_equal(walker_model("toy_walker").nominal.values, table.values)
        # the tools' nominal for a changed human is still the prosthesis's table: it does not follow the human
        from kneecosim.tools.parameters import nominal_for

        np.testing.assert_array_equal(nominal_for("toy_walker", {"knee_l_K_STF": 1.0}).values, table.values)
        assert nominal_for("walker", {"knee_l_K_STF": 1.0}).values[0, 0] == 1.0
    finally:
        unregister_model("toy_walker")
    with pytest.raises(ValueError, match="walker = 'toy_walker' is not a walker FMU; allowed: walker, walker_feet"):
        check_walker("toy_walker")


def test_a_toy_hardware_source_registered_carries_the_walk(fmu_dir):
    from kneecosim.walk import walk

    commands: list[float] = []

    def ideal(t: float, h: float, u: np.ndarray) -> tuple[float, ...]:
        commands.append(float(u[0]))
        return (u[0], 0.0, 0.0, 0.0)  # knee_torque = torque_command: an ideal bench

    def bench_source(name, value, base_dir, options):
        assert value == "toybench://bench-1"
        return FunctionComponent(name, ideal, inputs=("torque_command", "knee_angle", "knee_velocity"),
                                 outputs=("knee_torque", "motor_current", "motor_voltage", "saturated"))

    register_source("toybench", bench_source)
    try:
        assert "toybench" in source_kinds()
        result = walk(fmu_dir, 3, actuator="toybench://bench-1", compensation=False)
        assert len(result.gait) >= 1 and len(commands) > 1000 and any(c != 0 for c in commands)
        ts = result.timeseries
        np.testing.assert_array_equal(ts[S.ACTUATOR_KNEE_TORQUE], ts[S.CONTROLLER_TORQUE_COMMAND])
    finally:
        system_module._SOURCES.pop("toybench", None)


class ToyBench(PythonComponent):
    """A toy hardware adapter: an ideal bench (knee_torque = torque_command) that faults after ``fault_after`` steps
    (never: None), with the interface of :class:`kneecosim.cosim.hardware.HardwareAdapter`."""

    inputs = ("torque_command", "knee_angle", "knee_velocity")
    outputs = ("knee_torque", "motor_current", "motor_voltage", "saturated", "bench_faulted")
    faulted_output = "bench_faulted"
    paced = False  # a simulated bench follows the commands' times: no wall-clock pacing in the test

    def __init__(self, name: str, fault_after: int | None) -> None:
        super().__init__(name)
        self.fault_after = fault_after
        self.steps = 0
        self._fault: tuple[float, str] | None = None

    def setup(self, start_time, parameters):
        super().setup(start_time, parameters)
        self.steps, self._fault = 0, None

    @property
    def faulted(self) -> bool:
        return self._fault is not None

    @property
    def fault_time(self):
        return None if self._fault is None else self._fault[0]

    @property
    def fault_reason(self):
        return None if self._fault is None else self._fault[1]

    def link_counters(self):
        return {"sent": self.steps, "held_steps": 0}

    def step(self, t: float, h: float) -> None:
        if self._fault is None:
            self.steps += 1
            if self.fault_after is not None and self.steps > self.fault_after:
                self._fault = (t + h, "the toy bench tripped")
        self.y[:] = (0.0, 0.0, 0.0, 0.0, 1.0) if self._fault else (self.u[0], 0.0, 0.0, 0.0, 0.0)


def test_a_toy_hardware_adapter_registered_walks_through_the_command_line(fmu_dir, tmp_path, capsys):
    made: list[ToyBench] = []

    def bench(name, value, base_dir, options):
        made.append(ToyBench(name, options.get("fault_after")))
        return made[-1]

    register_hardware("toybench", bench, paced=False)
    try:
        assert "toybench" in hardware_schemes() and is_hardware("toybench://bench-1")
        assert is_hardware("udp://127.0.0.1:5005") and is_paced("udp://127.0.0.1:5005")
        assert not is_hardware("actuator.fmu") and not is_paced("toybench://bench-1")
        with pytest.raises(ValueError, match="already registered"):
            register_hardware("toybench", bench)
        out = tmp_path / "walk"
        assert main(["walk", "--actuator", "toybench://bench-1", "--cycles", "2",
                     "--fmus", str(fmu_dir), "--out", str(out)]) == 0
        assert isinstance(made[-1], HardwareAdapter)
        record = json.loads((out / "hardware.json").read_text())
        assert record["faulted"] is False and record["counters"]["sent"] == made[-1].steps > 1000
        assert record["pacer"] is None and record["degraded"] == []
        ts = pd.read_parquet(out / "timeseries.parquet")
        np.testing.assert_array_equal(ts[S.ACTUATOR_KNEE_TORQUE], ts[S.CONTROLLER_TORQUE_COMMAND])
        # a fault ends the walk at its step, through the adapter's faulted output, as udp:// does
        from kneecosim.walk import walk

        result = walk(fmu_dir, 5, actuator="toybench://bench-1", actuator_options={"fault_after": 1500},
                      compensation=False)
        assert result.hardware["faulted"] and result.hardware["fault_reason"] == "the toy bench tripped"
        assert result.hardware["fault_time"] == pytest.approx(1.501) and made[-1].steps == 1501
        assert result.timeseries["time"].iloc[-1] == pytest.approx(1.501)
    finally:
        unregister_hardware("toybench")
    assert not is_hardware("toybench://bench-1") and "toybench" not in source_kinds()


def test_registering_bad_entries_is_a_clear_error():
    with pytest.raises(ValueError, match="lower-case letters"):
        register_tuner("Toy Tuner", _stiffen, "bad name")
    with pytest.raises(ValueError, match="one-line description"):
        register_tuner("toy", _stiffen, " ")
    with pytest.raises(ValueError, match="kind = 'motor'"):
        from kneecosim.fmu_models import register_model

        register_model("toy", actuator_model.fmu_spec, "x", kind="motor")
    with pytest.raises(ValueError, match="a walker needs its WalkerParts"):
        register_model("toy", actuator_model.fmu_spec, "x", kind="walker")
    with pytest.raises(ValueError, match=r"walker initial_phase = 4 must be an integer in \[0, 3\]"):
        register_walker("toy", actuator_model.fmu_spec, "x", osim="a:b", human="c:d", initial_phase=4, segments=5)
    with pytest.raises(ValueError, match="walker osim = 'nowhere' must be a 'package.module:attribute' path"):
        register_walker("toy", actuator_model.fmu_spec, "x", osim="nowhere", human="c:d", initial_phase=0,
                        segments=5)
    with pytest.raises(ValueError, match="walker prosthesis = 'table.json' must be a 'package.module:attribute'"):
        register_walker("toy", actuator_model.fmu_spec, "x", osim="a:b", human="c:d", initial_phase=0, segments=5,
                        prosthesis="table.json")
    assert "toy" not in tuners() and "toy" not in models()


def test_the_built_in_names_are_the_registered_ones():
    assert BUILT_IN == ("policy-iteration", "dhdp", "dhdp-scratch", "hand-tuning", "linear-agent")
    assert list(models()) == ["actuator", "walker", "walker_feet"] and list(actuators()) == ["actuator"]
