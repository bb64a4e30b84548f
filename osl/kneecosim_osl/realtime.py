"""Real-time scheduling for the OSL side's paced loops: kneecosim's own helper (``cosim/realtime.py``), loaded from
its file (:mod:`kneecosim_osl.shared`), so that the bench and the virtual leg ask for SCHED_FIFO under the same
contract as kneecosim's paced co-simulation and HIL emulator: granted where the OS allows it (Linux, root or
CAP_SYS_NICE), the calling thread's previous policy restored after, whether it was granted yielded.
"""

from __future__ import annotations

from kneecosim_osl.shared import load_cosim_module

_realtime = load_cosim_module("realtime")
realtime_scheduling = _realtime.realtime_scheduling
"""``with realtime_scheduling(priority=REALTIME_PRIORITY) as granted:`` (``cosim/realtime.py``)."""
REALTIME_PRIORITY: int = _realtime.REALTIME_PRIORITY
"""The SCHED_FIFO priority a paced loop asks for (1-99)."""
