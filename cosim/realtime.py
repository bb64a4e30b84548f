"""Real-time pacing: keep a fixed-step loop on the wall clock and count the steps that miss their slot.

With hardware in the loop the simulation must not run ahead of the device (its clock is the wall
clock) nor fall behind it unnoticed. The caller does one step of work and then calls
:meth:`RealTimePacer.wait_next`; step ``k`` (counting from 1) is due at ``start + k * step_s``.

Waiting sleeps until shortly before the deadline and spins the rest, because ``time.sleep`` on Linux
overshoots by 50-100 µs (more on a loaded machine), a tenth of a 1 kHz slot. A step whose work ends
after its deadline is an overrun; the schedule is not shifted by it, so the next steps run without
waiting until the loop has caught up and simulated time stays locked to wall time. If the loop falls
more than ``resync_s`` behind (a debugger stop, a swapped-out process) catching up is pointless: the
schedule is re-anchored at the current time and :attr:`RealTimePacer.resyncs` counts it.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

REALTIME_PRIORITY = 10
"""The SCHED_FIFO priority a paced loop asks for (Linux's 1-99): above every normal process, below the kernel's
own real-time threads."""


@contextlib.contextmanager
def realtime_scheduling(priority: int = REALTIME_PRIORITY) -> Iterator[bool]:
    """Run the calling thread, and the threads it starts meanwhile, under SCHED_FIFO at ``priority`` where the OS
    allows it (Linux, as root or with CAP_SYS_NICE); its former policy is restored after. Yields whether it was
    granted (elsewhere the loop runs as before).

    Why: the normal scheduler may wake a sleeping thread milliseconds late. On this project's 2-core VM, idle, a
    plain 1 kHz sleep-and-spin loop missed 9 % of its slots under SCHED_OTHER (the latest by 8.8 ms) and 1.7 %
    under SCHED_FIFO (by 1.7 ms); a paced co-simulation or HIL emulator sleeps in every slot. The kernel's
    real-time throttling (by default 95 % of each second per CPU) keeps a runaway loop from taking the machine."""
    if not hasattr(os, "sched_setscheduler") or not 1 <= priority <= 99:
        yield False
        return
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):  # not permitted (no privilege, a container's limit): run as before
        yield False
        return
    try:
        yield True
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


@dataclass(frozen=True)
class PacerStats:
    """A snapshot of a pacer's counts; times in seconds."""

    steps: int
    overruns: int
    max_lateness_s: float
    resyncs: int

    @property
    def overrun_rate(self) -> float:
        """Overruns per step (0 before the first step)."""
        return self.overruns / self.steps if self.steps else 0.0


class RealTimePacer:
    """Paces a loop at one step per ``step_s`` seconds of wall clock.

    ``spin_s`` [s]: how long before a deadline to stop sleeping and spin (0 = sleep only).
    ``resync_s`` [s]: lateness beyond which the schedule is re-anchored instead of caught up.
    ``clock``/``sleep``: injectable for tests (``time.perf_counter``/``time.sleep``).
    """

    def __init__(self, step_s: float, *, spin_s: float = 2e-4, resync_s: float = 0.1,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep) -> None:
        # checked here, not with kneecosim.checks: the Open Source Leg side loads this file by path, without kneecosim
        for what, value in (("step_s", step_s), ("resync_s", resync_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"RealTimePacer {what} = {value!r} must be a positive number of seconds")
        if not (isinstance(spin_s, (int, float)) and math.isfinite(spin_s) and 0 <= spin_s <= step_s):
            raise ValueError(f"RealTimePacer spin_s = {spin_s!r} must be in 0..step_s ({step_s}) seconds")
        self.step_s = float(step_s)
        self.spin_s = float(spin_s)
        # How late this machine wakes from a sleep, tracked as a slowly decaying maximum [s]: where wake-ups are slow
        # (a virtual machine whose host deschedules an idle virtual CPU: 1-10 ms measured, docs/architecture.md) the
        # pacer spins that much longer instead of sleeping through its deadline; on a machine that wakes on time it
        # stays near zero and the pacer sleeps as before.
        self.wake_margin_s = 0.0
        self.resync_s = float(resync_s)
        self._clock = clock
        self._sleep = sleep
        self.reset()

    def reset(self) -> None:
        """Start a new schedule now: the next :meth:`wait_next` ends step 1 at ``now + step_s``."""
        self._t0 = self._clock()
        self._k = 0
        self.steps = 0
        """Steps paced so far."""
        self.overruns = 0
        """Steps whose work ended after their deadline."""
        self.max_lateness_s = 0.0
        """The largest amount [s] by which a step's work ended after its deadline."""
        self.resyncs = 0
        """Times the schedule was re-anchored because the loop fell more than ``resync_s`` behind."""

    def wait_next(self) -> float:
        """End the current step: wait until its deadline, or count an overrun if that has passed.

        Returns the lateness [s] (> 0 for an overrun, else 0).
        """
        self._k += 1
        self.steps += 1
        deadline = self._t0 + self._k * self.step_s
        now = self._clock()
        late = now - deadline
        if late > 0:
            self.overruns += 1
            self.max_lateness_s = max(self.max_lateness_s, late)
            if late > self.resync_s:
                self._t0, self._k = now, 0
                self.resyncs += 1
            return late
        remaining = deadline - now
        margin = min(self.spin_s + 2.0 * self.wake_margin_s, self.step_s)
        if remaining > margin:
            wake = now + remaining - margin
            self._sleep(remaining - margin)
            overshoot = self._clock() - wake
            self.wake_margin_s = max(0.999 * self.wake_margin_s, overshoot)
        if margin > 0:
            while self._clock() < deadline:
                os.sched_yield()  # lets this process's other threads (a device served in-process) take the GIL
        return 0.0

    @property
    def stats(self) -> PacerStats:
        """The counts so far, as a frozen snapshot (for a trial's results)."""
        return PacerStats(self.steps, self.overruns, self.max_lateness_s, self.resyncs)

    @property
    def overrun_rate(self) -> float:
        """Overruns per step (0 before the first step)."""
        return self.overruns / self.steps if self.steps else 0.0
