"""``can_bridge_node``: valve nodes on a CAN bus (DBC frames, E2E protected).

For every instance of the mapping file (``config/can_bridge.yaml``) it
publishes the command topics of the valve node in the instance's namespace
(``/<ns>/pedal_travel`` ...; ``sensor_msgs/FluidPressure`` for Pa,
``std_msgs/Float64`` otherwise) from the valid command frames, subscribes to
the status topics (``/<ns>/delivery_pressure`` ...) for the status frames,
and reports on ``/diagnostics``. With ``topics:=vector`` (the default, for
this package's valve nodes) a command frame is one ``/<ns>/commands``
message and a valve's outputs arrive as one ``/<ns>/outputs`` message
(``sensor_msgs/JointState``, stamped): one callback per valve sample, not one
per scalar; ``topics:=scalar`` uses one topic per signal (valves that speak
only those). All CAN logic is
:class:`valve_emulators.can.bridge.CanBridge`; this node only adapts it.

Parameters: ``interface`` (python-can interface, ``socketcan``; ``auto``:
SocketCAN if ``channel`` exists, else ``udp_loopback``, else the in-process ``virtual`` bus), ``channel``
(``vcan0``), ``mapping_file`` (default: the shipped file), ``dbc_file``
(default: the mapping's), ``namespaces`` (only these instances; default
all), ``fd`` (open the bus CAN FD capable), ``bitrate`` (0: leave the
interface's), ``diagnostics_period_s`` (1.0), ``backoff_max_s`` (5.0),
``niceness`` (0; e.g. 10 runs the bridge below the valve nodes, so that on
a saturated CPU a flooding ECU costs the bridge frames -- dropped and
counted -- rather than the valves their tick rate). All are typed and
read-only: they are read at start, so a later ``set_parameters`` fails with
that reason rather than succeeding and doing nothing. ``use_sim_time`` is
refused (wall clock, as the valve nodes). Topic QoS as the valve node's
(:mod:`.messages`), with ``qos_overrides``.

    can_bridge_node --ros-args -p channel:=can0
    can_bridge_node --ros-args -p interface:=pcan -p channel:=PCAN_USBBUS1 -p bitrate:=500000
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from diagnostic_msgs.msg import DiagnosticStatus as DiagnosticStatusMsg
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import String

from ..can.bridge import CanBridge
from ..can.ecu import choose_bus
from ..can.mapping import InstanceConfig, MappingError
from ..can.mapping import load as load_mapping
from ..params import BRIDGE_SETTINGS, BridgeSetting, ParameterError, check_bridge_setting
from ..rig.status import NODE_DOWN_TOPIC
from ..rig.supervisor import die_with_supervisor
from .messages import QOS_OVERRIDES, input_qos, message_type, output_qos, scalar_message
from .updates import refuse_sim_time

_LEVELS = {0: DiagnosticStatusMsg.OK, 1: DiagnosticStatusMsg.WARN, 2: DiagnosticStatusMsg.ERROR}
_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_STRING_ARRAY}


def _start_only(spec: BridgeSetting) -> ParameterDescriptor:
    """A typed, read-only descriptor (every bridge parameter is read at start), with the setting's range."""
    desc = ParameterDescriptor(type=_TYPES[type(spec.default)], description=spec.description + " (set at start only)",
                               read_only=True)
    if spec.lower is not None and spec.upper is not None:
        if isinstance(spec.default, int):
            desc.integer_range = [IntegerRange(from_value=int(spec.lower), to_value=int(spec.upper), step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=spec.lower, to_value=spec.upper, step=0.0)]
    return desc


class CanBridgeNode(Node):
    """ROS 2 adapter around :class:`CanBridge` (the node is the bridge's ValveLink)."""

    def __init__(self, *, node_name: str = "can_bridge", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        refuse_sim_time(self.get_parameter("use_sim_time").value, "parameter use_sim_time")

        p = {name: check_bridge_setting(name, self.declare_parameter(name, spec.default, _start_only(spec)).value,
                                        f"parameter {name}")
             for name, spec in BRIDGE_SETTINGS.items()}
        interface, channel, topics, niceness = p["interface"], p["channel"], p["topics"], p["niceness"]
        self.topics = topics
        if niceness:
            os.nice(niceness)
        if interface == "auto":
            interface, chosen, why = choose_bus(channel)
            channel = channel if interface == "socketcan" else chosen
            self.get_logger().info(f"interface auto: {why}")
        config = load_mapping(p["mapping_file"] or None, dbc_path=p["dbc_file"] or None)
        config = config.select([ns for ns in p["namespaces"] if ns])
        self.config = config
        self._pubs: dict[tuple[str, str], tuple[Any, type]] = {}
        self._vector_pubs: dict[str, Any] = {}
        for inst in config.instances:
            if topics == "vector":
                self._vector_pubs[inst.namespace] = self.create_publisher(
                    JointState, inst.topic("commands"), output_qos(), qos_overriding_options=QOS_OVERRIDES)
                continue
            for spec in inst.command.signals:
                msg_type = message_type(spec)
                self._pubs[(inst.namespace, spec.topic)] = (
                    self.create_publisher(msg_type, inst.topic(spec.topic), output_qos(),
                                          qos_overriding_options=QOS_OVERRIDES), msg_type)
        bus_kwargs: dict[str, Any] = {}
        if p["fd"]:
            bus_kwargs["fd"] = True
        if p["bitrate"]:
            bus_kwargs["bitrate"] = p["bitrate"]
        self._ros_minus_monotonic = self.get_clock().now().nanoseconds * 1e-9 - time.monotonic()
        self.bridge = CanBridge(config, self, interface=interface, channel=channel, bus_kwargs=bus_kwargs,
                                backoff_max_s=p["backoff_max_s"])
        for inst in config.instances:
            if topics == "vector":
                self.create_subscription(JointState, inst.topic("outputs"), self._outputs_callback(inst), input_qos(),
                                         qos_overriding_options=QOS_OVERRIDES)
                continue
            for st in inst.statuses:
                for spec in st.signals:
                    msg_type = message_type(spec)
                    self.create_subscription(msg_type, inst.topic(spec.topic),
                                             self._status_callback(inst.namespace, spec.topic, msg_type),
                                             input_qos(), qos_overriding_options=QOS_OVERRIDES)
        # a rig supervisor announces a valve process it saw die: Stale at once (see CanBridge.mark_down)
        self.create_subscription(String, NODE_DOWN_TOPIC, lambda msg: self.bridge.mark_down(msg.data), 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics)
        self.bridge.start()
        self.get_logger().info(
            f"{interface} {channel}: " + "; ".join(
                f"{i.namespace} ({i.valve}) {i.command.name} {i.command.label} -> "
                + ", ".join(f"{s.name} {s.label}" for s in i.statuses) for i in config.instances))

    # -- ValveLink ---------------------------------------------------------------------
    def publish_command(self, instance: InstanceConfig, values: Mapping[str, float], t_recv_ns: int) -> None:
        if self.topics == "vector":
            msg = JointState()
            # the frame's receive instant as ROS time: the valve node applies the values there
            seconds = self._ros_minus_monotonic + t_recv_ns * 1e-9
            msg.header.stamp.sec = int(seconds)
            msg.header.stamp.nanosec = min(int((seconds - int(seconds)) * 1e9), 999_999_999)
            msg.name = list(values)
            msg.position = [float(v) for v in values.values()]
            self._vector_pubs[instance.namespace].publish(msg)
            return
        stamp = None
        for topic, value in values.items():
            pub, msg_type = self._pubs[(instance.namespace, topic)]
            if msg_type is FluidPressure and stamp is None:
                stamp = self.get_clock().now().to_msg()
            pub.publish(scalar_message(msg_type, value, stamp))

    # -- status topics --------------------------------------------------------------------
    def _outputs_callback(self, inst: InstanceConfig) -> Any:
        bridge = self.bridge
        wanted = set(inst.status_topics)
        ns = inst.namespace

        def callback(msg: JointState) -> None:
            bridge.update_outputs(ns, {n: v for n, v in zip(msg.name, msg.position) if n in wanted})

        return callback

    def _status_callback(self, namespace: str, topic: str, msg_type: type) -> Any:
        bridge = self.bridge
        pressure = msg_type is FluidPressure

        def callback(msg: Any) -> None:
            bridge.update_status(namespace, topic, msg.fluid_pressure if pressure else msg.data)

        return callback

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        for d in self.bridge.diagnostics():
            status = DiagnosticStatusMsg()
            status.level = _LEVELS[d.level]
            status.name = f"{self.get_fully_qualified_name()}: {d.name}"
            status.hardware_id = d.hardware_id
            status.message = d.message
            status.values = [KeyValue(key=k, value=v) for k, v in d.values.items()]
            arr.status.append(status)
        self._diag_pub.publish(arr)

    def destroy_node(self) -> None:
        self.bridge.stop()
        super().destroy_node()


class BridgeThread:
    """A :class:`CanBridgeNode` spinning in a thread of this process, with its own context.

    For the python-can ``virtual`` interface, which only connects buses of
    one process: the demo and the tests run the bridge next to their ECU::

        bridge = BridgeThread(interface="virtual", channel="demo", mapping_file=path)
        ...
        bridge.stop()

    Keyword arguments are the node's parameters.
    """

    def __init__(self, **parameters: Any) -> None:
        from rclpy.parameter import Parameter

        from ..spun import SpunContext

        self._spun = SpunContext(spin_timeout_s=0.05, thread_name="can-bridge-node")
        self.context = self._spun.context
        self.executor = self._spun.executor
        overrides = [Parameter(k, value=str(v) if k in ("mapping_file", "dbc_file") else v)
                     for k, v in parameters.items()]
        self.node = self._spun.add(CanBridgeNode(context=self.context, parameter_overrides=overrides))
        self._spun.start()

    @property
    def bridge(self) -> CanBridge:
        return self.node.bridge

    def stop(self) -> None:
        self._spun.close()


def main(argv: list[str] | None = None) -> int:
    die_with_supervisor()  # no orphan when a rig supervisor dies
    rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.ALL)
    sys.setswitchinterval(2e-4)  # receive, supervision and executor threads hand over the GIL quickly
    node = None
    try:
        node = CanBridgeNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (MappingError, ParameterError, ParameterException) as exc:
        print(f"can_bridge_node: {exc}", file=sys.stderr)
        return 2
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down under a running spin: a clean exit
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
