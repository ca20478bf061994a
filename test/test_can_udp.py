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
