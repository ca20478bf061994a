"""The machine's floor for the real-time loop: the same deadlines with no model, measured beside it.

:func:`deadline_loop` is the real-time loop of :mod:`.realtime` with the
model taken out: compiled, without the GIL, sleeping to each absolute
CLOCK_MONOTONIC grid instant (``clock_nanosleep``) and recording how late it
woke, a missed tick run at once afterwards (as the loop catches up). What it
records is what the machine and its scheduler alone cost a tick; a valve
whose ticks are more often more than one tick behind than the floor's loses
them to its own work or its process, one at the floor's share loses them to
the machine. :class:`Floor` runs it in a thread (SCHED_FIFO like the valves
when asked) while a benchmark runs.

A shared machine's floor moves from one hour to the next, which is why the
benchmarks print it beside every figure (its measured values, with their
commands: docs/realtime.md).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from ..jit import njit
from .clock import monotonic_ns, sleep_until_ns

#: lateness histogram bins per tick (as the real-time loop's lag histogram)
BINS_PER_TICK = 64
BINS = 4096


@njit
def deadline_loop(origin_ns: int, period_ns: int, stop: np.ndarray, hist: np.ndarray,
                  ts: np.ndarray) -> int:  # pragma: no cover - compiled
    """Wake at ``origin_ns + (k + 1) * period_ns`` for k = 0, 1, ... until ``stop[0]`` is set.

    ``hist[b]`` counts ticks whose wake was ``b / BINS_PER_TICK`` ticks late
    (the last bin holds the rest); returns the number of ticks.
    """
    k = 0
    nbins = hist.shape[0]
    while stop[0] == 0:
        end = origin_ns + (k + 1) * period_ns
        now = monotonic_ns(ts)
        while now < end:
            sleep_until_ns(ts, end)
            now = monotonic_ns(ts)
        b = ((now - end) * BINS_PER_TICK) // period_ns
        if b >= nbins:
            b = nbins - 1
        hist[b] += 1
        k += 1
    return k


class Floor:
    """:func:`deadline_loop` at ``rate_hz`` in a thread of this process (SCHED_FIFO ``priority`` if > 0)."""

    def __init__(self, rate_hz: float, priority: int = 0) -> None:
        self.rate_hz = float(rate_hz)
        self.priority = int(priority)
        self.scheduling = "SCHED_OTHER"
        self.hist = np.zeros(BINS, dtype=np.int64)
        self._stop = np.zeros(1, dtype=np.int64)
        self._thread: threading.Thread | None = None
        deadline_loop(0, 1, np.ones(1, dtype=np.int64), np.zeros(BINS, dtype=np.int64),
                      np.zeros(2, dtype=np.int64))  # compiled (or loaded) now, not in the measured span

    def _run(self) -> None:
        if self.priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.scheduling = f"SCHED_FIFO {self.priority}"
            except (OSError, AttributeError) as exc:
                self.scheduling = f"SCHED_OTHER (SCHED_FIFO refused: {exc})"
        from ..process import timer_slack_1us

        timer_slack_1us()
        period = int(round(1e9 / self.rate_hz))
        deadline_loop(time.monotonic_ns(), period, self._stop, self.hist, np.zeros(2, dtype=np.int64))

    def start(self) -> Floor:
        self._stop[0] = 0
        self._thread = threading.Thread(target=self._run, name=f"floor-{self.rate_hz:g}Hz", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop[0] = 1
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    @property
    def ticks(self) -> int:
        return int(self.hist.sum())

    def beyond_one_tick(self) -> float:
        """Share (0..1) of ticks that woke more than one tick late."""
        n = self.ticks
        return float(self.hist[BINS_PER_TICK:].sum()) / n if n else 0.0

    def p999_ticks(self) -> float:
        n = self.ticks
        if not n:
            return 0.0
        b = int(np.searchsorted(np.cumsum(self.hist), 0.999 * n))
        return (b + 1) / BINS_PER_TICK

    def worst_ticks(self) -> float:
        nz = np.flatnonzero(self.hist)
        return (int(nz[-1]) + 1) / BINS_PER_TICK if nz.size else 0.0


__all__ = ["Floor", "deadline_loop", "BINS_PER_TICK"]
