"""Run in the OSL environment by ``tests/test_osl.py`` (``.venv-osl/bin/python tests/osl_bench_probe.py``): the bench
of ``osl/kneecosim_osl/bench.py`` serving the physics double on loopback, watched from inside the process, so that
what its actuator is commanded is seen directly. Prints one JSON object:

- the watchdog: HELLO, 20 RUN commands of 10 N·m at 1 ms, then silence; when the actuator's commanded torque went
  to zero [s after the last command], and the status and torque of a command sent after the trip;
- the SDK's safety: an actuator whose ``update()`` raises the SDK's ``ThermalLimitException``; the reply's status
  and the commanded torque after it.
"""

from __future__ import annotations

import json
import socket
import threading
import time

from opensourceleg.math import ThermalLimitException

from kneecosim_osl.bench import OSLBench
from kneecosim_osl.protocol import hil_protocol as hp
from kneecosim_osl.simulated import SimulatedActuator

WATCHDOG_S = 0.05


class OverheatingActuator(SimulatedActuator):
    """The double, whose thermal check fails at its 5th update (as the SDK's Dephy driver raises it)."""

    def update(self) -> None:
        super().update()
        if self.updates >= 5:
            raise ThermalLimitException()


def serve(actuator: SimulatedActuator) -> tuple[OSLBench, threading.Thread, socket.socket]:
    bench = OSLBench(actuator, 0, watchdog_s=WATCHDOG_S)
    bench.start_actuator()
    thread = threading.Thread(target=bench.serve_forever, daemon=True)
    thread.start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    sock.connect(("127.0.0.1", bench.port))
    sock.send(hp.encode(hp.Hello(7, 0)))
    assert isinstance(hp.decode(sock.recv(2048)), hp.Info)  # the bench's INFO comes just before its WELCOME
    assert isinstance(hp.decode(sock.recv(2048)), hp.Welcome)
    return bench, thread, sock


def command(sock: socket.socket, seq: int, torque: float) -> hp.Reply:
    sock.send(hp.encode(hp.Command(7, seq, seq * 1000, torque, 0.0, 0.0, hp.Mode.RUN)))
    return hp.decode_reply(sock.recv(2048))


def stop(bench: OSLBench, thread: threading.Thread, sock: socket.socket) -> None:
    bench.request_stop()
    thread.join(2.0)
    bench.close()
    sock.close()


def watchdog() -> dict:
    act = SimulatedActuator()
    bench, thread, sock = serve(act)
    before_first = act.commanded_output_torque
    for seq in range(1, 21):
        reply = command(sock, seq, 10.0)
    running = act.commanded_output_torque
    last = time.monotonic()
    zero_after = None
    while time.monotonic() - last < 1.0:
        if act.commanded_output_torque == 0.0:
            zero_after = time.monotonic() - last
            break
        time.sleep(0.0002)
    late = command(sock, 21, 10.0)
    out = {"watchdog_s": WATCHDOG_S, "torque_before_first_command": before_first, "torque_running": running,
           "running_status": int(reply.status), "zero_after_s": zero_after, "late_status": int(late.status),
           "torque_after_late_command": act.commanded_output_torque, "trips": bench.stats.watchdog_trips}
    stop(bench, thread, sock)
    return out


def thermal_fault() -> dict:
    act = OverheatingActuator()
    bench, thread, sock = serve(act)
    statuses = [int(command(sock, seq, 10.0).status) for seq in range(1, 8)]
    out = {"statuses": statuses, "torque_after": act.commanded_output_torque, "reason": bench.fault_reason}
    stop(bench, thread, sock)
    return out


if __name__ == "__main__":
    print(json.dumps({"watchdog": watchdog(), "thermal": thermal_fault()}))
