"""Run in the OSL environment by ``tests/test_osl.py`` (``.venv-osl/bin/python tests/osl_realtime_probe.py``): the
OSL side's real-time scheduling, seen from inside the process. Prints one JSON object:

- ``nested``: the scheduling policy and priority of this thread before, inside ``realtime_scheduling(5)``, inside a
  ``realtime_scheduling(10)`` within it, after the inner block and after the outer (each block restores the policy
  it found, not the normal one), and whether each was granted;
- ``bench``: the policy of the bench's serving thread while it serves (read by its native thread id), and after;
- ``leg``: a paced virtual leg's thread between ``open()`` and ``close()`` and after, and a lock-step leg's.
"""

from __future__ import annotations

import json
import os
import time

from osl_bench_probe import serve, stop  # this folder is the script's: on its path

from kneecosim_osl.realtime import realtime_scheduling
from kneecosim_osl.simulated import SimulatedActuator
from kneecosim_osl.virtual_leg import Measurement, SimulatedClock, VirtualLeg


def policy(tid: int = 0) -> list[int]:
    """[policy, priority] of thread ``tid`` (0: this one)."""
    return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]


def nested() -> dict:
    out = {"before": policy()}
    with realtime_scheduling(5) as outer:
        out["outer"] = policy()
        with realtime_scheduling(10) as inner:
            out["inner"] = policy()
        out["after_inner"] = policy()
    out["after_outer"] = policy()
    out["granted"] = [outer, inner]
    return out


def bench() -> dict:
    b, thread, sock = serve(SimulatedActuator(tag="knee"))  # WELCOMEd: its thread is inside serve_forever
    serving = policy(thread.native_id)
    stop(b, thread, sock)
    return {"serving": serving, "granted": b.realtime_scheduled, "after": policy()}


class StubLink:
    """A link that answers without a server (the leg's scheduling is what is probed)."""

    address = "udp://127.0.0.1:1"

    def open(self) -> None:
        pass

    def exchange(self, torque: float, step_us: int) -> Measurement:
        return Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, {})

    def close(self) -> None:
        pass


def leg() -> dict:
    out = {}
    for name, clock in (("paced", None), ("lock_step", SimulatedClock())):
        v = VirtualLeg(StubLink(), clock)  # type: ignore[arg-type]
        v.open()
        out[name] = {"open": policy(), "granted": v.realtime_scheduled}
        v.close()
        out[name]["closed"] = policy()
    return out


if __name__ == "__main__":
    start = time.monotonic()
    print(json.dumps({"nested": nested(), "bench": bench(), "leg": leg(), "fifo": os.SCHED_FIFO,
                      "normal": os.sched_getscheduler(0), "s": time.monotonic() - start}))
