"""The bridge without ROS, on python-can's virtual bus: what is forwarded, what is dropped."""

from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest

from valve_emulators.can.bridge import CanBridge
from valve_emulators.can.dbc import FAULT, STALE
from valve_emulators.can.ecu import EcuEmulator, command_defaults
from valve_emulators.can.frames import FrameDecoder, FrameEncoder
from valve_emulators.can.mapping import load, parse

INCH = 0.0254
BRAKE = "/brake_valve"


class Clock:
    """A clock the test moves (timeouts without waiting)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class RecordingLink:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []
        self.lock = threading.Lock()

    def publish_command(self, instance, values, t_recv_ns=None) -> None:
        with self.lock:
            self.calls.append((instance.namespace, dict(values)))

    def values(self, ns: str, topic: str) -> list[float]:
        with self.lock:
            return [v[topic] for n, v in self.calls if n == ns and topic in v]


def wait(predicate, timeout=5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


@pytest.fixture
def channel():
    return f"test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def rig(channel):
    """A bridge for every shipped instance (no valves behind it), an ECU-side bus."""
    config = load()
    clock = Clock()
    link = RecordingLink()
    bridge = CanBridge(config, link, interface="virtual", channel=channel, clock=clock)
    bridge.supervise()  # opens the bus; no supervision thread: the test steps time
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    yield config, bridge, link, clock, ecu_bus
    ecu_bus.shutdown()
    bridge.stop()


def command(config, ns=BRAKE, counter=0, **values) -> bytearray:
    inst = config.instance(ns)
    enc = FrameEncoder(inst.command, {**command_defaults(inst), **values})
    return inst.command.profile.protect(enc.payload(), counter)


def send(bus, config, data, ns=BRAKE, frame_id=None, extended=None) -> None:
    inst = config.instance(ns)
    bus.send(can.Message(arbitration_id=inst.command.frame_id if frame_id is None else frame_id,
                         is_extended_id=inst.command.is_extended if extended is None else extended,
                         data=bytes(data)))


def frames_in(bridge, label="0x180") -> int:
    return bridge.counters()["frames_in"].get(label, 0)


def step(bridge, bus, config, data, clock, dt=0.01) -> None:
    """Send one frame, wait until the bridge has it, then let ``dt`` pass (the DBC cycle by default)."""
    n = frames_in(bridge)
    send(bus, config, data)
    assert wait(lambda: frames_in(bridge) == n + 1)
    clock.t += dt


def test_valid_commands_are_forwarded_in_si(rig):
    config, bridge, link, clock, bus = rig
    step(bridge, bus, config, command(config, counter=0, pedal_travel=0.2 * INCH), clock)
    step(bridge, bus, config, command(config, counter=1, pedal_travel=0.1 * INCH), clock)
    assert wait(lambda: len(link.values(BRAKE, "pedal_travel")) == 2)
    assert link.values(BRAKE, "pedal_travel") == pytest.approx([0.00508, 0.00254], abs=1e-6)
    assert link.values(BRAKE, "supply_pressure")[0] == pytest.approx(928696.2, abs=25.0)


@pytest.mark.parametrize("reason, mangle", [
    ("bad_crc", lambda d: d.__setitem__(0, d[0] ^ 0x10)),
    ("bad_crc", lambda d: d.__setitem__(3, d[3] ^ 0x01)),  # a data bit flipped on the way
    ("wrong_length", lambda d: d.__delitem__(7)),
])
def test_corrupt_frames_are_dropped_and_counted(rig, reason, mangle):
    config, bridge, link, clock, bus = rig
    data = command(config, counter=0, pedal_travel=0.003)
    mangle(data)
    send(bus, config, data)
    assert wait(lambda: bridge.counters()["drops"][reason] == 1)
    assert link.calls == []


def test_repeated_and_jumping_counters_are_dropped(rig):
    config, bridge, link, clock, bus = rig
    for counter, value in ((3, 0.001), (3, 0.002), (4, 0.003), (9, 0.004), (10, 0.005)):
        step(bridge, bus, config, command(config, counter=counter, pedal_travel=value), clock)
    drops = bridge.counters()["drops"]
    assert drops["repeated_counter"] == 1 and drops["counter_jump"] == 1
    assert link.values(BRAKE, "pedal_travel") == pytest.approx([0.001, 0.003, 0.005], abs=1e-6)


def test_out_of_range_values_are_never_forwarded(rig):
    config, bridge, link, clock, bus = rig
    inst = config.instance(BRAKE)
    msg = inst.command.message
    raw = {"Crc": 0, "Counter": 0, "PedalTravel": 20000, "SupplyPressure": 37148}  # 0.020 m > 0.015 m
    data = inst.command.profile.protect(bytearray(msg.encode(raw, scaling=False, strict=False)), 0)
    send(bus, config, data)
    assert wait(lambda: bridge.counters()["drops"]["out_of_range"] == 1)
    assert link.calls == []
    diag = {d.name: d for d in bridge.diagnostics()}
    assert "PedalTravel=0.02 m outside [0, 0.015]" in diag["instance /brake_valve (brake_valve)"].values["last_drop"]


def test_only_command_ids_pass_the_receive_filters_and_remote_frames_are_dropped(rig):
    config, bridge, link, clock, bus = rig
    send(bus, config, command(config), frame_id=0x7AB)
    send(bus, config, command(config), frame_id=0x180, extended=True)  # same number, 29-bit: another frame
    send(bus, config, command(config), frame_id=0x181)  # a status ID (the bus's own traffic)
    bus.send(can.Message(arbitration_id=0x180, is_extended_id=False, is_remote_frame=True, dlc=8))
    assert wait(lambda: bridge.counters()["drops"]["not_data_frame"] == 1)
    time.sleep(0.05)
    # the filters (kernel filters on SocketCAN) keep everything but the command IDs out
    assert bridge.counters()["frames_in"] == {"0x180": 1}
    assert bridge.counters()["drops"]["unknown_id"] == 0 and bridge.counters()["drops"]["id_conflict"] == 0
    assert link.calls == []


def test_with_watch_status_ids_a_foreign_status_frame_is_an_id_conflict(channel):
    config = load()
    link = RecordingLink()
    bridge = CanBridge(config, link, interface="virtual", channel=channel, clock=Clock(), watch_status_ids=True)
    bridge.supervise()
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)))
        assert wait(lambda: bridge.counters()["drops"]["id_conflict"] == 1)
        assert "0x181" in bridge.diagnostics()[0].values["receive_filters"]
    finally:
        bus.shutdown()
        bridge.stop()


def test_unchanged_values_reach_the_valve_once_per_command_cycle(rig):
    config, bridge, link, clock, bus = rig
    for c in range(10):  # the same command every 1 ms: ten frames in one 10 ms command cycle
        step(bridge, bus, config, command(config, counter=c, pedal_travel=0.002), clock, dt=0.001)
    bridge.supervise()
    assert bridge.counters()["valid"][BRAKE] == 10
    assert len(link.values(BRAKE, "pedal_travel")) == 1
    clock.t += 0.001  # next cycle: the unchanged value is repeated once (keeps the node's watchdog fed)
    step(bridge, bus, config, command(config, counter=10, pedal_travel=0.002), clock)
    assert wait(lambda: len(link.values(BRAKE, "pedal_travel")) == 2)


def test_a_flood_of_changing_values_is_coalesced_to_twice_the_command_rate(rig):
    config, bridge, link, clock, bus = rig
    # ten new setpoints within one half command cycle (5 ms): the first goes out at once ...
    for c in range(10):
        step(bridge, bus, config, command(config, counter=c, pedal_travel=0.001 * (1 + c)), clock, dt=0.0004)
    assert link.values(BRAKE, "pedal_travel") == pytest.approx([0.001])
    bridge.supervise()  # ... nothing more inside the gap ...
    assert len(link.values(BRAKE, "pedal_travel")) == 1
    clock.t += 0.002
    bridge.supervise()  # ... and the newest one right after it; none is lost for good
    assert link.values(BRAKE, "pedal_travel") == pytest.approx([0.001, 0.010])
    inst = next(i for i in bridge.diagnostics() if i.name.startswith("instance /brake_valve"))
    assert inst.values["frames_coalesced"] == "9" and inst.values["frames_valid"] == "10"


def test_commands_read_later_than_the_command_timeout_warn_in_the_diagnostics(channel):
    """A receive thread that falls behind the bus forwards commands the ECU replaced long ago: the bus
    status says so (frames stamped 0.5 s before the bridge reads them, beyond the 0.1 s timeout)."""
    config = load()
    bridge = CanBridge(config, RecordingLink(), interface="virtual", channel=channel, clock=Clock())
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        bridge.supervise()
        bridge.diagnostics()  # a fresh latency window
        inst = config.instance(BRAKE)

        def frames(counter0: int, age: float) -> None:
            n = frames_in(bridge)
            for c in range(5):
                bus.send(can.Message(timestamp=time.time() - age, arbitration_id=inst.command.frame_id,
                                     is_extended_id=False, data=bytes(command(config, counter=counter0 + c))))
            assert wait(lambda: frames_in(bridge) == n + 5)

        frames(0, 0.0)
        diag = bridge.diagnostics()[0]
        assert diag.level == 0 and "keep up" not in diag.message
        frames(5, 0.5)
        diag = bridge.diagnostics()[0]
        assert diag.level == 1 and "does not keep up" in diag.message and "0.1 s command timeout" in diag.message
        assert float(diag.values["command_latency_p50_us"]) >= 0.5e6
        frames(10, 0.0)
        assert bridge.diagnostics()[0].level == 0  # the next period is in time again
    finally:
        bus.shutdown()
        bridge.stop()


def test_command_timeout_publishes_the_fail_safe_and_sets_fault(rig):
    config, bridge, link, clock, bus = rig
    send(bus, config, command(config, counter=5, pedal_travel=0.004))
    assert wait(lambda: len(link.calls) == 1)
    inst = config.instance(BRAKE)
    clock.t += inst.command_timeout_s * 0.9
    bridge.supervise()
    assert not bridge.status_flags(BRAKE)["fault"]
    clock.t += inst.command_timeout_s * 0.2
    bridge.supervise()
    assert bridge.status_flags(BRAKE)["fault"]
    assert link.values(BRAKE, "pedal_travel")[-1] == 0.0
    n = len(link.values(BRAKE, "pedal_travel"))
    clock.t += 0.011
    bridge.supervise()
    assert len(link.values(BRAKE, "pedal_travel")) == n + 1, "the fail-safe command is repeated every command cycle"
    # the status frame carries Fault
    st = bridge.instances[[i.config.namespace for i in bridge.instances].index(BRAKE)].statuses[0]
    dec = FrameDecoder(st.frame)
    values, reason = dec.decode(st.encoder.frames()[0])
    assert reason is None and values[FAULT] == 1.0
    # any counter is accepted after the timeout; the first valid command clears Fault
    send(bus, config, command(config, counter=2, pedal_travel=0.004))
    assert wait(lambda: link.values(BRAKE, "pedal_travel")[-1] == pytest.approx(0.004))
    assert not bridge.status_flags(BRAKE)["fault"]
    assert bridge.counters()["timeouts"][BRAKE] == 1


def test_stale_until_the_valve_publishes_and_again_when_it_stops(rig):
    config, bridge, link, clock, bus = rig
    assert bridge.status_flags(BRAKE)["stale"], "no output yet: the status must not look live"
    bridge.update_outputs(BRAKE, {"delivery_pressure": 2.0e5, "delivery_flow": 0.0})
    assert not bridge.status_flags(BRAKE)["stale"]
    clock.t += config.instance(BRAKE).output_timeout_s * 0.9
    bridge.supervise()
    assert not bridge.status_flags(BRAKE)["stale"]
    clock.t += config.instance(BRAKE).output_timeout_s * 0.2
    bridge.supervise()
    assert bridge.status_flags(BRAKE)["stale"]
    inst = next(i for i in bridge.instances if i.config.namespace == BRAKE)
    values, reason = FrameDecoder(inst.statuses[0].frame).decode(inst.statuses[0].encoder.frames()[0])
    assert reason is None and values[STALE] == 1.0


def test_status_frames_carry_the_newest_values_with_counter_and_crc(rig, channel):
    config, bridge, link, clock, bus = rig
    seen: list[can.Message] = []
    inst = config.instance(BRAKE)
    notifier = can.Notifier(bus, [lambda m: seen.append(m) if m.arbitration_id == 0x181 else None])
    try:
        bridge.update_status(BRAKE, "delivery_pressure", 3.0e5)
        bridge.update_status(BRAKE, "delivery_flow", 0.01)  # the frame is complete: pushed
        t_push = time.time()
        assert wait(lambda: any(m.timestamp > t_push for m in seen[-1:]) and len(seen) > 20, 10.0)
    finally:
        notifier.stop()
    dec = FrameDecoder(inst.statuses[0])
    fresh = [m for m in seen if m.timestamp > t_push]
    counters = []
    for m in fresh:
        values, reason = dec.decode(m.data)
        assert reason is None, reason
        counters.append(dec.last_counter)
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:])), counters
    assert values["delivery_pressure"] == pytest.approx(3.0e5, abs=12.5)
    assert values["delivery_flow"] == pytest.approx(0.01, abs=1e-5)
    assert bridge.counters()["pushes"]["0x181"] >= 1


def test_direct_transmit_sends_one_frame_per_update_with_the_next_counter(channel):
    """A valve's real-time thread on a bus without a broadcast manager sends each status frame itself."""
    config = load().select([BRAKE])
    bridge = CanBridge(config, RecordingLink(), interface="virtual", channel=channel, transmit="direct")
    bridge.supervise()
    bus = can.Bus(interface="virtual", channel=channel)
    seen: list[can.Message] = []
    notifier = can.Notifier(bus, [seen.append])
    try:
        for k in range(20):
            bridge.update_outputs(BRAKE, {"delivery_pressure": 2.0e5 + 1000.0 * k, "delivery_flow": 0.0})
        assert wait(lambda: len(seen) == 20)
        time.sleep(0.05)
        assert len(seen) == 20, "exactly one frame per update, no cyclic task of its own"
        dec = FrameDecoder(config.instance(BRAKE).statuses[0])
        got = []
        for m in seen:
            values, reason = dec.decode(m.data)
            assert reason is None, reason
            got.append(values["delivery_pressure"])
        assert got == pytest.approx([2.0e5 + 1000.0 * k for k in range(20)], abs=12.5)
        assert bridge.counters()["frames_out"]["0x181"] == 20
    finally:
        notifier.stop()
        bus.shutdown()
        bridge.stop()


def test_status_values_beyond_the_signal_range_saturate_and_are_counted(rig):
    config, bridge, link, clock, bus = rig
    bridge.update_outputs(BRAKE, {"delivery_pressure": 5.0e6, "delivery_flow": float("nan")})
    inst = next(i for i in bridge.instances if i.config.namespace == BRAKE)
    enc = inst.statuses[0].encoder
    assert enc.values["delivery_pressure"] == pytest.approx(1638375.0)
    assert enc.saturated == {"delivery_pressure": 1} and enc.rejected == {"delivery_flow": 1}


def test_two_instances_at_an_offset_and_extended_ids_are_separate(channel):
    data = load().valves
    cfg = parse({"valves": data, "instances": [
        {"namespace": "/front", "valve": "brake_valve"},
        {"namespace": "/rear", "valve": "brake_valve", "id_offset": 2},
        {"namespace": "/cyl1", "valve": "epva"},
        {"namespace": "/cyl2", "valve": "epva", "id_offset": {"command": 0x100, "status": 1}},
    ]})
    link = RecordingLink()
    bridge = CanBridge(cfg, link, interface="virtual", channel=channel, clock=Clock())
    bridge.supervise()
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        send(bus, cfg, command(cfg, "/rear", pedal_travel=0.001), ns="/rear")
        send(bus, cfg, command(cfg, "/cyl2", solenoid_1=1.0), ns="/cyl2")
        assert wait(lambda: len(link.calls) == 2)
        assert link.calls[0][0] == "/rear" and link.calls[0][1]["pedal_travel"] == pytest.approx(0.001)
        assert link.calls[1][0] == "/cyl2" and link.calls[1][1]["solenoid_1"] == 1.0
        assert bridge.counters()["frames_in"] == {"0x182": 1, "0x0CEF9100": 1}
    finally:
        bus.shutdown()
        bridge.stop()


def test_local_rig_drives_the_brake_valve_over_can(channel):
    """ECU -> virtual bus -> bridge -> ValveRuntime -> bridge -> ECU, no ROS."""
    from valve_emulators.can.local import LocalRig

    with LocalRig(namespaces=[BRAKE], channel=channel) as rig:
        bus = can.Bus(interface="virtual", channel=channel)
        ecu = EcuEmulator(bus, rig.config)
        try:
            ecu.start()
            assert ecu.wait_status(BRAKE, lambda r: not r.stale and not r.fault, 10.0)
            rest = ecu.latest(BRAKE).values["delivery_pressure"]
            assert rest == pytest.approx(101325.0, abs=25.0)
            ecu.set(BRAKE, pedal_travel=0.2 * INCH)
            # where the same step laps offline (the lap point depends on the step's path, so
            # the tolerance is 2 kPa = 0.3 psi)
            from valve_emulators.models import create
            from valve_emulators.simulate import simulate

            model = create("brake_valve")
            supply = model.default_inputs()[1]
            u = np.array([[0.0, supply], [0.2 * INCH, supply], [0.2 * INCH, supply]])
            lap = float(simulate(model, np.array([0.0, 0.01, 3.0]), u).column("delivery_pressure")[-1])
            assert ecu.wait_status(BRAKE, lambda r: abs(r.values["delivery_pressure"] - lap) < 2000.0, 10.0), \
                (lap, ecu.latest(BRAKE))
            assert sum(ecu.stats[BRAKE].status_errors.values()) == 0
            assert rig.bridge.counters()["drops"] == {k: 0 for k in rig.bridge.counters()["drops"]}
        finally:
            ecu.close()
            bus.shutdown()


def test_outputs_in_flight_from_a_dead_node_do_not_clear_stale_on_either_path(rig):
    """mark_down holds Stale against late outputs of the dead process: update_outputs and update_status alike."""
    config, bridge, link, clock, bus = rig
    bridge.update_outputs(BRAKE, {"delivery_pressure": 2.0e5, "delivery_flow": 0.0})
    assert not bridge.status_flags(BRAKE)["stale"]
    assert bridge.mark_down(BRAKE, hold_s=0.05)
    assert bridge.status_flags(BRAKE)["stale"]
    bridge.update_outputs(BRAKE, {"delivery_pressure": 2.1e5, "delivery_flow": 0.0})
    bridge.update_status(BRAKE, "delivery_pressure", 2.2e5)  # (can_bridge_node's scalar-topic path)
    bridge.update_status(BRAKE, "delivery_flow", 0.0)
    assert bridge.status_flags(BRAKE)["stale"], "a dead node's late output cleared Stale"
    clock.t += 0.06  # the hold is over: the restarted node's outputs clear it
    bridge.update_status(BRAKE, "delivery_pressure", 2.3e5)
    assert not bridge.status_flags(BRAKE)["stale"]


def test_the_supervision_step_says_when_its_next_deadline_is(channel):
    """The supervision thread sleeps until the soonest timeout, not a fixed few milliseconds."""
    from valve_emulators.can.bridge import MIN_SUPERVISE_S

    config = load().select([BRAKE])
    inst = config.instance(BRAKE)
    clock, link = Clock(), RecordingLink()
    bridge = CanBridge(config, link, interface="virtual", channel=channel, clock=clock)
    bridge.supervise()
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        assert bridge.supervise() == pytest.approx(bridge.supervise_period_s), "nothing due before the bus poll"
        send(bus, config, command(config, counter=1, pedal_travel=0.004))
        assert wait(lambda: len(link.calls) == 1)
        t_valid = clock.t
        clock.t = t_valid + inst.command_timeout_s - 0.01
        assert bridge.supervise() == pytest.approx(0.01 + MIN_SUPERVISE_S), "wakes just past the command timeout"
        assert not bridge.status_flags(BRAKE)["fault"]
        clock.t += 0.01 + MIN_SUPERVISE_S
        due = bridge.supervise()
        assert bridge.status_flags(BRAKE)["fault"]
        assert due == pytest.approx(bridge.instances[0].failsafe_every), "the fail-safe is repeated every cycle"
    finally:
        bus.shutdown()
        bridge.stop()


def test_the_supervision_thread_wakes_per_deadline_while_commands_arrive_in_time(channel):
    """Commands every DBC cycle for 1.5 s: the thread wakes for the bus poll, not every few ms (before: 5 ms)."""
    config = load().select([BRAKE])
    inst = config.instance(BRAKE)
    link = RecordingLink()
    bridge = CanBridge(config, link, interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    bridge.start()
    try:
        t0 = time.monotonic()
        w0 = bridge.supervision_wakes
        c = 0
        while time.monotonic() - t0 < 1.5:
            send(bus, config, command(config, counter=c % 16, pedal_travel=0.002))
            c += 1
            time.sleep(inst.command.cycle_s)
        span = time.monotonic() - t0
        wakes = bridge.supervision_wakes - w0
        timeouts = bridge.counters()["timeouts"][BRAKE]
        # each command timeout (a starved sender) adds the fail-safe repetitions until the next frame
        allowed = 1.5 * span / bridge.supervise_period_s + 5 + timeouts * (inst.command_timeout_s / 0.01 + 2)
        assert wakes <= allowed, f"{wakes} supervision wakes in {span:.2f} s ({timeouts} command timeouts)"
        assert bridge.counters()["valid"][BRAKE] == c
    finally:
        bridge.stop()
        bus.shutdown()
