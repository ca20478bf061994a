"""Topic-level test helpers: a node in its own process, a probe participant, an isolated domain.

No rclpy import at module level: the pytest plugin (:mod:`valve_emulators.testing`)
imports this module in every pytest run of an environment with the package installed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..polling import wait_for

#: the environment that keeps DDS discovery on this machine (what ``isolate`` sets; None: unset, as
#: Jazzy deprecates ROS_LOCALHOST_ONLY and lets it override the discovery range)
LOCALHOST_ENV: dict[str, str | None] = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "",
                                        "ROS_LOCALHOST_ONLY": None}


def isolate(domain_id: int, environ: dict[str, str] | None = None) -> dict[str, str | None]:
    """Set (in ``environ``, default ``os.environ``) ROS domain ``domain_id``, discovery on localhost only.

    Every rclpy context created afterwards in this process, and every node
    process started afterwards, joins that domain. Returns the previous values
    (None-valued keys were unset) for :func:`restore`.
    """
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS domain id must be 0-232, got {domain_id!r}")
    env = os.environ if environ is None else environ
    changes = {"ROS_DOMAIN_ID": str(int(domain_id)), **LOCALHOST_ENV}
    previous = {k: env.get(k) for k in changes}
    restore(changes, env)
    return previous


def restore(previous: dict[str, str | None], environ: dict[str, str] | None = None) -> None:
    """Undo :func:`isolate` (set these values; None: unset)."""
    env = os.environ if environ is None else environ
    for key, value in previous.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value


def node_command(executable: str) -> list[str]:
    """How ``ros2 run valve_emulators <executable>`` would start it here (:func:`.rig.supervisor.executable`)."""
    from ..rig.supervisor import executable as command

    return command(executable)


class NodeProcess:
    """A valve node started as a separate process, stopped with SIGINT (and SIGTERM'd if this process dies)."""

    def __init__(self, executable: str, *args: str, log: Path | None = None) -> None:
        from ..rig.supervisor import PARENT_ENV

        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        env[PARENT_ENV] = str(os.getpid())  # the node dies with this process (die_with_supervisor)
        self.log = log
        self._log_fh = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115
        self.proc = subprocess.Popen(node_command(executable) + list(args), env=env,
                                     stdout=self._log_fh, stderr=subprocess.STDOUT)

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.log:
            self._log_fh.close()
        return self.proc.returncode

    def output(self) -> str:
        """What the process printed (with a ``log`` file; else empty)."""
        if self.log and not self._log_fh.closed:
            self._log_fh.flush()
        return self.log.read_text() if self.log and self.log.exists() else ""


class Probe:
    """A second rclpy participant: publishes commands, records what it hears."""

    def __init__(self, name: str = "probe", namespace: str = "", domain_id: int | None = None) -> None:
        import rclpy

        from ..spun import SpunContext

        self.rclpy = rclpy
        self._spun = SpunContext(domain_id=domain_id, spin_timeout_s=0.05)
        self.context = self._spun.context
        self.executor = self._spun.executor
        self.node = self._spun.create_node(name, namespace)
        self.lock = threading.Lock()
        self.messages: dict[str, list[tuple[float, Any]]] = {}
        self._spun.start()

    def subscribe(self, msg_type: type, topic: str, callback: Callable[[float, Any], None] | None = None) -> Any:
        """Record ``topic`` (receive time ``time.monotonic()``, message); or hand each to ``callback``."""
        def cb(msg: Any, topic: str = topic) -> None:
            if callback is not None:
                callback(time.monotonic(), msg)
                return
            with self.lock:
                self.messages.setdefault(topic, []).append((time.monotonic(), msg))

        return self.node.create_subscription(msg_type, topic, cb, 50)

    def publisher(self, msg_type: type, topic: str) -> Any:
        return self.node.create_publisher(msg_type, topic, 10)

    def latest(self, topic: str) -> Any:
        with self.lock:
            msgs = self.messages.get(topic) or []
            return msgs[-1][1] if msgs else None

    def since(self, topic: str, t: float) -> list[Any]:
        with self.lock:
            return [m for (tr, m) in self.messages.get(topic, []) if tr >= t]

    def wait_for(self, predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
        """Whether ``predicate()`` became true within ``timeout`` s (:func:`valve_emulators.polling.wait_for`)."""
        return wait_for(predicate, timeout, interval)

    def wait_matched(self, publishers: list[Any], topics: list[str], timeout: float = 30.0) -> bool:
        """Discovery takes up to ~3.6 s here (more while a node compiles)."""

        def ok() -> bool:
            return all(p.get_subscription_count() > 0 for p in publishers) and all(
                self.node.count_publishers(t) > 0 for t in topics)

        return self.wait_for(ok, timeout)

    def call(self, srv_type: type, name: str, request: Any = None, timeout: float = 10.0) -> Any:
        """Call service ``name`` and return its response (TimeoutError naming it if there is none)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name} not available within {timeout:g} s")
            future = client.call_async(request if request is not None else srv_type.Request())
            if not self.wait_for(future.done, timeout, interval=0.005):
                raise TimeoutError(f"service {name}: no response within {timeout:g} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def ros_now(self) -> float:
        """ROS time now (s), the clock output stamps are in."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def close(self) -> None:
        self._spun.close()


def diagnostics_values(msg: Any) -> dict[str, str]:
    """The key/values of a DiagnosticArray's first status."""
    return {kv.key: kv.value for kv in msg.status[0].values}
