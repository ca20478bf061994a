"""The machine's floor (stepper/floor.py): the real-time loop's deadlines with no model."""

from __future__ import annotations

import threading
import time

import numpy as np

from valve_emulators.stepper.floor import BINS_PER_TICK, Floor, deadline_loop


def test_the_deadline_loop_counts_missed_deadlines_as_late_ticks_and_catches_up():
    """An origin 10 ticks in the past: those ticks are run at once, each recorded a tick or more late."""
    period = 1_000_000
    deadline_loop(0, period, np.ones(1, dtype=np.int64), np.zeros(4096, dtype=np.int64),
                  np.zeros(2, dtype=np.int64))  # compiled (or loaded) before the clock starts
    hist = np.zeros(4096, dtype=np.int64)
    stop = np.zeros(1, dtype=np.int64)
    origin = time.monotonic_ns() - 11 * period
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("k", deadline_loop(
        origin, period, stop, hist, np.zeros(2, dtype=np.int64))))
    thread.start()
    time.sleep(0.2)
    stop[0] = 1
    thread.join(5.0)
    assert result["k"] == hist.sum() >= 150
    assert hist[BINS_PER_TICK:].sum() >= 9  # the ten ticks that were due before it started


def test_a_floor_thread_ticks_at_its_rate_and_reports_its_share():
    floor = Floor(1000.0).start()
    time.sleep(0.5)
    floor.stop()
    assert 350 <= floor.ticks <= 520
    assert 0.0 <= floor.beyond_one_tick() <= 1.0
    assert floor.worst_ticks() >= floor.p999_ticks() > 0.0
