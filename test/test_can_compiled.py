"""Status frames packed and sent by the compiled real-time loop (stepper/transmit.py, can/compiled.py).

The loop's bytes must be the Python encoder's, bit for bit (scaling,
rounding half to even, saturation, a non-finite value keeping the previous
one, flags, the E2E counter and CRC), for every status frame of the shipped
mapping; and what it sends must reach another bus and decode there.
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest

from valve_emulators.can import compiled
from valve_emulators.can.dbc import FAULT, STALE
from valve_emulators.can.frames import FrameDecoder, FrameEncoder
from valve_emulators.can.mapping import load
from valve_emulators.can.udp import LoopbackUdpBus
from valve_emulators.stepper import transmit as tx

CONFIG = load()
FRAMES = [(inst.namespace, f) for inst in CONFIG.instances for f in inst.statuses]


def _row(frame):
    t = tx.Transmitter(rows=1)
    topics = [s.topic for s in frame.signals]
    compiled.describe(t, 0, frame, {topic: i for i, topic in enumerate(topics)})
    t.ints[0, tx.TI_EVERY] = 1
    return t, topics


def _values(spec, rng, n):
    """Values across and beyond the signal's range, exact half steps among them."""
    lo, hi = spec.minimum, spec.maximum
    span = hi - lo
    v = rng.uniform(lo - 0.1 * span, hi + 0.1 * span, n)
    half = spec.offset + spec.scale * (np.round((v - spec.offset) / spec.scale) + 0.5)
    return np.where(rng.random(n) < 0.3, half, v)


@pytest.mark.parametrize("ns,frame", FRAMES, ids=[f"{ns}:{f.name}" for ns, f in FRAMES])
def test_the_loop_packs_the_python_encoders_bytes(ns, frame):
    assert compiled.unsupported(frame) is None
    rng = np.random.default_rng(7)
    t, topics = _row(frame)
    enc = FrameEncoder(frame)
    n = 300
    columns = np.stack([_values(s, rng, n) for s in frame.signals], axis=1)
    columns[rng.random(columns.shape) < 0.05] = np.nan
    for i in range(n):
        for name, on in ((FAULT, i % 7 == 0), (STALE, i % 11 == 0)):
            enc.set_flag(name, on)
        t.ints[0, tx.TI_FLAGS] = enc.flag_word()
        for topic, value in zip(topics, columns[i]):
            enc.set(topic, value)
        expected = enc.next_frame()
        assert compiled.frame_bytes(t, 0, columns[i]) == expected, (i, columns[i])


@contextlib.contextmanager
def _loop_frame(counter: int):
    """The EPVA's 29-bit status frame bound to a ``udp_loopback`` bus, sent every second grid index,
    armed at ``counter``; yields (frame, transmitter, topics, a bus that receives it)."""
    ns, frame = next((ns, f) for ns, f in FRAMES if f.is_extended)
    channel = f"test_compiled_{time.time_ns() % 10**9}"
    sender = LoopbackUdpBus(channel)
    receiver = LoopbackUdpBus(channel, can_filters=[{"can_id": frame.frame_id, "can_mask": 0x1FFFFFFF,
                                                     "extended": True}])
    try:
        t, topics = _row(frame)
        compiled.bind(t, 0, compiled.raw_endpoint(sender, frame))
        t.ints[0, tx.TI_EVERY] = 2
        t.arm(0, counter=counter)
        yield frame, t, topics, receiver
    finally:
        t.disarm(0)
        sender.shutdown()
        receiver.shutdown()


def test_a_frame_that_would_leave_late_waits_one_tick_for_fresher_outputs():
    """``overdue_only`` (the loop finished its tick after the next tick's end): a frame due now waits, once."""
    with _loop_frame(counter=0) as (frame, t, topics, receiver):
        y0, y1 = np.array([0.001, 2.0e5, 0.5][:len(topics)]), np.array([0.002, 2.5e5, 1.0][:len(topics)])
        assert tx.transmit(t.ints, t.sigs, t.data, 2, y0, False) == 0  # due: sent, next due at 4
        assert tx.transmit(t.ints, t.sigs, t.data, 4, y0, True) == 1  # due but late: held back
        assert int(t.ints[0, tx.TI_SENT]) == 1
        assert tx.transmit(t.ints, t.sigs, t.data, 5, y1, True) == 0  # overdue: the next tick's outputs go
        assert int(t.ints[0, tx.TI_SENT]) == 2 and int(t.ints[0, tx.TI_LAST_K]) == 5
        assert int(t.ints[0, tx.TI_NEXT_K]) == 6  # and the cycle keeps its grid
        dec = FrameDecoder(frame)
        got = []
        while (msg := receiver.recv(0.3)) is not None:
            values, reason = dec.decode(msg.data)
            assert reason is None
            got.append(values)
        assert len(got) == 2
        spec = next(s for s in frame.signals if s.topic == topics[0])
        assert math.isclose(got[1][topics[0]], y1[0], abs_tol=spec.scale / 2 + 1e-12)


def test_a_frame_the_loop_sends_reaches_another_bus_and_decodes():
    with _loop_frame(counter=5) as (frame, t, topics, receiver):
        y = np.array([0.004, 3.0e5, -1.25][:len(topics)])
        for k in range(1, 9):  # due at once (a new grid), then at grid indices 2, 4, 6, 8 only
            assert tx.transmit(t.ints, t.sigs, t.data, k, y, False) == 0
        assert int(t.ints[0, tx.TI_SENT]) == 5 and int(t.ints[0, tx.TI_ERRORS]) == 0
        assert int(t.ints[0, tx.TI_LAST_K]) == 8
        dec = FrameDecoder(frame)
        got = []
        while (msg := receiver.recv(0.3)) is not None:
            assert msg.arbitration_id == frame.frame_id and msg.is_extended_id and msg.dlc == len(msg.data)
            values, reason = dec.decode(msg.data)
            assert reason is None
            got.append((dec.last_counter, values))
        assert [c for c, _ in got] == [5, 6, 7, 8, 9]
        for topic, value in zip(topics, y):
            spec = next(s for s in frame.signals if s.topic == topic)
            assert math.isclose(got[-1][1][topic], value, abs_tol=spec.scale / 2 + 1e-12)
        assert t.disarm(0) == 10
        tx.transmit(t.ints, t.sigs, t.data, 10, y, False)
        assert int(t.ints[0, tx.TI_SENT]) == 5  # disarmed: nothing more


def test_frames_the_loop_cannot_pack_are_named():
    class Big:  # a big-endian signal
        byte_order, is_float, multiplexer_ids, name, start, length = "big_endian", False, None, "X", 7, 8
        is_signed, scale, offset = False, 1.0, 0.0

    class Message:
        length, signals, name = 8, [Big()], "M"

        def is_multiplexed(self):
            return False

    class Frame:
        message, signals, name = Message(), [], "M"

    assert "big-endian" in compiled.unsupported(Frame())


def test_a_valve_on_udp_loopback_sends_its_status_from_the_loop_with_its_flags():
    """The LocalRig's EPVA: frames from the loop, valid at the ECU (CRC, counter), Fault once commands stop."""
    import can

    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.local import LocalRig

    channel = f"test_loop_{time.time_ns() % 10**9}"
    rig = LocalRig(interface="udp_loopback", channel=channel, namespaces=["/epva"])
    bus = can.Bus(interface="udp_loopback", channel=channel)
    ecu = EcuEmulator(bus, rig.config)
    try:
        rig.start()
        ecu.start()
        assert ecu.wait_for(lambda: ecu.stats["/epva"].status_frames >= 300, 60.0)
        transmitter = rig.runtimes["/epva"].transmitter
        label = rig.config.instance("/epva").statuses[0].label
        assert transmitter.armed(0) and transmitter.sent(0) > 0
        assert rig.bridge.counters()["from_loop"] == {label: True}
        assert ecu.stats["/epva"].status_errors == {}  # every frame's CRC and counter as the DBC says
        assert not ecu.latest("/epva").fault
        ecu.stop()  # no more commands: the endpoint's command timeout sets Fault, the loop's frames carry it
        assert ecu.wait_status("/epva", lambda r: r.fault, 5.0)
        assert transmitter.armed(0)
        assert ecu.stats["/epva"].status_errors == {}
        sent = transmitter.sent(0)
        assert abs(rig.bridge.counters()["frames_out"][label] - sent) <= 50  # counted as the loop sends
    finally:
        ecu.close()
        rig.stop()
        bus.shutdown()
    assert not transmitter.armed(0)  # the bus went down: disarmed before its socket closed


def test_the_counter_runs_on_when_the_python_way_takes_over_and_hands_back():
    """A hold (mark_down): the endpoint disarms the loop, sends Stale itself, then the loop goes on; no counter gap."""
    import can

    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.local import LocalRig

    channel = f"test_hold_{time.time_ns() % 10**9}"
    rig = LocalRig(interface="udp_loopback", channel=channel, namespaces=["/epva"])
    bus = can.Bus(interface="udp_loopback", channel=channel)
    ecu = EcuEmulator(bus, rig.config, history=100000)
    try:
        rig.start()
        ecu.start()
        assert ecu.wait_for(lambda: ecu.stats["/epva"].status_frames >= 100, 60.0)
        transmitter = rig.runtimes["/epva"].transmitter
        assert transmitter.armed(0)
        assert rig.bridge.mark_down("/epva", hold_s=0.1)
        assert not transmitter.armed(0)
        assert ecu.wait_status("/epva", lambda r: r.stale, 2.0)  # the endpoint's own frame
        before = transmitter.sent(0)
        assert ecu.wait_for(lambda: transmitter.armed(0) and transmitter.sent(0) > before + 50, 5.0)
        assert ecu.wait_status("/epva", lambda r: not r.stale, 2.0)
    finally:
        ecu.close()
        rig.stop()
        bus.shutdown()
    assert ecu.stats["/epva"].status_errors == {}  # no repeated or jumping counter across both hand-overs
    counters = [r.counter for r in ecu.history["/epva"]]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
