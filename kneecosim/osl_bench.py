"""``kneecosim osl-bench``: the Open Source Leg bench (``osl/kneecosim_osl/bench.py``) started from kneecosim.

The bench drives an ``opensourceleg`` actuator, and the SDK pins numpy < 2, so it cannot run in kneecosim's
environment: this command starts ``python -m kneecosim_osl.bench`` with the OSL environment's Python (``.venv-osl``,
``make osl``) as a child process, forwards its options, and lets it print to this command's output. The process
boundary is the HIL protocol (``docs/osl.md``), as when the bench is started by hand; nothing of the OSL side is
imported here. SIGTERM and Ctrl-C are passed on, so that the bench zeroes its actuator before this command ends.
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
