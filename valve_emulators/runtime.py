"""Real-time execution of one valve model, independent of ROS.

:class:`ValveRuntime` owns a :class:`~valve_emulators.stepper.FixedRateStepper`
and two threads:

* the **real-time thread** runs the compiled loop of
  :mod:`valve_emulators.stepper.realtime` and stays in it: ticks on a grid of
  absolute CLOCK_MONOTONIC instants, inputs from a lock-free ring at their
  receive instants, the watchdog, and every tick's outputs into an output
  ring, all without the GIL. It returns to Python only to apply a staged
  parameter or rate change, or to stop. No other thread of the process (a
  CAN receive thread, the ROS executor, a second valve, an ECU emulator)
  can delay a tick by holding the GIL;
* the **output thread** (one per process, shared by its runtimes:
  :class:`~valve_emulators.process.OutputThread`) wakes on the grid at the
  instants a sink is due (the node's topic publisher, a CAN endpoint's status
  frames), takes the newest tick's outputs from the ring and hands them over.
  If it is late, only that hand-over is late; the model is not. While a
  runtime runs, the process's full garbage collections are off
  (:func:`~valve_emulators.process.quiet_gc`).

**Model time is wall time.** Model time ``t`` stands for the wall instant
:meth:`wall_time` ``(t)``; a tick runs once its end has passed. A thread that
wakes late runs the ticks it missed back to back (a catch-up, counted); one
more than ``max_catch_up_s`` behind (a stopped process, a frozen machine)
jumps model time forward with the state held (a time jump, counted and
reported), so its lag is back within one tick at once. Nothing is skipped
silently and model time never falls behind the wall clock for good.

Inputs arrive from any thread through :meth:`submit` with their receive time
and are applied at that instant *inside* the tick (sub-tick edges). Bad
inputs are rejected and counted, a watchdog falls back to the model's
fail-safe inputs, and a failed solver step resets the model to its rest state
(inside the compiled loop; the following ticks are kept).

The ROS node, the CAN endpoint, the in-process demo and the tests all drive
this one class.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .models.base import ValveModel
from .process import OutputThread, feeder_priority, fifo_this_thread, gc_status, normal_gc, quiet_gc, timer_slack_1us
from .stepper import FixedRateStepper
from .stepper import realtime as rt
from .stepper import receive as rx
from .stepper.receive import Receiver
from .stepper.transmit import TI_ARMED, TI_EVERY, Transmitter

OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2
DEFAULT_MAX_CATCH_UP_S = 0.1
#: the output thread wakes this long after a due grid instant (the tick ending there is done by then)
OUTPUT_DELAY_S = 100e-6

#: ``callback(model_time, outputs)``: ``outputs`` belongs to the callee
OutputSink = Callable[[float, np.ndarray], None]


@dataclass
class Diagnostics:
    """One diagnostics snapshot (what ``/diagnostics`` carries)."""

    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


@dataclass
class _StagedReset:
    """A :meth:`ValveRuntime.reset_to_rest` waiting for the real-time thread."""

    model: ValveModel
    rest: np.ndarray
    head: int  # inputs queued before this index are dropped
    t_ns: int  # and those the loop holds that were received before this instant (CLOCK_MONOTONIC)
    done: threading.Event = field(default_factory=threading.Event)
    model_time: float = float("nan")


class _Sink:
    def __init__(self, rate_hz: float, every: int, callback: OutputSink, name: str) -> None:
        self.rate_hz = float(rate_hz)
        self.every = max(1, int(every))
        self.callback = callback
        self.name = name
        self.next_k = 0
        self.errors = 0
        self.last_error = ""


class ValveRuntime:
    """Run ``model`` at ``rate_hz`` in real time, model time locked to the wall clock.

    Parameters
    ----------
    on_publish:
        Called from the output thread every ``rate_hz / publish_rate_hz``
        ticks with ``(model_time, outputs)``; it must not block. More sinks at
        other rates: :meth:`add_sink`.
    max_catch_up_s:
        A thread that wakes this far behind (or further) jumps model time
        instead of catching up: the bound on the work of one late wake.
    """

    def __init__(
        self,
        model: ValveModel,
        *,
        rate_hz: float,
        publish_rate_hz: float,
        input_timeout_s: float,
        on_publish: OutputSink | None = None,
        realtime_priority: int = 0,
        max_catch_up_s: float = DEFAULT_MAX_CATCH_UP_S,
    ) -> None:
        self.model = model
        #: SCHED_FIFO priority of the real-time thread (0: the normal scheduler);
        #: ``scheduling`` says what the thread got
        self.realtime_priority = int(realtime_priority)
        self.scheduling = "SCHED_OTHER"
        self.max_catch_up_s = float(max_catch_up_s)
        self._names = model.input_names()
        self._index = {n: i for i, n in enumerate(self._names)}
        self._bounds = _input_bounds(model)
        self._lock = threading.Lock()
        self.inbox = rt.Inbox()
        #: the real-time loop's own input ring: it moves the inbox's events and its command frames' values here
        self.events = rt.Inbox()
        self._staged_model: ValveModel | None = None
        self._staged_rate: float | None = None
        self._staged_reset: _StagedReset | None = None
        #: :meth:`reset_to_rest` calls applied
        self.rest_resets = 0
        #: the instant (``time.monotonic_ns()``) the last reset was asked for: an input received (or stamped by
        #: its sender) before it that is submitted after it is stale, dropped and counted here
        self._reset_floor_ns = 0
        self.stale_inputs = 0
        self.stepper = self._new_stepper(model, rate_hz, None, model.default_inputs())
        self._outputs = rt.OutputRing(len(model.outputs))
        #: frames the real-time loop sends itself (:meth:`add_frame`, :mod:`.stepper.transmit`)
        self.transmitter = Transmitter()
        self._frame_rates: dict[int, float] = {}
        #: command frames the real-time loop reads itself (:meth:`add_command_frame`, :mod:`.stepper.receive`)
        self.receiver = Receiver()
        self._sinks: list[_Sink] = []
        self._publish_sink: _Sink | None = None
        self._publish_rate_hz = float(publish_rate_hz)
        self._thread: threading.Thread | None = None
        self._output_thread = OutputThread.shared()
        self._delay_ns = int(OUTPUT_DELAY_S * 1e9)
        self._retry_ns = 0
        self._stop = threading.Event()
        # the grid: tick k of the stepper is the wall interval origin + [k, k+1] period
        self._clock = rt.new_clock(self._period_ns(), time.monotonic_ns(), self._max_late_ticks())
        self._t_base = self.stepper.time
        self._origin_s = self._clock[rt.CK_ORIGIN] * 1e-9
        self._hist = rt.new_hist()
        self._watched = np.zeros(len(self._names), dtype=np.int64)
        self._safe = np.zeros(len(self._names))
        self._set_watchdog(model)
        self.input_timeout_s = float(input_timeout_s)
        self.on_publish = on_publish
        # statistics
        self.rejected: dict[str, int] = {}
        self.last_rejection = ""
        self._rejections_since_report = 0
        self._mark: dict[str, Any] = self._marks(time.monotonic_ns())
        self._lag_worst_ns = 0
        # the output thread: how late it hands a tick over (wake lateness + its own work)
        self._handovers = 0
        self._handover_sum = self._handover_max = 0
        self._wake_late_sum = self._sink_sum = 0  # the delay's two parts: waking (the GIL, the CPU), the sinks
        self._handover_hist = np.zeros(256, dtype=np.int64)  # bins of 50 us
        self._last_outputs = self.stepper.outputs()

    # -- configuration -----------------------------------------------------------
    def _new_stepper(self, model: ValveModel, rate_hz: float, state: np.ndarray | None,
                     inputs: np.ndarray) -> FixedRateStepper:
        rest = model.rest_state(model.fail_safe_inputs(inputs))
        stepper = FixedRateStepper(model, rate_hz, state=state, inputs=inputs, rest_state=rest)
        stepper.use_column_groups()  # the real-time loop's Jacobians: a right-hand side per column group
        stepper.warm_up()
        return stepper

    def _set_watchdog(self, model: ValveModel) -> None:
        self._watched[:] = [1 if n in model.fail_safe else 0 for n in self._names]
        self._safe[:] = model.fail_safe_inputs(model.default_inputs())

    def _period_ns(self) -> int:
        return int(round(self.stepper.dt * 1e9))

    def _max_late_ticks(self) -> int:
        return max(1, int(self.max_catch_up_s * self.stepper.rate_hz))

    @property
    def rate_hz(self) -> float:
        return self.stepper.rate_hz

    @property
    def input_timeout_s(self) -> float:
        return self._input_timeout_s

    @input_timeout_s.setter
    def input_timeout_s(self, value: float) -> None:
        self._input_timeout_s = float(value)
        self._clock[rt.CK_WD_TIMEOUT] = int(self._input_timeout_s * 1e9) if self._watched.any() else 0

    @property
    def ticks(self) -> int:
        """Ticks integrated since start."""
        return int(self._clock[rt.CK_TICKS])

    @property
    def resets(self) -> int:
        """Failed ticks (each reset the model to its rest state)."""
        return int(self._clock[rt.CK_FAILED])

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self._clock[rt.CK_WD_TRIPPED])

    @property
    def u_commanded(self) -> np.ndarray:
        return self.stepper.u.copy()

    @property
    def origin(self) -> float:
        """The wall instant (``time.monotonic()`` s) that model time zero stands for."""
        return self._clock[rt.CK_ORIGIN] * 1e-9 - self._t_base

    def wall_time(self, model_time: float) -> float:
        """The wall instant (``time.monotonic()`` s) that ``model_time`` stands for."""
        return self._origin_s + (model_time - self._t_base)

    def model_time(self) -> float:
        """Model time at the end of the newest tick."""
        return self._t_base + int(self._clock[rt.CK_K]) * self.stepper.dt

    def lag(self) -> float:
        """Wall time now minus the wall instant of the newest tick's end (s; one tick or less when on time)."""
        c = self._clock
        return (time.monotonic_ns() - int(c[rt.CK_ORIGIN]) - int(c[rt.CK_K]) * int(c[rt.CK_PERIOD])) * 1e-9

    @property
    def on_publish(self) -> OutputSink | None:
        return self._publish_sink.callback if self._publish_sink else None

    @on_publish.setter
    def on_publish(self, callback: OutputSink | None) -> None:
        if self._publish_sink is not None:
            self.remove_sink(self._publish_sink)
            self._publish_sink = None
        if callback is not None:
            self._publish_sink = self.add_sink(self._publish_rate_hz, callback, "publish")

    @property
    def publish_rate_hz(self) -> float:
        return self._publish_rate_hz

    @publish_rate_hz.setter
    def publish_rate_hz(self, value: float) -> None:
        self._publish_rate_hz = float(value)
        if self._publish_sink is not None:
            self.set_sink_rate(self._publish_sink, self._publish_rate_hz)

    def set_sink_rate(self, sink: _Sink, rate_hz: float) -> None:
        """Call ``sink`` at ``rate_hz`` from its next call on (any thread)."""
        sink.rate_hz = float(rate_hz)
        sink.every = self._every(sink.rate_hz)
        self._output_thread.changed.set()

    def _every(self, rate_hz: float) -> int:
        return max(1, int(round(self.stepper.rate_hz / float(rate_hz))))

    def add_sink(self, rate_hz: float, callback: OutputSink, name: str = "sink") -> _Sink:
        """Call ``callback(model_time, outputs)`` from the output thread at ``rate_hz``.

        Calls fall on grid ticks that are multiples of ``rate_hz / rate``
        (so two sinks of one rate are served at the same instants) and carry
        that tick's outputs, or a newer tick's if the thread woke late. A sink
        must not block. An exception is counted, reported, and the sink kept.
        """
        sink = _Sink(rate_hz, self._every(rate_hz), callback, name)
        with self._lock:
            self._sinks = [*self._sinks, sink]
        self._output_thread.changed.set()
        return sink

    def add_frame(self, rate_hz: float) -> int:
        """A row of :attr:`transmitter` for a frame the real-time loop sends at ``rate_hz``, on grid ticks.

        The caller fills the row (what to pack, where to send:
        :mod:`valve_emulators.can.compiled`) and arms it; until then it is not sent.
        """
        row = self.transmitter.claim()
        self._frame_rates[row] = float(rate_hz)
        self.transmitter.ints[row, TI_EVERY] = self._every(rate_hz)
        return row

    def add_command_frame(self) -> int:
        """A row of :attr:`receiver` for a command frame the real-time loop reads and applies itself.

        The caller describes the frame (:func:`valve_emulators.can.compiled.describe_command`)
        and arms the receiver on a socket; until then nothing is read.
        """
        return self.receiver.claim()

    def remove_sink(self, sink: _Sink) -> None:
        with self._lock:
            self._sinks = [s for s in self._sinks if s is not sink]
        self._output_thread.changed.set()

    def stage_model(self, model: ValveModel) -> None:
        """Swap in a model with new parameters within a tick (state kept)."""
        from .stepper import kernels_for
        from .stepper.sparsity import column_groups

        column_groups(model, kernels_for(type(model)).rhs, model.parameter_vector())  # here, not in the tick
        with self._lock:
            self._staged_model = model
            self._clock[rt.CK_STOP] = 1

    def stage_rate(self, rate_hz: float) -> None:
        """Change the tick rate within a tick (state and time mapping kept)."""
        with self._lock:
            self._staged_rate = float(rate_hz)
            self._clock[rt.CK_STOP] = 1

    def reset_to_rest(self, timeout: float = 2.0) -> float:
        """Put the valve back to rest, as a freshly started runtime with this model is; returns the model time.

        Rest: the inputs at their defaults, the state at the model's rest state
        for them (what :meth:`__init__` starts from), the solver history and
        the watchdog's timer restarted, and every input queued before this
        call dropped (inputs submitted after it are kept, unless received or
        stamped before it: a command sent before the reset that its
        subscriber hands over after it is stale, :attr:`stale_inputs`). Model time, the
        grid and the cumulative statistics go on. The real-time thread applies
        it between two ticks, as a staged parameter change (within a tick, so
        this waits at most ``timeout`` s for it: TimeoutError, the reset then
        still pending); on a stopped runtime it applies here.
        """
        model = self.model
        rest = model.rest_state(model.fail_safe_inputs(model.default_inputs()))  # here, not in the tick
        staged = _StagedReset(model, rest, int(self.inbox.counters[0]), time.monotonic_ns())
        with self._lock:
            self._reset_floor_ns = max(self._reset_floor_ns, staged.t_ns)
            self._staged_reset = staged
            self._clock[rt.CK_STOP] = 1
        if not self.running:
            self._apply_staged()
        if not staged.done.wait(timeout):
            raise TimeoutError(f"the real-time thread did not apply the reset within {timeout:g} s")
        return staged.model_time

    def _apply_staged(self) -> bool:
        with self._lock:
            staged_model, self._staged_model = self._staged_model, None
            staged_rate, self._staged_rate = self._staged_rate, None
            staged_reset, self._staged_reset = self._staged_reset, None
        if staged_model is None and staged_rate is None:
            if staged_reset is not None:
                self._apply_reset(staged_reset)
                return True
            return False
        if staged_model is not None:
            self.model = staged_model
            self._bounds = _input_bounds(staged_model)
            self._set_watchdog(staged_model)
        old = self.stepper
        wall_ns = int(round(self.wall_time(old.time) * 1e9))
        same_shape = len(self.model.states) == old.state.shape[0]
        state = old.state.copy() if same_shape else None  # another variant starts at rest
        self.stepper = self._new_stepper(self.model, staged_rate or old.rate_hz, state, old.u.copy())
        self.stepper.reset(state, time=old.time)
        self._regrid(wall_ns)
        for sink in self._sinks:
            sink.every = self._every(sink.rate_hz)
            sink.next_k = 0
        for row, rate in self._frame_rates.items():
            self.transmitter.ints[row, TI_EVERY] = self._every(rate)
        self._output_thread.changed.set()
        if staged_reset is not None:
            self._apply_reset(staged_reset)
        return True

    def _apply_reset(self, staged: _StagedReset) -> None:
        """(the real-time thread, between chunks) See :meth:`reset_to_rest`."""
        model = self.model
        rest = staged.rest if staged.model is model else \
            model.rest_state(model.fail_safe_inputs(model.default_inputs()))  # the model changed meanwhile
        stepper = self.stepper
        stepper.u[:] = model.default_inputs()
        stepper.set_rest_state(rest)
        stepper.reset(rest)  # state and solver history; model time and the grid go on
        inbox = self.inbox
        with inbox._lock:
            inbox.counters[1] = max(int(inbox.counters[1]), staged.head)
        ev = self.events  # (the loop's ring holds its unconsumed events in receive order)
        while ev.counters[1] < ev.counters[0] and ev.time_ns[ev.counters[1] % len(ev.time_ns)] < staged.t_ns:
            ev.counters[1] += 1
        self._clock[rt.CK_WD_LAST] = time.monotonic_ns()
        self._clock[rt.CK_WD_TRIPPED] = 0
        self._last_outputs = stepper.outputs()
        self.rest_resets += 1
        staged.model_time = stepper.time
        staged.done.set()

    def _regrid(self, origin_ns: int) -> None:
        """A new grid from ``origin_ns`` = the wall instant of the current model time (mapping kept)."""
        c = self._clock
        c[rt.CK_ORIGIN] = origin_ns
        c[rt.CK_PERIOD] = self._period_ns()
        c[rt.CK_MAX_LATE] = self._max_late_ticks()
        c[rt.CK_K] = 0
        self._t_base = self.stepper.time
        self._origin_s = origin_ns * 1e-9  # (a Python float: read at every hand-over)
        self.transmitter.regrid()
        self.stepper.reset(self.stepper.state, time=self.stepper.time)
        self.input_timeout_s = self._input_timeout_s

    # -- inputs ------------------------------------------------------------------------
    def submit(self, name: str, value: float, t_recv: float | None = None) -> str | None:
        """Queue an input value received at ``t_recv`` (``time.monotonic()`` s; default now).

        Returns the reason it was rejected, or None.
        """
        return self.submit_ns(name, value, None if t_recv is None else int(t_recv * 1e9))

    def submit_ns(self, name: str, value: float, t_recv_ns: int | None = None) -> str | None:
        """:meth:`submit` with the receive time in ``time.monotonic_ns()`` ns."""
        if t_recv_ns is not None and t_recv_ns < self._reset_floor_ns:
            with self._lock:
                self.stale_inputs += 1  # from before the last reset (:meth:`reset_to_rest`): not applied
            return None
        value = float(value)
        bounds = self._bounds.get(name)  # the usual case without the model's generic check (~2 us a value)
        reason = None if bounds is not None and math.isfinite(value) and bounds[0] <= value <= bounds[1] \
            else self.model.check_input(name, value)
        if reason is not None:
            with self._lock:
                self.rejected[name] = self.rejected.get(name, 0) + 1
                self.last_rejection = reason
                self._rejections_since_report += 1
            return reason
        if not self.inbox.put(self._index[name], value, t_recv_ns):
            return "input queue full"
        return None

    @property
    def output_priority(self) -> int:
        """The output thread's priority this runtime asks for: two below its real-time thread's."""
        return feeder_priority(self.realtime_priority, 2)

    # -- the threads -------------------------------------------------------------------
    def _loop(self) -> None:
        timer_slack_1us()
        if self.realtime_priority > 0:
            self.scheduling = fifo_this_thread(self.realtime_priority)
        timespec = np.zeros(2, dtype=np.int64)
        clock = self._clock
        while not self._stop.is_set():
            self._apply_staged()
            with self._lock:
                if self._stop.is_set():
                    break
                if self._staged_model is not None or self._staged_rate is not None or self._staged_reset is not None:
                    continue
                clock[rt.CK_STOP] = 0
            self.stepper.realtime_chunk(clock, self._t_base, self.inbox, self._hist, timespec,
                                        self._watched, self._safe, self._outputs, self.transmitter,
                                        events=self.events, receiver=self.receiver)

    def _due_ns(self) -> int | None:
        """When the output thread (:class:`~valve_emulators.process.OutputThread`) next serves this runtime."""
        sinks = self._sinks
        if not sinks:
            return None
        clock = self._clock
        k_due = min(s.next_k for s in sinks)
        target = int(clock[rt.CK_ORIGIN]) + k_due * int(clock[rt.CK_PERIOD]) + self._delay_ns
        return max(target, self._retry_ns)

    def _serve(self, woke: int) -> None:
        """The newest tick's outputs to every sink that is due (the output thread, at ``woke``)."""
        sinks = self._sinks
        if not sinks:
            return
        clock = self._clock
        period = int(clock[rt.CK_PERIOD])
        k_due = min(s.next_k for s in sinks)
        grid = int(clock[rt.CK_ORIGIN]) + k_due * period
        newest = self._outputs.newest(clock)
        k = -1 if newest is None else int(round((newest[1] - self._t_base) / self.stepper.dt))
        if k < k_due:  # that tick is not done yet: look again shortly
            self._retry_ns = woke + min(period, 1_000_000)
            return
        self._retry_ns = 0
        _seq, t, y = newest
        self._last_outputs = y
        for s in sinks:
            if s.next_k > k:
                continue
            s.next_k = (k // s.every + 1) * s.every
            try:
                s.callback(t, y)
            except Exception as exc:  # reported in diagnostics; the thread must live on
                s.errors += 1
                s.last_error = f"{type(exc).__name__}: {exc}"
        done = time.monotonic_ns()
        late = done - grid
        self._wake_late_sum += max(0, woke - grid - self._delay_ns)
        self._sink_sum += done - woke
        self._handovers += 1
        self._handover_sum += late
        if late > self._handover_max:
            self._handover_max = late
        b = late // 50_000
        self._handover_hist[b if b < 255 else 255] += 1

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._clock[rt.CK_STOP] = 0
        now = time.monotonic_ns()
        self._regrid(now)
        self._clock[rt.CK_WD_LAST] = now
        self._mark = self._marks(now)
        for s in self._sinks:
            s.next_k = 0
        self._retry_ns = 0
        quiet_gc()
        self._thread = threading.Thread(target=self._loop, name=f"{self.model.name}-rt", daemon=True)
        self._thread.start()
        self._output_thread.add(self)

    def stop(self) -> None:
        self._stop.set()
        self._clock[rt.CK_STOP] = 1
        self._output_thread.remove(self)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
            normal_gc()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- reporting -----------------------------------------------------------------------
    def outputs(self) -> dict[str, float]:
        newest = self._outputs.newest(self._clock)
        y = newest[2] if newest is not None else self._last_outputs
        return dict(zip(self.model.output_names(), map(float, y)))

    def _marks(self, now_ns: int) -> dict[str, Any]:
        c = self._clock
        return {"ns": now_ns, "ticks": int(c[rt.CK_TICKS]), "model": self.model_time(), "late": int(c[rt.CK_LATE]),
                "jumps": int(c[rt.CK_JUMPS]), "steps": int(c[rt.CK_STEP_SUM]),
                "hist": self._hist.copy(), "trips": int(c[rt.CK_WD_TRIPS]), "ev_late": int(c[rt.CK_EV_LATE]),
                "failed": int(c[rt.CK_FAILED])}

    def timing(self) -> dict[str, float]:
        """Cumulative real-time figures (ticks, late ticks, catch-ups, jumps, lag percentiles)."""
        c = self._clock
        period = c[rt.CK_PERIOD] * 1e-9
        lag = self._hist[rt.H_LAG]
        scale = 1.0 / rt.LAG_BINS_PER_TICK
        return {
            "ticks": float(c[rt.CK_TICKS]),
            "late_ticks": float(c[rt.CK_LATE]),
            "catch_ups": float(c[rt.CK_CATCHUPS]),
            "time_jumps": float(c[rt.CK_JUMPS]),
            "jumped_s": float(c[rt.CK_JUMPED] * period),
            "lag_p99_ticks": rt.hist_percentile(lag, 0.99) * scale,
            "lag_p999_ticks": rt.hist_percentile(lag, 0.999) * scale,
            "lag_max_ticks": float(max(self._lag_worst_ns, int(c[rt.CK_LAG_MAX])) * 1e-9 / period),
            "ticks_beyond_one_tick_lag": float(lag[rt.LAG_BINS_PER_TICK:].sum()),
            "watchdog_trips": float(c[rt.CK_WD_TRIPS]),
            "late_events": float(c[rt.CK_EV_LATE]),
            "replayed_events": float(c[rt.CK_EV_REPLAYED]),
            "replayed_ticks": float(c[rt.CK_REPLAYED_TICKS]),
            "status_frames_held": float(c[rt.CK_TX_HELD]),
        }

    def diagnostics(self) -> Diagnostics:
        """Snapshot since the previous call: rate, model-minus-wall offset, catch-ups, jumps, faults."""
        now = time.monotonic_ns()
        c = self._clock
        mark, self._mark = self._mark, self._marks(now)
        new = self._mark
        elapsed = max((now - mark["ns"]) * 1e-9, 1e-9)
        period_ns = int(c[rt.CK_PERIOD])
        ticks = new["ticks"] - mark["ticks"]
        hist = new["hist"] - mark["hist"]
        step_sum = new["steps"] - mark["steps"]
        step_max, lag_max = int(c[rt.CK_STEP_MAX]), int(c[rt.CK_LAG_MAX])
        longest, ev_late_max = int(c[rt.CK_MAX_CATCHUP]), int(c[rt.CK_EV_LATE_MAX])
        c[rt.CK_RESET] = 1  # the loop zeroes the maxima at its next tick
        self._lag_worst_ns = max(self._lag_worst_ns, lag_max)
        period_late = new["late"] - mark["late"]
        period_jumps = new["jumps"] - mark["jumps"]
        failed = new["failed"] - mark["failed"]
        handovers = max(self._handovers, 1)
        handover = {"output_handovers": self._handovers,
                    "output_delay_mean_us": self._handover_sum / handovers * 1e-3,
                    "output_delay_p99_us": rt.hist_percentile(self._handover_hist, 0.99) * 50.0,
                    "output_delay_max_us": self._handover_max * 1e-3,
                    "output_wake_late_mean_us": self._wake_late_sum / handovers * 1e-3,
                    "output_sinks_mean_us": self._sink_sum / handovers * 1e-3}
        self._handovers = self._handover_sum = self._handover_max = 0
        self._wake_late_sum = self._sink_sum = 0
        self._handover_hist[:] = 0
        stats = self.stepper.stats()
        with self._lock:
            rejections, self._rejections_since_report = self._rejections_since_report, 0
            rejected_total = sum(self.rejected.values())
            last_rejection = self.last_rejection
        level, message = OK_LEVEL, "running"
        if rejections:
            level, message = WARN_LEVEL, f"rejected {rejections} input(s): {last_rejection}"
        if ticks and period_late > 0.01 * ticks:
            level = max(level, WARN_LEVEL)
            if not rejections:
                message = f"{period_late} late tick(s) caught up in {ticks} ticks"
        if period_jumps:
            level = max(level, WARN_LEVEL)
            message = (f"model time jumped {period_jumps} time(s) (the thread was more than "
                       f"{self.max_catch_up_s:g} s behind the wall clock); state held")
        if failed:
            level = max(level, WARN_LEVEL)
            message = f"{failed} solver step(s) failed; model reset to rest each time"
        sink_errors = [s for s in self._sinks if s.errors]
        if sink_errors:
            level = max(level, ERROR_LEVEL)
            message = "; ".join(f"{s.name}: {s.errors} error(s), last {s.last_error}" for s in sink_errors)
        if self.watchdog_tripped:
            names = ", ".join(n for n in self.model.fail_safe)
            level = ERROR_LEVEL
            message = f"watchdog: no {names} for > {self.input_timeout_s:g} s, fail-safe inputs applied"
        mean_step = step_sum / ticks if ticks else 0.0
        timing = self.timing()
        values: dict[str, Any] = {
            "rate_hz": self.stepper.rate_hz,
            "scheduling": self.scheduling,
            "output_scheduling": self._output_thread.scheduling,
            "tick_rate_achieved_hz": ticks / elapsed,
            "real_time_factor": (new["model"] - mark["model"]) / elapsed,
            "ticks": new["ticks"],
            "late_ticks": new["late"],
            "late_ticks_last_period": period_late,
            "catch_ups": int(c[rt.CK_CATCHUPS]),
            "longest_catch_up_ticks": longest,
            "time_jumps": new["jumps"],
            "time_jumps_last_period": period_jumps,
            "jumped_s": timing["jumped_s"],
            "max_catch_up_s": self.max_catch_up_s,
            "model_minus_wall_s": -self.lag() if self.running else 0.0,
            "model_minus_wall_worst_s": -lag_max * 1e-9,
            "model_minus_wall_worst_ever_s": -self._lag_worst_ns * 1e-9,
            "lag_p999_ticks_last_period": rt.hist_percentile(hist[rt.H_LAG], 0.999) / rt.LAG_BINS_PER_TICK,
            "lag_p999_ticks": timing["lag_p999_ticks"],
            "ticks_beyond_one_tick_lag": int(timing["ticks_beyond_one_tick_lag"]),
            "worst_step_time_us": step_max * 1e-3,
            "p99_step_time_us": rt.hist_percentile(hist[rt.H_STEP], 0.99),
            "mean_step_time_us": mean_step * 1e-3,
            "compute_headroom": period_ns / max(mean_step, 1.0),
            "model_cpu_percent": 100.0 * step_sum * 1e-9 / elapsed,
            **handover,
            **gc_status(),
            "input_events": int(c[rt.CK_EVENTS]),
            "late_input_events": new["ev_late"],
            "late_input_event_max_us": ev_late_max * 1e-3,
            # of the late ones, those whose tick was run again with them (stamped in one of the last
            # REPLAY_TICKS ticks), and the ticks run again for them
            "replayed_input_events": int(c[rt.CK_EV_REPLAYED]),
            "replayed_ticks": int(c[rt.CK_REPLAYED_TICKS]),
            # status frames the real-time loop held back a tick: they would have left after the next tick's
            # end, older than the newest tick (that tick's outputs went instead)
            "status_frames_held": int(c[rt.CK_TX_HELD]),
            # status frames the real-time loop sends itself now (armed), and command frames it reads itself
            "status_frames_from_loop": int(self.transmitter.ints[:self.transmitter.claimed, TI_ARMED].sum()),
            "command_frames_read_by_loop": (int(self.receiver.socket[rx.RS_ROWS]) if self.receiver.armed else 0),
            "rejected_inputs": rejected_total,
            "dropped_inputs": self.inbox.dropped + int(self.receiver.socket[rx.RS_EV_DROPPED]),
            "watchdog": "tripped" if self.watchdog_tripped else "ok",
            "watchdog_trips": new["trips"],
            "solver_resets": self.resets,
            "rest_resets": self.rest_resets,
            "stale_inputs": self.stale_inputs,
            "solver_substeps": stats.accepted,
            # right-hand sides per Jacobian (column groups; the states if one by one) and the sparse Jacobians
            # that met a dependence outside their pattern (then one by one)
            "jacobian_evaluations_per_jacobian": self.stepper.jacobian_groups,
            "jacobian_pattern_misses": stats.pattern_misses,
            "solver_rejected_substeps": stats.rejected,
            "model_time_s": self.model_time(),
            # the wall-clock (time.time) instant of grid index 0 and the tick: every tick ends on
            # this grid, which an offline replay needs to sample where the valve does (demo --check)
            "grid_origin_unix_s": f"{c[rt.CK_ORIGIN] * 1e-9 + (time.time() - time.monotonic()):.9f}",
        }
        return Diagnostics(level, message, {k: _fmt(v) for k, v in values.items()})


def _input_bounds(model: ValveModel) -> dict[str, tuple[float, float]]:
    return {s.name: (float(s.minimum), float(s.maximum)) for s in model.inputs}


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def inputs_dict(model: ValveModel, u: np.ndarray) -> Mapping[str, float]:
    return dict(zip(model.input_names(), map(float, u)))


__all__ = ["ValveRuntime", "Diagnostics", "OutputSink", "OK_LEVEL", "WARN_LEVEL", "ERROR_LEVEL"]
