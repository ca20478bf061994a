"""An ECU emulator: sends protected command frames, checks the status frames.

For people without hardware, for the tests and for the demo::

    from valve_emulators.can.ecu import EcuEmulator, choose_bus
    import can

    interface, channel, why = choose_bus()          # vcan0 if present, else udp_loopback, else virtual
    bus = can.Bus(interface=interface, channel=channel)
    ecu = EcuEmulator(bus)                           # every instance of config/can_bridge.yaml
    ecu.set("/brake_valve", pedal_travel=0.005)
    ecu.start()                                      # commands at the DBC cycle time
    ecu.wait_for(lambda: ecu.latest("/brake_valve") is not None, 5.0)
    print(ecu.latest("/brake_valve").values["delivery_pressure"])
    ecu.stop(); bus.shutdown()

Where the valves run:

* SocketCAN (``vcan0``, ``can0``): valve nodes plus ``can_bridge_node`` as
  processes (``valve-emulators up`` with ``can_bridge:`` in the rig file),
  the ECU anywhere on the machine or the bus;
* ``udp_loopback`` (no kernel CAN, :mod:`.udp`): the same, between the
  processes of this host;
* python-can ``virtual``: the bus exists in one process only, so the
  bridge runs in it too, either as the ROS node in a thread
  (:class:`valve_emulators.nodes.can_bridge_node.BridgeThread`, the valve
  nodes stay processes) or without ROS (:class:`~.local.LocalRig`).

:func:`choose_bus` picks SocketCAN when the channel exists, else
``udp_loopback`` where this host carries it, and says which was chosen
and why. Command defaults are the valve model's input defaults
where the valve is registered (e.g. the brake valve's 120 psig supply).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from ..models import VALVES, model_class
from ..polling import wait_for
from ..process import fifo_this_thread, normal_gc, quiet_gc, timer_slack_1us
from .frames import FrameDecoder, FrameEncoder
from .mapping import BridgeConfig, InstanceConfig
from .mapping import load as load_mapping

VIRTUAL_CHANNEL = "valve_emulators"
#: command profile: seconds since start -> {namespace: {topic: value}} (missing: unchanged)
Profile = Callable[[float], Mapping[str, Mapping[str, float]]]


def vcan_available(channel: str = "vcan0") -> bool:
    """True if a SocketCAN interface ``channel`` exists and a raw socket binds to it."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
        return True
    except OSError:
        return False


def choose_bus(channel: str = "vcan0") -> tuple[str, str, str]:
    """``(interface, channel, explanation)`` for ``auto``: SocketCAN ``channel`` if present, else
    ``udp_loopback`` ``channel`` (between the processes of this host, as SocketCAN is) where a frame sent
    on it comes back, else python-can virtual (one process only)."""
    if vcan_available(channel):
        return "socketcan", channel, f"SocketCAN interface {channel} (real kernel CAN; candump {channel} shows it)"
    hint = (f"For kernel CAN: sudo modprobe vcan && sudo ip link add dev {channel} type vcan && "
            f"sudo ip link set {channel} up")
    from .udp import loopback_works

    if loopback_works():
        return ("udp_loopback", channel,
                f"udp_loopback {channel} (no SocketCAN {channel} here: CAN frames as UDP multicast on this host's "
                f"loopback, between processes; any python-can program joins with "
                f"can.Bus(interface='udp_loopback', channel='{channel}')). {hint}")
    return ("virtual", VIRTUAL_CHANNEL,
            f"python-can virtual bus '{VIRTUAL_CHANNEL}' (in this process only): no SocketCAN {channel} here, "
            f"and UDP multicast on the loopback interface does not come back. {hint}")


def command_defaults(instance: InstanceConfig) -> dict[str, float]:
    """The valve model's input defaults (registered valves), else 0 clipped to the range."""
    out = {s.topic: s.clip(0.0) for s in instance.command.signals}
    if instance.valve in VALVES:
        for sig in model_class(instance.valve).inputs:
            if sig.name in out:
                spec = next(s for s in instance.command.signals if s.topic == sig.name)
                out[sig.name] = spec.clip(sig.default)
    return out


@dataclass
class StatusReading:
    """One decoded status frame."""

    namespace: str
    frame: str
    values: dict[str, float]
    fault: bool
    stale: bool
    counter: int
    timestamp: float  # the frame's bus timestamp (wall clock)
    received: float  # time.monotonic() when decoded


@dataclass
class EcuStats:
    commands_sent: int = 0
    status_frames: int = 0
    status_errors: dict[str, int] = field(default_factory=dict)


class _EcuListener(can.Listener):
    def __init__(self, ecu: EcuEmulator) -> None:
        self.ecu = ecu

    def on_message_received(self, msg: can.Message) -> None:
        if not self.ecu.receive_scheduling:  # the notifier's thread, at the sending thread's priority
            self.ecu.receive_scheduling = fifo_this_thread(self.ecu.realtime_priority)
        self.ecu._on_message(msg)

    def on_error(self, exc: Exception) -> None:
        # interface down: keep the socket (SocketCAN delivers again once it is up)
        self.ecu.bus_errors += 1
        time.sleep(0.05)


class EcuEmulator:
    """Command frames out, status frames in, for the instances of a mapping.

    Parameters
    ----------
    bus:
        An open python-can bus (the caller owns it).
    config:
        The mapping (default: the shipped ``config/can_bridge.yaml``).
    namespaces:
        Only these instances (default: all).
    realtime_priority:
        ``SCHED_FIFO`` priority of the sending thread (0: normal scheduling).
        A real ECU is hardware of its own; sharing a loaded machine with the
        valves' real-time threads, the sending thread at normal priority kept
        the servo valve's 1 ms cycle at 95.5 % in the six-valve demo, at 45
        (and a 0.2 ms GIL switch interval in its process) at 100 %.
    """

    def __init__(self, bus: can.BusABC, config: BridgeConfig | None = None, *,
                 namespaces: list[str] | None = None, history: int = 0, record: bool = False,
                 realtime_priority: int = 0) -> None:
        self.bus = bus
        self.realtime_priority = realtime_priority
        #: what the sending thread got (``SCHED_FIFO 45``, or why not), once :meth:`start` ran
        self.scheduling = ""
        #: the same for the thread that receives the status frames, once the first arrived (at normal
        #: priority it starved beside the sending thread: 12 valves lost most of their status frames)
        self.receive_scheduling = ""
        self.config = (config or load_mapping()).select(namespaces)
        self._lock = threading.Lock()
        self.encoders: dict[str, FrameEncoder] = {}
        self._names: dict[str, str] = {}
        self._instances: dict[str, InstanceConfig] = {}
        self._decoders: dict[tuple[int, bool], tuple[str, FrameDecoder]] = {}
        self.stats: dict[str, EcuStats] = {}
        self._latest: dict[str, StatusReading] = {}
        self.history: dict[str, list[StatusReading]] = {}
        self._history_len = history
        self.listeners: list[Callable[[StatusReading], None]] = []
        self.raw_listeners: list[Callable[[can.Message], None]] = []  # every frame received (incl. own, if echoed)
        for inst in self.config.instances:
            self.encoders[inst.namespace] = FrameEncoder(inst.command, command_defaults(inst))
            for st in inst.statuses:
                self._decoders[(st.frame_id, st.is_extended)] = (inst.namespace, FrameDecoder(st))
            self.stats[inst.namespace] = EcuStats()
            self.history[inst.namespace] = []
        self.bus_errors = 0
        self.send_errors = 0
        #: with ``record``: per instance, every command frame sent as (its bus instant, bytes) and every valid
        #: status frame as (bus timestamp, values); :meth:`clear_records` starts afresh. A command's bus
        #: instant is the bus's own stamp of it where the bus has one (the in-process bus; ``udp_loopback``
        #: with ``stamp_sent``: the kernel's receive stamp, what the valve's endpoint sees), else the wall
        #: time just before the send (SocketCAN), which a preempted thread puts early
        self.record = record
        if record and hasattr(bus, "stamp_sent"):
            bus.stamp_sent = True
        self.sent_log: dict[str, list[tuple[float, bytes]]] = {ns: [] for ns in self.encoders}
        self.status_log: dict[str, list[tuple[float, dict[str, float]]]] = {ns: [] for ns in self.encoders}
        self._scripts: dict[str, Callable[[float], Mapping[str, float]]] = {}
        self._scripts_t0 = 0.0
        if hasattr(bus, "set_inline_receiver"):  # in-process bus: frames are checked in the sender's thread
            bus.set_inline_receiver(self._on_message)
        # (on the in-process bus the notifier gets only what plain python-can VirtualBus senders queue)
        self._notifier = can.Notifier(bus, [_EcuListener(self)], timeout=0.1)
        self._thread: threading.Thread | None = None
        self._periodic: dict[str, tuple[Any, list[bytes]]] = {}  # namespace -> (cyclic task, its frames)
        self._stop = threading.Event()
        self._profile: Profile | None = None
        self.t0 = time.monotonic()

    # -- commands --------------------------------------------------------------------
    def set(self, namespace: str, **values: float) -> None:
        """Set command values of one instance (sent with the next frame)."""
        self.set_values(namespace, values)

    def _ns(self, namespace: str) -> str:
        """The instance namespace ``namespace`` names (``front/`` -> ``/front``), looked up once."""
        ns = self._names.get(namespace)
        if ns is None:
            ns = self._names[namespace] = self.config.instance(namespace).namespace
        return ns

    def set_values(self, namespace: str, values: Mapping[str, float]) -> None:
        ns = self._ns(namespace)
        enc = self.encoders[ns]
        unknown = sorted(set(values) - set(enc.topics))
        if unknown:
            raise KeyError(f"{namespace}: no command signals {unknown}; valid: {enc.topics}")
        with self._lock:
            for k, v in values.items():
                enc.set(k, v)
            periodic = self._periodic.get(ns)
            if periodic is not None and enc.frames_changed(periodic[1]):
                frames = enc.frames()
                periodic[0].modify_data(self._messages(ns, frames))
                self._periodic[ns] = (periodic[0], frames)

    def command(self, namespace: str) -> dict[str, float]:
        with self._lock:
            return dict(self.encoders[self._ns(namespace)].values)

    def frame(self, namespace: str) -> can.Message:
        """The next command frame of ``namespace`` (counter advanced), not sent."""
        inst = self._instances.get(namespace) or self._instances.setdefault(namespace, self.config.instance(namespace))
        with self._lock:
            data = self.encoders[inst.namespace].next_frame()
        return can.Message(arbitration_id=inst.command.frame_id, is_extended_id=inst.command.is_extended,
                           data=data)

    def send_once(self, namespace: str) -> can.Message:
        msg = self.frame(namespace)
        ns = self._ns(namespace)
        t = time.time()
        self.bus.send(msg)
        if self.record:  # the bus's own timestamp of the frame where it has one (see ``sent_log``)
            self.sent_log[ns].append((getattr(self.bus, "last_timestamp", 0.0) or t, bytes(msg.data)))
        self.stats[ns].commands_sent += 1
        return msg

    def drive(self, scripts: Mapping[str, Callable[[float], Mapping[str, float]]], t0: float | None = None) -> None:
        """Per instance, ``script(t)`` (``t`` s since ``t0``, default now) sets the values of every frame it sends."""
        self._scripts_t0 = time.monotonic() if t0 is None else t0
        self._scripts = {self._ns(ns): f for ns, f in scripts.items()}

    def sent_frames(self) -> list[can.Message]:
        """Every command frame recorded (``record=True``) as a :class:`can.Message`, in send order.

        Written with :func:`.logs.write_log` it is a log that ``ecu --replay``
        (or ``canplayer``) sends again, counters and CRCs as they were.
        """
        with self._lock:
            logs = {ns: list(v) for ns, v in self.sent_log.items()}
        frames = []
        for ns, sent in logs.items():
            cmd = self.config.instance(ns).command
            frames += [can.Message(timestamp=t, arbitration_id=cmd.frame_id, is_extended_id=cmd.is_extended,
                                   data=data)
                       for t, data in sent]
        frames.sort(key=lambda m: m.timestamp)
        return frames

    def records(self) -> tuple[dict[str, list[tuple[float, bytes]]], dict[str, list[tuple[float, dict[str, float]]]]]:
        """Copies of (:attr:`sent_log`, :attr:`status_log`), taken at one instant."""
        with self._lock:
            return ({ns: list(v) for ns, v in self.sent_log.items()},
                    {ns: list(v) for ns, v in self.status_log.items()})

    def clear_records(self) -> None:
        with self._lock:
            for log in (*self.sent_log.values(), *self.status_log.values()):
                log.clear()

    def _messages(self, ns: str, frames: list[bytes]) -> list[can.Message]:
        cmd = self.config.instance(ns).command
        return [can.Message(arbitration_id=cmd.frame_id, is_extended_id=cmd.is_extended, data=d) for d in frames]

    def start_periodic(self) -> None:
        """Send every instance's command with python-can's ``send_periodic`` at its cycle time.

        For held commands (no profile, no script): each instance's task cycles
        through its frames, one per counter value (:meth:`.FrameEncoder.frames`),
        and :meth:`set_values` swaps their data without restarting the cycle
        (``modify_data``). On SocketCAN the kernel's broadcast manager sends
        them (no Python thread, the cycle exact); elsewhere a python-can
        thread per instance. Frames are not recorded one by one here (``record``
        needs :meth:`start`; a :class:`~.logs.BusRecorder` logs them).
        :meth:`start` evaluates a profile or script at each frame's send
        instant, which a prepared cycle cannot do.
        """
        if self._thread is not None or self._periodic:
            return
        self.t0 = time.monotonic()
        with self._lock:
            for inst in self.config.instances:
                frames = self.encoders[inst.namespace].frames()
                task = self.bus.send_periodic(self._messages(inst.namespace, frames), inst.command.send_period_s)
                self._periodic[inst.namespace] = (task, frames)

    def start(self, profile: Profile | None = None, rate_scale: float = 1.0) -> None:
        """Send every instance's command at its cycle time (``rate_scale`` x faster)."""
        if self._thread is not None or self._periodic:
            return
        self._profile = profile
        self._stop.clear()
        self.t0 = time.monotonic()
        # no full garbage collection while it sends: in a big process (a test session, a notebook) one
        # held the GIL for 229 ms here, a gap in the commands that tripped the valves' command timeouts
        quiet_gc()
        self._thread = threading.Thread(target=self._run, args=(rate_scale,), name="ecu-emulator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
            normal_gc()
        with self._lock:
            tasks, self._periodic = list(self._periodic.values()), {}
        for task, _frames in tasks:
            task.stop()

    def close(self) -> None:
        self.stop()
        if hasattr(self.bus, "set_inline_receiver"):
            self.bus.set_inline_receiver(None)
        self._notifier.stop(timeout=1.0)

    def _run(self, rate_scale: float) -> None:
        timer_slack_1us()
        self.scheduling = fifo_this_thread(self.realtime_priority)
        insts = self.config.instances
        periods = [inst.command.send_period_s / rate_scale for inst in insts]
        nxt = [self.t0] * len(insts)
        while not self._stop.is_set():
            now = time.monotonic()
            if self._profile is not None:
                for ns, values in self._profile(now - self.t0).items():
                    self.set_values(ns, values)
            for k, inst in enumerate(insts):
                if now >= nxt[k]:
                    script = self._scripts.get(inst.namespace)
                    if script is not None:  # the newest values of this instance's script, as the frame goes out
                        # (never before its start: ``now`` may have been read before drive() set it)
                        self.set_values(inst.namespace, script(max(0.0, now - self._scripts_t0)))
                    try:
                        self.send_once(inst.namespace)
                    except (can.CanError, OSError):
                        self.send_errors += 1  # interface down: the ECU keeps trying
                    nxt[k] += periods[k]
                    if nxt[k] < now - periods[k]:
                        nxt[k] = now + periods[k]  # fell behind: skip, never burst
            delay = min(nxt) - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    # -- status ----------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        for cb in self.raw_listeners:
            cb(msg)
        entry = self._decoders.get((msg.arbitration_id, msg.is_extended_id))
        if entry is None:
            return
        ns, dec = entry
        values, reason = dec.decode(msg.data, is_fd=msg.is_fd, is_remote=msg.is_remote_frame)
        stats = self.stats[ns]
        if reason is not None:
            with self._lock:
                stats.status_errors[reason] = stats.status_errors.get(reason, 0) + 1
            return
        reading = StatusReading(
            ns, dec.frame.name, {k: v for k, v in values.items() if k not in ("Fault", "Stale")},
            bool(values.get("Fault", 0)), bool(values.get("Stale", 0)), dec.last_counter or 0,
            msg.timestamp, time.monotonic())
        with self._lock:
            stats.status_frames += 1
            self._latest[ns] = reading
            if self.record:
                self.status_log[ns].append((msg.timestamp, reading.values))
            if self._history_len:
                hist = self.history[ns]
                hist.append(reading)
                del hist[:-self._history_len]
        for cb in self.listeners:
            cb(reading)

    def latest(self, namespace: str) -> StatusReading | None:
        with self._lock:
            return self._latest.get(self._ns(namespace))

    def wait_for(self, predicate: Callable[[], bool], timeout: float, interval: float = 0.01) -> bool:
        """Whether ``predicate()`` became true within ``timeout`` s (:func:`valve_emulators.polling.wait_for`)."""
        return wait_for(predicate, timeout, interval)

    def wait_status(self, namespace: str, predicate: Callable[[StatusReading], bool], timeout: float) -> bool:
        """Wait until the newest status of ``namespace`` satisfies ``predicate``."""
        def ok() -> bool:
            r = self.latest(namespace)
            return r is not None and predicate(r)

        return self.wait_for(ok, timeout)

    def __enter__(self) -> EcuEmulator:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def step_profile(instance: InstanceConfig, *, input_name: str | None = None, value: float | None = None,
                 at: float = 0.5, until: float | None = None) -> Profile:
    """A step of one command signal (default: the first, to 30 % of its range) at ``at`` s."""
    specs = {s.topic: s for s in instance.command.signals}
    name = input_name or instance.command.signals[0].topic
    spec = specs[name]
    base = command_defaults(instance)[name]
    target = spec.clip(value if value is not None else base + 0.3 * (spec.maximum - base))

    def profile(t: float) -> Mapping[str, Mapping[str, float]]:
        on = t >= at and (until is None or t < until)
        return {instance.namespace: {name: target if on else base}}

    return profile
