"""Several valve nodes in one process: one ROS context (one DDS participant), one executor thread.

Like a component container: every valve is still its own
:class:`~valve_emulators.nodes.valve_node.ValveNode` (its namespace, its
parameters, its real-time thread, its own CAN endpoint on the HIL path),
started with exactly the ``--ros-args`` the rig's supervisor would give its
process. What the valves share is the participant and the executor thread,
which is what an idle node spends most of its overhead on.

The rig sessions use it where the CAN bus exists in one process only
(python-can's ``virtual`` bus on a host without vcan): the valve nodes and
the ECU emulator then live in this process, each valve still its own node.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

from .config import RigSpec

SWITCH_INTERVAL_S = 2e-4


class InProcessHost:
    """The valve nodes of ``rig`` in this process; ``extra_args`` per namespace (e.g. the CAN settings)."""

    def __init__(self, rig: RigSpec, extra_args: dict[str, list[str]] | None = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ..nodes.valve_node import ValveNode

        # a thread waiting for the GIL gets it within this (default 5 ms): the output and CAN threads
        # of every valve and the ECU share one interpreter here
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO,
                   domain_id=rig.ros_domain_id)
        self.nodes: dict[str, Any] = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        try:
            for inst in rig.valves:
                args = inst.ros_arguments() + list((extra_args or {}).get(inst.namespace, []))
                node = ValveNode(inst.valve, context=self.context, cli_args=args)
                self.nodes[inst.namespace] = node
                self.executor.add_node(node)
        except BaseException:
            self.stop()
            raise
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="valve-host-executor", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=1.0)

    def stop(self) -> None:
        self._running = False
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join(timeout=5.0)
        self.executor.shutdown()
        for node in self.nodes.values():
            node.destroy_node()
        self.nodes.clear()
        self._rclpy.try_shutdown(context=self.context)
