"""Emulated valves for integration tests: start, drive, await, record, compare with ``simulate``.

Everything goes over the node's ROS interface, as a user's controller sees
it: a probe participant (:class:`~.ros.Probe`) publishes stamped
``commands`` (``sensor_msgs/JointState``, applied by the node at the stamp),
records the node's ``outputs`` vector (stamped with the wall instant of the
model time it belongs to) and every input the valve could have received
(``commands`` and the per-input topics, whoever published them), and calls
``~/reset``. Because both sides are stamped on the grid of the node's ticks, a
recording can be replayed offline through :func:`valve_emulators.simulate.simulate`
on the same grid and compared sample by sample (:meth:`EmulatedValve.compare_with_simulation`).

No ROS import at module level (the pytest plugin imports this module in every
pytest run of an environment with the package installed).
"""

from __future__ import annotations

import math
import operator
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..models import model_class
from ..models.base import ValveModel
from ..params import PHYSICS
from ..rig.config import BridgeSpec, RigSpec, SupervisorSpec, ValveInstance, instance_model, load_rig
from ..rig.supervisor import Child
from ..simulate import Trace, read_csv, signal_units, simulate, write_csv
from .ros import NodeProcess, Probe

#: a ``commands`` stamp this far from its receive time is not used (the node's own rule)
_STAMP_TRUST_S = 1.0
_OPS: dict[str, Callable[[float, float], bool]] = {
    ">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le,
}


def valve_instance(valve: str, namespace: str = "/", parameters: Mapping[str, Any] | None = None,
                   params_file: str | Path | None = None) -> ValveInstance:
    """A :class:`~valve_emulators.rig.config.ValveInstance` from node parameter names.

    ``parameters`` are ROS parameter names and values: ``physics.<name>``
    for the model, the rest node settings (``rate_hz``, ``input_timeout_s``,
    ``model``, ...).
    """
    model_class(valve)  # ValueError naming the valid valves
    if not namespace.startswith("/"):
        raise ValueError(f"namespace must be absolute (start with /), got {namespace!r}")
    physics: dict[str, float] = {}
    settings: dict[str, Any] = {}
    for key, value in (parameters or {}).items():
        if key.startswith(PHYSICS + "."):
            physics[key[len(PHYSICS) + 1:]] = value
        else:
            settings[key] = value
    return ValveInstance(valve, namespace.rstrip("/") or "/", Path(params_file) if params_file else None,
                         physics, settings)




def _ns_join(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


# -- what was seen --------------------------------------------------------------------------
class Recording:
    """The outputs and inputs seen since the recording began (after start or :meth:`EmulatedValve.reset`).

    Times are seconds since :attr:`t0`, the ROS time stamp of the first output
    sample of the recording (a tick instant of the node's grid).
    """

    def __init__(self, output_names: Sequence[str], input_names: Sequence[str], initial_inputs: np.ndarray,
                 t_begin: float, units: Mapping[str, str] | None = None) -> None:
        self.output_names = list(output_names)
        self.input_names = list(input_names)
        #: column -> unit written in the CSVs' units line (:func:`~valve_emulators.simulate.signal_units`)
        self.units = dict(units or {})
        self.initial_inputs = np.array(initial_inputs, dtype=np.float64)
        #: ROS time (s) from which samples belong to this recording
        self.t_begin = float(t_begin)
        self.t0: float | None = None
        #: the latest the node reported an input reaching it after its tick, while this recording ran (s)
        self.input_lateness_s = 0.0
        #: inputs without a stamp were seen (others publishing the per-input topics): timed by their receipt here
        self.unstamped_inputs = False
        self._lock = threading.Lock()
        self._t: list[float] = []
        self._y: list[list[float]] = []
        self._events: list[tuple[float, int, float]] = []  # (ROS time, input index, value)

    # -- filled by the probe's executor thread ---------------------------------------------
    def add_sample(self, stamp: float, names: Sequence[str], values: Sequence[float]) -> None:
        if stamp < self.t_begin:
            return
        if list(names) != self.output_names:
            index = {n: i for i, n in enumerate(names)}
            values = [values[index[n]] if n in index else math.nan for n in self.output_names]
        with self._lock:
            if self.t0 is None:
                self.t0 = stamp
            self._t.append(stamp)
            self._y.append(list(values))

    def add_input(self, t: float, name: str, value: float, stamped: bool = True) -> None:
        if t < self.t_begin or name not in self.input_names:
            return
        with self._lock:
            self.unstamped_inputs |= not stamped
            self._events.append((t, self.input_names.index(name), float(value)))

    # -- reading ---------------------------------------------------------------------------
    def __len__(self) -> int:
        with self._lock:
            return len(self._t)

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """``(time, outputs)`` of the samples so far, consistent with each other (samples keep arriving)."""
        with self._lock:
            n = len(self._t)
            t = np.array(self._t[:n]) - (self.t0 or 0.0)
            y = np.array(self._y[:n], dtype=np.float64).reshape(n, len(self.output_names))
        return t, y

    @property
    def time(self) -> np.ndarray:
        """Sample times (s since :attr:`t0`)."""
        return self.snapshot()[0]

    @property
    def outputs(self) -> np.ndarray:
        """One row per sample, one column per :attr:`output_names`."""
        return self.snapshot()[1]

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, self.output_index(name)]

    def latest(self) -> dict[str, float] | None:
        with self._lock:
            return dict(zip(self.output_names, self._y[-1])) if self._y else None

    def samples_from(self, i: int) -> list[tuple[float, list[float]]]:
        """``(stamp, outputs)`` of sample ``i`` on (stamps as received, not since :attr:`t0`)."""
        with self._lock:
            return list(zip(self._t[i:], self._y[i:]))

    def output_index(self, name: str) -> int:
        """The column of output ``name`` (KeyError naming the recorded ones)."""
        if name not in self.output_names:
            raise KeyError(f"{name!r} is not a recorded output; recorded: {', '.join(self.output_names)}")
        return self.output_names.index(name)

    def input_events(self) -> list[tuple[float, str, float]]:
        """``(time since t0, input name, value)`` of every input seen, in time order."""
        with self._lock:
            t0 = self.t0 if self.t0 is not None else self.t_begin
            events = sorted(self._events)
        return [(t - t0, self.input_names[i], v) for t, i, v in events]

    def inputs_trace(self, until: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(time, inputs)`` as :func:`~valve_emulators.simulate.simulate` takes them: the initial
        (rest) inputs at 0, then one row per instant an input changed, held until ``until``
        (default: the last sample). Inputs seen before :attr:`t0` count from 0."""
        if until is None:
            t = self.time
            until = float(t[-1]) if len(t) else 0.0
        end = float(until)
        times, rows = [0.0], [self.initial_inputs.copy()]
        for t, name, value in self.input_events():
            t = max(t, 0.0)
            if t > end:
                break
            row = rows[-1].copy()
            row[self.input_names.index(name)] = value
            if t <= times[-1] + 1e-9:  # the same instant: one row
                rows[-1] = row
            else:
                times.append(t)
                rows.append(row)
        if end > times[-1]:
            times.append(end)
            rows.append(rows[-1].copy())
        return np.array(times), np.array(rows)

    def to_csv(self, path: str | Path) -> Path:
        """The recorded outputs in ``simulate``'s CSV format (``time`` + one column per output)."""
        t, y = self.snapshot()
        write_csv(path, t, self.output_names, y, self.units)
        return Path(path)

    def inputs_to_csv(self, path: str | Path) -> Path:
        """The inputs seen, as an input CSV that ``valve-emulators simulate --inputs`` replays."""
        t, u = self.inputs_trace()
        write_csv(path, t, self.input_names, u, self.units)
        return Path(path)


@dataclass
class Comparison:
    """Recorded outputs against the offline replay of the same inputs, at the recorded sample times.

    An input reaches the node a transport latency after its stamp; a tick that
    ran before it arrived cannot take it, so the node applies it at the start
    of the tick it arrives in: up to a latency plus a tick later than the
    offline replay does. A recorded sample at ``t`` is therefore compared with
    the range the offline signal spans over ``[t - max_delay, t + max_lead]``
    (:attr:`lower`, :attr:`upper`); its error is how far outside that range it
    lies (0 inside). ``max_lead`` > 0 where inputs were timed by their receipt
    at the probe, which may be later than at the node. Both 0: sample against
    sample.
    """

    time: np.ndarray
    recorded: dict[str, np.ndarray]
    offline: dict[str, np.ndarray]
    lower: dict[str, np.ndarray]
    upper: dict[str, np.ndarray]
    units: dict[str, str]
    max_delay: float
    max_lead: float = 0.0
    #: what the node said about its own timing (late inputs, time jumps, the watchdog), for the report
    notes: list[str] = field(default_factory=list)

    def error(self, name: str) -> np.ndarray:
        """Recorded minus the nearest value of the offline range (0 inside it)."""
        y = self.recorded[name]
        return np.where(y > self.upper[name], y - self.upper[name],
                        np.where(y < self.lower[name], y - self.lower[name], 0.0))

    def max_error(self, name: str) -> float:
        err = self.error(name)
        return float(np.nanmax(np.abs(err))) if len(err) else 0.0

    def excursion(self, name: str) -> float:
        """Range (max - min) of the offline signal: the scale errors are measured against."""
        y = self.offline[name]
        return float(np.nanmax(y) - np.nanmin(y)) if len(y) else 0.0

    def report(self) -> str:
        span = self.time[-1] if len(self.time) else 0.0
        lines = [f"{len(self.time)} samples over {span:.3f} s, input timing allowed -{self.max_delay * 1e3:.3g} / "
                 f"+{self.max_lead * 1e3:.3g} ms"]
        for name in self.recorded:
            err = np.abs(self.error(name))
            unit = self.units.get(name, "")
            exc = self.excursion(name)
            rel = f" = {self.max_error(name) / exc:.2%} of its excursion {exc:.6g} {unit}" if exc > 0 else ""
            at = ""
            if len(err):
                k = int(np.nanargmax(err))
                at = (f" at t={self.time[k]:.4f} s (recorded {self.recorded[name][k]:.6g}, offline "
                      f"{self.lower[name][k]:.6g} .. {self.upper[name][k]:.6g})")
            lines.append(f"  {name}: max |error| {self.max_error(name):.4g} {unit}{rel}{at}")
        return "\n".join(lines + [f"  {n}" for n in self.notes])

    def assert_close(self, rtol: float = 0.02, atol: float | Mapping[str, float] = 0.0,
                     signals: Sequence[str] | None = None) -> None:
        """AssertionError (with :meth:`report`) unless every signal's error is within ``atol + rtol * excursion``."""
        bad = []
        for name in signals or list(self.recorded):
            a = atol.get(name, 0.0) if isinstance(atol, Mapping) else float(atol)
            limit = a + rtol * self.excursion(name)
            if not self.max_error(name) <= limit:
                bad.append(f"{name} (limit {limit:.4g} {self.units.get(name, '')})")
        if bad:
            raise AssertionError(f"the emulated valve and its offline replay differ in {', '.join(bad)}:\n"
                                 + self.report())


def compare(time: np.ndarray, recorded: Mapping[str, np.ndarray], offline_time: np.ndarray,
            offline: Mapping[str, np.ndarray], *, max_delay: float = 0.005, max_lead: float = 0.0,
            units: Mapping[str, str] | None = None) -> Comparison:
    """A :class:`Comparison` of samples ``recorded`` at ``time`` with a finer ``offline`` trace."""
    time = np.asarray(time, dtype=np.float64)
    offline_time = np.asarray(offline_time, dtype=np.float64)
    lo_idx = np.searchsorted(offline_time, time - max_delay, side="left")
    hi_idx = np.searchsorted(offline_time, time + max_lead, side="right")
    at, lower, upper = {}, {}, {}
    for name, y_off in offline.items():
        y_off = np.asarray(y_off, dtype=np.float64)
        at[name] = np.interp(time, offline_time, y_off)
        before = np.interp(time - max_delay, offline_time, y_off)
        after = np.interp(time + max_lead, offline_time, y_off)
        lo = np.minimum(np.minimum(at[name], before), after)
        hi = np.maximum(np.maximum(at[name], before), after)
        for k in np.nonzero(hi_idx > lo_idx)[0]:
            window = y_off[lo_idx[k]:hi_idx[k]]
            lo[k] = min(lo[k], window.min())
            hi[k] = max(hi[k], window.max())
        lower[name], upper[name] = lo, hi
    return Comparison(time, {n: np.asarray(recorded[n], dtype=np.float64) for n in offline}, at, lower, upper,
                      dict(units or {}), float(max_delay), float(max_lead))


# -- one valve under test ----------------------------------------------------------------------
class EmulatedValve:
    """One valve node seen from a probe: drive its inputs, await and record its outputs, reset it.

    Made by :func:`start_valve`, :func:`start_rig` or the pytest fixtures of
    :mod:`valve_emulators.testing`. ``keepalive_hz``: inputs set with :meth:`set`
    are re-sent at this rate (as an ECU sends cyclically), so the node's
    watchdog (``input_timeout_s``) does not release them; 0: never.
    """

    def __init__(self, instance: ValveInstance, probe: Probe, *, process: Child | NodeProcess | None = None,
                 keepalive_hz: float = 20.0, owned: Sequence[Callable[[], Any]] = ()) -> None:
        from sensor_msgs.msg import FluidPressure, JointState

        from ..nodes.messages import message_type

        self.instance = instance
        self.valve = instance.valve
        self.namespace = instance.namespace
        self.node_name = _ns_join(self.namespace, self.valve)
        self.probe = probe
        self.process = process
        self.model, self.rate_hz = instance_model(instance)
        m = self.model
        n = m.primary_outputs if m.primary_outputs is not None else len(m.outputs)
        self.output_names = m.output_names()[:n]
        self.input_names = m.input_names()
        self.units = {s.name: s.unit for s in (*m.inputs, *m.outputs)}
        self._owned = list(owned)
        self._lock = threading.Lock()
        self._commanded: dict[str, float] = {}
        self._diag: tuple[float, int, str, dict[str, str]] | None = None
        self.recording = self._new_recording(-math.inf)
        self._subs = [probe.subscribe(JointState, self.topic("outputs"), self._on_outputs),
                      probe.subscribe(JointState, self.topic("commands"), self._on_commands),
                      probe.subscribe(_diagnostic_array(), "/diagnostics", self._on_diagnostics)]
        for sig in m.inputs:
            mt = message_type(sig)
            field_name = "fluid_pressure" if mt is FluidPressure else "data"
            self._subs.append(probe.subscribe(mt, self.topic(sig.name), self._input_callback(sig.name, field_name)))
        self._commands = probe.node.create_publisher(JointState, self.topic("commands"), 10)
        self._joint_state = JointState
        self._keepalive_period = 1.0 / keepalive_hz if keepalive_hz > 0 else 0.0
        self._stop = threading.Event()
        self._keepalive = threading.Thread(target=self._keep_alive, name=f"{self.node_name}-keepalive", daemon=True)
        self._keepalive.start()

    def topic(self, name: str) -> str:
        """The full name of the node's topic ``name`` (``delivery_pressure`` -> ``/fbv/delivery_pressure``)."""
        return _ns_join(self.namespace, name)

    def __repr__(self) -> str:
        return f"<EmulatedValve {self.valve} at {self.node_name}>"

    # -- probe callbacks (the executor thread) ----------------------------------------------
    def _new_recording(self, t_begin: float) -> Recording:
        return Recording(self.output_names, self.input_names, self.model.default_inputs(), t_begin,
                         signal_units(self.model))

    def _on_outputs(self, _t: float, msg: Any) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.recording.add_sample(stamp, msg.name, msg.position)

    def _on_commands(self, _t: float, msg: Any) -> None:
        now = self.probe.ros_now()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        t = stamp if stamp > 0 and 0.0 <= now - stamp <= _STAMP_TRUST_S else now
        for name, value in zip(msg.name, msg.position):
            self.recording.add_input(t, name, value)

    def _input_callback(self, name: str, field_name: str) -> Callable[[float, Any], None]:
        def callback(_t: float, msg: Any) -> None:
            self.recording.add_input(self.probe.ros_now(), name, getattr(msg, field_name), stamped=False)

        return callback

    def _on_diagnostics(self, t: float, msg: Any) -> None:
        for status in msg.status:
            if status.name.startswith(self.node_name + ":") and status.name.endswith("emulator"):
                values = {kv.key: kv.value for kv in status.values}
                try:
                    late = float(values.get("late_input_event_max_us", 0.0)) * 1e-6
                except ValueError:
                    late = 0.0
                rec = self.recording
                rec.input_lateness_s = max(rec.input_lateness_s, late)
                self._diag = (t, int.from_bytes(status.level, "little") if isinstance(status.level, bytes)
                              else int(status.level), status.message, values)

    # -- discovery ---------------------------------------------------------------------------
    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until the node is discovered both ways (not a sleep): our ``commands`` publisher matched, its first
        output sample recorded, and a command taken by it (the inputs at their defaults, a no-op on a node at
        rest, re-sent until its diagnostics count an input event: the first sample a reader gets right after
        matching can come tens of ms late, and the node would apply it that late)."""
        deadline = time.monotonic() + timeout

        def ready() -> bool:
            return (self._commands.get_subscription_count() > 0
                    and self.probe.node.count_publishers(self.topic("outputs")) > 0 and len(self.recording) > 0)

        defaults = dict(zip(self.input_names, map(float, self.model.default_inputs())))

        def taken() -> bool:
            with self._lock:
                if not self._commanded:
                    self._publish(defaults)
            return self._diag is not None and int(self._diag[3].get("input_events", "0")) > 0

        if not (self.probe.wait_for(ready, timeout)
                and self.probe.wait_for(taken, max(deadline - time.monotonic(), 0.0), interval=0.05)):
            raise TimeoutError(self._why(f"{self.node_name} not discovered within {timeout:g} s (commands matched: "
                                         f"{self._commands.get_subscription_count() > 0}, outputs publishers: "
                                         f"{self.probe.node.count_publishers(self.topic('outputs'))}, samples: "
                                         f"{len(self.recording)}, commands taken: {taken()})"))

    def wait_for_peer(self, topic: str, *, publishers: int = 0, subscribers: int = 0, timeout: float = 30.0) -> None:
        """Until ``topic`` (relative to the valve's namespace, or absolute) has that many publishers and
        subscribers besides this probe (e.g. a controller under test connecting to the valve)."""
        full = topic if topic.startswith("/") else self.topic(topic)
        me = self.probe.node.get_name()
        node = self.probe.node

        def counts() -> tuple[int, int]:
            pubs = [i for i in node.get_publishers_info_by_topic(full) if i.node_name != me]
            subs = [i for i in node.get_subscriptions_info_by_topic(full) if i.node_name != me]
            return len(pubs), len(subs)

        def ok() -> bool:
            p, s = counts()
            return p >= publishers and s >= subscribers

        if not self.probe.wait_for(ok, timeout):
            p, s = counts()
            raise TimeoutError(f"{full}: {p} publisher(s) and {s} subscriber(s) besides the probe after "
                               f"{timeout:g} s; waited for {publishers} and {subscribers}")

    # -- driving -------------------------------------------------------------------------------
    def set(self, values: Mapping[str, float] | None = None, /, *, validate: bool = True, **inputs: float) -> None:
        """Command inputs (SI), e.g. ``set(pedal_travel=0.005)``: one stamped ``commands`` message,
        applied by the node at this instant; held (and re-sent, see ``keepalive_hz``) until changed.
        ``validate``: refuse values the node would reject (ValueError naming the range)."""
        new = {**(values or {}), **inputs}
        for name, value in new.items():
            if name not in self.input_names:
                raise KeyError(f"{self.valve} has no input {name!r}; inputs: {', '.join(self.input_names)}")
            reason = self.model.check_input(name, float(value)) if validate else None
            if reason is not None:
                raise ValueError(f"{self.node_name}: the node would reject {reason}")
        with self._lock:
            self._publish(new)
            self._commanded.update({k: float(v) for k, v in new.items()})

    def _publish(self, values: Mapping[str, float]) -> None:
        msg = self._joint_state()
        msg.header.stamp = self.probe.node.get_clock().now().to_msg()
        msg.name = list(values)
        msg.position = [float(v) for v in values.values()]
        self._commands.publish(msg)

    def _keep_alive(self) -> None:
        while not self._stop.wait(self._keepalive_period or 0.2):
            if not self._keepalive_period:
                continue
            with self._lock:
                if self._commanded:
                    self._publish(self._commanded)

    def commanded(self, name: str) -> float:
        """The value last :meth:`set` (the model's default before that)."""
        with self._lock:
            if name in self._commanded:
                return self._commanded[name]
        return float(self.model.default_inputs()[self.input_names.index(name)])

    def hold(self, seconds: float) -> None:
        """Let ``seconds`` pass with the inputs held (re-sent while the keepalive runs)."""
        time.sleep(seconds)

    def ramp(self, name: str, to: float, duration: float, *, rate_hz: float = 100.0) -> None:
        """Move input ``name`` linearly from its commanded value to ``to`` over ``duration`` s, sent at
        ``rate_hz`` (returns when it is there)."""
        start = self.commanded(name)
        n = max(1, int(math.ceil(duration * rate_hz)))
        t0 = time.monotonic()
        for k in range(1, n + 1):
            _sleep_until(t0 + k * duration / n)
            self.set({name: start + (to - start) * k / n})

    def play(self, trace: Trace | str | Path, *, speed: float = 1.0) -> None:
        """Send a recorded input trace (a :class:`~valve_emulators.simulate.Trace` or an input CSV as
        ``simulate`` reads it: ``time`` + input columns, SI) in real time (``speed`` x); returns after
        its last row. Columns may be a subset of the inputs; NaN cells are not sent."""
        if not isinstance(trace, Trace):
            trace = read_csv(trace, self.model)  # a declared unit that is not the model's is refused
        unknown = [c for c in trace.columns if c not in self.input_names]
        if unknown:
            raise KeyError(f"{self.valve} has no input(s) {', '.join(unknown)}; inputs: "
                           f"{', '.join(self.input_names)}")
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed!r}")
        t0 = time.monotonic()
        for k, t in enumerate(trace.time):
            _sleep_until(t0 + (t - trace.time[0]) / speed)
            row = {c: float(v[k]) for c, v in trace.columns.items() if not math.isnan(v[k])}
            if row:
                self.set(row)

    def reset(self, timeout: float = 10.0) -> None:
        """Back to rest through ``~/reset`` (and the inputs set here forgotten); a new :attr:`recording`
        begins with the first output sample after the reset (this waits for it)."""
        from std_srvs.srv import Trigger

        with self._lock:
            self._commanded.clear()
        time.sleep(2 * self._keepalive_period)  # a keep-alive in flight reaches the node before the reset
        response = self.probe.call(Trigger, _ns_join(self.node_name, "reset"), timeout=timeout)
        if not response.success:
            raise RuntimeError(self._why(f"{self.node_name}/reset failed: {response.message}"))
        self.recording = self._new_recording(self.probe.ros_now())
        self.wait_for(lambda y: True, timeout, what="an output sample after the reset")

    # -- awaiting ------------------------------------------------------------------------------
    def latest(self, name: str) -> float:
        """The newest recorded value of output ``name`` (LookupError before the first sample)."""
        latest = self.recording.latest()
        if latest is None:
            raise LookupError(f"{self.node_name}: no output sample recorded yet")
        return latest[self.output_names[self.recording.output_index(name)]]

    def wait_for(self, condition: Callable[[dict[str, float]], bool], timeout: float, *,
                 what: str = "the condition") -> dict[str, float]:
        """Until ``condition(latest outputs)`` holds for a sample of the current recording; returns those
        outputs. AssertionError after ``timeout`` s saying what was awaited and what was seen."""
        deadline = time.monotonic() + timeout
        while True:
            latest = self.recording.latest()
            if latest is not None and condition(latest):
                return latest
            if time.monotonic() >= deadline:
                raise AssertionError(self._why(f"{self.node_name}: {what} not seen within {timeout:g} s"))
            time.sleep(0.01)

    def wait_until(self, name: str, op: str, value: float, *, timeout: float, tol: float | None = None,
                   hold: float = 0.0) -> float:
        """Until output ``name`` is ``op`` (``>``, ``>=``, ``<``, ``<=``, or ``near`` with ``tol``) ``value``,
        for ``hold`` s of model time if given; returns the value. AssertionError after ``timeout``."""
        self.recording.output_index(name)
        if op == "near":
            if tol is None:
                raise ValueError("op 'near' needs tol")
            check = lambda y: abs(y - value) <= tol  # noqa: E731
            text = f"within {tol:g} of {value:g}"
        elif op in _OPS:
            fn = _OPS[op]
            check = lambda y: fn(y, value)  # noqa: E731
            text = f"{op} {value:g}"
        else:
            raise ValueError(f"op must be one of {', '.join([*_OPS, 'near'])}, got {op!r}")
        unit = self.units.get(name, "")
        j = self.recording.output_index(name)
        state: dict[str, Any] = {"rec": None, "seen": 0, "ok_since": None, "last": None}

        def holds(_y: dict[str, float]) -> bool:
            rec = self.recording
            if state["rec"] is not rec:  # (a reset began a new recording)
                state.update(rec=rec, seen=0, ok_since=None, last=None)
            new = rec.samples_from(state["seen"])
            state["seen"] += len(new)
            for t, y in new:
                state["last"] = t
                if not check(float(y[j])):
                    state["ok_since"] = None
                elif state["ok_since"] is None:
                    state["ok_since"] = t
            ok_since = state["ok_since"]
            return ok_since is not None and (not hold or state["last"] - ok_since >= hold)

        what = f"{name} {text} {unit}" + (f" for {hold:g} s" if hold else "")
        return self.wait_for(holds, timeout, what=what)[name]

    def diagnostics(self, timeout: float = 3.0) -> dict[str, str]:
        """The key/values of the node's newest ``/diagnostics`` status (waits up to ``timeout`` for one
        published after this call; TimeoutError without)."""
        t_call = time.monotonic()
        if not self.probe.wait_for(lambda: self._diag is not None and self._diag[0] >= t_call, timeout):
            raise TimeoutError(f"{self.node_name}: no /diagnostics within {timeout:g} s")
        return dict(self._diag[3])

    def _why(self, headline: str) -> str:
        """A failure message: what was seen, what was commanded, the node's state and log."""
        lines = [headline]
        rec = self.recording
        n = len(rec)
        if n:
            t, y = rec.snapshot()
            lines.append(f"  seen: {n} sample(s) over {t[-1]:.3f} s since the recording began; last, min, max:")
            for j, name in enumerate(rec.output_names):
                unit = self.units.get(name, "")
                lines.append(f"    {name} = {y[-1, j]:.6g} {unit} (min {np.nanmin(y[:, j]):.6g}, "
                             f"max {np.nanmax(y[:, j]):.6g})")
        else:
            lines.append(f"  seen: no output sample on {self.topic('outputs')} since the recording began")
        with self._lock:
            commanded = dict(self._commanded)
        lines.append("  commanded here: " + (", ".join(f"{k}={v:g} {self.units.get(k, '')}"
                                                       for k, v in commanded.items()) or "nothing"))
        events = rec.input_events()
        if events:
            t, name, value = events[-1]
            lines.append(f"  inputs seen: {len(events)}, last {name}={value:g} at t={t:.3f} s")
        if self._diag is not None:
            _t, level, message, values = self._diag
            lines.append(f"  node diagnostics: level {level}: {message} (watchdog {values.get('watchdog', '?')})")
        if self.process is not None:
            tail = self.process.output().strip().splitlines()[-15:]
            state = "running" if self.process.running() else f"exited with {self.process.proc.returncode}"
            lines.append(f"  node process {state}; log {self.process.log}:" + "".join(f"\n    | {x}" for x in tail))
        return "\n".join(lines)

    # -- comparing -------------------------------------------------------------------------
    def compare_with_simulation(self, model: ValveModel | None = None, *, signals: Sequence[str] | None = None,
                                max_delay: float | None = None) -> Comparison:
        """Replay the inputs of :attr:`recording` offline (``simulate``, from rest, on the node's grid)
        and compare with the recorded outputs at the recorded instants.

        Valid for a recording that began at rest (after start or :meth:`reset`)
        while the watchdog did not trip. Inputs the kit sent are applied at their
        stamps offline, and by the node up to a transport latency plus a tick
        later (``max_delay`` allows for that, see :class:`Comparison`; default:
        what the node's diagnostics report, at least 5 ms: this waits for a
        fresh diagnostics message, up to 1 s). Inputs others published on the
        input topics count from when the probe received them. ``model``:
        another model to replay (default: the node's).
        """
        rec = self.recording
        if max_delay is None:
            self.diagnostics()  # covering the recording up to now
            max_delay = max(0.005, rec.input_lateness_s + 2.0 / self.rate_hz)
        t, y = rec.snapshot()
        if len(t) < 2:
            raise AssertionError(self._why(f"{self.node_name}: fewer than 2 samples to compare"))
        model = model or self.model
        t_in, u = rec.inputs_trace(until=float(t[-1]))
        res = simulate(model, t_in, u, self.rate_hz, duration=float(t[-1]))
        names = list(signals or rec.output_names)
        recorded = {n: y[:, rec.output_index(n)] for n in names}
        result = compare(t, recorded, res.time, {n: res.column(n) for n in names}, max_delay=max_delay,
                         max_lead=max_delay if rec.unstamped_inputs else 0.0,
                         units={n: self.units.get(n, "") for n in names})
        if self._diag is not None:
            d = self._diag[3]
            result.notes.append(
                f"the node: {d.get('late_input_events', '?')} input(s) reached it after their tick, the latest "
                f"during this recording by {rec.input_lateness_s * 1e3:.3g} ms; {d.get('time_jumps', '?')} time "
                f"jump(s), watchdog {d.get('watchdog', '?')}")
        return result

    # -- end -------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop re-sending, leave the probe, and stop what this valve owns (its node, its probe)."""
        self._stop.set()
        self._keepalive.join(timeout=2.0)
        # (the subscriptions go with the probe: destroying them while its executor spins can abort)
        owned, self._owned = self._owned, []
        close_all(owned)


def _diagnostic_array() -> type:
    from diagnostic_msgs.msg import DiagnosticArray

    return DiagnosticArray


def _sleep_until(t: float) -> None:
    wait = t - time.monotonic()
    if wait > 0:
        time.sleep(wait)


# -- starting ----------------------------------------------------------------------------------
def _stop_session(session: Any, children: Sequence[Child]) -> None:
    """Stop the rig's nodes; a node process (``children``) that did not end cleanly on SIGINT is an error."""
    session.stop()
    for child in children:
        if child.last_exit not in (0, -2):
            raise RuntimeError(f"{child.log_path or child.name} exited with {child.last_exit}:\n"
                               f"{child.output()[-2000:]}")


def start_valve(valve: str, namespace: str = "/", parameters: Mapping[str, Any] | None = None, *,
                params_file: str | Path | None = None, in_process: bool = False, log_dir: str | Path | None = None,
                keepalive_hz: float = 20.0, timeout: float = 60.0) -> EmulatedValve:
    """Start one valve node and return it discovered, at rest, recording (:meth:`EmulatedValve.close` stops it).

    ``parameters``: ROS parameter names and values (``physics.D4``,
    ``rate_hz``, ...). ``in_process=False`` runs ``<valve>_node`` as ``ros2
    run`` would (its own process, stopped with SIGINT, its log in
    ``log_dir``); True hosts it in this process
    (:class:`~valve_emulators.rig.host.InProcessHost`: faster to start, but it
    shares this interpreter). The ROS domain is the environment's (the
    pytest plugin's ``ros_domain`` fixture isolates one).
    """
    inst = valve_instance(valve, namespace, parameters, params_file)
    rig = start_rig(RigSpec(f"test_{valve}", None, [inst], BridgeSpec(), SupervisorSpec()), in_process=in_process,
                    log_dir=log_dir, keepalive_hz=keepalive_hz, timeout=timeout)
    emulated = rig[inst.namespace]
    emulated._owned, rig._closers = rig._closers, []  # the valve owns its node and probe
    return emulated


class EmulatedRig(dict):
    """The valves of a rig by namespace (:func:`start_rig`); :meth:`close` stops them all."""

    def __init__(self, valves: Mapping[str, EmulatedValve], closers: list[Callable[[], Any]]) -> None:
        super().__init__(valves)
        self._closers = closers  # (filled while the rig starts)

    def reset(self, timeout: float = 10.0) -> None:
        for v in self.values():
            v.reset(timeout)

    def close(self) -> None:
        close_all([v.close for v in self.values()] + self._closers)
        self._closers = []


def close_all(closers: Sequence[Callable[[], Any]]) -> None:
    """Call every closer; re-raise the first error after all ran."""
    errors = []
    for close in closers:
        try:
            close()
        except Exception as exc:  # noqa: BLE001 - every one gets closed
            errors.append(exc)
    if errors:
        raise errors[0]


def start_rig(rig: RigSpec | str | Path, *, in_process: bool = True, log_dir: str | Path | None = None,
              keepalive_hz: float = 20.0, timeout: float = 60.0) -> EmulatedRig:
    """Start the valve nodes of a rig (a :class:`RigSpec` or a rig file; its CAN bus is not started: topics
    only) and return them discovered, at rest, recording, seen by one probe participant.

    The nodes run as :class:`~valve_emulators.rig.session.RigSession` runs every rig (``demo``, the
    benches): ``in_process=True`` in this process (one ROS context, each valve its own node), False
    one supervised process per valve (``<valve>_node`` as ``ros2 run`` starts it, stopped with SIGINT,
    its log in ``log_dir``; a node that dies is reported, not restarted).
    """
    import os
    import tempfile

    from ..rig.session import RigSession

    spec = rig if isinstance(rig, RigSpec) else load_rig(rig)
    closers: list[Callable[[], Any]] = []
    result = EmulatedRig({}, closers)
    try:
        domain = int(os.environ.get("ROS_DOMAIN_ID", "0")) if in_process else spec.ros_domain_id
        logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="valve_emulators_"))
        topics = RigSpec(spec.name, spec.path, spec.valves, BridgeSpec(), spec.supervisor, domain)
        session = RigSession(topics, logs, host="one_process" if in_process else "processes", monitor=False)
        children: list[Child] = []  # the node processes (none in this process)
        closers.append(lambda: _stop_session(session, children))
        session.start()
        children += [c for c in (session.child(inst.namespace) for inst in spec.valves) if c is not None]
        probe = Probe(f"valve_emulators_probe_{os.getpid()}")
        closers.insert(0, probe.close)  # the probe leaves before the nodes stop
        for inst in spec.valves:
            result[inst.namespace] = EmulatedValve(inst, probe, process=session.child(inst.namespace),
                                                   keepalive_hz=keepalive_hz)
        for v in result.values():
            v.wait_ready(timeout)
        return result
    except BaseException:
        try:
            result.close()
        except Exception:  # noqa: BLE001, S110 - the start failure is what the caller needs to see
            pass
        raise
