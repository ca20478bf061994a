"""The CAN endpoint of one or more valve instances, independent of ROS.

:class:`CanBridge` connects the valve instances of a
:class:`~.mapping.BridgeConfig` to a CAN bus. It is the one CAN endpoint of
the package: a valve node with a CAN interface hosts one for its own
instance (the HIL path: frames straight into the model's inbox, status
frames from its real-time outputs), ``can_bridge_node`` hosts one for the
valves that speak only ROS topics, :mod:`.local` one for runtimes in a
process without ROS.

* receive (a python-can :class:`~can.Notifier` thread): the bus is opened
  with filters for the command IDs only (kernel filters on SocketCAN: the
  endpoint never wakes for the status traffic of the bus, its own
  included); each frame is checked (length, CRC, counter, ranges; see
  :mod:`.frames`) and either dropped and counted by reason or forwarded to
  the valve through the :class:`ValveLink` with its receive timestamp.
  Changed values go out at once, unchanged ones once per command cycle. A
  link that publishes on ROS topics (``coalesce = True``) gets at most one
  command per half command cycle (frames faster than that are coalesced, the
  newest values forwarded at the end of the gap), so an ECU flooding the
  bus cannot flood a valve node; a link into a runtime's inbox gets every
  frame;
* transmit, ``transmit="periodic"``: each status frame is a cyclic task at
  the cycle time of the DBC (the kernel's broadcast manager through
  ``send_periodic`` on SocketCAN, a python-can thread elsewhere) cycling
  through one frame per counter value; :meth:`update_outputs` re-encodes the
  frames with the newest valve outputs and replaces the task's data in place
  when they changed on the wire. With ``align_status_s`` the task starts
  that long after the first update, so later updates made at the same phase
  of the cycle (a valve's real-time thread) land just before each
  transmission. ``transmit="direct"``: every :meth:`update_outputs` sends
  the next frame itself (its caller keeps the cycle: a valve's real-time
  thread on a bus without a broadcast manager);
* receive in the valve's real-time loop (:meth:`receive_in_loop`, the
  valve node's default): where every instance of the endpoint is one
  runtime's and the bus is a socket the loop can read (SocketCAN,
  ``udp_loopback``), no notifier thread starts: the compiled loop reads the
  bus's own socket (same kernel filters) each tick, checks each frame as
  :mod:`.frames` does and applies it inside the tick it arrived in, and owns
  the command timeout and its fail-safe (:mod:`valve_emulators.stepper.receive`);
  this endpoint copies the loop's counts, drops and timeout state into its
  own at every supervision step (Fault follows the loop's timeout within a
  step);
* supervision (one thread, :meth:`supervise`): no valid command for
  ``command_timeout_s`` publishes the instance's fail-safe command (repeated
  every command cycle) and sets the status ``Fault`` bit; no valve output
  for ``output_timeout_s`` sets ``Stale``; the :class:`~.bus.BusSupervisor`
  re-opens the bus after faults. The thread sleeps until the soonest of
  these deadlines (each :meth:`supervise` returns it), at most
  ``supervise_period_s`` (the bus-state poll), and is woken early by what
  moves a deadline forward (a held command, a fault report, a flag to push):
  a valve whose commands arrive in time costs it a wake per timeout span,
  not one every few milliseconds;
* :meth:`diagnostics`: frames in/out per ID, drops by reason, bus state,
  latency percentiles; ``WARN`` when the median command frame of the period
  was read later than the smallest command timeout after the bus had it (a
  receive thread that cannot keep up forwards old commands: measured in a
  saturated one-CPU guest, 17 s late).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import can
import numpy as np

from ..process import fifo_this_thread
from . import bus as busmod
from . import compiled
from .compiled import RawEndpoint
from .dbc import FAULT, STALE
from .frames import DROP_REASONS, ID_CONFLICT, UNKNOWN_ID, FrameDecoder, FrameEncoder
from .mapping import BridgeConfig, FrameConfig, InstanceConfig

if TYPE_CHECKING:
    from ..stepper.receive import Receiver
    from ..stepper.transmit import Transmitter

OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2
#: the shortest sleep of the supervision thread (s): deadlines closer than this are met this late
MIN_SUPERVISE_S = 0.0005


class ValveLink(Protocol):
    """Where commands go: one call per accepted frame (or fail-safe).

    ``t_recv_ns`` is the frame's receive time on ``time.monotonic_ns()``
    (the kernel timestamp where the bus gives one). A link may set
    ``coalesce = False`` (default True) to receive every frame.
    """

    def publish_command(self, instance: InstanceConfig, values: Mapping[str, float], t_recv_ns: int) -> None: ...


TRANSMIT_MODES = ("periodic", "direct")


@dataclass
class DiagnosticStatus:
    """One ``diagnostic_msgs/DiagnosticStatus`` worth of data."""

    name: str
    hardware_id: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


def failsafe_period_s(command: FrameConfig) -> float:
    """How often a command timeout's fail-safe is applied again while it lasts: every command cycle, at most
    at 100 Hz (the endpoint's publications and the real-time loop's, :mod:`..stepper.receive`)."""
    return max(command.cycle_s or 0.0, 0.01)


class _Status:
    """One status frame of one instance, with its cyclic task."""

    def __init__(self, frame: FrameConfig) -> None:
        self.frame = frame
        self.encoder = FrameEncoder(frame)
        self.topics = set(self.encoder.topics)
        self.fresh: set[str] = set()
        self.dirty = True
        self.task: Any = None
        self.pushes = 0
        self.frames_out = 0
        self.pending_since: float | None = None  # wall time of the oldest value not yet on the bus
        self.last_push_wall = 0.0
        self.pushed: list[bytes] | None = None  # the frames the task cycles through now
        #: (transmitter, row) of a valve's real-time loop that may send this frame (:meth:`CanBridge.send_from_loop`)
        self.loop: tuple[Transmitter, int] | None = None
        self.loop_endpoint: RawEndpoint | None = None  # set while the bus is up and the loop can send on it
        self.loop_armed = False
        self.loop_sent = 0  # the loop's frames counted into frames_out so far
        self.loop_errors = 0
        self.loop_hold_until = -np.inf  # the instance is marked down: the Python way until then
        self.loop_on_armed: Callable[[bool], None] | None = None  # told when the loop starts or stops sending


class _Instance:
    def __init__(self, config: InstanceConfig, now: float) -> None:
        self.config = config
        self.decoder = FrameDecoder(config.command)
        self.statuses = [_Status(f) for f in config.statuses]
        self.by_topic = {t: st for st in self.statuses for t in st.topics}
        self.last_valid = now
        self.timed_out = False
        self.timeouts = 0
        self.last_failsafe = -np.inf
        self.last_output = now
        self.stale = True  # no valve output yet
        self.down_until = -np.inf  # outputs before this are from a process reported dead
        self.downs = 0
        for st in self.statuses:
            st.encoder.set_flag(STALE, True)
        self.forwarded: dict[str, tuple[float, float]] = {}  # topic -> (value, time)
        self.frames_in = 0
        self.valid = 0
        self.drops: dict[str, int] = {}
        self.last_drop = ""
        self.cycle = config.command.cycle_s or 0.0
        self.failsafe_every = failsafe_period_s(config.command)
        # an ECU faster than twice the DBC rate gets its newest values forwarded at twice the DBC rate
        self.min_forward_s = 0.5 * self.cycle
        self.last_forward = -np.inf
        self.held: dict[str, float] = {}  # valid values waiting for min_forward_s
        self.coalesced = 0
        #: (receiver, row) of a valve's real-time loop that may read this instance's commands
        #: (:meth:`CanBridge.receive_in_loop`), and the loop's counts copied so far
        self.loop_rx: tuple[Receiver, int] | None = None
        self.loop_seen: dict[int, int] = {}
        self.values_rejected = 0  # values the loop rejected (outside the model's input bounds)

    def set_stale(self, on: bool) -> None:
        """``Stale`` in every status frame of this instance (to be pushed: ``dirty``)."""
        self.stale = on
        for st in self.statuses:
            st.encoder.set_flag(STALE, on)
            st.dirty = True


class _Listener(can.Listener):
    def __init__(self, bridge: CanBridge) -> None:
        self.bridge = bridge
        self._thread = 0  # the receive thread whose scheduling was set (a reconnect starts a new one)

    def on_message_received(self, msg: can.Message) -> None:
        if self._thread != threading.get_ident():
            self._thread = threading.get_ident()
            if self.bridge.receive_priority > 0:
                self.bridge.receive_scheduling = fifo_this_thread(self.bridge.receive_priority)
        self.bridge.on_message(msg)

    def on_error(self, exc: Exception) -> None:
        self.bridge.report_fault(exc)
        time.sleep(0.05)  # the notifier retries at once; do not spin on a dead socket


class CanBridge:
    """All valve instances of ``config`` on one bus (see the module docstring).

    Parameters
    ----------
    interface, channel, bus_kwargs:
        python-can bus (``socketcan``/``vcan0`` by default).
    open_bus:
        Bus factory replacing ``can.Bus(interface, channel, **bus_kwargs)``.
    link_probe:
        Interface up/down probe; default: sysfs for SocketCAN, none otherwise.
    clock, wallclock:
        Monotonic clock (timeouts) and the clock of frame timestamps (latency).
    supervise_period_s:
        The supervision thread's longest sleep (how often the bus state is
        polled); timeouts are met at their own deadlines in between.
    receive_priority:
        ``SCHED_FIFO`` priority of the receive thread (0: the normal class); a
        valve node gives it one below its real-time thread's.
    """

    def __init__(
        self,
        config: BridgeConfig,
        link: ValveLink,
        *,
        interface: str = "socketcan",
        channel: str = "vcan0",
        bus_kwargs: Mapping[str, Any] | None = None,
        open_bus: Callable[[], can.BusABC] | None = None,
        link_probe: Callable[[], bool | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wallclock: Callable[[], float] = time.time,
        supervise_period_s: float = 0.05,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
        transmit: str = "periodic",
        align_status_s: float | None = None,
        watch_status_ids: bool = False,
        receive_priority: int = 0,
    ) -> None:
        if transmit not in TRANSMIT_MODES:
            raise ValueError(f"transmit must be one of {TRANSMIT_MODES}, got {transmit!r}")
        self.config = config
        self.link = link
        self.coalesce = bool(getattr(link, "coalesce", True))
        self.interface = interface
        self.channel = channel
        self.clock = clock
        self.wallclock = wallclock
        self.supervise_period_s = supervise_period_s
        self.transmit = transmit
        self.align_status_s = align_status_s
        #: also receive the status IDs, to count frames with our status IDs from other nodes (ID conflicts);
        #: off by default: the endpoint then never wakes for status traffic
        self.watch_status_ids = watch_status_ids
        self.receive_priority = int(receive_priority)
        self.receive_scheduling = "SCHED_OTHER"
        kwargs = dict(bus_kwargs or {})
        kwargs.setdefault("can_filters", self.receive_filters())
        if open_bus is None:
            def open_bus() -> can.BusABC:
                return busmod.open_python_can_bus(interface, channel, **kwargs)
        if link_probe is None and interface == "socketcan":
            link_probe = busmod.sysfs_link_probe(channel)
        self.supervisor = busmod.BusSupervisor(
            open_bus, on_up=self._on_up, on_down=self._on_down, link_probe=link_probe, clock=clock,
            backoff_initial_s=backoff_initial_s, backoff_max_s=backoff_max_s,
            description=f"{interface} {channel}")
        now = clock()
        self._lock = threading.Lock()  # instance state
        self._tx_lock = threading.Lock()  # cyclic tasks
        self.instances = [_Instance(inst, now) for inst in config.instances]
        self._by_ns = {i.config.namespace: i for i in self.instances}
        self._by_command: dict[tuple[int, bool], _Instance] = {
            (i.config.command.frame_id, i.config.command.is_extended): i for i in self.instances}
        self._by_status: dict[tuple[int, bool], _Status] = {
            (st.frame.frame_id, st.frame.is_extended): st for i in self.instances for st in i.statuses}
        self._notifier: can.Notifier | None = None
        self._bus: can.BusABC | None = None
        self._rx_loop: Receiver | None = None  # the receiver reading the bus now (no notifier then)
        self._rx_seen: dict[int, int] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()  # a deadline moved forward: supervise now
        self.supervision_wakes = 0
        # statistics
        self.frames_in: dict[str, int] = {}
        self.drops: dict[str, int] = {r: 0 for r in DROP_REASONS}
        self.unknown_ids: dict[str, int] = {}
        self.error_frames = 0
        self._rx_latency: deque[float] = deque(maxlen=20000)
        self._tx_latency: deque[float] = deque(maxlen=20000)
        self._status_age: deque[float] = deque(maxlen=20000)
        self._reported_drops = 0
        self.started_wall = wallclock()

    def receive_filters(self) -> list[dict[str, Any]]:
        """python-can ``can_filters`` for what this endpoint must hear (kernel filters on SocketCAN)."""
        frames = [i.command for i in self.config.instances]
        if self.watch_status_ids:
            frames += [f for i in self.config.instances for f in i.statuses]
        return [{"can_id": f.frame_id, "can_mask": 0x1FFFFFFF if f.is_extended else 0x7FF,
                 "extended": f.is_extended} for f in frames]

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        """Open the bus (now, if possible) and start the supervision thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self.supervise()
        self._thread = threading.Thread(target=self._run, name="can-bridge-supervision", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.supervisor.close()

    def _run(self) -> None:
        due = self.supervise_period_s
        while True:
            self._wake.wait(due)
            if self._stop.is_set():
                return
            self._wake.clear()  # before supervising: a wake during it is not lost
            self.supervision_wakes += 1
            try:
                due = self.supervise()
            except Exception as exc:  # never let the supervision thread die
                self.supervisor.report_fault(exc)
                due = MIN_SUPERVISE_S

    def wake(self) -> None:
        """Run the supervision step now (a deadline moved forward, a fault to handle)."""
        self._wake.set()

    def report_fault(self, error: BaseException | str) -> None:
        """A bus fault for the supervisor, handled by a supervision step now (not at the next bus poll)."""
        self.supervisor.report_fault(error)
        self._wake.set()

    def send_from_loop(self, namespace: str, frame_name: str, transmitter: Transmitter, row: int,
                       on_armed: Callable[[bool], None] | None = None) -> None:
        """Let a real-time loop send the status frame ``frame_name`` of ``namespace`` (:mod:`.compiled`).

        ``row`` of ``transmitter`` must describe the frame already
        (:func:`.compiled.describe`). While the bus is up and is a socket the
        loop can write (``udp_loopback``: :func:`.compiled.raw_endpoint`), the loop sends it at the
        end of every tick it is due and this endpoint only keeps its flags
        (Fault, Stale) and counts; elsewhere, and while the instance is
        marked down, the frame goes the Python way (its E2E counter goes on).
        ``on_armed(True)`` is called when the loop starts sending it, ``on_armed(False)``
        when it stops (the caller's outputs then need to reach :meth:`update_outputs`
        at the frame's cycle again; while armed, a few times per ``output_timeout_s`` keep
        this endpoint's view: Stale, counts, the values for a hand-over).
        """
        st = next((st for st in self._by_ns[namespace].statuses if st.frame.name == frame_name), None)
        if st is None:
            raise KeyError(f"{namespace} has no status frame {frame_name!r}")
        st.loop = (transmitter, row)
        st.loop_on_armed = on_armed

    def receive_in_loop(self, namespace: str, receiver: Receiver, row: int) -> None:
        """Let a real-time loop read the command frames of ``namespace`` itself (:mod:`..stepper.receive`).

        ``row`` of ``receiver`` must describe the command frame already
        (:func:`.compiled.describe_command`). The loop reads the bus only where
        every instance of this endpoint is read by that one receiver, the
        status IDs are not watched, timeouts run on ``time.monotonic`` and the
        bus is a socket it can read (:func:`.compiled.raw_receive`); elsewhere
        the notifier thread receives as before.
        """
        self._by_ns[namespace].loop_rx = (receiver, row)

    def _loop_receiver(self) -> Receiver | None:
        rows = [inst.loop_rx for inst in self.instances]
        if not rows or any(r is None for r in rows) or self.watch_status_ids or self.clock is not time.monotonic:
            return None
        receivers = {id(r[0]) for r in rows}
        return rows[0][0] if len(receivers) == 1 else None

    def _on_up(self, bus: can.BusABC) -> None:
        self._bus = bus
        receiver = self._loop_receiver()
        raw = compiled.raw_receive(bus) if receiver is not None else None
        with self._tx_lock:
            for inst in self.instances:
                for st in inst.statuses:
                    st.loop_endpoint = compiled.raw_endpoint(bus, st.frame) if st.loop is not None else None
        if self.transmit == "periodic" and self.align_status_s is None:
            with self._tx_lock:
                for inst in self.instances:
                    for st in inst.statuses:
                        if st.loop_endpoint is None:
                            self._start_task(bus, st)
        if receiver is not None and raw is not None:  # the loop reads the bus's socket: nothing else may
            with self._lock:
                receiver.arm(raw.fd, raw.fmt, raw.tag)
                self._rx_loop = receiver
                self.receive_scheduling = "the real-time loop"
            return
        if hasattr(bus, "set_inline_receiver"):  # in-process bus: frames are checked in the sender's thread
            bus.set_inline_receiver(self.on_message)
        # (on the in-process bus the notifier gets only what plain python-can VirtualBus senders queue)
        self._notifier = can.Notifier(bus, [_Listener(self)], timeout=0.1)

    def _start_task(self, bus: can.BusABC, st: _Status) -> None:
        """The cyclic task of ``st`` with its newest frames (under the transmit lock)."""
        with self._lock:
            frames = st.encoder.frames()
            st.dirty = False
        st.task = bus.send_periodic([self._message(st.frame, d) for d in frames], st.frame.cycle_s)
        st.pushed = frames
        st.pushes += 1
        st.last_push_wall = self.wallclock()

    def _on_down(self) -> None:
        receiver, self._rx_loop = self._rx_loop, None
        if receiver is not None:  # before the socket closes under the loop
            receiver.disarm()
            with self._lock:
                self._sync_loop(receiver)
        with self._tx_lock:  # before the socket closes under the loop
            for inst in self.instances:
                for st in inst.statuses:
                    self._disarm_loop(st)
                    st.loop_endpoint = None
        bus, self._bus = self._bus, None
        if bus is not None and hasattr(bus, "set_inline_receiver"):
            bus.set_inline_receiver(None)
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(timeout=1.0)
        with self._tx_lock:
            for inst in self.instances:
                for st in inst.statuses:
                    task, st.task = st.task, None
                    if task is not None:
                        try:
                            task.stop()
                        except Exception:  # the socket may be gone with the interface
                            pass
                        # python-can's thread-based task only flags itself stopped: let its
                        # thread finish its sleep before the bus is shut under it
                        thread = getattr(task, "thread", None)
                        if thread is not None and thread is not threading.current_thread():
                            thread.join(timeout=1.0)
                    st.dirty = True
                    st.pushed = None

    @staticmethod
    def _message(frame: FrameConfig, data: bytes) -> can.Message:
        return can.Message(arbitration_id=frame.frame_id, is_extended_id=frame.is_extended, data=data,
                           is_fd=False)

    # -- receive (notifier thread) ---------------------------------------------------------
    def on_message(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            self.supervisor.on_error_frame(msg)
            return
        t_recv_ns = self._receive_ns(msg)
        key = (msg.arbitration_id, msg.is_extended_id)
        inst = self._by_command.get(key)
        if inst is None:
            st = self._by_status.get(key)
            if st is not None and not msg.is_rx:  # (watch_status_ids) our own status frame looped back
                self._own_status(st, msg)
                return
            reason = ID_CONFLICT if st is not None else UNKNOWN_ID
            with self._lock:
                self.drops[reason] += 1
                label = _label(msg.arbitration_id, msg.is_extended_id)
                if reason == UNKNOWN_ID and (label in self.unknown_ids or len(self.unknown_ids) < 64):
                    self.unknown_ids[label] = self.unknown_ids.get(label, 0) + 1
            return
        label = inst.config.command.label
        now = self.clock()
        with self._lock:
            self.frames_in[label] = self.frames_in.get(label, 0) + 1
            inst.frames_in += 1
            values, reason = inst.decoder.decode(msg.data, is_fd=msg.is_fd, is_remote=msg.is_remote_frame)
            if reason is not None:
                inst.drops[reason] = inst.drops.get(reason, 0) + 1
                self.drops[reason] += 1
                inst.last_drop = reason if reason != "out_of_range" else inst.decoder.last_out_of_range
                return
            inst.valid += 1
            inst.last_valid = now
            wake = False
            if inst.timed_out:
                inst.timed_out = False
                for st in inst.statuses:
                    st.encoder.set_flag(FAULT, False)
                    st.dirty = True
                wake = self.transmit == "periodic"  # the flag goes out with the supervision step's push
            if self.coalesce and now - inst.last_forward < inst.min_forward_s:
                wake |= not inst.held  # the supervision step after the gap flushes them (or the next frame)
                inst.held.update(values)
                inst.coalesced += 1
                out = {}
            else:
                out = self._to_forward(inst, {**inst.held, **values}, now)
        if wake:
            self._wake.set()
        if out:
            self.link.publish_command(inst.config, out, t_recv_ns)
        if msg.timestamp:
            self._rx_latency.append(self.wallclock() - msg.timestamp)

    def _receive_ns(self, msg: can.Message) -> int:
        """The frame's receive instant on ``time.monotonic_ns()`` (from its bus timestamp, wall clock)."""
        now = time.monotonic_ns()
        if not msg.timestamp:
            return now
        age = self.wallclock() - msg.timestamp
        return now - int(age * 1e9) if 0.0 <= age < 10.0 else now

    @staticmethod
    def _to_forward(inst: _Instance, values: Mapping[str, float], now: float) -> dict[str, float]:
        """Changed values, and unchanged ones once per command cycle (under the state lock)."""
        inst.held.clear()
        out = {}
        for topic, value in values.items():
            prev = inst.forwarded.get(topic)
            if prev is None or prev[0] != value or now - prev[1] >= inst.cycle * 0.999:
                out[topic] = value
                inst.forwarded[topic] = (value, now)
        if out:
            inst.last_forward = now
        return out

    def _own_status(self, st: _Status, msg: can.Message) -> None:
        st.frames_out += 1
        pending = st.pending_since
        # the first frame on the bus after the push that carried the values waiting since `pending`
        if pending is not None and st.last_push_wall >= pending and msg.timestamp >= st.last_push_wall:
            st.pending_since = None
            self._tx_latency.append(msg.timestamp - pending)

    # -- status values (any thread; the ROS executor in the node) -------------------------
    def update_status(self, namespace: str, topic: str, value: float) -> None:
        """A new valve output; pushed to the bus once every signal of its frame is new."""
        inst = self._by_ns[namespace]
        st = inst.by_topic[topic]
        push = False
        if self.clock() < inst.down_until:
            return  # in flight from a process reported dead: must not clear Stale
        with self._lock:
            if st.pending_since is None:
                st.pending_since = self.wallclock()
            st.encoder.set(topic, value)
            self._output_seen(inst)
            st.fresh.add(topic)
            st.dirty = True
            if st.fresh >= st.topics:
                st.fresh.clear()
                push = True
        if push:
            self._push(st)

    def mark_down(self, namespace: str, hold_s: float = 0.05) -> bool:
        """The valve node of ``namespace`` is known dead (its supervisor saw it exit).

        Sets ``Stale`` in its status frames now, instead of after
        ``output_timeout_s``; outputs still in flight from the dead process
        (the next ``hold_s``) are ignored, the restarted node's clear it.
        Returns False for a namespace this bridge does not serve.
        """
        inst = self._by_ns.get(namespace)
        if inst is None:
            return False
        with self._lock:
            inst.down_until = self.clock() + hold_s
            inst.downs += 1
            inst.set_stale(True)
            with self._tx_lock:
                for st in inst.statuses:
                    self._disarm_loop(st)
                    st.loop_hold_until = inst.down_until
        if self.supervisor.connected:
            for st in inst.statuses:
                self._push(st)
        return True

    def update_outputs(self, namespace: str, values: Mapping[str, float], age_s: float | None = None) -> None:
        """Several outputs of one valve at once (one push per frame).

        ``age_s``: how old the values are (wall time now minus the wall instant
        of the model time they describe), for the ``status_age`` statistics.
        """
        inst = self._by_ns[namespace]
        touched = []
        if self.clock() < inst.down_until:
            return
        if age_s is not None:
            self._status_age.append(age_s)
        with self._lock:
            wall = self.wallclock()
            for topic, value in values.items():
                st = inst.by_topic.get(topic)
                if st is None:
                    continue
                if st.pending_since is None:
                    st.pending_since = wall
                st.encoder.set(topic, value)
                if st not in touched:
                    touched.append(st)
            if touched:
                self._output_seen(inst)
            for st in touched:
                st.fresh.clear()
                st.dirty = True
        for st in touched:
            self._push(st)

    def _output_seen(self, inst: _Instance) -> None:
        inst.last_output = self.clock()
        if inst.stale:
            inst.set_stale(False)

    def _disarm_loop(self, st: _Status) -> None:
        """(under the transmit lock) The loop stops sending ``st``; its E2E counter goes on here."""
        if st.loop_armed and st.loop is not None:
            transmitter, row = st.loop
            st.encoder.next_counter = transmitter.disarm(row)
            st.loop_armed = False
            self._count_loop(st)
            if st.loop_on_armed is not None:
                st.loop_on_armed(False)

    def _count_loop(self, st: _Status) -> None:
        transmitter, row = st.loop
        sent, errors = transmitter.sent(row), transmitter.errors(row)
        st.frames_out += sent - st.loop_sent
        st.pushes += sent - st.loop_sent
        st.loop_sent = sent
        if errors > st.loop_errors:
            st.loop_errors = errors
            self.report_fault(f"{st.frame.name}: {errors} send(s) from the real-time loop failed")

    def _push_loop(self, st: _Status) -> None:
        """(under the transmit lock) ``st`` sent by the loop: its flags to the loop, its frames counted."""
        transmitter, row = st.loop
        with self._lock:
            flags = st.encoder.flag_word()
            st.dirty = False
        transmitter.set_flags(row, flags)
        if not st.loop_armed:
            task, st.task = st.task, None
            if task is not None:  # the Python way had taken over meanwhile (a hold): the loop alone sends
                task.stop()
                st.pushed = None
            compiled.bind(transmitter, row, st.loop_endpoint)
            transmitter.arm(row, st.encoder.next_counter)
            st.loop_armed = True
            if st.loop_on_armed is not None:
                st.loop_on_armed(True)
        self._count_loop(st)
        st.last_push_wall = self.wallclock()

    def _push(self, st: _Status) -> None:
        """The newest values of ``st`` onto the bus (periodic: into its task, if they changed)."""
        with self._tx_lock:
            if st.loop_endpoint is not None and self._bus is not None and self.clock() >= st.loop_hold_until:
                self._push_loop(st)
                return
            if self.transmit == "direct":
                bus = self._bus
                if bus is None:
                    return
                with self._lock:
                    data = st.encoder.next_frame()
                    st.dirty = False
                try:
                    bus.send(self._message(st.frame, data))
                except Exception as exc:
                    st.dirty = True
                    self.report_fault(exc)
                    return
                st.pushes += 1
                st.frames_out += 1
                st.last_push_wall = self.wallclock()
                return
            if st.task is None:
                bus = self._bus
                if bus is None or self.align_status_s is None:
                    return
                if self.align_status_s > 0.0:
                    time.sleep(self.align_status_s)  # once per connection: the cycle's phase
                try:
                    self._start_task(bus, st)
                except Exception as exc:
                    st.dirty = True
                    self.report_fault(exc)
                return
            with self._lock:
                frames = st.encoder.frames()
                st.dirty = False
            if frames is st.pushed:
                return  # the same bytes on the wire: the task already sends them
            try:
                st.task.modify_data([self._message(st.frame, d) for d in frames])
            except Exception as exc:
                st.dirty = True
                self.report_fault(exc)
                return
            st.pushed = frames
            st.pushes += 1
            st.last_push_wall = self.wallclock()

    # -- supervision (one thread) -----------------------------------------------------------
    def supervise(self, now: float | None = None) -> float:
        """Bus state, command timeouts (fail-safe), stale outputs, pending pushes.

        Returns the time (s) until the soonest deadline of these, between
        :data:`MIN_SUPERVISE_S` and ``supervise_period_s``: when the next
        supervision step is due.
        """
        self.supervisor.poll()
        now = self.clock() if now is None else now
        failsafe: list[_Instance] = []
        held: list[tuple[_Instance, dict[str, float]]] = []
        loop = self._rx_loop
        with self._lock:
            if loop is not None:
                self._sync_loop(loop)
            for inst in self.instances:
                cfg = inst.config
                if loop is not None:  # the loop keeps the timeout and its fail-safe (copied above)
                    if not inst.stale and now - inst.last_output > cfg.output_timeout_s:
                        inst.set_stale(True)
                    continue
                if inst.held and not inst.timed_out and now - inst.last_forward >= inst.min_forward_s:
                    held.append((inst, self._to_forward(inst, dict(inst.held), now)))
                if not inst.timed_out and now - inst.last_valid > cfg.command_timeout_s:
                    inst.timed_out = True
                    inst.timeouts += 1
                    inst.held.clear()
                    inst.decoder.reset()
                    inst.forwarded.clear()
                    inst.last_failsafe = -np.inf
                    for st in inst.statuses:
                        st.encoder.set_flag(FAULT, True)
                        st.dirty = True
                if inst.timed_out and now - inst.last_failsafe >= inst.failsafe_every:
                    inst.last_failsafe = now
                    failsafe.append(inst)
                if not inst.stale and now - inst.last_output > cfg.output_timeout_s:
                    inst.set_stale(True)
        now_ns = time.monotonic_ns()
        for inst, out in held:
            if out:
                self.link.publish_command(inst.config, out, now_ns)
        for inst in failsafe:
            if inst.config.fail_safe:
                self.link.publish_command(inst.config, inst.config.fail_safe, now_ns)
        if self.supervisor.connected and self.transmit == "periodic":  # direct: the caller's cycle sends
            for inst in self.instances:
                for st in inst.statuses:
                    if st.dirty:
                        self._push(st)
        return self._next_due(self.clock())

    def _next_due(self, now: float) -> float:
        """Seconds until the soonest supervision deadline (see :meth:`supervise`)."""
        due = self.supervise_period_s
        loop = self._rx_loop is not None
        with self._lock:
            for inst in self.instances:
                cfg = inst.config
                if loop and inst.timed_out:  # the loop's timeout: Fault is cleared by the next step after it ends
                    due = min(due, inst.failsafe_every)
                elif inst.held and not inst.timed_out:
                    due = min(due, inst.last_forward + inst.min_forward_s - now)
                if inst.timed_out:
                    due = min(due, inst.last_failsafe + inst.failsafe_every - now)
                else:  # just past the timeout: `>` in supervise
                    due = min(due, inst.last_valid + cfg.command_timeout_s - now + MIN_SUPERVISE_S)
                if not inst.stale:
                    due = min(due, inst.last_output + cfg.output_timeout_s - now + MIN_SUPERVISE_S)
        return max(due, MIN_SUPERVISE_S)

    # -- reporting ------------------------------------------------------------------------
    def status_flags(self, namespace: str) -> dict[str, bool]:
        inst = self._by_ns[namespace]
        return {"fault": inst.timed_out, "stale": inst.stale}

    def _sync_loop(self, receiver: Receiver | None = None) -> None:
        """(under the state lock) The counts, drops, timeouts and receive delays of the loop reading the bus."""
        receiver = receiver or self._rx_loop
        if receiver is None:
            return
        from ..stepper import receive as rx  # (loaded with the runtime that owns the receiver)

        reasons = compiled.drop_reasons()
        for inst in self.instances:
            if inst.loop_rx is None or inst.loop_rx[0] is not receiver:
                continue
            r = receiver.row(inst.loop_rx[1])
            seen = inst.loop_seen
            counts = {k: int(r[k]) for k in (rx.RI_FRAMES, rx.RI_VALID, rx.RI_TIMEOUTS, rx.RI_REJECTED, *reasons)}
            delta = {k: v - seen.get(k, 0) for k, v in counts.items()}
            seen.update(counts)
            label = inst.config.command.label
            if delta[rx.RI_FRAMES]:
                self.frames_in[label] = self.frames_in.get(label, 0) + delta[rx.RI_FRAMES]
                inst.frames_in += delta[rx.RI_FRAMES]
            inst.valid += delta[rx.RI_VALID]
            inst.timeouts += delta[rx.RI_TIMEOUTS]
            inst.values_rejected += delta[rx.RI_REJECTED]
            for k, reason in reasons.items():
                if delta[k]:
                    inst.drops[reason] = inst.drops.get(reason, 0) + delta[k]
                    self.drops[reason] += delta[k]
            if any(delta[k] for k in reasons):
                inst.last_drop = reasons.get(int(r[rx.RI_DROP]), "")
                if int(r[rx.RI_DROP]) == rx.RI_OUT_OF_RANGE:
                    spec = inst.config.command.signals[int(r[rx.RI_OOR_SIGNAL])]
                    inst.last_drop = (f"{spec.name}={spec.offset + spec.scale * int(r[rx.RI_OOR_RAW]):g} {spec.unit} "
                                      f"outside [{spec.minimum:g}, {spec.maximum:g}]")
            if delta[rx.RI_VALID]:
                inst.last_valid = int(r[rx.RI_LAST_VALID]) * 1e-9
            timed_out = bool(r[rx.RI_TIMED_OUT])
            if timed_out != inst.timed_out:
                inst.timed_out = timed_out
                for st in inst.statuses:
                    st.encoder.set_flag(FAULT, timed_out)
                    st.dirty = True
        sock = receiver.socket
        counts = {k: int(sock[k]) for k in (rx.RS_OTHER_IDS, rx.RS_ERROR_FRAMES, rx.RS_ERRORS, rx.RS_DELAY_SEQ)}
        delta = {k: v - self._rx_seen.get(k, 0) for k, v in counts.items()}
        self._rx_seen.update(counts)
        self.drops[UNKNOWN_ID] += delta[rx.RS_OTHER_IDS]
        if delta[rx.RS_ERROR_FRAMES]:
            self.error_frames += delta[rx.RS_ERROR_FRAMES]
            data = int(sock[rx.RS_ERR_DATA]).to_bytes(8, "little", signed=True)
            self.supervisor.on_error_frame(can.Message(arbitration_id=int(sock[rx.RS_ERR_ID]), is_error_frame=True,
                                                       data=data))
        if delta[rx.RS_ERRORS]:
            self.supervisor.report_fault(f"receive in the real-time loop: {os.strerror(int(sock[rx.RS_ERRNO]))}")
            self._wake.set()
        seq = counts[rx.RS_DELAY_SEQ]
        for q in range(max(seq - delta[rx.RS_DELAY_SEQ], seq - len(receiver.delays)), seq):
            self._rx_latency.append(int(receiver.delays[q % len(receiver.delays)]) * 1e-9)

    def counters(self) -> dict[str, Any]:
        """Cumulative counters (tests and the benchmark read these)."""
        with self._lock:
            self._sync_loop()
            return {
                "frames_in": dict(self.frames_in),
                "frames_out": {st.frame.label: st.frames_out for i in self.instances for st in i.statuses},
                "valid": {i.config.namespace: i.valid for i in self.instances},
                "drops": dict(self.drops),
                "drops_by_instance": {i.config.namespace: dict(i.drops) for i in self.instances},
                "timeouts": {i.config.namespace: i.timeouts for i in self.instances},
                "unknown_ids": dict(self.unknown_ids),
                "error_frames": self.error_frames,
                "pushes": {st.frame.label: st.pushes for i in self.instances for st in i.statuses},
                # the status frames the valve's real-time loop sends now (:meth:`send_from_loop`)
                "from_loop": {st.frame.label: st.loop_armed for i in self.instances for st in i.statuses},
            }

    def _late_commands(self, latencies: np.ndarray | None) -> str:
        """Why the period's commands are late (their median latency beyond the smallest command
        timeout: the valve runs on commands the ECU replaced long ago), or ``""``."""
        if latencies is None or not self.instances:
            return ""
        timeout = min(i.config.command_timeout_s for i in self.instances)
        median = float(np.median(latencies))
        if median <= timeout:
            return ""
        return (f"commands read {median:.3g} s after they were on the bus (median of {len(latencies)}), "
                f"beyond the {timeout:g} s command timeout: this endpoint does not keep up")

    def diagnostics(self) -> list[DiagnosticStatus]:
        """One status for the bus, one per instance; latency windows restart."""
        sup = self.supervisor.summary()
        counters = self.counters()
        rx = np.array(self._rx_latency) if self._rx_latency else None
        tx = np.array(self._tx_latency) if self._tx_latency else None
        age = np.array(self._status_age) if self._status_age else None
        self._rx_latency.clear()
        self._tx_latency.clear()
        self._status_age.clear()
        total_drops = sum(counters["drops"].values())
        new_drops = total_drops - self._reported_drops
        self._reported_drops = total_drops
        state = sup["state"]
        level, message = OK_LEVEL, f"{state}"
        if state in (busmod.ERROR_WARNING, busmod.ERROR_PASSIVE):
            level = WARN_LEVEL
        if state in (busmod.BUS_OFF, busmod.DOWN, busmod.CONNECTING):
            level = ERROR_LEVEL
            message = f"{state}: {sup['last_error']}" if sup["last_error"] else state
            if state == busmod.BUS_OFF:
                message += f" (restart the controller, e.g. ip link set {self.channel} type can restart-ms 100)"
        elif new_drops:
            level = max(level, WARN_LEVEL)
            message = f"{state}; dropped {new_drops} frame(s)"
        late = self._late_commands(rx)
        if late and level < ERROR_LEVEL:
            level = WARN_LEVEL
            message += f"; {late}"
        values: dict[str, Any] = {
            "interface": self.interface,
            "receive_scheduling": self.receive_scheduling,
            "channel": self.channel,
            "bus_state": state,
            "connects": sup["connects"],
            "reconnects": sup["reconnects"],
            "failed_open_attempts": sup["failed_open_attempts"],
            "last_error": sup["last_error"],
            "error_frames": counters["error_frames"],
            "transmit": self.transmit,
            "receive_filters": ", ".join(f"0x{f['can_id']:X}" for f in self.receive_filters()),
        }
        for name, n in sorted(sup["error_frames"].items()):
            values[f"error_frames.{name}"] = n
        for label, n in sorted(counters["frames_in"].items()):
            values[f"frames_in.{label}"] = n
        measured_out = self.transmit == "direct" or self.watch_status_ids
        for label, n in sorted(counters["frames_out"].items()):
            if measured_out:  # periodic without watching: the task sends, nothing here counts it
                values[f"frames_out.{label}"] = n
        for label, n in sorted(counters["pushes"].items()):
            values[f"status_updates.{label}"] = n
        for reason in DROP_REASONS:
            values[f"dropped.{reason}"] = counters["drops"][reason]
        for label, n in sorted(counters["unknown_ids"].items(), key=lambda kv: -kv[1])[:8]:
            values[f"unknown_id.{label}"] = n
        for name, arr in (("command_latency", rx), ("status_latency", tx), ("status_age", age)):
            if arr is not None:
                p50, p99 = np.percentile(arr, [50, 99]) * 1e6
                values[f"{name}_p50_us"] = p50
                values[f"{name}_p99_us"] = p99
                values[f"{name}_max_us"] = float(arr.max() * 1e6)
                values[f"{name}_samples"] = len(arr)
        out = [DiagnosticStatus(f"bus {self.interface} {self.channel}", f"{self.interface}:{self.channel}",
                                level, message, {k: _fmt(v) for k, v in values.items()})]
        for inst in self.instances:
            cfg = inst.config
            ilevel, imsg = OK_LEVEL, "ok"
            if inst.stale:
                ilevel, imsg = WARN_LEVEL, f"no output from the valve for > {cfg.output_timeout_s:g} s (status Stale)"
            if inst.timed_out:
                ilevel = ERROR_LEVEL
                imsg = (f"no valid {cfg.command.name} for > {cfg.command_timeout_s:g} s: fail-safe "
                        f"{cfg.fail_safe} published, status Fault set")
            ivalues: dict[str, Any] = {
                "valve": cfg.valve,
                "command_frame": f"{cfg.command.name} {cfg.command.label}",
                "status_frames": ", ".join(f"{st.frame.name} {st.frame.label}" for st in inst.statuses),
                "e2e": cfg.command.profile.describe(),
                "command_timeout": "tripped" if inst.timed_out else "ok",
                "command_timeouts": inst.timeouts,
                "outputs": "stale" if inst.stale else "ok",
                "frames_in": inst.frames_in,
                "frames_valid": inst.valid,
                "frames_coalesced": inst.coalesced,
                "commands_read_by": "the real-time loop" if self._rx_loop is not None else "the receive thread",
                "values_rejected": inst.values_rejected,
                "last_drop": inst.last_drop,
            }
            for reason, n in sorted(inst.drops.items()):
                ivalues[f"dropped.{reason}"] = n
            for st in inst.statuses:
                if measured_out:
                    ivalues[f"frames_out.{st.frame.label}"] = st.frames_out
                ivalues[f"status_updates.{st.frame.label}"] = st.pushes
                for topic, n in sorted(st.encoder.saturated.items()):
                    ivalues[f"saturated.{topic}"] = n
            if any(inst.drops.values()) and ilevel == OK_LEVEL:
                ilevel, imsg = OK_LEVEL, f"ok; last drop: {inst.last_drop}"
            out.append(DiagnosticStatus(f"instance {cfg.namespace} ({cfg.valve})", cfg.namespace, ilevel, imsg,
                                        {k: _fmt(v) for k, v in ivalues.items()}))
        return out


def _label(frame_id: int, extended: bool) -> str:
    return f"0x{frame_id:08X}" if extended else f"0x{frame_id:03X}"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
