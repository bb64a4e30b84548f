"""An observer that records signals of an execution into a table (pandas / Parquet).

    rec = Recorder(["walker.knee_r", "walker.knee_l"], decimation=10)   # every 10th base step
    execution.add_observer(rec)          # rec.every = decimation
    execution.initialize(); execution.run_until(5.0)
    rec.to_dataframe()                   # columns: time [s], walker.knee_r, walker.knee_l
    rec.write_parquet("out/timeseries.parquet")

Rows are taken at ``t0`` and after every ``decimation``-th base step. Buffers are preallocated and
grow by doubling (nothing is ever dropped: the capacity is only a first allocation), so recording
costs one row copy per sample. :meth:`Recorder.since` looks at the recent samples without copying.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from kneecosim.checks import check_int
from kneecosim.files import write_parquet_atomic

if TYPE_CHECKING:
    from kneecosim.cosim.master import Execution


class Recorder:
    """Records ``signals`` (``"component.variable"``; default: every output of every component).

    ``decimation``: keep one sample every that many base steps. ``capacity``: rows allocated up front
    (grows as needed); pass the expected number of rows to avoid regrowth.
    """

    def __init__(self, signals: Sequence[str] | None = None, *, decimation: int = 1, capacity: int = 1024) -> None:
        check_int("Recorder decimation", decimation, 1, hint="base steps")
        check_int("Recorder capacity", capacity, 1, hint="rows")
        if signals is not None:
            signals = list(signals)
            dup = sorted({s for s in signals if signals.count(s) > 1})
            if dup:
                raise ValueError(f"Recorder: signals {dup} are listed twice")
        self._requested = None if signals is None else tuple(signals)
        self.every = decimation
        self.signals: tuple[str, ...] = ()
        self._idx = np.zeros(0, dtype=np.intp)
        self._time = np.empty(capacity)
        self._data = np.empty((capacity, 0))
        self._capacity = capacity
        self._n = 0

    def attach(self, execution: Execution) -> None:
        """Resolve names to indices (raises :class:`KeyError` naming an unknown signal)."""
        if self._requested is None:
            outputs = [f"{m.name}.{o}" for m in execution.system.members for o in m.component.outputs]
            self.signals = tuple(outputs)
        else:
            self.signals = self._requested
        self._idx = np.array([execution.index(s) for s in self.signals], dtype=np.intp)
        self._data = np.empty((self._capacity, len(self.signals)))
        self._n = 0

    def native_recorder(self) -> bool:
        """Whether the master's native loop may append this recorder's rows itself, as :meth:`observe`
        would (not for a subclass or an instance whose ``observe`` is replaced: it would be bypassed)."""
        return type(self) is Recorder and "observe" not in vars(self)

    def observe(self, step: int, t: float, values: np.ndarray) -> None:
        """Append one row (step 0 means the execution was (re)initialised: start a new recording)."""
        n = 0 if step == 0 else self._n
        if n == self._capacity:
            self._grow()
        self._time[n] = t
        # the method, not np.take (a Python-level wrapper), and mode="clip" (the default "raise" copies
        # through a temporary buffer when ``out`` is given); the indices are valid, so the row is the same
        values.take(self._idx, out=self._data[n], mode="clip")
        self._n = n + 1

    def _grow(self) -> None:
        cap = 2 * self._capacity
        time = np.empty(cap)
        time[: self._n] = self._time[: self._n]
        data = np.empty((cap, self._data.shape[1]))
        data[: self._n] = self._data[: self._n]
        self._time, self._data, self._capacity = time, data, cap

    def clear(self) -> None:
        """Drop the recorded rows (keeps the signals)."""
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def time(self) -> np.ndarray:
        """Sample times [s] (a copy)."""
        return self._time[: self._n].copy()

    def column(self, signal: str) -> np.ndarray:
        """Recorded values of one signal (a copy)."""
        try:
            k = self.signals.index(signal)
        except ValueError:
            raise KeyError(f"signal {signal!r} is not recorded; recorded: {list(self.signals)}") from None
        return self._data[: self._n, k].copy()

    def since(self, t_start: float) -> dict[str, np.ndarray]:
        """The samples taken at or after ``t_start`` [s]: ``{"time": ..., signal: ...}``, without a copy.

        Costs O(log n) to find the first sample plus O(1) per signal whatever the length of the
        recording, so a caller that looks at the recent past (a gait cycle) pays for that, not for the
        whole history. The arrays are read-only views of the recorder's buffers: valid until the next
        :meth:`clear` or re-initialisation of the execution (later samples never touch them; a
        buffer that grows moves on to a new array and leaves the view intact). Sample times increase
        within a recording, so this is the same as masking ``time >= t_start``. Copy what is kept.
        """
        n = self._n
        i = int(np.searchsorted(self._time[:n], t_start, side="left"))
        out = {"time": self._time[i:n]}
        for k, s in enumerate(self.signals):
            out[s] = self._data[i:n, k]
        for a in out.values():
            a.flags.writeable = False
        return out

    def to_dataframe(self) -> pd.DataFrame:
        """Column ``time`` [s], then one column per signal named ``component.variable``."""
        n = self._n
        cols = {"time": self._time[:n].copy()}
        for k, s in enumerate(self.signals):
            cols[s] = self._data[:n, k].copy()
        return pd.DataFrame(cols)

    def write_parquet(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dataframe` to ``path`` atomically (temporary file, then ``os.replace``)."""
        return write_parquet_atomic(path, self.to_dataframe())
