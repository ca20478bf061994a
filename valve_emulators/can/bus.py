"""Bus supervision: open, watch and re-open a python-can bus.

:class:`BusSupervisor` owns the bus. It opens it through a factory, tracks
the controller state from SocketCAN error frames (error warning, error
passive, bus-off, restarted), watches the link (``/sys/class/net/<channel>``
for SocketCAN) and, when the interface goes away or an operation fails,
closes everything and re-opens with exponential back-off. The owner (the
bridge) is told through ``on_up(bus)`` / ``on_down()`` so it can re-create
its receive notifier and cyclic senders. :meth:`poll` does all the work; the
owner calls it periodically from one thread, so no step here ever blocks.
"""

from __future__ import annotations

import errno
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

# Bus states (a string each, as /diagnostics carries them)
CONNECTING = "connecting"
ACTIVE = "active"
ERROR_WARNING = "error_warning"
ERROR_PASSIVE = "error_passive"
BUS_OFF = "bus_off"
DOWN = "down"

# SocketCAN error frame classes (linux/can/error.h), in the CAN ID
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
# data[1] of a CAN_ERR_CRTL frame
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

_CLASSES = (
    (CAN_ERR_TX_TIMEOUT, "tx_timeout"), (CAN_ERR_LOSTARB, "lost_arbitration"), (CAN_ERR_CRTL, "controller"),
    (CAN_ERR_PROT, "protocol"), (CAN_ERR_TRX, "transceiver"), (CAN_ERR_ACK, "no_ack"), (CAN_ERR_BUSOFF, "bus_off"),
    (CAN_ERR_BUSERROR, "bus_error"), (CAN_ERR_RESTARTED, "restarted"), (CAN_ERR_CNT, "error_counters"),
)
IFF_UP = 0x1
#: python-can interface name of :class:`~valve_emulators.can.udp.LoopbackUdpBus`
UDP_LOOPBACK = "udp_loopback"


def classify_error_frame(msg: can.Message) -> tuple[list[str], str | None]:
    """(error classes, new controller state or None) of a SocketCAN error frame."""
    cls = msg.arbitration_id
    names = [name for bit, name in _CLASSES if cls & bit] or ["unspecified"]
    data = bytes(msg.data) + bytes(8)
    state = None
    if cls & CAN_ERR_CRTL:
        ctrl = data[1]
        if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            state = ERROR_PASSIVE
        elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            state = ERROR_WARNING
        elif ctrl & CAN_ERR_CRTL_ACTIVE:
            state = ACTIVE
        if ctrl & CAN_ERR_CRTL_RX_OVERFLOW:
            names.append("rx_overflow")
        if ctrl & CAN_ERR_CRTL_TX_OVERFLOW:
            names.append("tx_overflow")
    if cls & CAN_ERR_RESTARTED:
        state = ACTIVE
    if cls & CAN_ERR_BUSOFF:
        state = BUS_OFF
    return names, state


def sysfs_link_probe(channel: str, root: str = "/sys/class/net") -> Callable[[], bool | None]:
    """``probe() -> True`` (up) / ``False`` (down or missing) / None (unknown)."""
    path = Path(root) / channel / "flags"

    def probe() -> bool | None:
        try:
            return bool(int(path.read_text().strip(), 16) & IFF_UP)
        except FileNotFoundError:
            return False if path.parent.parent.is_dir() else None
        except (OSError, ValueError):
            return None

    return probe


class FilteredVirtualBus(VirtualBus):
    """python-can's virtual bus, with receive filters applied where the frame is sent.

    Like SocketCAN's kernel filters: a frame is copied only into the queues
    of the buses whose ``can_filters`` accept it, so a valve's receive thread
    never wakes for the status traffic of the bus. python-can's own
    ``VirtualBus.send`` deep-copies every frame into every queue of the
    channel and each receiver's thread drops what its filters reject: with
    six valves and an ECU on one channel, about 4000 status frames/s became
    24 000 copies and wake-ups/s, all under one GIL. It is a subclass on the
    same channels, so plain ``VirtualBus`` instances on the channel work
    with it (they receive everything, as before).
    """

    def __init__(self, channel: Any = "channel-0", **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self._inline: Any = None
        self.inline_errors = 0
        self.last_timestamp = 0.0  # of the newest frame this bus sent
        with _receivers_lock:
            _receivers[id(self.queue)] = self

    def set_inline_receiver(self, callback: Any) -> None:
        """Hand accepted frames to ``callback(msg)`` in the sender's thread instead of queueing them.

        In one process a receive thread only adds a wake-up and a wait for
        the GIL to every frame; the receiver's own checks then run where the
        frame is sent (as a kernel delivers into a socket), so a command frame
        reaches a valve's inbox within microseconds of its send. An exception
        in ``callback`` is counted (``inline_errors``), never the sender's.
        None: back to the queue (``recv``).
        """
        self._inline = callback

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        data = bytes(msg.data)
        lost = False
        deliveries = []
        for bus_queue in list(self.channel):
            own = bus_queue is self.queue
            if own and not self.receive_own_messages:
                continue
            rx = _receivers.get(id(bus_queue))
            if rx is not None and not rx._matches_filters(msg):
                continue
            deliveries.append((bus_queue, rx, own))
        # the instant the frame is on the bus: taken as late as possible, just before it is delivered
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        self.last_timestamp = timestamp
        for bus_queue, rx, own in deliveries:
            copy = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc, data=data,
                               is_fd=msg.is_fd, is_rx=not own, bitrate_switch=msg.bitrate_switch,
                               error_state_indicator=msg.error_state_indicator)
            inline = rx._inline if rx is not None else None
            if inline is not None:
                try:
                    inline(copy)
                except Exception:  # the receiver's fault, not the sender's
                    rx.inline_errors += 1
                continue
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                lost = True
        if lost:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def shutdown(self) -> None:
        with _receivers_lock:
            _receivers.pop(id(self.queue), None)
        super().shutdown()


_receivers: dict[int, FilteredVirtualBus] = {}
_receivers_lock = threading.Lock()


def open_python_can_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """``can.Bus(interface, channel, **kwargs)``; ``can_filters`` act before the receive thread wakes.

    On SocketCAN they are kernel filters: a raw socket never sees what they
    leave out (the status frames of the bus, the broadcast manager's own
    ones included). On ``virtual`` the bus is a :class:`FilteredVirtualBus`,
    which applies them where a frame is sent. On ``udp_loopback``
    (:mod:`.udp`, between the processes of a host without kernel CAN) exact
    IDs are multicast groups the IP stack filters by.
    """
    if interface == "virtual":
        return FilteredVirtualBus(channel=channel, **kwargs)
    if interface == UDP_LOOPBACK:
        from .udp import LoopbackUdpBus

        return LoopbackUdpBus(channel=channel, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)


class BusSupervisor:
    """Owns the bus; reconnects with back-off; tracks the bus state.

    ``open_bus`` makes a new bus (raises on failure); ``on_up(bus)`` is called
    after every successful open, ``on_down()`` before the bus is closed.
    ``link_probe`` says whether the interface is up (None: unknown).
    """

    def __init__(
        self,
        open_bus: Callable[[], can.BusABC],
        *,
        on_up: Callable[[can.BusABC], None],
        on_down: Callable[[], None],
        link_probe: Callable[[], bool | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
        description: str = "",
    ) -> None:
        self._open = open_bus
        self._on_up = on_up
        self._on_down = on_down
        self._probe = link_probe
        self.clock = clock
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.description = description
        self.bus: can.BusABC | None = None
        self.state = CONNECTING
        self.controller_state = ACTIVE  # from error frames, while connected
        self.connects = 0
        self.reconnects = 0
        self.failed_attempts = 0
        self.last_error = ""
        self.error_frames: dict[str, int] = {}
        self._backoff = backoff_initial_s
        self._next_attempt = clock()
        self._fault: str | None = None
        self._lock = threading.Lock()
        self.state_changes: list[tuple[float, str]] = []

    # -- called from any thread ------------------------------------------------------
    def report_fault(self, error: BaseException | str) -> None:
        """An operation on the bus failed: reconnect at the next poll."""
        text = _describe(error)
        with self._lock:
            if self._fault is None:
                self._fault = text

    def on_error_frame(self, msg: can.Message) -> None:
        names, state = classify_error_frame(msg)
        with self._lock:
            for n in names:
                self.error_frames[n] = self.error_frames.get(n, 0) + 1
            if state is not None:
                self.controller_state = state
                self.last_error = f"error frame: {', '.join(names)}"

    # -- the supervision step (one thread) ---------------------------------------------
    def poll(self) -> str:
        """Advance the state machine; returns the bus state."""
        now = self.clock()
        with self._lock:
            fault, self._fault = self._fault, None
        link = self._probe() if self._probe is not None else None
        if self.bus is not None:
            if fault is None and link is False:
                fault = "link down"
            if fault is not None:
                self.last_error = fault
                self._close()
                self._set(DOWN, now)
                self._next_attempt = now + self._backoff
                return self.state
            self._set(self.controller_state, now)
            return self.state
        # not connected
        if link is False:
            self._set(DOWN, now)
            return self.state
        if now < self._next_attempt:
            return self.state
        try:
            bus = self._open()
        except Exception as exc:  # every backend raises its own types
            self.failed_attempts += 1
            self.last_error = f"open failed: {_describe(exc)}"
            self._next_attempt = now + self._backoff
            self._backoff = min(self._backoff * 2.0, self.backoff_max_s)
            self._set(DOWN if self.connects else CONNECTING, now)
            return self.state
        self.bus = bus
        self.controller_state = ACTIVE
        try:
            self._on_up(bus)
        except Exception as exc:
            self.last_error = f"setup failed: {_describe(exc)}"
            self._close()
            self._next_attempt = now + self._backoff
            self._backoff = min(self._backoff * 2.0, self.backoff_max_s)
            self._set(DOWN, now)
            return self.state
        if self.connects:
            self.reconnects += 1
        self.connects += 1
        self._backoff = self.backoff_initial_s
        self._set(ACTIVE, now)
        return self.state

    def _set(self, state: str, now: float) -> None:
        if state != self.state:
            self.state = state
            self.state_changes.append((now, state))
            del self.state_changes[:-50]

    def _close(self) -> None:
        bus, self.bus = self.bus, None
        try:
            self._on_down()
        except Exception as exc:
            self.last_error = f"{self.last_error}; teardown: {_describe(exc)}"
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # a dead socket may fail to close; it is gone either way
                pass

    def close(self) -> None:
        """Shut down for good (no reconnect)."""
        if self.bus is not None:
            self._close()
        self._set(DOWN, self.clock())

    @property
    def connected(self) -> bool:
        return self.bus is not None

    def summary(self) -> dict[str, Any]:
        with self._lock:
            errors = dict(self.error_frames)
        return {
            "state": self.state,
            "connects": self.connects,
            "reconnects": self.reconnects,
            "failed_open_attempts": self.failed_attempts,
            "last_error": self.last_error,
            "error_frames": errors,
        }


def _describe(error: BaseException | str) -> str:
    if isinstance(error, str):
        return error
    code = getattr(error, "error_code", None) or getattr(error, "errno", None)
    name = errno.errorcode.get(code, "") if isinstance(code, int) else ""
    text = str(error) or type(error).__name__
    return f"{text} ({name})" if name and name not in text else text
