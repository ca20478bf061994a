"""Live status of a rig from its nodes' ``/diagnostics``."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from .supervisor import Supervisor

_LEVEL = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
#: std_msgs/String, the namespace of a valve node the supervisor saw exit (the CAN bridge
#: flags that valve's status frames Stale at once instead of after its output timeout)
NODE_DOWN_TOPIC = "/valve_emulators/node_down"


@dataclass
class NodeStatus:
    level: int = 3
    message: str = ""
    values: dict[str, str] = field(default_factory=dict)
    received: float = 0.0


class DiagnosticsMonitor:
    """An rclpy participant that keeps the newest diagnostics per node (own thread)."""

    def __init__(self, node_name: str = "rig_supervisor") -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import String

        from ..spun import SpunContext

        self._spun = SpunContext(spin_timeout_s=0.1)
        self.context = self._spun.context
        self.executor = self._spun.executor
        self.node = self._spun.create_node(node_name)
        self.status: dict[str, NodeStatus] = {}
        self._lock = threading.Lock()
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self._string = String
        self._down_pub = self.node.create_publisher(String, NODE_DOWN_TOPIC, 10)
        self._spun.start()

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        with self._lock:
            for st in msg.status:
                # a valve node's own status is keyed by the node; the statuses of its CAN endpoint
                # ("<node>: CAN bus ...", "<node>: CAN instance ...") by their full names
                node, _, what = st.name.partition(": ")
                name = st.name if what.startswith("CAN ") else node
                level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                self.status[name] = NodeStatus(level, st.message, {kv.key: kv.value for kv in st.values}, now)

    def get(self, name: str, max_age: float = 3.0) -> NodeStatus:
        with self._lock:
            st = self.status.get(name)
        if st is None or time.monotonic() - st.received > max_age:
            return NodeStatus(3, "no diagnostics" if st is None else "stale")
        return st

    def all(self) -> dict[str, NodeStatus]:
        """The newest status of everything that reports (a snapshot)."""
        with self._lock:
            return dict(self.status)

    def announce_down(self, namespace: str) -> None:
        """Tell the CAN bridge that the valve node of ``namespace`` died (``NODE_DOWN_TOPIC``)."""
        self._down_pub.publish(self._string(data=namespace))

    def close(self) -> None:
        self._spun.close()


def table(sup: Supervisor, monitor: DiagnosticsMonitor | None) -> list[str]:
    """Rows of the live status table (one per node process)."""
    head = (f"{'node':34} {'state':10} {'pid':>7} {'rst':>3} {'tick Hz':>9} {'late':>7} {'RTF':>6}  "
            f"{'diag':5} message")
    rows = [head, "-" * len(head)]
    for c in sup.children:
        st = monitor.get(c.name) if monitor else None
        v = st.values if st else {}
        rate = v.get("tick_rate_achieved_hz", "-")
        rows.append(
            f"{c.name[:34]:34} {c.state:10} {c.pid or '-':>7} {len(c.restarts):>3} {_short(rate):>9} "
            f"{v.get('late_ticks_last_period', '-'):>7} {_short(v.get('real_time_factor', '-')):>6}  "
            f"{_LEVEL.get(st.level, '?') if st else '-':5} {(st.message if st else '')[:60]}")
    return rows


def _short(text: str) -> str:
    try:
        return f"{float(text):.4g}"
    except (TypeError, ValueError):
        return str(text)
