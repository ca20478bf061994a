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
from typing import Any

from .config import RigSpec

SWITCH_INTERVAL_S = 2e-4


class InProcessHost:
    """The valve nodes of ``rig`` in this process; ``extra_args`` per namespace (e.g. the CAN settings)."""

    def __init__(self, rig: RigSpec, extra_args: dict[str, list[str]] | None = None) -> None:
        from ..nodes.valve_node import ValveNode
        from ..spun import SpunContext

        # a thread waiting for the GIL gets it within this (default 5 ms): the output and CAN threads
        # of every valve and the ECU share one interpreter here
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._spun = SpunContext(domain_id=rig.ros_domain_id, spin_timeout_s=1.0, thread_name="valve-host-executor")
        self.context = self._spun.context
        self.executor = self._spun.executor
        self.nodes: dict[str, Any] = {}
        try:
            for inst in rig.valves:
                args = inst.ros_arguments() + list((extra_args or {}).get(inst.namespace, []))
                self.nodes[inst.namespace] = self._spun.add(ValveNode(inst.valve, context=self.context, cli_args=args))
        except BaseException:
            self.stop()
            raise
        self._spun.start()

    def stop(self) -> None:
        self._spun.close()
        self.nodes.clear()
