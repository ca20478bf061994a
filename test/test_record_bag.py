"""The bag ``record`` writes: rosbag2 version 9, offered QoS, /parameter_events, the nodes' parameters."""

from __future__ import annotations

import time

import pytest
import yaml

pytestmark = pytest.mark.ros  # starts ROS nodes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from valve_emulators.testing import Probe  # noqa: E402


def test_the_bag_is_version_9_with_offered_qos_parameter_events_and_parameters(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosReliability

    from valve_emulators.record import Recorder, bag_parameters

    probe = Probe("rec_probe", namespace="/rec")
    probe.node.declare_parameter("gain", 2.5)
    noisy = probe.node.create_publisher(Float64, "/rec/noisy", qos_profile_sensor_data)
    steady = probe.node.create_publisher(Float64, "/rec/steady", 10)
    rec = Recorder(tmp_path / "bag", topics=["/rec/"], reserve_bytes=0)
    try:
        rec.start()
        wanted = {"/rec/noisy", "/rec/steady", "/parameter_events"}
        assert probe.wait_for(lambda: wanted <= rec._subscribed and rec.parameters.get("/rec/rec_probe"), 30.0), (
            rec._subscribed, rec.parameters)
        assert probe.wait_matched([noisy, steady], [], 30.0)
        assert probe.wait_for(lambda: probe.node.count_subscribers("/parameter_events") > 0, 30.0)
        time.sleep(0.5)  # the recorder's /parameter_events subscription matched the probe's publisher too
        for k in range(20):
            noisy.publish(Float64(data=float(k)))
            steady.publish(Float64(data=float(k)))
            time.sleep(0.01)
        assert probe.node.set_parameters([Parameter("gain", value=3.0)])[0].successful
        time.sleep(1.0)
    finally:
        stats = rec.stop()
        probe.close()
    assert stats.per_topic.get("/rec/noisy", 0) > 0, stats
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    with AnyReader([tmp_path / "bag"]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic["/rec/noisy"].ext.offered_qos_profiles[0].reliability == QosReliability.BEST_EFFORT
        assert by_topic["/rec/steady"].ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        changes = [reader.deserialize(raw, conn.msgtype) for conn, _, raw in reader.messages()
                   if conn.topic == "/parameter_events"]
    assert any(ev.node == "/rec/rec_probe" and any(p.name == "gain" and p.value.double_value == 3.0
                                                   for p in ev.changed_parameters) for ev in changes), changes
    params = bag_parameters(tmp_path / "bag")
    assert params["/rec/rec_probe"]["gain"] == 2.5  # as first seen; the change is in /parameter_events
