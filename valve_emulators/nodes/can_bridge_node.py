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
SocketCAN if ``channel`` exists, else the in-process ``virtual`` bus), ``channel``
(``vcan0``), ``mapping_file`` (default: the shipped file), ``dbc_file``
(default: the mapping's), ``namespaces`` (only these instances; default
all), ``fd`` (open the bus CAN FD capable), ``bitrate`` (0: leave the
interface's), ``diagnostics_period_s`` (1.0), ``backoff_max_s`` (5.0),
``niceness`` (0; e.g. 10 runs the bridge below the valve nodes, so that on
a saturated CPU a flooding ECU costs the bridge frames -- dropped and
counted -- rather than the valves their tick rate).

    can_bridge_node --ros-args -p channel:=can0
    can_bridge_node --ros-args -p interface:=pcan -p channel:=PCAN_USBBUS1 -p bitrate:=500000
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Mapping
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from diagnostic_msgs.msg import DiagnosticStatus as DiagnosticStatusMsg
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import String

from ..can.bridge import CanBridge
from ..can.ecu import choose_bus
from ..can.mapping import InstanceConfig, MappingError
from ..can.mapping import load as load_mapping
from ..rig.status import NODE_DOWN_TOPIC
from ..rig.supervisor import die_with_supervisor
from .messages import message_type, scalar_message

_LEVELS = {0: DiagnosticStatusMsg.OK, 1: DiagnosticStatusMsg.WARN, 2: DiagnosticStatusMsg.ERROR}


class CanBridgeNode(Node):
    """ROS 2 adapter around :class:`CanBridge` (the node is the bridge's ValveLink)."""

    def __init__(self, *, node_name: str = "can_bridge", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)

        def param(name: str, default: Any, description: str) -> Any:
            return self.declare_parameter(name, default, ParameterDescriptor(description=description)).value

        interface = param("interface", "socketcan",
                          "python-can interface (socketcan, virtual, pcan, kvaser, ...; auto: socketcan if the "
                          "channel exists, else virtual)")
        channel = param("channel", "vcan0", "python-can channel (vcan0, can0, PCAN_USBBUS1, ...)")
        mapping_file = param("mapping_file", "", "valve instances -> frames (default: config/can_bridge.yaml)")
        dbc_file = param("dbc_file", "", "DBC file (default: the mapping file's dbc:)")
        namespaces = param("namespaces", [""], "only these instances (default: every instance of the mapping)")
        fd = param("fd", False, "open the bus CAN FD capable")
        bitrate = param("bitrate", 0, "bit rate for interfaces that set it (0: leave as configured)")
        period = param("diagnostics_period_s", 1.0, "period of /diagnostics (s)")
        backoff_max = param("backoff_max_s", 5.0, "longest wait between reconnect attempts (s)")
        niceness = param("niceness", 0, "added to this process's nice value: > 0 lets a flooded bridge slow "
                         "down itself rather than the valve nodes on a busy CPU")
        topics = param("topics", "vector", "vector: /<ns>/commands and /<ns>/outputs (sensor_msgs/JointState, "
                       "this package's valve nodes); scalar: one topic per signal")
        if topics not in ("vector", "scalar"):
            raise MappingError(f"topics must be vector or scalar, got {topics!r}")
        self.topics = topics
        if niceness:
            os.nice(int(niceness))
        if interface == "auto":
            interface, chosen, why = choose_bus(channel)
            channel = channel if interface == "socketcan" else chosen
            self.get_logger().info(f"interface auto: {why}")
        config = load_mapping(mapping_file or None, dbc_path=dbc_file or None)
        config = config.select([ns for ns in namespaces if ns])
        self.config = config
        self._pubs: dict[tuple[str, str], tuple[Any, type]] = {}
        self._vector_pubs: dict[str, Any] = {}
        for inst in config.instances:
            if topics == "vector":
                self._vector_pubs[inst.namespace] = self.create_publisher(JointState, inst.topic("commands"), 10)
                continue
            for spec in inst.command.signals:
                msg_type = message_type(spec.unit)
                self._pubs[(inst.namespace, spec.topic)] = (
                    self.create_publisher(msg_type, inst.topic(spec.topic), 10), msg_type)
        bus_kwargs: dict[str, Any] = {}
        if fd:
            bus_kwargs["fd"] = True
        if bitrate:
            bus_kwargs["bitrate"] = int(bitrate)
        self._ros_minus_monotonic = self.get_clock().now().nanoseconds * 1e-9 - time.monotonic()
        self.bridge = CanBridge(config, self, interface=interface, channel=channel, bus_kwargs=bus_kwargs,
                                backoff_max_s=float(backoff_max))
        for inst in config.instances:
            if topics == "vector":
                self.create_subscription(JointState, inst.topic("outputs"), self._outputs_callback(inst), 10)
                continue
            for st in inst.statuses:
                for spec in st.signals:
                    msg_type = message_type(spec.unit)
                    self.create_subscription(msg_type, inst.topic(spec.topic),
                                             self._status_callback(inst.namespace, spec.topic, msg_type), 10)
        # a rig supervisor announces a valve process it saw die: Stale at once (see CanBridge.mark_down)
        self.create_subscription(String, NODE_DOWN_TOPIC, lambda msg: self.bridge.mark_down(msg.data), 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(float(period), self._publish_diagnostics)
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

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        overrides = [Parameter(k, value=str(v) if k in ("mapping_file", "dbc_file") else v)
                     for k, v in parameters.items()]
        self.node = CanBridgeNode(context=self.context, parameter_overrides=overrides)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="can-bridge-node", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    @property
    def bridge(self) -> CanBridge:
        return self.node.bridge

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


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
    except MappingError as exc:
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
