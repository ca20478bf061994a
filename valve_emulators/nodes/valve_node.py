"""One generic rclpy node for every valve, driven by the model's declared signals.

Topics (relative, so ``__ns:=/truck/front`` namespaces a whole valve):

* one subscription per model input, named after it: ``sensor_msgs/FluidPressure``
  for absolute pressures (Pa), ``std_msgs/Float64`` otherwise (SI; a signed
  difference too, :func:`.messages.message_type`); and
  ``commands`` (``sensor_msgs/JointState``: ``name`` = input names,
  ``position`` = their values, ``header.stamp`` = when they were received),
  several inputs in one message;
* one publisher per model output, same rule; FluidPressure messages are stamped
  with the ROS time of the wall instant the model time stands for; and
  ``outputs`` (``sensor_msgs/JointState``, the interface outputs in one
  stamped message, which PlotJuggler and Foxglove plot as they are);
* ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``) at 1 Hz, ``hardware_id``
  the node's fully qualified name (unique per instance);
* the service ``~/reset`` (``std_srvs/Trigger``): the valve back to rest, as
  the node starts (:meth:`ValveRuntime.reset_to_rest`), e.g. between two test
  cases; the response says from which model time.

QoS (:mod:`.messages`): the publishers are reliable (best-effort subscribers
match them too), the subscriptions best effort (a sensor driver's best-effort
publisher connects); ``qos_overrides./<topic>.publisher.reliability`` etc.
change either at start.

With ``can_interface`` set the node is its own CAN endpoint (the HIL path):
it opens its own python-can bus with receive filters for its command frame,
decodes the frames in the receive thread straight into the model's inbox
(with the frame's receive time), and updates its status frames from the
real-time thread every status cycle (:mod:`valve_emulators.can.local`). No
ROS topic is on that path; the topics observe it from the side.

Parameters: ``rate_hz``, ``publish_rate_hz``, ``input_timeout_s``,
``max_catch_up_s``, the ``can_*`` settings and every physical parameter as
``physics.<name>`` (defaults from ``config/<valve>.yaml``, so
``--ros-args --params-file`` that file, or a copy, works); ``model`` selects
a model variant where the valve has several. Updates are validated and
rejected with a reason. ``use_sim_time`` is refused (at start: the node
exits with the reason; later: the update fails): model time is wall time.
All physics and timing live in :class:`valve_emulators.runtime.ValveRuntime`;
this class only adapts it.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import deque
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger

from ..can.mapping import MappingError
from ..models import create, model_class
from ..params import NODE_SETTINGS, PHYSICS, ParameterError
from ..params import Parameter as ModelParameter
from ..process import PYTHON_THREADS_BELOW, feeder_priority, fifo_python_threads
from ..rig.supervisor import die_with_supervisor
from ..runtime import DEFAULT_MAX_CATCH_UP_S, ValveRuntime
from .messages import QOS_OVERRIDES, input_qos, message_type, output_qos, scalar_message
from .updates import ParameterUpdater, refuse_sim_time

_LEVELS = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR}
_NODE_DEFAULTS = {"internal_publish_rate_hz": 10.0, "realtime_priority": 0.0,
                  "max_catch_up_s": DEFAULT_MAX_CATCH_UP_S}
_CAN_PARAMETERS = {
    # name: (description, default); set at start only
    "can_interface": ("python-can interface of this valve's own CAN endpoint (socketcan, virtual, pcan, "
                      "kvaser, ...; auto: socketcan if can_channel exists, else udp_loopback, else virtual); "
                      "empty: no CAN here", ""),
    "can_channel": ("python-can channel (vcan0, can0, PCAN_USBBUS1, ...)", "vcan0"),
    "can_mapping": ("CAN mapping file (which frames this instance uses; default: config/can_bridge.yaml)", ""),
    "can_instance": ("the mapping's instance this node is (its namespace; default: this node's namespace)", ""),
}
#: a commands stamp further than this from the receive time is not trusted (clocks of two machines)
_STAMP_TRUST_S = 1.0


def _period(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0 else np.inf


class _Publishers:
    """The output publishers, each used only while something subscribes to it.

    ``rclpy`` serialises and hands a message to DDS even when no reader is
    matched; an idle node with nobody listening should cost its model only,
    so ``on_change(any_live)`` starts and stops the node's publish sink.
    Match counts are refreshed once a second (a new subscriber gets samples
    within a second of matching; DDS discovery itself takes that long). Not
    from the publishers' ``matched`` events: each is a waitable that the
    executor rebuilds into its wait set in Python at every wake, which for
    six valve nodes in one process cost 15 % of the GIL. For the same reason
    the output publishers carry no event handlers (rclpy gives every
    publisher two by default, incompatible QoS and incompatible type: 166 of
    the 212 waitables of the default rig's six nodes); a subscriber with an
    incompatible QoS still hears of it from its own side.
    """

    def __init__(self, node: Node, topics: list[tuple[str, type]], on_change: Any) -> None:
        self._on_change = on_change
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self.pubs = [node.create_publisher(mt, name, output_qos(), event_callbacks=quiet,
                                           qos_overriding_options=QOS_OVERRIDES) for name, mt in topics]
        self.types = [mt for _, mt in topics]
        self.live = [False] * len(self.pubs)
        self._any = None
        self.refresh()

    def refresh(self) -> None:
        self.live = [p.get_subscription_count() > 0 for p in self.pubs]
        any_live = any(self.live)
        if any_live != self._any:
            self._any = any_live
            self._on_change(any_live)


class ValveNode(Node):
    """ROS 2 adapter around :class:`ValveRuntime` for the valve named ``valve``."""

    def __init__(self, valve: str, *, node_name: str | None = None, **node_kwargs: Any) -> None:
        super().__init__(node_name or valve, **node_kwargs)
        refuse_sim_time(self.get_parameter("use_sim_time").value, "parameter use_sim_time")
        self.valve = valve
        base_cls = model_class(valve)
        defaults = base_cls()  # the shipped parameter file
        self._variants = dict(base_cls.variants)
        variant = None
        if self._variants:
            names = sorted(self._variants)
            default_variant = str(defaults.node_defaults.get("model").value) if "model" in defaults.node_defaults \
                else names[0]
            variant = self.declare_parameter(
                "model", default_variant,
                ParameterDescriptor(type=ParameterType.PARAMETER_STRING,
                                    description=f"model variant: {' | '.join(names)}"),
            ).value
        for name, setting in NODE_SETTINGS.items():
            desc, lo, hi = setting.description, setting.lower, setting.upper
            default = defaults.node_defaults[name].value if name in defaults.node_defaults else None
            if name == "rate_hz" and default is None:
                default = base_cls.default_rate_hz
            if default is None:
                default = _NODE_DEFAULTS[name]
            self._declare(name, float(default), ParameterDescriptor(
                type=ParameterType.PARAMETER_DOUBLE, description=desc,
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]))
        for name, (desc, default) in _CAN_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                type=ParameterType.PARAMETER_STRING, description=desc + " (set at start only)", read_only=True))
        self.declare_parameter("can_status_from_loop", True, ParameterDescriptor(
            type=ParameterType.PARAMETER_BOOL, read_only=True, description=(
                "status frames packed and sent by the real-time loop at the end of the tick they describe "
                "(udp_loopback; docs/can.md); false, and on other buses: by the output thread (set at start only)")))
        self.declare_parameter("can_receive_in_loop", True, ParameterDescriptor(
            type=ParameterType.PARAMETER_BOOL, read_only=True, description=(
                "command frames read, checked and applied by the real-time loop in the tick they arrive in "
                "(SocketCAN, udp_loopback; docs/can.md); false: by a receive thread (set at start only)")))
        overrides = {}
        for pname, par in defaults.parameters.items():
            full = f"{PHYSICS}.{pname}"
            desc = f"[{par.unit}] {par.source}"
            value = par.value
            if isinstance(value, list):
                declared = self._declare(full, [float(v) for v in value], ParameterDescriptor(
                    type=ParameterType.PARAMETER_DOUBLE_ARRAY, description=desc)).value
                overrides[pname] = list(declared)
            else:
                declared = self._declare(full, float(value), ParameterDescriptor(
                    type=ParameterType.PARAMETER_DOUBLE, description=desc)).value
                overrides[pname] = float(declared)
        self._overrides = overrides
        self._variant = variant
        model = create(valve, variant=variant, overrides={
            k: ModelParameter(k, v, origin=f"ROS parameter {PHYSICS}.{k}") for k, v in overrides.items()})
        self._updater = ParameterUpdater(valve, variant, overrides, self._variants)
        self.model = model
        self.runtime = ValveRuntime(
            model,
            rate_hz=self.get_parameter("rate_hz").value,
            publish_rate_hz=min(self.get_parameter("publish_rate_hz").value, self.get_parameter("rate_hz").value),
            input_timeout_s=self.get_parameter("input_timeout_s").value,
            realtime_priority=int(self.get_parameter("realtime_priority").value),
            max_catch_up_s=self.get_parameter("max_catch_up_s").value,
        )
        n_primary = model.primary_outputs if model.primary_outputs is not None else len(model.outputs)
        self._n_primary = n_primary
        self._out_names = model.output_names()
        self._pubs = _Publishers(self, [(sig.name, message_type(sig)) for sig in model.outputs]
                                 + [("outputs", JointState)], self._publishing_needed)
        self._vector = JointState()
        self._vector.name = self._out_names[:n_primary]
        self._internal_period = _period(self.get_parameter("internal_publish_rate_hz").value)
        self._last_internal = -np.inf
        # the real-time thread only hands samples over; this thread publishes them
        self._outbox: deque = deque(maxlen=64)
        self._outbox_ready = threading.Condition()
        self.dropped_samples = 0  # samples the publish thread was too slow to take (outbox full)
        self.publish_errors = 0  # samples whose publication raised (reported, never silent)
        self._last_publish_error = ""
        self._publishing = True
        self._pub_thread = threading.Thread(target=self._publish_loop, name=f"{valve}-publish", daemon=True)
        self._pub_thread.start()
        for sig in model.inputs:
            msg_type = message_type(sig)
            self.create_subscription(msg_type, sig.name, self._make_callback(sig.name, msg_type), input_qos(),
                                     qos_overriding_options=QOS_OVERRIDES)
        self.create_subscription(JointState, "commands", self._on_commands, input_qos(),
                                 qos_overriding_options=QOS_OVERRIDES)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._cpu_mark = (time.monotonic(), _process_cpu())
        # ROS time minus monotonic time: stamps are the ROS time of the wall instant a model time stands for
        self._ros_minus_monotonic = self.get_clock().now().nanoseconds * 1e-9 - time.monotonic()
        self.can = None
        #: the class of the process's other Python threads (``main`` sets it when the process is the node's own)
        self.python_threads_scheduling = ""
        self.runtime.start()
        self._start_can()
        self.get_logger().info(
            f"{model.title}: {self.runtime.rate_hz:g} Hz, inputs {model.input_names()}, "
            f"outputs {model.output_names()}" + (f"; CAN {self.can.describe()}" if self.can else ""))

    def _declare(self, name: str, default: Any, descriptor: ParameterDescriptor) -> Parameter:
        """``declare_parameter``; a value of the wrong type given at start (``-p rate_hz:=500``, an integer
        for a double) is a :class:`ParameterError` that says how to write it, not a traceback."""
        try:
            return self.declare_parameter(name, default, descriptor)
        except InvalidParameterTypeException:
            value = getattr(getattr(self, "_parameter_overrides", {}).get(name), "value", None)
            if descriptor.type == ParameterType.PARAMETER_DOUBLE:
                kind, example = "a double", f"{float(value)!r}" if isinstance(value, int) else "1.0"
            else:
                kind, example = "a list of doubles", "[1.0, 2.0]"
            how = "write it with a decimal point" if isinstance(value, (int, list)) else "give a number"
            raise ParameterError(f"parameter {name} must be {kind}, got {value!r}: {how}, "
                                 f"e.g. -p {name}:={example}") from None

    # -- the HIL path ----------------------------------------------------------------
    def _start_can(self) -> None:
        interface = self.get_parameter("can_interface").value
        if not interface:
            return
        from ..can.bridge import CanBridge
        from ..can.ecu import choose_bus
        from ..can.local import RuntimeLink, connect_runtime, status_alignment_s, transmit_mode
        from ..can.mapping import load as load_mapping

        channel = self.get_parameter("can_channel").value
        if interface == "auto":
            interface, chosen, why = choose_bus(channel)
            channel = channel if interface == "socketcan" else chosen
            self.get_logger().info(f"can_interface auto: {why}")
        instance = self.get_parameter("can_instance").value or self.get_namespace()
        config = load_mapping(self.get_parameter("can_mapping").value or None).select([instance])
        ns = config.instances[0].namespace
        bridge = CanBridge(config, RuntimeLink({ns: self.runtime}), interface=interface, channel=channel,
                           transmit=transmit_mode(interface), align_status_s=status_alignment_s(self.runtime.rate_hz),
                           receive_priority=feeder_priority(self.runtime.realtime_priority, 1))
        from_loop = bool(self.get_parameter("can_status_from_loop").value)
        in_loop = bool(self.get_parameter("can_receive_in_loop").value)
        for warning in connect_runtime(bridge, ns, self.runtime, from_loop=from_loop, receive_in_loop=in_loop):
            self.get_logger().warn(warning)
        bridge.start()
        self.can = _CanEndpoint(bridge, ns)

    # -- topics ----------------------------------------------------------------------
    def _make_callback(self, name: str, msg_type: type) -> Any:
        runtime = self.runtime
        logger = self.get_logger()

        def callback(msg: Any) -> None:
            t_recv = time.monotonic_ns()
            value = msg.fluid_pressure if msg_type is FluidPressure else msg.data
            reason = runtime.submit_ns(name, value, t_recv)
            if reason is not None:
                logger.warn(f"rejected input: {reason}", throttle_duration_sec=1.0)

        return callback

    def _on_commands(self, msg: JointState) -> None:
        """Several inputs at once, applied at the instant the sender received them (its stamp)."""
        now = time.monotonic_ns()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        t = now
        if stamp > 0.0:
            t_stamp = int((stamp - self._ros_minus_monotonic) * 1e9)
            if 0 <= now - t_stamp <= _STAMP_TRUST_S * 1e9:
                t = t_stamp
        names = self.runtime.model.input_names()
        for name, value in zip(msg.name, msg.position):
            reason = (f"unknown input {name!r}; valid: {names}" if name not in names
                      else self.runtime.submit_ns(name, value, t))
            if reason is not None:
                self.get_logger().warn(f"rejected input on commands: {reason}", throttle_duration_sec=1.0)

    def _publishing_needed(self, needed: bool) -> None:
        """Publish samples only while something subscribes (see :class:`_Publishers`)."""
        self.runtime.on_publish = self._publish if needed else None

    def _publish(self, model_time: float, outputs: np.ndarray) -> None:
        """Called by the runtime's output thread: queue the sample, never block on DDS."""
        with self._outbox_ready:
            if len(self._outbox) == self._outbox.maxlen:
                self.dropped_samples += 1
            self._outbox.append((model_time, outputs))
            self._outbox_ready.notify()

    def _publish_loop(self) -> None:
        while self._publishing:
            with self._outbox_ready:
                while not self._outbox and self._publishing:
                    self._outbox_ready.wait(0.2)
                if not self._publishing:
                    return
                model_time, outputs = self._outbox.popleft()
            try:
                self._publish_sample(model_time, outputs)
            except Exception as exc:  # counted and reported: the thread must live on
                if not self.context.ok():
                    return  # shutting down
                self.publish_errors += 1
                self._last_publish_error = f"{type(exc).__name__}: {exc}"
                self.get_logger().error(f"publishing a sample failed: {self._last_publish_error}",
                                        throttle_duration_sec=1.0)

    def _publish_sample(self, model_time: float, outputs: np.ndarray) -> None:
        pubs = self._pubs
        n = self._n_primary
        if model_time - self._last_internal >= self._internal_period:
            n = len(outputs)
            self._last_internal = model_time
        seconds = self._ros_minus_monotonic + self.runtime.wall_time(model_time)
        sec = math.floor(seconds)
        stamp = TimeMsg(sec=int(sec), nanosec=min(int((seconds - sec) * 1e9), 999_999_999))
        live = pubs.live
        for i in range(n):
            if live[i]:
                pubs.pubs[i].publish(scalar_message(pubs.types[i], outputs[i], stamp))
        if live[-1]:
            vec = self._vector
            vec.header.stamp = stamp
            vec.position = outputs[:self._n_primary].tolist()
            pubs.pubs[-1].publish(vec)

    def _publish_diagnostics(self) -> None:
        self._pubs.refresh()
        d = self.runtime.diagnostics()
        status = DiagnosticStatus()
        level, message = d.level, d.message
        values = dict(d.values)
        values["dropped_samples"] = str(self.dropped_samples)
        values["publish_errors"] = str(self.publish_errors)
        now, cpu = time.monotonic(), _process_cpu()
        values["process_cpu_percent"] = f"{100.0 * (cpu - self._cpu_mark[1]) / max(now - self._cpu_mark[0], 1e-9):.4g}"
        self._cpu_mark = (now, cpu)
        values["subscribed_outputs"] = str(sum(self._pubs.live))
        if self.python_threads_scheduling:
            values["python_threads_scheduling"] = self.python_threads_scheduling
        if self.publish_errors:
            values["last_publish_error"] = self._last_publish_error
            level = max(level, 2)
            message = f"{message}; {self.publish_errors} sample(s) failed to publish: {self._last_publish_error}"
        extra = []
        if self.can is not None:
            values["can"] = self.can.describe()
            for c in self.can.bridge.diagnostics():
                extra.append(_status_msg(f"{self.get_fully_qualified_name()}: CAN {c.name}", c.hardware_id,
                                         c.level, c.message, c.values))
        status.level = _LEVELS[level]
        status.name = f"{self.get_fully_qualified_name()}: {self.valve} emulator"
        status.hardware_id = self.get_fully_qualified_name()  # unique per instance (two brake valves: two ids)
        status.message = message
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status, *extra]
        self._diag_pub.publish(arr)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            model_time = self.runtime.reset_to_rest()
        except TimeoutError as exc:
            response.success, response.message = False, str(exc)
        else:
            response.success, response.message = True, f"at rest from model time {model_time:.6f} s"
        return response

    # -- parameters --------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Check the whole update (:class:`ParameterUpdater`), then apply it; refused: nothing applied."""
        try:
            plan = self._updater.plan([(p.name, p.value) for p in params])
        except (ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._updater.commit(plan)
        self._overrides, self._variant = plan.overrides, plan.variant
        if plan.model is not None:
            self.model = plan.model
            self.runtime.stage_model(plan.model)
        rate = plan.settings.get("rate_hz")
        if rate is not None:
            self.runtime.stage_rate(rate)
        if "publish_rate_hz" in plan.settings:
            self.runtime.publish_rate_hz = min(plan.settings["publish_rate_hz"], rate or self.runtime.rate_hz)
        if "internal_publish_rate_hz" in plan.settings:
            self._internal_period = _period(plan.settings["internal_publish_rate_hz"])
        if "input_timeout_s" in plan.settings:
            self.runtime.input_timeout_s = plan.settings["input_timeout_s"]
        return SetParametersResult(successful=True, reason="")

    def destroy_node(self) -> None:
        if self.can is not None:
            self.can.bridge.stop()
        self.runtime.stop()
        self._publishing = False
        with self._outbox_ready:
            self._outbox_ready.notify_all()
        self._pub_thread.join(timeout=2.0)
        super().destroy_node()


class _CanEndpoint:
    """The node's own CAN endpoint (one instance of the mapping)."""

    def __init__(self, bridge: Any, namespace: str) -> None:
        self.bridge = bridge
        self.namespace = namespace

    def describe(self) -> str:
        inst = self.bridge.config.instance(self.namespace)
        return (f"{self.bridge.interface} {self.bridge.channel}, instance {self.namespace}: {inst.command.name} "
                f"{inst.command.label} -> " + ", ".join(f"{s.name} {s.label}" for s in inst.statuses)
                + f" ({self.bridge.transmit})")


def _status_msg(name: str, hardware_id: str, level: int, message: str, values: dict[str, str]) -> DiagnosticStatus:
    status = DiagnosticStatus()
    status.level = _LEVELS[level]
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return status


def _process_cpu() -> float:
    t = os.times()
    return t.user + t.system


def main(valve: str, argv: list[str] | None = None) -> int:
    """Console-script body: init rclpy, spin one valve node, shut down cleanly."""
    # rclpy's own handlers turn SIGINT and SIGTERM into a clean shutdown
    die_with_supervisor()  # no orphan when a rig supervisor dies
    rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.ALL)
    sys.setswitchinterval(2e-4)  # GIL hand-over latency for the real-time thread
    node = None
    try:
        node = ValveNode(valve)
        # this process is the node's own: its Python threads (the executor, CAN supervision) go to
        # SCHED_FIFO under the feeders, which share the GIL with them (process.fifo_python_threads)
        below = feeder_priority(node.runtime.realtime_priority, PYTHON_THREADS_BELOW)
        moved = fifo_python_threads(below)
        node.python_threads_scheduling = f"SCHED_FIFO {below} ({len(moved)} threads)" if moved else "SCHED_OTHER"
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, MappingError) as exc:
        print(f"{valve}_node: {exc}", file=sys.stderr)
        return 2
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down while the node was starting: a clean exit
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _module_main() -> int:
    """``python -m valve_emulators.nodes.valve_node VALVE [--ros-args ...]``: any registered valve's node."""
    if len(sys.argv) < 2 or sys.argv[1].startswith("-"):
        from ..valves import names

        print(f"usage: python -m valve_emulators.nodes.valve_node VALVE [--ros-args ...]; valves: {', '.join(names())}",
              file=sys.stderr)
        return 2
    return main(sys.argv[1], [sys.argv[0]] + sys.argv[2:])


if __name__ == "__main__":
    raise SystemExit(_module_main())
