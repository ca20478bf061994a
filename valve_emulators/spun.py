"""An rclpy context of this process's own, its executor spun by a daemon thread.

What every in-process ROS participant of the package shares (the testing
kit's :class:`~valve_emulators.testing.ros.Probe`, the rig's
:class:`~valve_emulators.rig.status.DiagnosticsMonitor`, the
:class:`~valve_emulators.rig.host.InProcessHost` of several valve nodes):
its own ``rclpy.Context`` (so it never touches the default one a user's code
may own), no signal handlers (Ctrl-C stays the caller's, and no handler
thread is left joinable at interpreter exit, which aborts the process), a
``SingleThreadedExecutor`` spun with a bounded timeout so :meth:`close` ends
it promptly, and one teardown order: thread, executor, nodes, context.
"""

from __future__ import annotations

import threading
from typing import Any


class SpunContext:
    """``rclpy.init`` on a context of its own; :meth:`add` nodes, :meth:`start` the spin thread, :meth:`close`.

    ``spin_timeout_s`` bounds how long :meth:`close` waits for the thread
    (one ``spin_once``). ``domain_id`` None: the environment's
    ``ROS_DOMAIN_ID``.
    """

    def __init__(self, *, domain_id: int | None = None, spin_timeout_s: float = 0.1,
                 thread_name: str | None = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = rclpy.Context()
        kwargs: dict[str, Any] = {} if domain_id is None else {"domain_id": domain_id}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Any] = []
        self.spin_timeout_s = float(spin_timeout_s)
        self._thread_name = thread_name
        self._thread: threading.Thread | None = None
        self._running = False
        self._closed = False

    def create_node(self, name: str, namespace: str | None = None) -> Any:
        """A plain rclpy node in this context, spun by this executor."""
        return self.add(self.rclpy.create_node(name, namespace=namespace or None, context=self.context))

    def add(self, node: Any) -> Any:
        """Spin ``node`` (made with ``context=self.context``) here; destroyed by :meth:`close`."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def start(self) -> SpunContext:
        if self._thread is None:
            self._running = True
            self._thread = threading.Thread(target=self._spin, name=self._thread_name, daemon=True)
            self._thread.start()
        return self

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=self.spin_timeout_s)

    def close(self) -> None:
        """Stop the thread, then the executor, destroy the nodes, shut the context down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=max(5.0, 5.0 * self.spin_timeout_s))
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.nodes.clear()
        self.rclpy.try_shutdown(context=self.context)
