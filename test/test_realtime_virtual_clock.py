"""The compiled real-time loop on a virtual clock: when it wakes is the test's choice, so what it counts is exact.

The clock is one of ``rt_chunk``'s declared free names: the runtime's copy reads
CLOCK_MONOTONIC, the test's copy (``Kernels.virtual_clock_chunk``) a virtual
instant in its ``timespec`` array. Same loop, same integration: the state after
the loop's ticks is the offline ``run``'s to the bit, on time or caught up.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.models import VALVES, load_class
from valve_emulators.stepper import FixedRateStepper, clock, kernels_for
from valve_emulators.stepper import realtime as rt

ORIGIN_NS = 1_000_000_000


@pytest.fixture(scope="module")
def model():
    return load_class(VALVES["servo_valve"])()


def _run_on_virtual_clock(model, woke_ns: int, ticks: int, max_late: int = 100):
    st = FixedRateStepper(model, model.node_rate_hz)
    period = int(round(st.dt * 1e9))
    grid = rt.new_clock(period, ORIGIN_NS, max_late)
    grid[rt.CK_K_END] = ticks
    now = np.array([ORIGIN_NS + woke_ns(period), 0], dtype=np.int64)  # [virtual instant, ns per reading]
    st.realtime_chunk(grid, 0.0, rt.Inbox(), rt.new_hist(), now, kernel=kernels_for(type(model)).virtual_clock_chunk())
    return st, grid, now, period


def _offline(model, ticks: int) -> np.ndarray:
    st = FixedRateStepper(model, model.node_rate_hz)
    st.run(ticks)
    return st.state


def test_the_runtimes_loop_reads_clock_monotonic(model):
    chunk = kernels_for(type(model)).rt_chunk
    assert chunk.py_func.__globals__["monotonic_ns"] is clock.monotonic_ns
    assert chunk.py_func.__globals__["sleep_until_ns"] is clock.sleep_until_ns


def test_on_time_every_tick_sleeps_to_its_end_and_none_is_late(model):
    st, grid, now, period = _run_on_virtual_clock(model, lambda period: 0, 40)
    assert grid[rt.CK_TICKS] == 40 and grid[rt.CK_K] == 40
    assert grid[rt.CK_LATE] == 0 and grid[rt.CK_CATCHUPS] == 0 and grid[rt.CK_JUMPS] == 0
    assert grid[rt.CK_LAG_MAX] == 0  # each tick done at the instant it ends (readings cost nothing here)
    assert now[0] == ORIGIN_NS + 40 * period
    assert st.state.tobytes() == _offline(model, 40).tobytes()


def test_a_wake_ten_and_a_half_ticks_late_catches_up_nine_ticks_and_runs_them_as_on_time(model):
    st, grid, now, period = _run_on_virtual_clock(model, lambda period: 10 * period + period // 2, 20)
    assert grid[rt.CK_TICKS] == 20
    assert grid[rt.CK_LATE] == 9  # ticks 0-8 ran after the end of the tick after them
    assert grid[rt.CK_CATCHUPS] == 1 and grid[rt.CK_MAX_CATCHUP] == 9
    assert grid[rt.CK_JUMPS] == 0
    assert st.state.tobytes() == _offline(model, 20).tobytes()


def test_a_wake_further_behind_than_max_late_jumps_model_time_with_the_state_held(model):
    st, grid, now, period = _run_on_virtual_clock(model, lambda period: 50 * period + period // 2, 20, max_late=5)
    assert grid[rt.CK_JUMPS] == 1 and grid[rt.CK_JUMPED] == 49
    assert grid[rt.CK_K] == 50 and grid[rt.CK_TICKS] == 1  # the newest due tick, then K_END moved past it
    assert st.time == pytest.approx(50 * st.dt)
