"""Real SocketCAN (vcan0): valve nodes as their own CAN endpoints (and behind can_bridge_node), ECUs on the bus.

The HIL path (``in_node``): each valve node opens vcan0 itself with kernel
filters for its command frame and sends its status frames through the
broadcast manager. The bridge path (``bridge``): can_bridge_node between the
bus and the valve nodes' ROS topics, for valves that speak only topics.

Needs a kernel with vcan. Where the host has none, ``tools/test`` runs this
file inside User-Mode Linux (``tools/vcan-run``); elsewhere it is skipped.
Every valve that is registered and has a node and a mapping entry is
driven (on this branch: the brake valve).

    tools/vcan-run .venv/bin/python -m pytest -q test/test_can_socketcan.py
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import yaml

from valve_emulators.can.ecu import EcuEmulator, command_defaults, vcan_available
from valve_emulators.can.frames import FrameEncoder
from valve_emulators.can.mapping import load

CHANNEL = os.environ.get("VALVE_EMULATORS_VCAN", "vcan0")
pytestmark = pytest.mark.skipif(
    not vcan_available(CHANNEL),
    reason=f"no SocketCAN interface {CHANNEL} on this host (its kernel has no vcan); tools/test runs these "
    f"inside User-Mode Linux with tools/vcan-run")

rclpy = pytest.importorskip("rclpy")
can = pytest.importorskip("can")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from valve_emulators.models import VALVES, create  # noqa: E402
from valve_emulators.simulate import simulate  # noqa: E402
from valve_emulators.testing import NodeProcess, Probe  # noqa: E402

BRAKE = "/brake_valve"
START_TIMEOUT = 240.0  # the guest imports several times slower than the host
GUEST_RATE_HZ = 500.0  # the tick rate of the valves whose default is higher (see start_rig)
# The frame cycle and topic rate of the valves whose default is faster (see start_rig). A system call
# costs the guest ~80 us (200k time.monotonic() calls: 16.6 s against 0.026 s on the host): at the
# servo valve's 1 ms frames the guest's CPU was saturated (valve 39 %, bridge 28 %, ECU and probe 24 %),
# the bridge read 11 command frames a second and forwarded them 17 s late (command_latency_p50)
GUEST_CYCLE_S = 0.01
GUEST_PUBLISH_HZ = 100.0


def driven_instances(config):
    """Instances whose valve is registered (every registered valve has a node: its console script, or
    ``python -m valve_emulators.nodes.valve_node VALVE``)."""
    return [inst for inst in config.instances if inst.valve in VALVES]


def bitwise_crc8(data: bytes) -> int:
    """CRC-8/SAE-J1850 from its definition: the independent client's own code."""
    c = 0xFF
    for b in data:
        c ^= b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c ^ 0xFF


def quantised(spec, value: float) -> float:
    return spec.offset + spec.scale * round((value - spec.offset) / spec.scale)


def offline_final(inst, values: dict, hold: float) -> dict:
    """The valve model's outputs after ``hold`` s of ``values`` from rest (what the status must show)."""
    model = create(inst.valve)
    specs = {s.topic: s for s in inst.command.signals}
    u0 = np.array([quantised(specs[n], v) for n, v in command_defaults(inst).items()])
    u1 = np.array([quantised(specs[n], values.get(n, v)) for n, v in command_defaults(inst).items()])
    t = np.array([0.0, 0.01, hold])
    res = simulate(model, t, np.vstack([u0, u1, u1]))
    return {n: float(res.column(n)[-1]) for n in inst.status_topics}


# Where 30 % of the range is an operating point whose settled value depends on the path to it.
# The brake valve's 0.0045 m laps at a friction-bound point: one CI run settled 9.7 kPa (6.6 % of
# the step) below the offline run. 0.2 in (the thesis' ramp, 0.00508 m) laps at one pressure:
# 288.8-289.5 kPa against the offline 289.1 kPa in the canplayer test's runs.
# The EPVA's solenoid is a switch: 0.3 of its range moves nothing (valve_lift, cylinder_pressure and
# velocity within 0.1 of their scale of rest offline), so its step is solenoid 1 on (lift 9.2 mm).
STEPS = {"brake_valve": {"pedal_travel": 0.00508}, "epva": {"solenoid_1": 1.0}}


def step_of(inst) -> dict:
    """The ECU's test step: the first command signal to 30 % of its range (or ``STEPS``)."""
    if inst.valve in STEPS:
        return dict(STEPS[inst.valve])
    spec = inst.command.signals[0]
    base = command_defaults(inst)[spec.topic]
    return {spec.topic: spec.clip(base + 0.3 * (spec.maximum - base))}


def bridge_status(probe: Probe, after: float, suffix: str) -> dict | None:
    """Values of the newest CAN endpoint diagnostics status whose name ends with ``suffix``.

    The endpoint is the valve node's own (``<node>: CAN instance /ns (valve)``) or
    can_bridge_node's (``/can_bridge: instance /ns (valve)``): one class, one report.
    """
    for msg in reversed(probe.since("/diagnostics", after)):
        for st in msg.status:
            if (st.name.startswith("/can_bridge:") or ": CAN " in st.name) and st.name.endswith(suffix):
                return {"level": st.level, "message": st.message, **{kv.key: kv.value for kv in st.values}}
    return None


def node_status(probe: Probe, after: float, node: str) -> dict | None:
    for msg in reversed(probe.since("/diagnostics", after)):
        for st in msg.status:
            if st.name.startswith(node + ":"):
                return {kv.key: kv.value for kv in st.values}
    return None


def start_rig(namespaces: list[str], logs, command_timeout_s: float | None = None, niceness: int = 0,
              probe_outputs: bool = False, path: str = "in_node"):
    """Valve nodes (``in_node``: each its own CAN endpoint; ``bridge``: behind can_bridge_node) for
    ``namespaces``, an ECU and a probe; waits until live.

    The probe hears /diagnostics and each instance's first command topic, and with
    ``probe_outputs`` also the topics of its status frames: at 100-1000 Hz these cost the
    test process (rclpy's Python executor) most of the guest's one CPU, starving the bridge.
    """
    base = load()
    data = yaml.safe_load(base.path.read_text())
    data["dbc"] = str(base.dbc_path)
    cycles = {i.namespace: (i.command.cycle_s, [st.cycle_s for st in i.statuses]) for i in base.instances}

    def guest_entry(e: dict) -> dict:
        ns = "/" + e["namespace"].strip("/")
        command_cycle, status_cycles = cycles[ns]
        e = dict(e, **({"command_timeout_s": command_timeout_s} if command_timeout_s else {}))
        if (command_cycle or GUEST_CYCLE_S) < GUEST_CYCLE_S:
            e["command_cycle_s"] = GUEST_CYCLE_S
        if min(c or GUEST_CYCLE_S for c in status_cycles) < GUEST_CYCLE_S:
            e["status_cycle_s"] = GUEST_CYCLE_S
        return e

    data["instances"] = [guest_entry(e) for e in data["instances"] if "/" + e["namespace"].strip("/") in namespaces]
    mapping = logs / "can_bridge.yaml"
    mapping.write_text(yaml.safe_dump(data))
    config = load(mapping)
    insts = config.instances
    can_args = {i.namespace: ["-p", "can_interface:=socketcan", "-p", f"can_channel:={CHANNEL}", "-p",
                              f"can_mapping:={mapping}", "-p", f"can_instance:={i.namespace}"]
                if path == "in_node" else [] for i in insts}
    if command_timeout_s:  # the valve's own watchdog as patient as the endpoint's command timeout
        for args in can_args.values():
            args += ["-p", f"input_timeout_s:={float(command_timeout_s)!r}"]
    for inst in insts:
        # the guest's one slow CPU does not hold a 2 kHz valve beside a bridge and an ECU: a valve that cannot
        # keep up catches up back to back (its thread then takes the whole CPU) and jumps. These tests are
        # about function; `bench` measures timing on the host
        defaults = create(inst.valve).node_defaults
        if defaults["rate_hz"].value > GUEST_RATE_HZ:
            can_args[inst.namespace] += ["-p", f"rate_hz:={GUEST_RATE_HZ!r}"]
        if defaults["publish_rate_hz"].value > GUEST_PUBLISH_HZ:
            can_args[inst.namespace] += ["-p", f"publish_rate_hz:={GUEST_PUBLISH_HZ!r}"]
    nodes = [NodeProcess(f"{i.valve}_node", "--ros-args", "-r", f"__ns:={i.namespace}", *can_args[i.namespace],
                         log=logs / f"{i.valve}.log") for i in insts]
    bridge = None
    if path == "bridge":
        ns_list = "[" + ", ".join(f"'{i.namespace}'" for i in insts) + "]"
        bridge = NodeProcess("can_bridge_node", "--ros-args", "-p", f"channel:={CHANNEL}", "-p",
                             f"namespaces:={ns_list}", "-p", f"mapping_file:={mapping}", "-p",
                             f"niceness:={niceness}", log=logs / "can_bridge.log")
    bus = can.Bus(interface="socketcan", channel=CHANNEL)
    ecu = EcuEmulator(bus, config, history=5000)
    probe = Probe("socketcan_probe")
    probe.subscribe(DiagnosticArray, "/diagnostics")
    for inst in insts:
        if path == "bridge":  # what the bridge forwards to the valve node
            probe.subscribe(JointState, inst.topic("commands"))
        for st in inst.statuses if probe_outputs else ():
            for spec in st.signals:
                probe.subscribe(FluidPressure if spec.pressure else Float64, inst.topic(spec.topic))
    ecu.start()
    rig = (config, insts, ecu, probe, bridge, nodes)
    try:
        for inst in insts:
            assert ecu.wait_status(inst.namespace, lambda r: not r.stale and not r.fault, START_TIMEOUT), (
                f"{inst.namespace}: no live status frame\n{bridge.output() if bridge else ''}\n"
                + "\n".join(n.output() for n in nodes))
            # live status frames need only the node's outputs; its commands and timers need its executor,
            # whose 1 Hz /diagnostics shows it runs and is discovered here (a guest run once had the outputs
            # flowing and neither a command taking effect nor a /diagnostics message for 13 s)
            node = f"{inst.namespace}/{inst.valve}"
            assert probe.wait_for(lambda node=node: node_status(probe, 0.0, node) is not None, START_TIMEOUT), (
                f"{node}: no /diagnostics within {START_TIMEOUT:g} s although its status frames are live\n"
                + "\n".join(n.output() for n in nodes))
    except BaseException:
        stop_rig(rig, check=False)
        raise
    return rig


def stop_rig(rig, check: bool = True) -> None:
    config, insts, ecu, probe, bridge, nodes = rig
    ecu.close()
    ecu.bus.shutdown()
    probe.close()
    rc = bridge.stop(signal.SIGTERM) if bridge is not None else 0
    codes = [n.stop(signal.SIGTERM) for n in nodes]
    if check:
        assert rc == 0, f"can_bridge_node exited with {rc}:\n{bridge.output()}"
        assert all(c == 0 for c in codes), (codes, [n.output()[-3000:] for n in nodes])


def forwarded(probe: Probe, inst, name: str, after: float) -> list[float]:
    """Values of ``name`` the bridge forwarded to the valve node (its commands topic) since ``after``."""
    return [dict(zip(m.name, m.position))[name] for m in probe.since(inst.topic("commands"), after)
            if name in m.name]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The brake valve node as its own CAN endpoint (the HIL path), for the tests of the endpoint's behaviour."""
    rig = start_rig([BRAKE], tmp_path_factory.mktemp("brake_rig"))
    yield rig
    stop_rig(rig)


# one valve at a time: the guest has one CPU (the benchmark runs them all at once)
DRIVEN = [i.namespace for i in driven_instances(load())]


@pytest.fixture(params=[(ns, path) for ns in DRIVEN for path in ("in_node", "bridge")],
                ids=lambda p: f"{p[0].strip('/')}-{p[1]}")
def valve_rig(request, tmp_path):
    # a long command timeout: this test is about values, and the ECU thread of this one-CPU guest may
    # pause longer than the shipped 0.1 s (the timeout has a test of its own)
    ns, path = request.param
    rig = start_rig([ns], tmp_path, command_timeout_s=2.0, probe_outputs=True, path=path)
    yield rig
    stop_rig(rig)


def test_the_test_ecu_drives_every_valve_and_the_status_reflects_the_model(valve_rig):
    config, insts, ecu, probe, bridge, nodes = valve_rig
    hold = 3.0
    for inst in insts:
        step = step_of(inst)
        expected = offline_final(inst, step, hold)
        errors_before = dict(ecu.stats[inst.namespace].status_errors)
        t0 = time.monotonic()
        ecu.set_values(inst.namespace, step)
        time.sleep(hold)
        specs = {spec.topic: spec for st in inst.statuses for spec in st.signals}

        rest = offline_final(inst, {}, hold)
        assert any(abs(v - rest[k]) > 10 * specs[k].scale for k, v in expected.items()), (
            f"{inst.namespace}: the step {step} moves no status signal offline ({expected} at rest {rest})")

        def close(r, expected=expected, specs=specs, rest=rest) -> bool:
            # 5 % of the step's effect: the real-time run's sub-tick input timing moves e.g. the brake
            # valve's friction-bound lap point a little (the exact check is as_published below)
            return all(abs(r.values[k] - v) <= 3 * specs[k].scale + 0.05 * abs(v - rest[k])
                       for k, v in expected.items())

        ok = ecu.wait_status(inst.namespace, close, 10.0)
        reading = ecu.latest(inst.namespace)
        seen_forwarded = ({n: forwarded(probe, inst, n, t0)[-3:] for n in step} if bridge is not None
                          else "(in-node path)")
        assert ok, (f"{inst.namespace}: status {reading.values}, offline model {expected}; step {step}, "
                    f"forwarded by the bridge since the step {seen_forwarded}; valve "
                    f"{node_status(probe, t0, f'{inst.namespace}/{inst.valve}')}; endpoint "
                    f"{bridge_status(probe, t0, f'({inst.valve})')}\nnode log: {nodes[0].output()[-4000:]}\n"
                    f"bridge log: {bridge.output()[-2000:] if bridge else ''}")

        def as_published(specs=specs, inst=inst) -> bool:
            r = ecu.latest(inst.namespace)
            for topic, spec in specs.items():
                msg = probe.latest(inst.topic(topic))
                value = None if msg is None else (msg.fluid_pressure if spec.pressure else msg.data)
                if value is None or abs(spec.clip(value) - r.values[topic]) > 2 * spec.scale:
                    return False
            return True

        assert probe.wait_for(as_published, 10.0), f"{inst.namespace}: the status does not carry the node's outputs"
        if bridge is not None:  # the bridge path: the step reached the node as one commands message
            name, value = next(iter(step.items()))
            target = quantised(next(s for s in inst.command.signals if s.topic == name), value)
            # (waited for: the probe shares the test process with the ECU and may hear it seconds late)
            def reached(target=target, inst=inst, name=name, t0=t0) -> bool:
                return any(abs(v - target) < 1e-9 for v in forwarded(probe, inst, name, t0))

            assert probe.wait_for(reached, 10.0), forwarded(probe, inst, name, t0)[-5:]
        assert not reading.fault and not reading.stale
        frames = [r for r in ecu.history[inst.namespace] if r.received > t0]
        assert len(frames) >= 10, f"only {len(frames)} status frames in {hold} s"
        errors = ecu.stats[inst.namespace].status_errors
        for reason in ("bad_crc", "wrong_length", "out_of_range"):
            assert errors.get(reason, 0) == errors_before.get(reason, 0), f"status frames with {reason}: {errors}"
        # counter errors here are frames this (starved, one-CPU guest) receiver lost, not the bridge's:
        # candump sees the kernel's sequence intact (test_cansend_candump_and_canplayer_...)
        ecu.set_values(inst.namespace, command_defaults(inst))


def _candump(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(["candump", "-L", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.fixture
def patient_brake_rig(tmp_path):
    """The brake valve (its own CAN endpoint) with a 2 s command timeout: canplayer, like the ECU
    thread, can pause longer than the shipped 0.1 s in this one-CPU guest, and each pause
    would release the brake (the timeout has a test of its own, on ``rig``)."""
    rig = start_rig([BRAKE], tmp_path, command_timeout_s=2.0)
    yield rig
    stop_rig(rig)


def test_cansend_candump_and_canplayer_as_an_independent_client(patient_brake_rig, tmp_path):
    """can-utils and a CRC written from the definition: no project code on the ECU side.

    canplayer replays up to 15 s of pedal commands; the status frames candump records must
    settle at the offline model's lap pressure while the replay still runs. (In the one-CPU
    guest the chain takes 1-4 s to get there: the niced bridge reads its socket up to ~1.5 s
    late and the valve node ticks at a quarter to a half of real time.)
    """
    config, insts, ecu, probe, bridge, nodes = patient_brake_rig
    brake = config.instance(BRAKE)
    ecu.stop()  # the independent client alone commands the brake valve
    player = None
    try:
        # 0.2 in = 0.00508 m at 1e-6 m/bit, 928700 Pa at 25 Pa/bit (the DBC); the model laps there (at
        # 0.003 m it chatters between ~240 and ~315 kPa for ever, offline too)
        pedal_raw, supply_raw = 5080, 37148
        expected = offline_final(brake, {"pedal_travel": 0.00508}, 3.0)["delivery_pressure"]
        assert expected > 101325.0 + 5 * 6894.76  # the pedal really applies the brake
        tolerance = 0.03 * (expected - 101325.0) + 75.0
        lines = []
        for k in range(1500):  # 15 s at the 10 ms cycle
            body = bytes([k % 16]) + pedal_raw.to_bytes(2, "little") + supply_raw.to_bytes(2, "little") + bytes(2)
            data = bytes([bitwise_crc8(body)]) + body
            lines.append(f"({1000.0 + 0.01 * k:.6f}) {CHANNEL} 180#{data.hex().upper()}")
        log = tmp_path / "brake.log"
        log.write_text("\n".join(lines) + "\n")
        dump = _candump([f"{CHANNEL},181:7FF"])
        pattern = re.compile(rf"\(([\d.]+)\) {CHANNEL} 181#([0-9A-F]{{16}})")
        frames: list[bytes] = []

        def read() -> None:
            for line in dump.stdout:
                m = pattern.search(line)
                if m:
                    frames.append(bytes.fromhex(m.group(2)))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        time.sleep(0.5)

        def pressure(data: bytes) -> float:
            return int.from_bytes(data[2:4], "little") * 25.0  # DeliveryPressure, bytes 2-3 at 25 Pa/bit

        def settled() -> bool:  # 20 status frames in a row (0.2 s) at the lap pressure
            recent = frames[-20:]
            return len(recent) == 20 and all(abs(pressure(d) - expected) < tolerance for d in recent)

        t_play = time.monotonic()
        player = subprocess.Popen(["canplayer", "-I", str(log)])
        # settled, and enough frames for the CRC and counter checks below (a fast chain settles in < 1 s)
        while (not settled() or len(frames) < 100) and player.poll() is None:
            time.sleep(0.05)
        ok, t_settled, playing = settled(), time.monotonic() - t_play, player.poll() is None
        player.terminate()
        player.wait(timeout=30)
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=30)
        reader.join(timeout=30)
        assert len(frames) >= 100, f"{len(frames)} status frames"
        assert ok and playing, (f"the status did not settle at {expected:.0f} Pa during the {t_settled:.1f} s "
                                f"replay; last frames at {[pressure(d) for d in frames[-5:]]}")
        for data in frames:
            assert data[0] == bitwise_crc8(data[1:]), f"status frame {data.hex()}: bad CRC"
        counters = [data[1] & 0x0F for data in frames]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:])), counters
        # a frame from cansend with a wrong CRC changes nothing
        t0 = time.monotonic()
        assert probe.wait_for(lambda: bridge_status(probe, t0, "(brake_valve)") is not None, 10.0)
        valid_before = int(bridge_status(probe, t0, "(brake_valve)")["frames_valid"])
        body = bytes([5]) + (10000).to_bytes(2, "little") + supply_raw.to_bytes(2, "little") + bytes(2)
        bad = bytes([bitwise_crc8(body) ^ 0x5A]) + body
        t1 = time.monotonic()
        subprocess.run(["cansend", CHANNEL, f"180#{bad.hex()}"], check=True, timeout=30)
        assert probe.wait_for(lambda: (bridge_status(probe, t1, "(brake_valve)") or {}).get("dropped.bad_crc", "0")
                              != "0", 10.0)
        assert int(bridge_status(probe, t1, "(brake_valve)")["frames_valid"]) == valid_before, \
            "the frame with a bad CRC reached the valve"
    finally:
        if player is not None and player.poll() is None:
            player.kill()
        ecu.set_values(BRAKE, command_defaults(brake))
        ecu.start()


def test_corrupt_stale_and_foreign_frames_are_dropped_counted_and_never_forwarded(rig):
    config, insts, ecu, probe, bridge, nodes = rig
    brake = config.instance(BRAKE)
    ecu.stop()
    bus = ecu.bus
    prof = brake.command.profile
    marker = 0.0123  # a pedal travel only the first, valid frame carries
    enc = FrameEncoder(brake.command, {**command_defaults(brake), "pedal_travel": marker})

    def frame(counter: int, data: bytes | None = None, cut: int = 8) -> can.Message:
        d = prof.protect(bytearray(enc.payload() if data is None else data), counter)
        return can.Message(arbitration_id=0x180, is_extended_id=False, data=bytes(d[:cut]))

    try:
        assert ecu.wait_status(BRAKE, lambda r: r.fault, 10.0)  # command timeout
        # counts from a report made after the ECU's last frame (nothing changes them until we send)
        t_quiet = time.monotonic() + 1.0
        assert probe.wait_for(lambda: bridge_status(probe, t_quiet, f"bus socketcan {CHANNEL}") is not None
                              and bridge_status(probe, t_quiet, "(brake_valve)") is not None, 20.0)
        before = bridge_status(probe, t_quiet, "(brake_valve)")
        assert before.get("commands_read_by") == "the real-time loop"  # CAN_RAW read by the compiled loop
        bus_before = bridge_status(probe, t_quiet, f"bus socketcan {CHANNEL}")
        # the counter after the ECU's last one: valid whether or not the (possibly lagging) bridge read
        # the ECU's last frames after its timeout reset the reference
        modulo = prof.new_counter_check().modulo
        c = prof.counter_of(ecu.frame(BRAKE).data)
        t0 = time.monotonic()
        bus.send(frame(c))  # valid
        bus.send(frame(c))  # repeated counter
        bus.send(frame((c + 2) % modulo))  # a jump (c + 1 never sent); the reference moves to c + 2
        corrupt = frame((c + 3) % modulo)
        corrupt.data[0] ^= 0xFF
        bus.send(corrupt)  # bad CRC
        bus.send(frame((c + 3) % modulo, cut=6))  # wrong length
        raw = {"Crc": 0, "Counter": 0, "PedalTravel": 16000, "SupplyPressure": 37148}  # 0.016 m > 0.015 m
        bus.send(frame((c + 3) % modulo, brake.command.message.encode(raw, scaling=False, strict=False)))  # range
        bus.send(can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8)))  # unknown ID
        bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)))  # a status ID

        # the one-CPU guest may read the socket a second late: wait until every frame is accounted for,
        # i.e. every drop counted and the one valid frame (the marker) taken into the valve's inbox
        def accounted() -> bool:
            v = bridge_status(probe, t0, "(brake_valve)") or {}
            return (all(int(v.get(f"dropped.{r}", 0)) > int(before.get(f"dropped.{r}", 0)) for r in (
                "repeated_counter", "counter_jump", "bad_crc", "wrong_length", "out_of_range"))
                and int(v.get("frames_valid", 0)) == int(before.get("frames_valid", 0)) + 1)

        assert probe.wait_for(accounted, 15.0), (
            bridge_status(probe, t0, "(brake_valve)"), bridge_status(probe, t0, f"bus socketcan {CHANNEL}"))
        # the kernel filters keep what is not our command ID out of the endpoint: never received, never counted
        bus_values = bridge_status(probe, t0, f"bus socketcan {CHANNEL}") or {}
        assert bus_values.get("receive_filters") == "0x180"
        assert int(bus_values.get("dropped.unknown_id", 0)) == int(bus_before.get("dropped.unknown_id", 0))
        assert int(bus_values.get("dropped.id_conflict", 0)) == int(bus_before.get("dropped.id_conflict", 0))

    finally:
        ecu.set_values(BRAKE, command_defaults(brake))
        ecu.start()


def test_command_timeout_publishes_the_fail_safe_and_sets_the_fault_bit(rig):
    config, insts, ecu, probe, bridge, nodes = rig
    for inst in insts:
        ecu.set_values(inst.namespace, step_of(inst))
    time.sleep(1.0)
    t_stop = time.monotonic()
    ecu.stop()
    try:
        for inst in insts:
            assert ecu.wait_status(inst.namespace, lambda r: r.fault, 5.0), "no Fault bit after the timeout"
        # the fail-safe went into the valve: the brake releases (in this guest's time: it is slow)
        assert ecu.wait_status(BRAKE, lambda r: r.values["delivery_pressure"] < 101325.0 + 1 * 6894.76, 60.0), \
            ecu.latest(BRAKE)
        # (the probe stamps a message when it takes it; in the one-CPU guest a diagnostics array published
        # before the stop can be taken a second later, so wait for the report rather than read one sample)
        def reported() -> bool:
            diag = bridge_status(probe, t_stop, "(brake_valve)") or {}
            return diag.get("command_timeout") == "tripped" and diag.get("level") == DiagnosticStatus.ERROR

        assert probe.wait_for(reported, 10.0), bridge_status(probe, t_stop, "(brake_valve)")
    finally:
        for inst in insts:
            ecu.set_values(inst.namespace, command_defaults(inst))
        ecu.start()
    for inst in insts:
        assert ecu.wait_status(inst.namespace, lambda r: not r.fault, 10.0), "Fault stays set with valid commands"


def test_interface_down_and_up_while_running(rig):
    config, insts, ecu, probe, bridge, nodes = rig
    t0 = time.monotonic()
    subprocess.run(["ip", "link", "set", CHANNEL, "down"], check=True)
    try:
        assert probe.wait_for(lambda: (bridge_status(probe, t0, f"bus socketcan {CHANNEL}") or {}).get(
            "bus_state") == "down", 10.0), "the bridge did not report the interface down"
    finally:
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=True)
    t_up = time.monotonic()
    for inst in insts:
        assert ecu.wait_status(inst.namespace, lambda r: r.received > t_up + 0.5 and not r.stale and not r.fault,
                               30.0), (f"{inst.namespace}: no live status frames after the interface came back: "
                                       f"{ecu.latest(inst.namespace)}\n{bridge.output()[-3000:]}")
    assert probe.wait_for(lambda: (bridge_status(probe, t_up + 1.0, f"bus socketcan {CHANNEL}") or {}).get(
        "bus_state") == "active", 15.0)
    values = bridge_status(probe, t_up + 1.0, f"bus socketcan {CHANNEL}")
    assert int(values["reconnects"]) >= 1
    assert all(n.proc.poll() is None for n in nodes), "a valve node died"


def _play(tmp_path, name: str, rate_hz: float, seconds: float) -> int:
    """Valid brake commands with a changing pedal value, replayed by canplayer at ``rate_hz``."""
    lines = []
    n = int(rate_hz * seconds)
    for k in range(n):
        pedal = 1000 + 40 * (k % 50)  # 1.0 .. 2.96 mm: a new setpoint in every frame
        body = bytes([k % 16]) + pedal.to_bytes(2, "little") + (37148).to_bytes(2, "little") + bytes(2)
        lines.append(f"({1000.0 + k / rate_hz:.6f}) {CHANNEL} 180#{(bytes([bitwise_crc8(body)]) + body).hex()}")
    log = tmp_path / f"{name}.log"
    log.write_text("\n".join(lines) + "\n")
    return n


def test_a_flood_of_ten_times_the_command_rate_keeps_the_valves_rate(rig, tmp_path):
    """Status frame rate and valve tick rate under 10x the command rate vs. the nominal rate.

    The commands come from canplayer and the status frames are counted by
    candump (C programs: the one-CPU guest's Python would be the bottleneck).
    Rates are compared with the same guest's nominal-rate run (loose bounds),
    never with wall-clock numbers.
    """
    config, insts, ecu, probe, bridge, nodes = rig
    brake = config.instance(BRAKE)
    cycle = brake.command.cycle_s
    ecu.stop()
    seconds = 3.0

    def run(name: str, rate_hz: float) -> dict:
        n = _play(tmp_path, name, rate_hz, seconds)
        t0 = time.monotonic()
        assert probe.wait_for(lambda: bridge_status(probe, t0, "(brake_valve)") is not None, 10.0)
        before = bridge_status(probe, t0, "(brake_valve)")
        dump = _candump([f"{CHANNEL},181:7FF"])
        time.sleep(0.5)
        subprocess.run(["canplayer", "-I", str(tmp_path / f"{name}.log")], check=True, timeout=120)
        t1 = time.monotonic()
        dump.send_signal(signal.SIGINT)
        out, _ = dump.communicate(timeout=30)
        stamps = [float(t) for t in re.findall(rf"\(([\d.]+)\) {CHANNEL} 181#", out)]
        span = stamps[-1] - stamps[0]
        assert probe.wait_for(lambda: bridge_status(probe, t1 + 0.2, "(brake_valve)") is not None, 10.0)
        after = bridge_status(probe, t1 + 0.2, "(brake_valve)")
        assert probe.wait_for(lambda: node_status(probe, t1 - 0.8, f"{BRAKE}/brake_valve") is not None, 10.0)
        valve = node_status(probe, t1 - 0.8, f"{BRAKE}/brake_valve")
        return {"sent": n, "status_hz": (len(stamps) - 1) / span, "tick_hz": float(valve["tick_rate_achieved_hz"]),
                "valid": int(after["frames_valid"]) - int(before["frames_valid"]),
                "dropped": {k: int(v) - int(before.get(k, 0)) for k, v in after.items()
                            if k.startswith("dropped.") and v != before.get(k, "0")}}

    try:
        nominal = run("nominal", 1.0 / cycle)
        flood = run("flood", 10.0 / cycle)
    finally:
        ecu.set_values(BRAKE, command_defaults(brake))
        ecu.start()
    # Under the flood the endpoint may fall behind (this one-CPU guest takes ~500 frames/s; the host
    # >10000, see `valve-emulators bench can`): frames it could not read in time are lost in the
    # socket and show up as counter errors, dropped and counted; nothing invalid is forwarded.
    lost_only = {"dropped.counter_jump", "dropped.repeated_counter"}
    assert set(nominal["dropped"]) <= lost_only and set(flood["dropped"]) <= lost_only, (nominal, flood)
    assert flood["valid"] + sum(flood["dropped"].values()) <= flood["sent"], flood
    assert flood["valid"] > 0, f"the flooded endpoint took nothing: {flood}"
    # the valve's own rate holds: the status cycle, and the model keeps ticking. The tick rate is
    # a sanity bound only: this guest's one CPU is saturated by the valve alone, and the same
    # nominal-rate run measured 404 and 581 Hz in two runs, so a tighter ratio fails on noise
    # (the 10x flood cost 0.76 of a 581 Hz nominal run once in CI); `bench can` measures rates
    assert flood["status_hz"] > 0.8 * nominal["status_hz"], (nominal, flood)
    assert flood["tick_hz"] > 0.5 * nominal["tick_hz"], (nominal, flood)
    print(f"\nflood: {flood['valid']}/{flood['sent']} frames forwarded; status {flood['status_hz']:.0f} Hz "
          f"(nominal run {nominal['status_hz']:.0f} Hz), valve {flood['tick_hz']:.0f} Hz ({nominal['tick_hz']:.0f} Hz)")
