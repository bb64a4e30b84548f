"""``kneecosim virtual-leg``: the walker co-simulation served as a knee device, for an Open Source Leg controller.

The SDK side (``osl/kneecosim_osl/virtual_leg.py``, in ``.venv-osl``) is the protocol's master: it opens a session
(HELLO) and sends one COMMAND per update of its actuator, carrying the knee torque it asks for and the controller
time at the end of the step. This server is the device (``docs/hil-protocol.md``, roles as there): on each command it
steps the standard prosthesis system (walker FMU with the intact side under the human controller, actuator FMU)
with that torque held, in whole 1 ms base steps, up to the command's time, and answers with a SENSORS packet
(the load cell, the intact knee, whether the walker fell; channels in :data:`SENSOR_CHANNELS`) and the REPLY (the
prosthesis knee's angle and velocity, the actuator's torque, current, voltage, speed, screw force, moment arm).
The co-simulation's clock is the commands' time and nothing else, so a run is lock-step and deterministic however
fast or slowly the controller runs; pacing to the wall clock is the controller's choice (``docs/osl.md``).

A HELLO builds a fresh system (a new subject walk from the start) and is answered by an INFO packet (what a
controller needs to know of the subject before it walks: the served walker's nominal impedance table and the
subject's body mass; values in :data:`INFO_CHANNELS`) and the WELCOME; a session's commands are stepped in order
(stale ones dropped). The watchdog (wall clock, ``watchdog_s``): a session silent for that long is latched to
zero torque (WATCHDOG, SAFE_STOP), as a device's is.
"""

from __future__ import annotations

import argparse
import contextlib
import select
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from kneecosim import signals as S
from kneecosim.checks import check_int, check_number
from kneecosim.cosim import hil_protocol as hp
from kneecosim.cosim.component import ComponentError
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.stopping import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, signals_stop

if TYPE_CHECKING:
    from kneecosim.cosim.master import Execution
    from kneecosim.tuner.fsm import ProsthesisController
    from kneecosim.tuner.impedance import ImpedanceTable

SENSOR_CHANNELS = (
    ("loadcell_fz", S.GRF_R_Y, -1.0),
    ("loadcell_fx", S.GRF_R_X, 1.0),
    ("intact_knee_angle", S.KNEE_L, 1.0),
    ("intact_knee_velocity", S.KNEE_L_U, 1.0),
    ("thigh_angle", S.HIP_R, 1.0),
    ("thigh_velocity", S.HIP_R_U, 1.0),
    ("intact_loadcell_fz", S.GRF_L_Y, -1.0),
    ("fallen", S.FALLEN, 1.0),
)
"""The SENSORS channels of the virtual leg, in order: (name, the system's signal, sign). The load cells read the
foot's ground force along the shank, negative in compression as an OSL's load cell reads body weight [N]; angles
[rad] and velocities [rad/s] flexion positive; ``fallen`` 1 once the walker fell."""
REPLY_SIGNALS = (S.KNEE_R, S.KNEE_R_U, S.ACTUATOR_KNEE_TORQUE, S.ACTUATOR_MOTOR_CURRENT, S.ACTUATOR_MOTOR_VOLTAGE,
                 S.ACTUATOR_MOTOR_SPEED, S.ACTUATOR_SCREW_FORCE, S.ACTUATOR_MOMENT_ARM)
"""What a REPLY carries, in its field order: the prosthesis knee [rad, rad/s] and the actuator FMU's outputs."""
_PHASES, _COLUMNS = ("STF", "STE", "SWF", "SWE"), ("K", "B", "theta_e")  # an ImpedanceTable's rows and columns
INFO_CHANNELS = (*(f"nominal_{column}_{phase}" for phase in _PHASES for column in _COLUMNS),
                 "body_mass", "walker_segments", "reserved", "layout")
"""The INFO values of the virtual leg, in order: the served walker's nominal impedance table (its human's intact
knee, :attr:`~kneecosim.prosthesis_system.WalkerModel.nominal`; per phase STF, STE, SWF, SWE: K [N·m/rad], B
[N·m·s/rad], θe [rad]), the subject's body mass [kg] (:func:`kneecosim.walk.walker_mass`), the walker's segment
count (5 ``walker``, 7 ``walker_feet``), a zero kept for a later value, and :data:`INFO_LAYOUT`."""
INFO_LAYOUT = 1.0
"""The last INFO value: which device's layout the values are (1: the virtual leg's subject; the OSL bench's actuator
is 2), so that a master never reads one device's values as another's."""
BASE_STEP = 1e-3
"""The co-simulation's base step [s] (the prosthesis system's, checked when a system is built)."""
_STEP_US = round(BASE_STEP * 1e6)
_RECV_BYTES = 2048


def session_info(walker: str, walker_parameters: Mapping[str, float] | None = None,
                 nominal: ImpedanceTable | None = None) -> tuple[float, ...]:
    """The INFO values (:data:`INFO_CHANNELS`) of a session on ``walker`` with a subject's ``walker_parameters``;
    ``nominal``: the table sent instead of the walker's nominal (a prosthesis fitted to the subject, as a batch's
    ``nominal_impedance``)."""
    from kneecosim.prosthesis_system import check_walker, walker_model
    from kneecosim.tuner.impedance import COLUMNS, PHASES
    from kneecosim.walk import walker_mass

    assert (tuple(PHASES), tuple(COLUMNS)) == (_PHASES, _COLUMNS), (PHASES, COLUMNS)  # the wire order is fixed
    model = walker_model(check_walker(walker))
    table = (nominal or model.nominal).values  # rows STF, STE, SWF, SWE; columns K, B, theta_e
    values = (*(float(v) for v in table.ravel()), walker_mass(dict(walker_parameters or {}), walker),
              float(model.segments), 0.0, INFO_LAYOUT)
    assert len(values) == len(INFO_CHANNELS) == hp.INFO_VALUES, (len(values), len(INFO_CHANNELS))
    return values


@dataclass(frozen=True)
class LegStats:
    """What the server saw (counts since it started)."""

    sessions: int
    commands: int
    base_steps: int
    stale_commands: int
    malformed: int
    watchdog_trips: int


class VirtualLegServer:
    """The prosthesis system of ``fmu_dir`` (walker parameters ``walker_parameters``: a subject's) behind UDP
    ``host:port`` (0: a free port). ``watchdog_s`` [s]: a session's longest silence before zero torque;
    ``max_step_s`` [s]: the longest a command may ask the co-simulation to step."""

    _hosted = False
    """Whether the co-simulation served is a trial's (:class:`HostedLeg`), whose errors are the trial's own."""

    def __init__(self, fmu_dir: Path = DEFAULT_FMU_DIR, walker_parameters: Mapping[str, float] | None = None,
                 port: int = 0, *, host: str = "127.0.0.1", watchdog_s: float = 10.0, max_step_s: float = 1.0,
                 actuator: str | None = "actuator.fmu", walker: str = "walker",
                 nominal: ImpedanceTable | None = None) -> None:
        from kneecosim.prosthesis_system import check_walker

        self.walker = check_walker(walker)
        """The walker FMU served (``<walker>.fmu``; :func:`~kneecosim.prosthesis_system.walkers`)."""
        check_int("virtual-leg port", port, 0, 65535, hint="0: any free port")
        for name, value in (("watchdog_s", watchdog_s), ("max_step_s", max_step_s)):
            check_number(f"virtual-leg {name}", value, 1e-3, 4294.0, what="a time", unit="s")
        self.fmu_dir = Path(fmu_dir)
        self.walker_parameters = dict(walker_parameters or {})
        if nominal is not None:
            nominal.checked_inside("virtual-leg nominal impedance")
        self.info = session_info(self.walker, self.walker_parameters, nominal)
        """The values of the INFO packet sent before each WELCOME (:data:`INFO_CHANNELS`)."""
        self.actuator = actuator
        self.watchdog_s = float(watchdog_s)
        self.max_step_s = float(max_step_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise OSError(f"virtual-leg cannot bind udp://{host}:{port}: {e}") from e
        self._sock.setblocking(False)
        self.host = host
        self._stop = False
        self._counts = dict.fromkeys(LegStats.__dataclass_fields__, 0)
        self._system = None
        self._execution = None  # the master's Execution of the current session
        self._session: int | None = None
        self._client: tuple[str, int] | None = None
        self._torque = [0.0]  # the remote controller's command [N·m], read by the system's controller component
        self.fault_reason: str | None = None
        """Why the current session latched FAULT (None if it has not)."""
        self._start_us = 0  # the session's HELLO time [µs]
        self._steps = 0  # base steps taken in this session
        self._last_seq: int | None = None
        self._armed = False  # the watchdog runs once a session has had its first command
        self._latched = hp.Status(0)
        self._last_command_at = 0.0  # time.monotonic() of the last command [s]
        self._command: hp.Command | None = None  # the command being stepped, not yet answered
        self._target = 0  # the base step the current command steps to
        self.on_session = None
        """Called with ``(session, (host, port))`` when a session opens (the CLI prints it)."""

    @property
    def address(self) -> str:
        host, port = self._sock.getsockname()[:2]
        return f"udp://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}"

    @property
    def stats(self) -> LegStats:
        return LegStats(**self._counts)

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        self._close_system()
        self._sock.close()

    def __enter__(self) -> VirtualLegServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the co-simulation -------------------------------------------------------------------------

    def _close_system(self) -> None:
        if self._system is not None:
            self._system.close()
        self._system = self._execution = None

    def _open_system(self) -> None:
        """A fresh walk: the standard system with the remote torque in the controller's place, at 1 kHz."""
        # imported here, so that the command line's parser stays cheap to build
        from kneecosim.cosim.master import Execution
        from kneecosim.cosim.python_component import FunctionComponent
        from kneecosim.prosthesis_system import BASE_STEP as SYSTEM_STEP
        from kneecosim.prosthesis_system import build_prosthesis_system

        assert SYSTEM_STEP == BASE_STEP, (SYSTEM_STEP, BASE_STEP)
        self._close_system()
        torque = self._torque
        torque[0] = 0.0
        remote = FunctionComponent(S.CONTROLLER, lambda _t, _h, _u: (torque[0],),
                                   inputs=S.FSM_INPUTS, outputs=(S.TORQUE_COMMAND,))
        system = build_prosthesis_system(self.fmu_dir, remote, actuator=self.actuator, intact_observer=False,
                                         walker=f"{self.walker}.fmu",
                                         walker_parameters=self.walker_parameters or None, controller_step=BASE_STEP)
        system.__enter__()
        self._system = system
        execution = Execution(system)
        execution.initialize()
        self._bind(execution)

    def _bind(self, execution: Execution) -> None:
        """Serve ``execution``'s values: the REPLY's and SENSORS' signals found in it once."""
        self._execution = execution
        self._reply_index = [execution.index(s) for s in REPLY_SIGNALS]
        self._sensor_index = [(execution.index(s), sign) for _, s, sign in SENSOR_CHANNELS]
        self._saturated = execution.index(S.ACTUATOR_SATURATED) if self.actuator else None

    # -- serving -----------------------------------------------------------------------------------

    def serve_forever(self, poll_s: float = 0.05) -> None:
        """Serve until :meth:`request_stop`."""
        while not self._stop:
            try:
                readable, _, _ = select.select([self._sock], [], [], poll_s)
            except InterruptedError:
                continue
            if readable:
                self._drain()
            if self._armed and not self._latched & hp.Status.WATCHDOG and \
                    time.monotonic() - self._last_command_at > self.watchdog_s:
                self._latched |= hp.Status.WATCHDOG | hp.Status.SAFE_STOP
                self._torque[0] = 0.0
                self._counts["watchdog_trips"] += 1

    def _drain(self, until_command: bool = False) -> None:
        """Read the packets waiting (at most 64) and answer them; ``until_command``: take a command only (a
        hosted trial steps it), and stop at the first taken (the rest wait for the next call)."""
        for _ in range(64):
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            try:
                packet = hp.decode(data)
            except hp.ProtocolError:
                self._counts["malformed"] += 1
                continue
            if isinstance(packet, hp.Hello):
                self._on_hello(packet, addr[:2])
            elif isinstance(packet, hp.Command):
                if not until_command:
                    self._on_command(packet, addr[:2])
                elif self._accept(packet, addr[:2]):
                    return

    def _send_table(self, session: int, addr: tuple[str, int]) -> None:
        """Before a reply: nothing on the server's own walks (a hosted trial sends the tuner's new tables)."""

    def _send(self, packet: hp.Packet, addr: tuple[str, int]) -> None:
        try:
            self._sock.sendto(hp.encode(packet), addr)
        except OSError:
            pass

    def _on_hello(self, hello: hp.Hello, addr: tuple[str, int]) -> None:
        if not hello.min_version <= hp.VERSION <= hello.max_version:
            self._send(hp.Error(hello.session, 0, hp.ErrorCode.UNSUPPORTED_VERSION), addr)
            return
        if not (hello.session == self._session and addr == self._client):  # a retry does not restart the walk
            self._open_system()
            self._session, self._client = hello.session, addr
            self._start_us = hello.start_time_us
            self._steps = 0
            self._last_seq = None
            self._armed, self._latched = False, hp.Status(0)
            self.fault_reason = None
            self._counts["sessions"] += 1
            if self.on_session is not None:
                self.on_session(hello.session, addr)
        # INFO first, so that a master holds it when the WELCOME arrives (a HELLO retry gets both again)
        self._send(hp.Info(hello.session, self.info), addr)
        self._send(hp.Welcome(hello.session, self._start_us + self._steps * _STEP_US, hp.VERSION, hp.VERSION,
                              round(self.watchdog_s * 1e6)), addr)

    def _on_command(self, cmd: hp.Command, addr: tuple[str, int]) -> None:
        if self._accept(cmd, addr):
            self._advance()
            self._reply()

    def _accept(self, cmd: hp.Command, addr: tuple[str, int]) -> bool:
        """Take ``cmd`` as the session's command: its torque from now on and its time as the target of the
        stepping (:meth:`_advance`); False (answered or dropped) when it is not the session's next command."""
        if self._session is None or cmd.session != self._session or addr != self._client:
            self._send(hp.Error(cmd.session, cmd.seq, hp.ErrorCode.NO_SESSION), addr)
            return False
        if self._last_seq is not None and hp.seq_age(self._last_seq, cmd.seq) >= 0:
            self._counts["stale_commands"] += 1
            return False
        self._last_seq = cmd.seq
        self._command = cmd
        self._counts["commands"] += 1
        self._armed, self._last_command_at = True, time.monotonic()
        if cmd.mode is hp.Mode.SAFE_STOP:
            self._latched |= hp.Status.SAFE_STOP
        if self._latched:
            self._torque[0] = 0.0
        elif cmd.mode is hp.Mode.RUN:
            self._torque[0] = cmd.effort
        # whole base steps up to the command's time; a time between two steps waits for the next command
        self._target = max(self._steps, (cmd.time_us - self._start_us) // _STEP_US)
        if (self._target - self._steps) * BASE_STEP > self.max_step_s and not self._latched & hp.Status.FAULT:
            self._latched |= hp.Status.FAULT | hp.Status.SAFE_STOP
            self._torque[0] = 0.0
            self.fault_reason = (f"command {cmd.seq} asks to step {(self._target - self._steps) * BASE_STEP:.6g} s "
                                 f"(more than max_step_s = {self.max_step_s:g} s)")
        if self._latched & hp.Status.FAULT:
            self._target = self._steps  # a failed co-simulation is not stepped again; its last values are reported
        return True

    def _advance(self, stop: Callable[[], bool] | None = None) -> bool:
        """Step the co-simulation towards the current command's time; with ``stop``, return as soon as it holds
        after a base step (the rest of the command's steps wait for the next call). True when the command's time
        is reached."""
        ex = self._execution
        assert ex is not None
        try:
            while self._steps < self._target:
                ex.step()
                self._steps += 1
                self._counts["base_steps"] += 1
                if stop is not None and stop():
                    break
        except (ComponentError, ValueError, RuntimeError) as e:  # an FMU failed: this walk cannot go on
            if self._hosted:
                raise  # the trial's own error (run_trial ends errored)
            self._latched |= hp.Status.FAULT | hp.Status.SAFE_STOP
            self._torque[0] = 0.0
            self.fault_reason = f"the co-simulation failed at t = {self._steps * BASE_STEP:.3f} s: {e}"
            self._steps = self._target
        return self._steps >= self._target

    def _reply(self, status: hp.Status | None = None) -> None:
        """SENSORS then REPLY to the current command, from the co-simulation's values now (and, hosting a trial,
        first an INFO with the trial's table whenever the tuner has changed it)."""
        cmd, addr = self._command, self._client
        assert cmd is not None and addr is not None and self._execution is not None
        v = self._execution.values
        device_us = self._start_us + self._steps * _STEP_US
        self._send_table(cmd.session, addr)
        channels = tuple(sign * float(v[i]) for i, sign in self._sensor_index)
        self._send(hp.Sensors(cmd.session, cmd.seq, device_us, channels), addr)
        status = self._latched | (status or hp.Status(0))
        if self._saturated is not None and v[self._saturated] > 0.5:
            status |= hp.Status.SATURATED
        self._send(hp.Reply(cmd.session, cmd.seq, device_us, *(float(v[i]) for i in self._reply_index), status),
                   addr)
        self._command = None


TABLE_LAYOUT = 3.0
"""The ``layout`` of the INFO a hosted leg sends whenever the trial's tuner changes the table (values 0–11 the table,
as :data:`INFO_CHANNELS`' first twelve, then three zeros): the controller is to walk with it from then on."""
FIRST_COMMAND_S = 120.0
"""How long [s, wall clock] a hosted leg waits for its controller's first command (someone has to start it)."""


class HostedLeg(VirtualLegServer):
    """The virtual leg of a tuning trial: the trial's co-simulation (its walker, actuator FMU, intact side and the
    tuner), served to an Open Source Leg controller at UDP ``host:port`` (0: a free port), which sends the knee
    torque as it would to its leg (``examples/osl_knee_fsm.py --leg udp://…``). The trial steps the co-simulation
    only as far as the controller's commands reach (:meth:`run_until`), so the walk is lock-step with it; the
    tuner's tables go to the controller in INFO packets of :data:`TABLE_LAYOUT`; when the trial ends the last
    command is answered with SAFE_STOP (:meth:`close`). A controller silent for ``watchdog_s`` [s, wall clock]
    faults the trial (``HardwareFault``)."""

    _hosted = True

    def __init__(self, walker: str, walker_parameters: Mapping[str, float] | None = None, port: int = 0, *,
                 host: str = "127.0.0.1", watchdog_s: float = 10.0, announce: Callable[[str], None] | None = None,
                 ) -> None:
        super().__init__(walker_parameters=walker_parameters, port=port, host=host, watchdog_s=watchdog_s,
                         walker=walker)
        self._controller: ProsthesisController | None = None
        self._sent_table: tuple[float, ...] | None = None
        self._announce = announce

    def controller(self, **kwargs: object) -> ProsthesisController:
        """The trial's prosthesis controller (:class:`~kneecosim.remote_torque.RemoteTorqueController` on this
        leg's torque; ``kwargs`` as :class:`~kneecosim.tuner.fsm.ProsthesisController`'s)."""
        from kneecosim.remote_torque import RemoteTorqueController

        self._controller = RemoteTorqueController(self._torque, **kwargs)
        return self._controller

    def attach(self, execution: Execution) -> None:
        """Serve ``execution``, the trial's initialised co-simulation; announce the address."""
        self._bind(execution)
        if self._announce is not None:
            self._announce(self.address)

    def _on_hello(self, hello: hp.Hello, addr: tuple[str, int]) -> None:
        if self._session is not None and not (hello.session == self._session and addr == self._client):
            self._send(hp.Error(hello.session, 0, hp.ErrorCode.NO_SESSION), addr)  # one controller per trial
            return
        if self._session is None:
            assert self._controller is not None
            self.info = session_info(self.walker, self.walker_parameters, self._controller.impedance)
            self._sent_table = self.info[:12]
        super()._on_hello(hello, addr)

    def _open_system(self) -> None:
        pass  # the trial's co-simulation is served (attach), not a walk of the server's own

    def _send_table(self, session: int, addr: tuple[str, int]) -> None:
        assert self._controller is not None
        table = tuple(float(v) for v in self._controller.impedance.values.ravel())
        if table != self._sent_table:
            self._send(hp.Info(session, (*table, 0.0, 0.0, 0.0, TABLE_LAYOUT)), addr)
            self._sent_table = table

    def run_until(self, t_limit: float, stop: Callable[[Execution], bool]) -> None:
        """Step the trial's co-simulation as the controller's commands ask, answering each, until ``stop`` holds
        after a base step or the time reaches ``t_limit`` [s]."""
        from kneecosim.trial import HardwareFault

        ex = self._execution
        assert ex is not None

        def done() -> bool:
            return ex.time >= t_limit - 1e-9 or bool(stop(ex))

        while not done():
            if self._command is not None:
                if self._advance(done):
                    self._reply()
                continue
            wait = self.watchdog_s if self._armed else FIRST_COMMAND_S
            deadline = time.monotonic() + wait
            while self._command is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise HardwareFault(f"the OSL controller at {self._client or 'no address'} sent no command for "
                                        f"{wait:g} s (t = {ex.time:.3f} s)" if self._armed else
                                        f"no OSL controller connected to {self.address} within {wait:g} s")
                try:
                    readable, _, _ = select.select([self._sock], [], [], remaining)
                except InterruptedError:
                    continue
                if readable:
                    self._drain(until_command=True)

    def close(self) -> None:
        """Answer the command in hand with SAFE_STOP (the trial has ended: the controller stops), then close."""
        if self._command is not None and self._execution is not None:
            with contextlib.suppress(Exception):
                self._reply(hp.Status.SAFE_STOP)
        super().close()  # the trial's system is the trial's to close: the leg holds none of its own


# ---------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``kneecosim virtual-leg``."""
    parser.add_argument("--port", type=int, required=True, help="UDP port to listen on (0: any free port)")
    parser.add_argument("--host", default="127.0.0.1", help="IPv4 address to listen on (default: %(default)s)")
    parser.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="folder holding the FMUs (default: %(default)s)")
    from kneecosim.prosthesis_system import DEFAULT_WALKER, walkers

    parser.add_argument("--subject", help="virtual subject: a name of models/subjects or a subject file (.toml) "
                                          "(default: nominal on walker, the FMU's defaults on walker_feet)")
    parser.add_argument("--walker", choices=walkers(),
                        help="the walker FMU served; walker_feet: the 7-segment walker with feet "
                             f"(default: the subject's, else {DEFAULT_WALKER})")
    parser.add_argument("--watchdog-s", type=float, default=10.0,
                        help="zero torque after this long without commands [s] (default: %(default)s)")
    parser.add_argument("--nominal-impedance", help="impedance table (JSON) the INFO sends as the subject's nominal, "
                        "instead of the walker's (a prosthesis fitted to this subject)")


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM, then raise ``KeyboardInterrupt`` or :class:`kneecosim.stopping.Terminated`."""
    from kneecosim.prosthesis_system import check_fmus, fmu_files, subject_walker_parameters

    name, walker = subject_walker_parameters(args.subject, getattr(args, "walker", None))
    check_fmus(fmu_files(Path(args.fmus), walker=name))
    from kneecosim.tuner.impedance import ImpedanceTable

    nominal = ImpedanceTable.load(Path(args.nominal_impedance)) if getattr(args, "nominal_impedance", None) else None
    server = VirtualLegServer(Path(args.fmus), walker, args.port, host=args.host, watchdog_s=args.watchdog_s,
                              walker=name, nominal=nominal)
    server.on_session = lambda session, addr: print(f"virtual-leg: session {session} from {addr[0]}:{addr[1]}",
                                                    flush=True)

    try:
        with signals_stop(server.request_stop, "virtual-leg"):
            print(f"virtual-leg: subject {args.subject or 'nominal'} on {name} at {server.address}", flush=True)
            server.serve_forever()
            s = server.stats
            print(f"virtual-leg: stopped after {s.sessions} sessions, {s.commands} commands, {s.base_steps} base "
                  "steps", flush=True)
    finally:
        server.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m kneecosim.virtual_leg --port P [...]``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="kneecosim virtual-leg", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except Terminated:
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except (ValueError, OSError) as e:
        print(f"virtual-leg: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
