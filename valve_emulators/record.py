"""Record a rig's topics to rosbag2 (MCAP by default) with ``rosbags``.

The recorder is a process of its own that does nothing but record:
subscriptions are *raw* (the serialized CDR bytes go to the bag untouched,
nothing is deserialized), callbacks only enqueue, and a writer thread
drains the queue into the bag. Topics are discovered every second (new
nodes of a rig are picked up), filtered by ``--topics`` (exact names, or
prefixes ending in ``/``); ``/parameter_events`` is always recorded.

The bag is rosbag2 version 9. Each topic is recorded once a publisher offers
it, with the QoS profiles its publishers offer in the metadata
(``offered_qos_profiles``; the recorder subscribes best effort if any of them
is best effort, else reliable, so it matches every one). The parameters of
every node seen (as each is first discovered; their later changes are in
``/parameter_events``) are a ROS 2 params file in the metadata's
``custom_data`` under :data:`PARAMETERS_KEY`, readable with
:func:`bag_parameters`.

Disk full: a reserve file is written at the start; when the free space
(the reserve not counted) falls below the reserve, or a write fails, the
recorder stops, deletes the reserve and closes the bag in the space it freed,
so what was written stays a valid, readable bag.
"""

from __future__ import annotations

import os
import queue
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: message types the recorder knows (the valve nodes and the CAN bridge use only these)
RECORDABLE = {
    "std_msgs/msg/Float64",
    "sensor_msgs/msg/FluidPressure",
    "diagnostic_msgs/msg/DiagnosticArray",
    "std_msgs/msg/Bool",
    "std_msgs/msg/String",
    "sensor_msgs/msg/JointState",
    "rcl_interfaces/msg/ParameterEvent",
}
PARAMETER_EVENTS = "/parameter_events"
#: the ``custom_data`` key of the recorded nodes' parameters (a params file: ``{node: {ros__parameters: ...}}``)
PARAMETERS_KEY = "valve_emulators.parameters"


@dataclass
class RecordStats:
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    stopped_because: str = ""


class Recorder:
    """Record matching topics into the bag directory ``out`` until :meth:`stop`."""

    def __init__(self, out: str | os.PathLike, *, topics: list[str] | None = None, storage: str = "mcap",
                 reserve_bytes: int = 4 << 20, node_name: str = "valve_emulators_recorder") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.out = Path(out)
        if self.out.exists():
            raise FileExistsError(f"{self.out} exists; rosbag2 writes a new directory")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.filters = topics or []
        self.stats = RecordStats()
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        self._writer = Writer(self.out, version=9, storage_plugin=plugin)
        self._writer.open()
        self._reserve = self.out.parent / f".{self.out.name}.reserve"
        self.reserve_bytes = int(reserve_bytes)
        self._write_reserve()
        self._connections: dict[str, object] = {}
        self._queue: queue.Queue = queue.Queue(maxsize=1_000_000)
        self._stop = threading.Event()
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(node_name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._subscribed: set[str] = set()
        self.parameters: dict[str, dict[str, Any]] = {}  # node -> its parameters as first seen
        self._asking: dict[str, tuple[Any, Any]] = {}  # node -> (list client, get client)
        self._spin_thread = threading.Thread(target=self._spin, name="recorder-spin", daemon=True)
        self._write_thread = threading.Thread(target=self._drain, name="recorder-write", daemon=True)

    # -- space -------------------------------------------------------------------------
    def _write_reserve(self) -> None:
        if self.reserve_bytes <= 0:
            return
        with open(self._reserve, "wb") as fh:
            chunk = b"\0" * (1 << 16)
            left = self.reserve_bytes
            while left > 0:
                fh.write(chunk[: min(left, len(chunk))])
                left -= len(chunk)

    def _release_reserve(self) -> None:
        try:
            self._reserve.unlink()
        except FileNotFoundError:
            pass

    def free_bytes(self) -> int:
        return shutil.disk_usage(self.out.parent).free

    # -- subscriptions -------------------------------------------------------------------
    def _wanted(self, topic: str) -> bool:
        if not self.filters or topic == PARAMETER_EVENTS:
            return True
        return any(topic == f or (f.endswith("/") and topic.startswith(f)) for f in self.filters)

    def discover(self) -> list[str]:
        """Subscribe to every new matching topic that has a publisher; returns the new ones."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        added = []
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._subscribed or not types or types[0] not in RECORDABLE or not self._wanted(topic):
                continue
            offered = [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]
            if not offered:
                continue  # subscribers only, so far: recorded once a publisher offers it (its QoS known)
            msgtype = types[0]
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self._typestore, offered_qos_profiles=[_bag_qos(q) for q in offered])
            module, _, name = msgtype.replace("/msg/", "/").partition("/")
            msg_cls = getattr(__import__(f"{module}.msg", fromlist=[name]), name)
            best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
            qos = QoSProfile(depth=1000, durability=DurabilityPolicy.VOLATILE,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)

            def cb(data: bytes, topic: str = topic) -> None:
                try:
                    self._queue.put_nowait((topic, time.time_ns(), data))
                except queue.Full:
                    self.stats.dropped += 1

            self.node.create_subscription(msg_cls, topic, cb, qos, raw=True)
            self._subscribed.add(topic)
            added.append(topic)
        self._ask_parameters()
        return added

    def _ask_parameters(self) -> None:
        """Ask every node not yet asked for its parameters (list, then get; answered in the spin thread)."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        me = self.node.get_fully_qualified_name()
        for name, ns in self.node.get_node_names_and_namespaces():
            fqn = ns.rstrip("/") + "/" + name
            if fqn == me or fqn in self.parameters:
                continue
            if fqn not in self._asking:
                self._asking[fqn] = (self.node.create_client(ListParameters, f"{fqn}/list_parameters"),
                                     self.node.create_client(GetParameters, f"{fqn}/get_parameters"))
                continue  # its services are asked at the next discovery, when they have matched
            lister, getter = self._asking[fqn]
            if not (lister.service_is_ready() and getter.service_is_ready()):
                continue
            self.parameters[fqn] = {}  # asked: not again

            def listed(future: Any, fqn: str = fqn, getter: Any = getter) -> None:
                if future.result() is None:
                    return  # no answer (the node went away): nothing to record of it
                names = list(future.result().result.names)
                getter.call_async(GetParameters.Request(names=names)).add_done_callback(
                    lambda f: f.result() is not None and self._got_parameters(fqn, names, f.result().values))

            lister.call_async(ListParameters.Request()).add_done_callback(listed)

    def _got_parameters(self, fqn: str, names: list[str], values: list[Any]) -> None:
        from rclpy.parameter import parameter_value_to_python

        self.parameters[fqn] = {n: _plain(parameter_value_to_python(v)) for n, v in zip(names, values)}
        for client in self._asking.pop(fqn, ()):
            self.node.destroy_client(client)

    def _spin(self) -> None:
        last = 0.0
        while not self._stop.is_set() and self.context.ok():
            now = time.monotonic()
            if now - last > 1.0:
                self.discover()
                last = now
            self.executor.spin_once(timeout_sec=0.05)

    def _drain(self) -> None:
        last_check = 0.0
        while True:
            try:
                topic, stamp, data = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            now = time.monotonic()
            if now - last_check > 0.2:
                last_check = now
                if self.reserve_bytes > 0 and self.free_bytes() < self.reserve_bytes:
                    self.stats.stopped_because = (f"disk almost full ({self.free_bytes()} bytes free besides the "
                                                  f"{self.reserve_bytes}-byte reserve)")
                    self._stop.set()
                    return
            try:
                self._writer.write(self._connections[topic], stamp, data)
            except OSError as exc:
                self.stats.stopped_because = f"write failed: {exc}"
                self._stop.set()
                return
            self.stats.messages += 1
            self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        self.discover()
        self._spin_thread.start()
        self._write_thread.start()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def stop(self) -> RecordStats:
        """Stop subscribing, write what is queued (space permitting), close the bag."""
        self._stop.set()
        self._spin_thread.join(timeout=5)
        self._write_thread.join(timeout=30)
        if not self.stats.stopped_because:
            while True:  # what was received before the stop still goes in
                try:
                    topic, stamp, data = self._queue.get_nowait()
                except queue.Empty:
                    break
                try:
                    self._writer.write(self._connections[topic], stamp, data)
                    self.stats.messages += 1
                    self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1
                except OSError as exc:
                    self.stats.stopped_because = f"write failed: {exc}"
                    break
        self.stats.dropped += self._queue.qsize()
        self._release_reserve()  # the space the bag's index and metadata need
        self._writer.set_custom_data(PARAMETERS_KEY, yaml.safe_dump(
            {fqn: {"ros__parameters": _nested(p)} for fqn, p in sorted(self.parameters.items()) if p},
            sort_keys=False))
        self._writer.close()
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        return self.stats


def _bag_qos(profile: Any) -> Any:
    """An rclpy QoSProfile as a rosbags Qos (the same policy names)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def span(d: Any) -> QosTime:
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(QosHistory[profile.history.name], int(profile.depth), QosReliability[profile.reliability.name],
               QosDurability[profile.durability.name], span(profile.deadline), span(profile.lifespan),
               QosLiveliness[profile.liveliness.name], span(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def _plain(value: Any) -> Any:
    """A parameter value YAML can write (arrays come back as ``array.array``)."""
    return value if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") else list(value)


def _nested(parameters: dict[str, Any]) -> dict[str, Any]:
    """``{"physics.D1": 1.0}`` -> ``{"physics": {"D1": 1.0}}``, as a params file nests them."""
    out: dict[str, Any] = {}
    for name, value in parameters.items():
        *path, leaf = name.split(".")
        level = out
        for part in path:
            level = level.setdefault(part, {})
        level[leaf] = value
    return out


def bag_parameters(bag: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The recorded nodes' parameters of a bag directory :class:`Recorder` wrote: ``{node: {name: value}}``
    (nested as a params file); empty for a bag without them."""
    meta = yaml.safe_load((Path(bag) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    text = (meta.get("custom_data") or {}).get(PARAMETERS_KEY, "")
    doc = yaml.safe_load(text) if text else {}
    return {fqn: entry.get("ros__parameters", {}) for fqn, entry in (doc or {}).items()}
