"""Command frames read, checked and applied by the compiled real-time loop (stepper/receive.py).

The loop's verdict on every frame must be the Python decoder's (drop reason,
values, the counter reference that follows) for every command frame of the
shipped mapping; the loop's command timeout must put the fail-safe values at
the instant it is due; and a valve endpoint on ``udp_loopback`` must read its
commands in the loop (no receive thread) with the endpoint's counters, drops,
Fault flag and fail-safe as before.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from valve_emulators.can import compiled
from valve_emulators.can.frames import FrameDecoder, Layout
from valve_emulators.can.mapping import load
from valve_emulators.stepper import realtime as rt
from valve_emulators.stepper import receive as rx

CONFIG = load()
COMMANDS = [(inst.namespace, inst.command) for inst in CONFIG.instances]


def _receiver(frame, timeout_s=0.0, fail_safe=None, every_s=0.01):
    r = rx.Receiver(rows=1)
    r.claim()
    topics = [s.topic for s in frame.signals]
    compiled.describe_command(r, 0, frame, {t: i for i, t in enumerate(topics)}, {}, fail_safe, timeout_s, every_s)
    return r, topics


def _frames(frame, rng, n):
    """Frames as an ECU, a faulty ECU and a noisy bus send them: values across and beyond each signal's raw range,
    counters that step by 1, repeat and jump, CRC bytes flipped, frames cut short or too long."""
    layout = Layout(frame.message)
    profile = frame.profile
    counter = 0
    out = []
    for _ in range(n):
        raw = {}
        for s in frame.signals:
            span = s.raw_max - s.raw_min
            raw[s.name] = int(rng.integers(s.raw_min - span // 10 - 1, s.raw_max + span // 10 + 2))
        step = rng.choice([1, 1, 1, 1, 0, 2, 3, 7])
        counter = (counter + step) % (1 << 8)
        data = bytearray(layout.encode({}, raw))
        profile.protect(data, counter % profile.counter_modulo)
        if rng.random() < 0.05:
            data[profile.crc_index] ^= 1 << int(rng.integers(0, 8))
        if rng.random() < 0.03:
            data = data[:-1] if rng.random() < 0.5 else data + b"\x00"
        if rng.random() < 0.02:  # any bytes at all
            data = bytearray(rng.integers(0, 256, len(data), dtype=np.uint8).tobytes())
        out.append(bytes(data))
    return out


@pytest.mark.parametrize("ns,frame", COMMANDS, ids=[f"{ns}:{f.name}" for ns, f in COMMANDS])
def test_the_loop_gives_the_python_decoders_verdict_on_every_frame(ns, frame):
    assert compiled.command_unsupported(frame) is None
    rng = np.random.default_rng(11)
    receiver, topics = _receiver(frame)
    decoder = FrameDecoder(frame)
    reasons = compiled.drop_reasons()
    verdicts = set()
    for i, data in enumerate(_frames(frame, rng, 600)):
        not_data = i % 97 == 0
        values, reason = decoder.decode(data, is_remote=not_data)
        got, code = compiled.check_with_loop(receiver, 0, data, not_data=not_data)
        verdicts.add(reason)
        if reason is None:
            assert code == 0, (i, reasons.get(code))
            assert got == [values[t] for t in topics], i
        else:
            assert reasons.get(code) == reason, (i, data.hex())
        if reason is None or reason in ("counter_jump",):
            ref = decoder.counter.reference
            assert int(receiver.row(0)[rx.RI_REFERENCE]) == (-1 if ref is None else ref), i
    # the sequence met every verdict the decoder has for a data frame of this ID
    assert verdicts >= {None, "not_data_frame", "wrong_length", "bad_crc", "repeated_counter", "counter_jump",
                        "out_of_range"}


def _ring():
    box = rt.Inbox(64)
    return box.time_ns, box.index, box.value, box.counters


def test_the_command_timeout_puts_the_fail_safe_at_the_instant_it_is_due_and_again_every_cycle():
    inst = CONFIG.instance("/brake_valve")
    receiver, topics = _receiver(inst.command, timeout_s=0.1, fail_safe=inst.fail_safe, every_s=0.01)
    ring = _ring()
    receiver.ints[0, rx.RS_ARMED] = 1
    row = receiver.row(0)
    row[rx.RI_LAST_VALID] = 1_000_000_000
    row[rx.RI_REFERENCE] = 5
    period = 1_000_000
    events = []
    for k in range(1000, 1130):  # ticks [k, k+1] ms
        before = int(ring[3][0])
        rx.supervise(receiver.ints, receiver.sigs, k * period, (k + 1) * period, *ring)
        events += [(int(ring[0][j]), int(ring[1][j]), float(ring[2][j])) for j in range(before, int(ring[3][0]))]
        ring[3][1] = ring[3][0]
    pedal = topics.index("pedal_travel")
    assert row[rx.RI_TIMED_OUT] == 1 and row[rx.RI_TIMEOUTS] == 1 and row[rx.RI_REFERENCE] == -1
    # at 1.1 s (last valid + timeout), then every 10 ms (the last at the end of the last tick); only the
    # signal with a fail-safe value
    assert [t for t, _, _ in events] == [1_100_000_000 + q * 10_000_000 for q in range(4)]
    assert all(i == pedal and v == inst.fail_safe["pedal_travel"] for _, i, v in events)


def test_pending_events_are_taken_in_receive_order():
    ring = _ring()
    for t in (5, 3, 9, 3, 1):
        rx.put_event(*ring, t, t, float(t))
    ring[3][1] = 1  # the first is consumed: it stays where it is
    rx.sort_pending(*ring)
    assert list(ring[0][:5]) == [5, 1, 3, 3, 9]


@pytest.mark.slow
def test_a_single_valve_endpoint_reads_its_commands_in_the_loop():
    """The LocalRig's brake valve on udp_loopback: no receive thread; commands act; drops, Fault and the fail-safe
    follow the loop's verdicts; a bad frame is counted, not applied."""
    import can

    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.local import LocalRig

    channel = f"test_rx_{time.time_ns() % 10**9}"
    rig = LocalRig(interface="udp_loopback", channel=channel, namespaces=["/brake_valve"])
    bus = can.Bus(interface="udp_loopback", channel=channel)
    ecu = EcuEmulator(bus, rig.config)
    runtime = rig.runtimes["/brake_valve"]
    pedal = runtime.model.input_names().index("pedal_travel")
    try:
        rig.start()
        ecu.set("/brake_valve", pedal_travel=0.005)
        ecu.start()
        assert ecu.wait_for(lambda: rig.bridge.counters()["valid"]["/brake_valve"] >= 50, 30.0)
        assert rig.bridge._notifier is None and runtime.receiver.armed
        assert abs(runtime.u_commanded[pedal] - 0.005) < 1e-6
        # a frame with a broken CRC, sent between the ECU's: dropped and counted, the valve keeps the ECU's value
        bad = bytearray(ecu.frame("/brake_valve").data)
        bad[CONFIG.instance("/brake_valve").command.profile.crc_index] ^= 0x55
        bus.send(can.Message(arbitration_id=0x180, is_extended_id=False, data=bytes(bad)))
        assert ecu.wait_for(lambda: rig.bridge.counters()["drops"]["bad_crc"] == 1, 5.0)
        counters = rig.bridge.counters()
        assert counters["frames_in"]["0x180"] == counters["valid"]["/brake_valve"] + 1 + sum(
            n for r, n in counters["drops"].items() if r != "bad_crc")
        diag = {d.hardware_id: d for d in rig.bridge.diagnostics()}["/brake_valve"]
        assert diag.values["commands_read_by"] == "the real-time loop"
        # the loop sends the status frames too: the output thread serves the endpoint's view at 20 Hz,
        # not at the frame's 100 Hz cycle
        assert runtime.transmitter.armed(0)
        runtime.diagnostics()
        time.sleep(1.0)
        values = runtime.diagnostics().values
        assert int(values["output_handovers"]) <= 40
        assert values["status_frames_from_loop"] == "1" and values["command_frames_read_by_loop"] == "1"
        ecu.stop()  # no more commands: the loop's timeout applies the fail-safe, the endpoint sets Fault
        assert ecu.wait_status("/brake_valve", lambda r: r.fault, 5.0)
        assert rig.bridge.counters()["timeouts"]["/brake_valve"] == 1
        assert runtime.u_commanded[pedal] == 0.0
        ecu.start()  # commands again: Fault clears, the command acts
        assert ecu.wait_status("/brake_valve", lambda r: not r.fault, 5.0)
        assert ecu.wait_for(lambda: abs(runtime.u_commanded[pedal] - 0.005) < 1e-6, 5.0)
    finally:
        ecu.close()
        rig.stop()
        bus.shutdown()
    assert not runtime.receiver.armed  # the bus went down: disarmed before its socket closed
