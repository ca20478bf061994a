"""ROS conventions of the nodes: QoS, typed bridge parameters, message types, hardware_id, use_sim_time."""

from __future__ import annotations

import uuid

import pytest

pytestmark = pytest.mark.ros  # starts ROS nodes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from valve_emulators.models import model_class  # noqa: E402
from valve_emulators.nodes.messages import message_type  # noqa: E402
from valve_emulators.params import ParameterError, check_bridge_setting  # noqa: E402
from valve_emulators.spun import SpunContext  # noqa: E402
from valve_emulators.testing import Probe  # noqa: E402

NS = "/conv"
OVERRIDE = f"qos_overrides.{NS}/load_flow.publisher.reliability"


class _Spun:
    """A node of its own context, spun in a thread (timers run: diagnostics, subscriber refresh)."""

    def __init__(self, make) -> None:
        self._spun = SpunContext(spin_timeout_s=0.05)
        self.context = self._spun.context
        self.node = self._spun.add(make(self.context))
        self._spun.start()

    def close(self) -> None:
        self._spun.close()


@pytest.fixture(scope="module")
def servo():
    from valve_emulators.nodes.valve_node import ValveNode

    spun = _Spun(lambda ctx: ValveNode("servo_valve", context=ctx, namespace=NS,
                                       parameter_overrides=[Parameter(OVERRIDE, value="best_effort")]))
    yield spun.node
    spun.close()


@pytest.fixture(scope="module")
def probe():
    p = Probe("conventions_probe")
    yield p
    p.close()


def _publisher_qos(probe: Probe, topic: str, timeout: float = 30.0):
    assert probe.wait_for(lambda: probe.node.get_publishers_info_by_topic(topic), timeout), f"no publisher of {topic}"
    return probe.node.get_publishers_info_by_topic(topic)[0].qos_profile


def test_a_best_effort_subscriber_hears_the_outputs(servo, probe):
    got: list[float] = []
    probe.node.create_subscription(Float64, f"{NS}/spool_position", lambda m: got.append(m.data),
                                   qos_profile_sensor_data)
    assert probe.wait_for(lambda: len(got) >= 5, 30.0), "a sensor-data (best-effort) subscriber got no outputs"


def test_a_qos_override_parameter_sets_the_publishers_reliability(servo, probe):
    assert _publisher_qos(probe, f"{NS}/load_flow").reliability == ReliabilityPolicy.BEST_EFFORT
    assert _publisher_qos(probe, f"{NS}/spool_position").reliability == ReliabilityPolicy.RELIABLE
    assert servo.get_parameter(OVERRIDE).value == "best_effort"
    result = servo.set_parameters([Parameter(OVERRIDE, value="reliable")])[0]
    assert not result.successful, "a QoS override is applied at start only"


def test_the_inputs_take_best_effort_publishers(servo, probe):
    current = probe.node.create_publisher(Float64, f"{NS}/current", qos_profile_sensor_data)
    commands = probe.node.create_publisher(JointState, f"{NS}/commands", qos_profile_sensor_data)
    assert probe.wait_matched([current, commands], [], 30.0), "a best-effort publisher does not match the inputs"
    assert servo.get_subscriptions_info_by_topic(f"{NS}/current")[0].qos_profile.reliability \
        == ReliabilityPolicy.BEST_EFFORT
    current.publish(Float64(data=0.01))
    assert probe.wait_for(lambda: servo.runtime.u_commanded[0] == 0.01, 10.0)
    commands.publish(JointState(name=["current"], position=[0.02]))
    assert probe.wait_for(lambda: servo.runtime.u_commanded[0] == 0.02, 10.0)
    commands.publish(JointState(name=["current"], position=[0.0]))


def test_a_signed_pressure_difference_is_float64_and_absolute_pressures_fluid_pressure(servo, probe):
    outputs = {s.name: s for s in model_class("servo_valve").outputs}
    assert outputs["control_pressure_difference"].difference
    assert message_type(outputs["control_pressure_difference"]) is Float64
    assert message_type(outputs["control_pressure_1"]) is FluidPressure
    assert probe.wait_for(lambda: f"{NS}/control_pressure_difference" in dict(probe.node.get_topic_names_and_types()),
                          30.0)
    topics = dict(probe.node.get_topic_names_and_types())
    assert topics[f"{NS}/control_pressure_difference"] == ["std_msgs/msg/Float64"]
    assert topics[f"{NS}/control_pressure_1"] == ["sensor_msgs/msg/FluidPressure"]


def test_the_hardware_id_is_the_node_s_full_name(servo, probe):
    arrays: list[DiagnosticArray] = []
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", arrays.append, 10)
    mine = f"{NS}/servo_valve"

    def status():
        return next((st for a in arrays for st in a.status if st.name.startswith(f"{mine}:")), None)

    assert probe.wait_for(lambda: status() is not None, 30.0)
    assert status().hardware_id == mine == servo.get_fully_qualified_name()


def test_use_sim_time_is_refused_with_a_reason(servo):
    result = servo.set_parameters([Parameter("use_sim_time", value=True)])[0]
    assert not result.successful and "wall-clock" in result.reason
    assert not servo.get_parameter("use_sim_time").value

    from valve_emulators.nodes.valve_node import ValveNode

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ParameterError, match="use_sim_time is refused"):
            ValveNode("brake_valve", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    finally:
        rclpy.shutdown(context=context)


# -- can_bridge_node ---------------------------------------------------------------------
def test_bridge_parameters_are_typed_read_only_and_checked():
    from valve_emulators.nodes.can_bridge_node import CanBridgeNode

    channel = f"conv-{uuid.uuid4().hex[:8]}"
    spun = _Spun(lambda ctx: CanBridgeNode(context=ctx, parameter_overrides=[
        Parameter("interface", value="virtual"), Parameter("channel", value=channel),
        Parameter("namespaces", value=["/brake_valve"])]))
    node = spun.node
    try:
        for name in ("channel", "diagnostics_period_s", "niceness", "topics"):
            value = node.get_parameter(name).value
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and "read-only" in result.reason, (name, result.reason)
        described = {d.name: d for d in node.describe_parameters(["bitrate", "diagnostics_period_s", "namespaces"])}
        assert described["bitrate"].type == ParameterType.PARAMETER_INTEGER
        assert described["diagnostics_period_s"].type == ParameterType.PARAMETER_DOUBLE
        assert described["namespaces"].type == ParameterType.PARAMETER_STRING_ARRAY
        assert all(d.read_only for d in described.values())
        # its topics: subscriptions best effort, publishers reliable, with QoS overrides
        sub = node.get_subscriptions_info_by_topic("/brake_valve/outputs")
        pub = node.get_publishers_info_by_topic("/brake_valve/commands")
        assert sub[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert pub[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert node.has_parameter("qos_overrides./brake_valve/outputs.subscription.reliability")
    finally:
        spun.close()

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        for bad, error in ((Parameter("diagnostics_period_s", value=0.0), ParameterException),
                           (Parameter("bitrate", value="fast"), ParameterException),
                           (Parameter("topics", value="both"), ParameterError),
                           (Parameter("use_sim_time", value=True), ParameterError)):
            with pytest.raises(error):
                CanBridgeNode(context=context, parameter_overrides=[Parameter("interface", value="virtual"), bad])
    finally:
        rclpy.shutdown(context=context)


def test_rig_file_bridge_settings_are_checked_and_typed():
    from valve_emulators.rig.config import BridgeSpec, RigError, parse_rig

    assert check_bridge_setting("niceness", 10.0) == 10 and type(check_bridge_setting("niceness", 10.0)) is int
    assert check_bridge_setting("diagnostics_period_s", 2) == 2.0
    for name, value in (("niceness", 2.5), ("fd", 1), ("channel", 0), ("backoff_max_s", -1.0), ("nosuch", 1)):
        with pytest.raises(ParameterError):
            check_bridge_setting(name, value)
    args = BridgeSpec(enabled=True, extra={"niceness": 10, "diagnostics_period_s": 2}).ros_arguments()
    assert "niceness:=10" in args and "diagnostics_period_s:=2.0" in args
    with pytest.raises(RigError, match="unknown can_bridge_node parameter"):
        parse_rig({"rig": {"name": "r", "valves": [{"valve": "brake_valve", "namespace": "/a"}],
                           "can_bridge": {"enabled": True, "nicenes": 10}}})
