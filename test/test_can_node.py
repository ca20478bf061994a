"""can_bridge_node at topic level on the virtual bus (runs everywhere, no kernel CAN).

The bridge node runs in this process (python-can's virtual bus is
in-process), the brake valve node in its own process, an ECU emulator on
the bus, a probe participant on ROS.
"""

from __future__ import annotations

import signal
import time
import uuid

import pytest
import yaml

pytestmark = pytest.mark.ros  # starts ROS nodes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

import can  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402

from valve_emulators.can.ecu import EcuEmulator  # noqa: E402
from valve_emulators.can.mapping import load  # noqa: E402
from valve_emulators.testing import NodeProcess, Probe  # noqa: E402

NS = "/can_node_test/brake"
INCH = 0.0254


def bridge_status(probe: Probe, after: float, suffix: str) -> tuple[bytes, str, dict] | None:
    for msg in reversed(probe.since("/diagnostics", after)):
        for st in msg.status:
            if st.name.startswith("/can_bridge:") and st.name.endswith(suffix):
                return st.level, st.message, {kv.key: kv.value for kv in st.values}
    return None


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    channel = f"node-{uuid.uuid4().hex[:8]}"
    tmp = tmp_path_factory.mktemp("can_node")
    base = load()
    mapping = tmp / "mapping.yaml"
    data = yaml.safe_load(base.path.read_text())
    data.update(dbc=str(base.dbc_path), instances=[{"namespace": NS, "valve": "brake_valve"}])
    mapping.write_text(yaml.safe_dump(data))
    config = load(mapping)
    valve = NodeProcess("brake_valve_node", "--ros-args", "-r", f"__ns:={NS}", log=tmp / "brake_valve_node.log")
    from valve_emulators.nodes.can_bridge_node import BridgeThread

    bridge = BridgeThread(interface="virtual", channel=channel, mapping_file=mapping)
    node = bridge.node
    bus = can.Bus(interface="virtual", channel=channel)
    ecu = EcuEmulator(bus, config)
    probe = Probe("can_node_probe")
    probe.subscribe(DiagnosticArray, "/diagnostics")
    probe.subscribe(JointState, f"{NS}/commands")
    probe.subscribe(FluidPressure, f"{NS}/delivery_pressure")
    ecu.start()
    try:
        assert ecu.wait_status(NS, lambda r: not r.stale and not r.fault, 90.0), valve.output()
        yield config, ecu, probe, node, valve
    finally:
        ecu.close()
        bus.shutdown()
        probe.close()
        bridge.stop()
        valve.stop(signal.SIGTERM)


def test_a_pedal_command_over_can_reaches_the_valve_and_its_pressure_comes_back(rig):
    config, ecu, probe, node, valve = rig
    t0 = time.monotonic()
    ecu.set(NS, pedal_travel=0.2 * INCH)
    # the valve applies (offline it laps at 26.7 psig; a loaded machine moves the real-time lap point,
    # which is the model's business) ...
    assert ecu.wait_status(NS, lambda r: r.values["delivery_pressure"] > 101325.0 + 15.0 * 6894.76, 15.0), \
        ecu.latest(NS)
    # (the probe may match the bridge's publisher later than the valve node did)
    probe.wait_for(lambda: bool(probe.since(f"{NS}/commands", t0)), 10.0)
    forwarded = [dict(zip(m.name, m.position))["pedal_travel"] for m in probe.since(f"{NS}/commands", t0)
                 if "pedal_travel" in m.name]
    assert forwarded and abs(forwarded[-1] - 0.00508) < 1e-6
    # ... and the status frame carries what the node publishes, to the DBC's 25 Pa resolution

    def same() -> bool:
        msg, r = probe.latest(f"{NS}/delivery_pressure"), ecu.latest(NS)
        return msg is not None and r is not None and abs(msg.fluid_pressure - r.values["delivery_pressure"]) <= 25.0

    assert probe.wait_for(same, 10.0), (probe.latest(f"{NS}/delivery_pressure"), ecu.latest(NS))
    assert sum(ecu.stats[NS].status_errors.values()) == 0


def test_diagnostics_report_frames_per_id_drops_bus_state_and_latency(rig):
    config, ecu, probe, node, valve = rig
    ecu.bus.send(can.Message(arbitration_id=0x6FF, is_extended_id=False, data=bytes(8)))
    t0 = time.monotonic()
    assert probe.wait_for(lambda: bridge_status(probe, t0, "(brake_valve)") is not None, 5.0)
    level, message, bus = bridge_status(probe, t0, "bus virtual " + node.bridge.channel)
    assert bus["bus_state"] == "active" and bus["interface"] == "virtual"
    assert int(bus["frames_in.0x180"]) > 0 and int(bus["status_updates.0x181"]) > 0
    # the receive filters keep every other ID out before the bridge's thread wakes
    assert bus["receive_filters"] == "0x180" and int(bus["dropped.unknown_id"]) == 0
    for key in ("command_latency_p50_us", "command_latency_p99_us"):
        assert float(bus[key]) >= 0.0
    level, message, inst = bridge_status(probe, t0, "(brake_valve)")
    assert level == DiagnosticStatus.OK and inst["command_timeout"] == "ok" and inst["outputs"] == "ok"
    assert "j1850" in inst["e2e"]


def test_silence_publishes_the_fail_safe_and_recovers(rig):
    config, ecu, probe, node, valve = rig
    ecu.set(NS, pedal_travel=0.2 * INCH)
    time.sleep(0.5)
    t_stop = time.monotonic()
    ecu.stop()
    try:
        assert ecu.wait_status(NS, lambda r: r.fault, 5.0)
        assert probe.wait_for(lambda: any(dict(zip(m.name, m.position)).get("pedal_travel") == 0.0
                                          for m in probe.since(f"{NS}/commands", t_stop)), 5.0)
        assert probe.wait_for(lambda: (bridge_status(probe, t_stop + 0.5, "(brake_valve)") or (None,))[0]
                              == DiagnosticStatus.ERROR, 5.0)
    finally:
        ecu.set(NS, pedal_travel=0.0)
        ecu.start()
    assert ecu.wait_status(NS, lambda r: not r.fault, 5.0)


def test_a_dead_valve_node_shows_as_stale(rig):
    config, ecu, probe, node, valve = rig
    valve.stop(signal.SIGKILL)
    assert ecu.wait_status(NS, lambda r: r.stale, 10.0), "the status frame keeps claiming live values"
    t0 = time.monotonic()
    assert probe.wait_for(lambda: (bridge_status(probe, t0, "(brake_valve)") or (None, None, {}))[2].get("outputs")
                          == "stale", 5.0)
