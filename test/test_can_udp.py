"""The ``udp_loopback`` bus: CAN between processes of one host without kernel CAN (can/udp.py).

What it must keep of SocketCAN: broadcast to every bus of the channel that
accepts the frame, exact-ID filters acting before a receive thread wakes (a
bus does not get the datagrams of IDs it did not ask for), no own frames
unless asked, kernel receive timestamps, channels that never mix, and
frames crossing processes (the reason it exists).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import can
import pytest

from valve_emulators.can.bus import open_python_can_bus
from valve_emulators.can.udp import LoopbackUdpBus, exact_ids, group_address, group_key

CHANNEL = f"test_udp_{time.time_ns() % 10**9}"  # a channel of this run's own


def _bus(channel: str = CHANNEL, **kwargs):
    return LoopbackUdpBus(channel, **kwargs)


def _drain(bus: can.BusABC, timeout: float = 0.3) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
        timeout = 0.05
    return out


def _only(can_id: int, extended: bool = False) -> list[dict]:
    return [{"can_id": can_id, "can_mask": 0x1FFFFFFF if extended else 0x7FF, "extended": extended}]


def test_a_frame_reaches_every_bus_that_accepts_it_with_its_fields():
    tx, rx_all, rx_one = _bus(), _bus(), _bus(can_filters=_only(0x180))
    try:
        tx.send(can.Message(arbitration_id=0x180, data=bytes([1, 2, 3]), is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x0CEF9000, data=bytes(range(8)), is_extended_id=True))
        got_all, got_one = _drain(rx_all), _drain(rx_one)
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got_all] == [
            (0x180, False, bytes([1, 2, 3])), (0x0CEF9000, True, bytes(range(8)))]
        assert [(m.arbitration_id, bytes(m.data)) for m in got_one] == [(0x180, bytes([1, 2, 3]))]
        assert all(m.is_rx for m in got_all + got_one)
    finally:
        for b in (tx, rx_all, rx_one):
            b.shutdown()


def test_exact_filters_are_group_memberships_so_other_ids_never_reach_the_socket():
    rx = _bus(can_filters=_only(0x180) + _only(0x0CEF9000, extended=True))
    tx = _bus()
    try:
        assert rx.groups == sorted([group_address(group_key(0x180, False)),
                                    group_address(group_key(0x0CEF9000, True))])
        for _ in range(50):
            tx.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x180, data=b"\x07", is_extended_id=False))
        time.sleep(0.1)
        # not filtered in Python: the 50 other frames are not even in the socket's queue
        first = rx._recv_internal(0.5)[0]
        assert first is not None and first.arbitration_id == 0x180
        assert rx._recv_internal(0.05)[0] is None
        # a masked filter (not one ID) listens to everything and python-can filters exactly
        rx.set_filters([{"can_id": 0x100, "can_mask": 0x700, "extended": False}])
        assert rx.groups == ["239.255.255.255"]
        tx.send(can.Message(arbitration_id=0x1AB, data=b"", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x2AB, data=b"", is_extended_id=False))
        assert [m.arbitration_id for m in _drain(rx)] == [0x1AB]
    finally:
        rx.shutdown()
        tx.shutdown()


def test_own_frames_only_with_receive_own_messages_and_channels_never_mix():
    quiet, echo = _bus(), _bus(receive_own_messages=True)
    other = _bus(CHANNEL + "_other")
    try:
        quiet.send(can.Message(arbitration_id=0x10, data=b"q", is_extended_id=False))
        echo.send(can.Message(arbitration_id=0x11, data=b"e", is_extended_id=False))
        assert [m.arbitration_id for m in _drain(quiet)] == [0x11]
        got = _drain(echo)
        assert [(m.arbitration_id, m.is_rx) for m in got] == [(0x10, True), (0x11, False)]
        assert _drain(other, 0.1) == []
    finally:
        for b in (quiet, echo, other):
            b.shutdown()


def test_receive_timestamps_are_the_kernels_wall_clock_at_arrival():
    tx, rx = _bus(), _bus()
    try:
        before = time.time()
        tx.send(can.Message(arbitration_id=0x20, data=b"", is_extended_id=False))
        time.sleep(0.2)  # read well after arrival: the stamp is still the arrival's
        msg = rx.recv(1.0)
        assert msg is not None and before - 0.001 <= msg.timestamp <= before + 0.1
        assert time.time() - msg.timestamp > 0.15
    finally:
        tx.shutdown()
        rx.shutdown()


class _BusyThread:
    """A thread busy in Python (as an ECU's other threads are): a GIL released by a send is slow to come back."""

    def __enter__(self) -> _BusyThread:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self) -> None:
        n = 0
        while not self._stop.is_set():
            n += 1

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.mark.parametrize("extended", [False, True])
def test_a_frame_has_one_instant_for_exact_filters_and_for_none_while_the_sender_is_busy(extended):
    """candump's view (no filters: the all group) and a valve's (its ID's group) stamp a frame alike.

    Two ``sendto`` calls, the GIL released between them, put the switch
    interval (5 ms) between the two datagrams here.
    """
    can_id = 0x0CEF9000 if extended else 0x181
    tx, rx_one, rx_all = _bus(), _bus(can_filters=_only(can_id, extended)), _bus()
    try:
        with _BusyThread():
            for i in range(30):
                tx.send(can.Message(arbitration_id=can_id, data=bytes([i]), is_extended_id=extended))
        one, every = _drain(rx_one), _drain(rx_all)
        assert [bytes(m.data) for m in one] == [bytes(m.data) for m in every] == [bytes([i]) for i in range(30)]
        gaps = [abs(a.timestamp - b.timestamp) for a, b in zip(one, every)]
        assert max(gaps) < 1e-3, f"{max(gaps) * 1e3:.2f} ms between the two receivers' stamps of one frame"
    finally:
        for b in (tx, rx_one, rx_all):
            b.shutdown()


def test_with_stamp_sent_the_senders_last_timestamp_is_the_receivers_stamp():
    tx, rx = _bus(stamp_sent=True), _bus(can_filters=_only(0x183) + _only(0x0CEF9001, extended=True))
    plain = _bus()
    try:
        mine = []
        with _BusyThread():
            for i in range(20):
                extended = bool(i % 2)
                tx.send(can.Message(arbitration_id=0x0CEF9001 if extended else 0x183, data=bytes([i]),
                                    is_extended_id=extended))
                mine.append(tx.last_timestamp)
        got = _drain(rx)
        assert [bytes(m.data) for m in got] == [bytes([i]) for i in range(20)]
        assert [m.timestamp for m in got] == pytest.approx(mine, abs=1e-6)
        before = time.time()
        plain.send(can.Message(arbitration_id=0x183, data=b"p", is_extended_id=False))
        assert before <= plain.last_timestamp <= _drain(rx)[0].timestamp  # without: the instant before the send
        tx.stamp_sent = False
        assert not tx.stamp_sent
    finally:
        for b in (tx, rx, plain):
            b.shutdown()


def test_frames_cross_processes_and_the_interface_is_registered_with_python_can():
    rx = open_python_can_bus("udp_loopback", CHANNEL, can_filters=_only(0x321))
    try:
        code = (f"import can; b = can.Bus(interface='udp_loopback', channel={CHANNEL!r}); "
                "b.send(can.Message(arbitration_id=0x321, data=b'xp', is_extended_id=False)); b.shutdown()")
        subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
        msg = rx.recv(5.0)
        assert msg is not None and msg.arbitration_id == 0x321 and bytes(msg.data) == b"xp"
    finally:
        rx.shutdown()


def test_which_filters_name_one_id():
    assert exact_ids(None) is None and exact_ids([]) is None
    assert exact_ids(_only(0x180)) == [(0x180, False)]
    assert exact_ids([{"can_id": 0x180, "can_mask": 0x7F0}]) is None
    assert group_key(0x7FF, False) == 0x7FF and group_key(0x0CEF9000, True) & 0x800000


@pytest.mark.parametrize("bad", [{"can_id": 1, "can_mask": 0x7FF, "extended": False}])
def test_more_filters_than_a_socket_may_join_fall_back_to_the_all_group(bad):
    many = [{**bad, "can_id": i} for i in range(40)]
    rx = _bus(can_filters=many)
    try:
        assert rx.groups == ["239.255.255.255"]
    finally:
        rx.shutdown()
