"""ValveRuntime without ROS: model time is wall time, late ticks are caught up, stalls jump once.

The compiled loop is driven directly on a grid whose origin the test places
in the past (so "late" and "very late" are exact, not timing luck), and the
runtime's threads are run for real where the claim is about them.
"""

from __future__ import annotations

import ctypes
import time

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.runtime import ValveRuntime
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.stepper import realtime as rt

INCH = 0.0254


@pytest.fixture(scope="module")
def brake():
    return create("brake_valve")


def _grid(stepper: FixedRateStepper, behind_ticks: int, max_late: int) -> np.ndarray:
    """A clock whose tick 0 ended ``behind_ticks`` ticks ago: that many ticks are due at once."""
    stepper.warm_up()  # compiled (or loaded) now, not inside the measured span
    period = int(round(stepper.dt * 1e9))
    return rt.new_clock(period, time.monotonic_ns() - (behind_ticks + 1) * period, max_late)


def test_a_late_wake_catches_up_every_missed_tick_without_a_jump(brake):
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 50, max_late=100)
    clock[rt.CK_K_END] = 60
    t0 = time.monotonic()
    st.realtime_chunk(clock, st.time, rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64))
    spent = time.monotonic() - t0
    if clock[rt.CK_JUMPS]:
        # only a machine that took the loop's CPU for longer than the bound's slack (50 ticks) may
        # force a jump here (a loaded CI host); then the span took at least that long
        assert spent >= 0.05, (spent, clock[rt.CK_JUMPS])
        return
    assert clock[rt.CK_K] == 60 and clock[rt.CK_TICKS] == 60, "every tick of the span is integrated"
    assert clock[rt.CK_LATE] >= 45, "the ticks run after their next tick's end are counted as late"
    # one catch-up of the 50 due ticks; a preemption inside it (a loaded machine) can make a second one
    assert clock[rt.CK_CATCHUPS] >= 1 and clock[rt.CK_MAX_CATCHUP] >= 45
    assert st.time == pytest.approx(60 * st.dt)


def test_a_wake_beyond_the_catch_up_bound_jumps_once_and_is_back_within_a_tick(brake):
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 2000, max_late=100)  # 2 s stopped (SIGSTOP, a frozen machine)
    clock[rt.CK_K_END] = 2005
    x0 = st.state.copy()
    st.realtime_chunk(clock, st.time, rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64))
    assert clock[rt.CK_JUMPS] == 1 and 1990 <= clock[rt.CK_JUMPED] <= 2001
    assert clock[rt.CK_TICKS] <= 10, "the work after a jump is bounded: the state is held, not integrated"
    assert np.allclose(st.state, x0, rtol=1e-6, atol=1e-12), "at rest the held state stays the rest state"
    lag = clock[rt.CK_LAG_NOW] / clock[rt.CK_PERIOD]
    assert lag < 1.0, f"the lag is back within one tick after the jump ({lag:.2f} ticks)"


def test_inputs_are_applied_at_their_receive_instant_inside_the_tick(brake):
    """Two runs of the same late span, the pedal edge 0.3 ms into tick 5 or at its start, differ."""
    def run(offset_ns: int) -> float:
        st = FixedRateStepper(brake, 1000.0)
        clock = _grid(st, 40, max_late=100)
        clock[rt.CK_K_END] = 40
        inbox = rt.Inbox()
        inbox.put(0, 0.2 * INCH, int(clock[rt.CK_ORIGIN] + 5 * clock[rt.CK_PERIOD] + offset_ns))
        st.realtime_chunk(clock, st.time, inbox, rt.new_hist(), np.zeros(2, dtype=np.int64))
        assert clock[rt.CK_EVENTS] == 1 and clock[rt.CK_EV_LATE] == 0
        return float(st.outputs()[0])

    offline = FixedRateStepper(brake, 1000.0)
    u1 = offline.u.copy()
    u1[0] = 0.2 * INCH
    for k in range(40):
        offline.tick(events=[(offline.time + 0.3e-3, u1)] if k == 5 else ())
    assert run(300_000) == pytest.approx(float(offline.outputs()[0]), rel=1e-9), \
        "the real-time loop places the edge where the offline stepper does"
    assert run(300_000) != run(0)


def _offline_with_edge(brake, n_ticks: int, edge_tick: int, offset_s: float) -> float:
    offline = FixedRateStepper(brake, 1000.0)
    u1 = offline.u.copy()
    u1[0] = 0.2 * INCH
    for k in range(n_ticks):
        offline.tick(events=[(offline.time + offset_s, u1)] if k == edge_tick else ())
    return float(offline.outputs()[0])


def test_an_event_that_reached_the_ring_after_its_tick_ran_runs_that_tick_again(brake):
    """The pedal edge stamped 0.3 ms into tick 5 reaches the ring only after tick 5 ran (the receive
    thread woke late): tick 5 is run again from its start with the edge in place, as offline."""
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 40, max_late=100)
    inbox, hist, ts = rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64)
    clock[rt.CK_K_END] = 6  # ticks 0..5 have run
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    inbox.put(0, 0.2 * INCH, int(clock[rt.CK_ORIGIN] + 5 * clock[rt.CK_PERIOD] + 300_000))
    clock[rt.CK_K_END] = 40
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    assert clock[rt.CK_EV_LATE] == 1 and clock[rt.CK_EV_REPLAYED] == 1 and clock[rt.CK_EVENTS] == 1
    assert float(st.outputs()[0]) == pytest.approx(_offline_with_edge(brake, 40, 5, 0.3e-3), rel=1e-9)


@pytest.mark.parametrize("back", [2, rt.REPLAY_TICKS])
def test_an_event_a_few_ticks_late_runs_those_ticks_again(brake, back):
    """Stamped 0.3 ms into tick 5, it reaches the ring only after tick 4 + back ran: the ticks from 5 on
    run again with the edge in place, as offline."""
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 40, max_late=100)
    inbox, hist, ts = rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64)
    clock[rt.CK_K_END] = 5 + back
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    inbox.put(0, 0.2 * INCH, int(clock[rt.CK_ORIGIN] + 5 * clock[rt.CK_PERIOD] + 300_000))
    clock[rt.CK_K_END] = 40
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    assert clock[rt.CK_EV_LATE] == 1 and clock[rt.CK_EV_REPLAYED] == 1 and clock[rt.CK_REPLAYED_TICKS] == back
    assert float(st.outputs()[0]) == pytest.approx(_offline_with_edge(brake, 40, 5, 0.3e-3), rel=1e-9)


def test_an_event_older_than_the_ticks_on_record_is_applied_at_the_oldest_ones_start(brake):
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 40, max_late=100)
    inbox, hist, ts = rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64)
    clock[rt.CK_K_END] = 9  # ticks 0..8 have run: 5..8 are on record, tick 3 no longer
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    inbox.put(0, 0.2 * INCH, int(clock[rt.CK_ORIGIN] + 3 * clock[rt.CK_PERIOD] + 300_000))
    clock[rt.CK_K_END] = 40
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    assert clock[rt.CK_EV_LATE] == 1 and clock[rt.CK_EV_REPLAYED] == 0
    assert clock[rt.CK_REPLAYED_TICKS] == rt.REPLAY_TICKS
    assert float(st.outputs()[0]) == pytest.approx(_offline_with_edge(brake, 40, 9 - rt.REPLAY_TICKS, 0.0),
                                                   rel=1e-9)


def test_no_replay_across_a_change_of_the_state_between_chunks(brake):
    """What Python changed between two chunks (a reset, other inputs) is not undone by a replay."""
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 40, max_late=100)
    inbox, hist, ts = rt.Inbox(), rt.new_hist(), np.zeros(2, dtype=np.int64)
    clock[rt.CK_K_END] = 6
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    st.u[0] = 0.1 * INCH
    inbox.put(0, 0.2 * INCH, int(clock[rt.CK_ORIGIN] + 5 * clock[rt.CK_PERIOD] + 300_000))
    clock[rt.CK_K_END] = 40
    st.realtime_chunk(clock, 0.0, inbox, hist, ts)
    assert clock[rt.CK_EV_LATE] == 1 and clock[rt.CK_EV_REPLAYED] == 0


def test_the_watchdog_applies_the_fail_safe_inside_the_loop_and_commands_clear_it(brake):
    # 0.3 s timeout: each check below follows the event it checks within far less than that even on a
    # loaded 2-core machine (with 0.05 s a 50 ms stall between the clearing command and the diagnostics
    # read counted a second, genuine, trip)
    runtime = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=100.0, input_timeout_s=0.3)
    runtime.start()
    try:
        runtime.submit("pedal_travel", 0.2 * INCH)
        time.sleep(0.02)
        assert not runtime.watchdog_tripped
        deadline = time.monotonic() + 5.0
        while not runtime.watchdog_tripped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert runtime.watchdog_tripped and runtime.u_commanded[0] == 0.0, "pedal released after the timeout"
        runtime.submit("pedal_travel", 0.1 * INCH)
        deadline = time.monotonic() + 5.0
        while runtime.watchdog_tripped and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not runtime.watchdog_tripped and runtime.u_commanded[0] == pytest.approx(0.1 * INCH)
        assert runtime.diagnostics().values["watchdog_trips"] == "1"
    finally:
        runtime.stop()


def test_model_time_stays_on_the_wall_clock_while_another_thread_holds_the_gil(brake):
    """The ticks need no GIL: 0.3 s of a C call that holds it leaves model time on the wall clock."""
    runtime = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=100.0, input_timeout_s=10.0)
    runtime.start()
    try:
        time.sleep(0.3)
        k0 = runtime.ticks
        hold = ctypes.PyDLL(None).usleep
        hold.argtypes = [ctypes.c_uint]
        j0 = runtime.timing()["jumped_s"]
        t0 = time.monotonic()
        hold(300_000)
        ticks_during = runtime.ticks - k0  # read right after: the loop ran while we held the GIL
        held = time.monotonic() - t0
        # model time went on during the hold: integrated, or (a loaded machine that starved the loop
        # thread past its catch-up bound) jumped; a loop that needed the GIL would have done neither
        jumped = (runtime.timing()["jumped_s"] - j0) * 1000.0
        assert ticks_during + jumped >= 0.9 * held * 1000.0, (ticks_during, jumped, held)
        assert abs(runtime.model_time() - (time.monotonic() - runtime.origin)) < 0.05
    finally:
        runtime.stop()


def test_sinks_get_the_newest_tick_at_their_rate_on_the_grid(brake):
    seen: list[float] = []
    runtime = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=100.0, input_timeout_s=10.0,
                           on_publish=lambda t, y: seen.append(t))
    runtime.start()
    try:
        time.sleep(1.0)
    finally:
        runtime.stop()
    first_s = [t for t in seen if t <= 1.0]  # model time: a loaded machine oversleeps the 1 s
    assert 80 <= len(first_s) <= 102, len(first_s)
    ticks = np.round(np.array(seen) * 1000.0).astype(int)
    assert np.all(np.diff(seen) > 0)
    slots = ticks // 10
    assert np.all(np.diff(slots) > 0), "at most one sample per 10 ms publish slot"
    # On a quiet machine every sample is a multiple of 10 ticks; a starved output thread takes the newest
    # tick when it wakes (26, 64, ... seen with the machine's 2 cores fully loaded: 61 % on the grid). A
    # sink fed without the grid would be on it about 1 time in 10.
    on_grid = float(np.mean(ticks % 10 == 0))
    assert on_grid > 0.4, f"{on_grid:.0%} of the samples on the 10-tick grid"



def test_a_failed_tick_resets_to_rest_once_and_the_next_ticks_go_on(brake):
    """A NaN input slipped into the ring: that tick fails and resets; a good input after it is integrated."""
    st = FixedRateStepper(brake, 1000.0)
    clock = _grid(st, 30, max_late=100)
    clock[rt.CK_K_END] = 30
    inbox = rt.Inbox()
    origin, period = int(clock[rt.CK_ORIGIN]), int(clock[rt.CK_PERIOD])
    inbox.put(0, float("nan"), origin + 2 * period + 100_000)
    inbox.put(0, 0.2 * INCH, origin + 3 * period + 100_000)
    st.realtime_chunk(clock, st.time, inbox, rt.new_hist(), np.zeros(2, dtype=np.int64))
    assert 1 <= clock[rt.CK_FAILED] <= 2
    assert np.all(np.isfinite(st.state))
    rest = brake.rest_state(brake.default_inputs())
    assert not np.allclose(st.state, rest), "the ticks after the failure are kept (the pedal moved the valve)"


def test_the_output_thread_runs_at_the_priority_its_runtimes_ask_for_while_it_serves_them():
    """Two below the real-time thread's (a SCHED_FIFO 50 valve: 48); once it served its last runtime, the
    next thread starts from the next runtime's priority, not from the highest one it ever served."""
    from valve_emulators.process import OutputThread, feeder_priority

    class Idle:
        def __init__(self, priority: int) -> None:
            self.output_priority = priority

        def _due_ns(self) -> None:
            return None

        def _serve(self, now_ns: int) -> None:
            raise AssertionError("nothing is due")

    assert feeder_priority(50, 2) == 48 and feeder_priority(2, 2) == 0 and feeder_priority(0, 1) == 0
    out = OutputThread()
    rt = Idle(feeder_priority(50, 2))
    out.add(rt)
    thread = out.thread
    assert out.priority == 48
    out.remove(rt)
    thread.join(timeout=5.0)
    assert not thread.is_alive() and out.priority == 0
    out.add(Idle(0))
    assert out.priority == 0
    out.remove(out._served[0])


def _fifo_allowed() -> bool:
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.skipif(not _fifo_allowed(), reason="SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
def test_the_python_threads_of_a_real_time_process_leave_the_normal_class_and_come_back():
    """Every Python thread in the normal class goes to SCHED_FIFO (none is left to hold the GIL while starved,
    a feeder waiting behind it); a thread already real-time keeps its priority; restore puts them back."""
    import os
    import threading

    from valve_emulators.process import fifo_python_threads, restore_scheduling

    release = threading.Event()
    started = threading.Barrier(3)

    def idle(priority: int) -> None:
        if priority:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        started.wait()
        release.wait()

    normal = threading.Thread(target=idle, args=(0,), daemon=True)
    feeder = threading.Thread(target=idle, args=(48,), daemon=True)
    normal.start()
    feeder.start()
    started.wait()
    try:
        moved = fifo_python_threads(40)
        tids = {tid for tid, _, _ in moved}
        assert {threading.main_thread().native_id, normal.native_id} <= tids
        assert feeder.native_id not in tids
        for t, prio in ((normal, 40), (threading.main_thread(), 40), (feeder, 48)):
            assert os.sched_getscheduler(t.native_id) == os.SCHED_FIFO
            assert os.sched_getparam(t.native_id).sched_priority == prio
        assert fifo_python_threads(40) == [], "nothing left in the normal class"
        restore_scheduling(moved)
        assert os.sched_getscheduler(normal.native_id) == os.SCHED_OTHER
        assert os.sched_getscheduler(threading.main_thread().native_id) == os.SCHED_OTHER
        assert os.sched_getscheduler(feeder.native_id) == os.SCHED_FIFO
    finally:
        restore_scheduling(moved if "moved" in locals() else [])
        release.set()
        normal.join(timeout=5.0)
        feeder.join(timeout=5.0)
    assert fifo_python_threads(0) == []


def test_the_runtimes_of_a_process_share_one_output_thread_and_each_gets_its_rate(brake):
    """Two valves at 100 and 50 Hz hand-overs: one thread serves both; a stopped one is no longer served."""
    import threading

    from valve_emulators.process import OutputThread

    seen: dict[str, list[tuple[float, str]]] = {"a": [], "b": []}

    def sink(key: str):
        return lambda t, y: seen[key].append((t, threading.current_thread().name))

    a = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=100.0, input_timeout_s=10.0, on_publish=sink("a"))
    b = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=50.0, input_timeout_s=10.0, on_publish=sink("b"))
    a.start()
    b.start()
    try:
        time.sleep(1.0)
        b.stop()
        n_b = len(seen["b"])
        time.sleep(0.3)
        assert len(seen["b"]) == n_b, "a stopped runtime is not served"
        assert OutputThread.shared().serving(a) and not OutputThread.shared().serving(b)
    finally:
        a.stop()
        b.stop()
    assert 80 <= len([t for t, _ in seen["a"] if t <= 1.0]) <= 102
    assert 40 <= len([t for t, _ in seen["b"] if t <= 1.0]) <= 52
    threads = {name for log in seen.values() for _, name in log}
    assert threads == {"valve-output"}, threads
    for t in (0.5, 1.0):  # the thread ends with its last runtime and starts again with the next one
        deadline = time.monotonic() + t
        while OutputThread.shared().thread is not None and time.monotonic() < deadline:
            time.sleep(0.01)
    assert OutputThread.shared().thread is None


def test_full_garbage_collections_are_off_while_a_runtime_runs_and_back_after(brake):
    import gc

    from valve_emulators.process import gc_status

    before = gc.get_threshold()
    runtime = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=10.0, input_timeout_s=10.0)
    runtime.start()
    try:
        assert gc_status()["gc_full_collections_off"] is True
        assert gc.get_threshold()[2] > 10**6 and gc.get_freeze_count() > 0
        assert runtime.diagnostics().values["gc_full_collections_off"] == "True"
    finally:
        runtime.stop()
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0


def test_submit_accepts_exactly_what_the_models_input_check_accepts(brake):
    """submit's fast bounds check is the model's check_input: same accept/refuse for edge values."""
    runtime = ValveRuntime(brake, rate_hz=1000.0, publish_rate_hz=10.0, input_timeout_s=10.0)
    for sig in brake.inputs:
        span = sig.maximum - sig.minimum
        for value in (float("nan"), float("inf"), -float("inf"), sig.minimum, sig.maximum,
                      sig.minimum - 1e-9 * span, sig.maximum + 1e-9 * span, 0.5 * (sig.minimum + sig.maximum)):
            expected = brake.check_input(sig.name, value)
            got = runtime.submit_ns(sig.name, value, time.monotonic_ns())
            assert (got is None) == (expected is None), (sig.name, value, got, expected)
            if expected is not None:
                assert got == expected
    assert runtime.submit_ns("no_such_input", 1.0) == brake.check_input("no_such_input", 1.0)
