"""``kneecosim osl-bench``: the Open Source Leg bench (``osl/kneecosim_osl/bench.py``) started from kneecosim.

The bench drives an ``opensourceleg`` actuator, and the SDK pins numpy < 2, so it cannot run in kneecosim's
environment: this command starts ``python -m kneecosim_osl.bench`` with the OSL environment's Python (``.venv-osl``,
``make osl``) as a child process, forwards its options, and lets it print to this command's output. The process
boundary is the HIL protocol (``docs/osl.md``), as when the bench is started by hand; nothing of the OSL side is
imported here. SIGTERM and Ctrl-C are passed on, so that the bench zeroes its actuator before this command ends.

:func:`check_compensation` is what ``tune`` and ``batch`` ask before a trial on a ``udp://`` actuator: a bench says
in its INFO packet that it is an OSL actuator, whose inertia is not the actuator FMU's that the controller's
compensation feeds forward, and the command refuses with that mismatch named instead of running a trial that fails
at its first update.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The repository (the package is installed editable: ``make setup``)."""
OSL_VENV = ROOT / ".venv-osl"
"""The OSL environment ``make osl`` builds."""
OSL_PYTHON = OSL_VENV / "bin" / "python"
STOP_TIMEOUT_S = 10.0
"""How long the bench may take to zero its actuator and stop after the signal is passed on [s]."""

# The bench's own options, forwarded as given: (option, type, default, help). Its defaults are restated here only
# for --help; the bench applies and checks them (one place decides what is allowed).
BENCH_OPTIONS = (
    ("--host", str, "127.0.0.1", "IPv4 address to listen on (default: %(default)s)"),
    ("--actuator", str, "dephy", "dephy: the SDK's DephyActuator; simulated: the physics double (default: "
                                 "%(default)s)"),
    ("--device", str, "/dev/ttyACM0", "the Dephy actuator's serial port (default: %(default)s)"),
    ("--gear-ratio", float, 41.5, "motor turns per joint turn (default: %(default)s)"),
    ("--frequency", int, 1000, "the actuator's update rate [Hz] (default: %(default)s)"),
    ("--watchdog-ms", float, 50.0, "zero torque after this long without commands [ms] (default: %(default)s)"),
    ("--max-torque", float, 80.0, "joint torque limit [N·m] (default: %(default)s)"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``kneecosim osl-bench``: the bench's, and where the OSL environment is."""
    parser.add_argument("--port", type=int, required=True, help="UDP port to listen on (0: any free port)")
    for option, kind, default, text in BENCH_OPTIONS:
        extra = {"choices": ("dephy", "simulated")} if option == "--actuator" else {}
        parser.add_argument(option, type=kind, default=default, help=text, **extra)
    parser.add_argument("--osl-python", type=Path, default=OSL_PYTHON,
                        help="the OSL environment's Python, which runs the bench (default: %(default)s, built by "
                             "`make osl`)")


def bench_command(args: argparse.Namespace) -> list[str]:
    """The child's command line: the OSL Python, the bench module and every bench option."""
    argv = [str(args.osl_python), "-m", "kneecosim_osl.bench", "--port", str(args.port)]
    for option, _kind, _default, _text in BENCH_OPTIONS:
        argv += [option, str(getattr(args, option[2:].replace("-", "_")))]
    return argv


def check_osl_python(python: Path) -> None:
    """A ``FileNotFoundError`` naming ``python`` and how to make it, unless it is there (and, for the default
    environment, ``make osl`` finished installing it: its stamp ``.venv-osl/.installed``)."""
    if not Path(python).is_file():
        raise FileNotFoundError(f"the OSL environment's Python {python} is missing: `make osl` creates {OSL_VENV} "
                                "(the Open Source Leg SDK and its numpy 1), or give --osl-python")
    if Path(python) == OSL_PYTHON and not (OSL_VENV / ".installed").is_file():
        raise FileNotFoundError(f"the OSL environment {OSL_VENV} is incomplete (no {OSL_VENV / '.installed'}): run "
                                "`make osl` to finish it")


def run(args: argparse.Namespace) -> int:
    """Run the bench until it ends; its exit code (2: a bad setting or an actuator it could not open). A SIGTERM or
    Ctrl-C of this command is passed on and waited for, then re-raised (exit 143 or 130)."""
    check_osl_python(args.osl_python)
    proc = subprocess.Popen(bench_command(args))
    try:
        return proc.wait()
    except KeyboardInterrupt as stop:  # kneecosim.stopping.Terminated (SIGTERM) is one too
        from kneecosim.stopping import Terminated

        # the bench stops between packets and commands its actuator zero torque on either signal
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM if isinstance(stop, Terminated) else signal.SIGINT)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()  # it did not stop: the device's own watchdog is what is left
            proc.wait()
        raise


BENCH_INFO_CHANNELS = ("gear_ratio", "output_inertia", "max_torque", "frequency",
                       *(f"reserved_{i}" for i in range(11)), "layout")
"""The INFO values the OSL bench sends before its WELCOME (``osl/kneecosim_osl/bench.py``, ``INFO_CHANNELS``;
``docs/osl.md``): gear ratio, the output inertia its actuator declares [kg·m²] (0: none), torque limit [N·m],
update rate [Hz], zeros, and :data:`BENCH_LAYOUT`."""
BENCH_LAYOUT = 2.0
"""The bench's INFO layout (its last value; the virtual leg's is 1)."""


def _fmu_reflected_inertia(theta: float) -> float:
    """The actuator FMU's motor and transmission inertia seen at the knee at flexion ``theta`` [rad], [kg·m²]: what
    the controller's compensation feeds forward (:class:`kneecosim.tuner.fsm.ActuatorCompensation`)."""
    from kneecosim.models.actuator import ActuatorParams, numeric_params, reflected_inertia

    return float(reflected_inertia(theta, numeric_params(ActuatorParams())))


def check_compensation(actuator: object, compensation: bool, remedy: str) -> None:
    """Before a trial whose controller compensates the actuator FMU's inertia and friction on the hardware
    ``actuator`` (``udp://HOST:PORT``): a ``ValueError`` naming the mismatch if that device says it is an Open Source
    Leg actuator (its INFO of :data:`BENCH_LAYOUT`), whose physics is not the FMU's; ``remedy`` says how to run
    without compensation. Nothing is asked of an FMU, a device that sends no INFO (the emulator) or none that
    answers (the trial's own handshake reports that)."""
    if not compensation or not isinstance(actuator, str) or not actuator.lower().startswith("udp://"):
        return
    from kneecosim.cosim.hil import device_info

    values = device_info(actuator)
    if values is None or values[-1] != BENCH_LAYOUT:
        return
    info = dict(zip(BENCH_INFO_CHANNELS, values, strict=True))
    declared = (f"output inertia {info['output_inertia']:.3g} kg·m²" if info["output_inertia"] > 0 else
                "no inertia declared, as the SDK's actuators declare none")
    raise ValueError(f"the actuator at {actuator} is an Open Source Leg actuator (kneecosim osl-bench: gear ratio "
                     f"{info['gear_ratio']:g}, {declared}), but the controller's compensation feeds forward the "
                     f"actuator FMU's reflected inertia ({_fmu_reflected_inertia(0.0):.3g} kg·m² straight, "
                     f"{_fmu_reflected_inertia(1.0):.3g} at 1 rad of flexion) and friction, which that actuator does "
                     f"not have: the trial would fail at its first update; run without it: {remedy}")
