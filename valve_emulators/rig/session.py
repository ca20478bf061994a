"""One way to run a rig (and drive it over CAN): :class:`RigSession`.

``demo``, ``bench soak``, ``bench can`` and the testing kit's ``start_rig``
run a rig this way::

    with RigSession(load_rig("rig_default.yaml"), Path("logs")) as rig:
        print(rig.description)
        ecu = rig.open_ecu()                       # an ECU on the rig's bus (closed with the rig)
        ecu.start()
        rig.wait_live(ecu, timeout=300.0)

Where it runs (printed as :attr:`description`):

* the rig's bus crosses processes (SocketCAN ``vcan0``, a vendor adapter):
  every valve node is a supervised process, as ``valve-emulators up`` runs
  it; with ``path: in_node`` each is its own CAN endpoint; with ``path:
  bridge`` a ``can_bridge_node`` process serves them;
* ``udp_loopback`` (:mod:`~valve_emulators.can.udp`, no kernel CAN needed):
  the same processes as on SocketCAN, the frames UDP multicast on loopback;
* python-can's ``virtual`` bus (no kernel CAN here): it exists in one process
  only, so the valve nodes run in this process
  (:class:`~.host.InProcessHost`: one ROS context, each valve still its own
  node and, on ``in_node``, its own CAN endpoint on that bus); on ``bridge``
  the nodes stay processes and the bridge node runs in a thread here.

A rig without a CAN bus (``can:`` off: the testing kit, ``demo --via topics``)
runs its valve nodes the same way, as supervised processes (``host="processes"``,
the default) or in this process (``host="one_process"``), and talks to them
over ROS topics only.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from ..process import restore_scheduling
from .config import RigSpec
from .supervisor import Supervisor, can_bus_of, in_node_namespaces

#: what ``bus=`` (``--bus`` of demo and bench) may say: the rig file's choice (``auto``: SocketCAN
#: if its channel exists, else ``udp_loopback``, else python-can's virtual bus) or one of these
BUS_CHOICES = ("auto", "socketcan", "udp_loopback", "virtual")


def add_bus_option(parser: Any) -> None:
    """``--bus`` (an argparse parser's), as ``demo``, ``bench can`` and ``bench soak`` take it."""
    parser.add_argument("--bus", choices=BUS_CHOICES, default=None,
                        help="the CAN bus instead of the rig file's (auto: SocketCAN vcan0 if present, else "
                        "udp_loopback, else the python-can virtual bus); udp_loopback: every valve node its "
                        "own process, the frames UDP multicast on this host's loopback (no kernel CAN needed); "
                        "virtual: every node in this process")


class RigSession:
    """Start, watch and stop a rig and its CAN bus (see the module docstring)."""

    def __init__(self, rig: RigSpec, log_dir: Path, *, host: str = "auto", bus: str | None = None,
                 monitor: bool = True) -> None:
        if host not in ("auto", "processes", "one_process"):
            raise ValueError(f"host must be auto, processes or one_process, got {host!r}")
        self.rig = rig
        self.log_dir = Path(log_dir)
        #: False: the rig has no CAN bus (ROS topics only; no ECU, no :meth:`wait_live`)
        self.can = rig.can_bridge.enabled
        self.supervisor: Supervisor | None = None
        self.host: Any = None
        self.bridge_thread: Any = None
        #: the ``/diagnostics`` listener (:class:`~.status.DiagnosticsMonitor`) while started (``monitor=True``)
        self.monitor: Any = None
        self._want_monitor = monitor
        self._ecu: Any = None
        self._moved_threads: list[tuple[int, int, int]] = []  # open_ecu's, put back by stop
        n = len(rig.valves)
        if not self.can:
            if bus is not None:
                raise ValueError(f"{rig.name}: --bus needs a rig with a CAN bus (can: in the rig file)")
            self.interface = self.channel = self.path = self.config = None
            self.bus_why = "no CAN bus"
            self.one_process = host == "one_process"
            where = "in this process (one ROS context)" if self.one_process else "processes"
            self.description = f"{n} valve nodes {where}, ROS topics only (no CAN bus)"
            return
        if bus is not None:  # replaces the rig file's can: interface (BUS_CHOICES)
            if bus not in BUS_CHOICES:
                raise ValueError(f"bus must be one of {', '.join(BUS_CHOICES)}, got {bus!r}")
            rig.can_bridge.interface = bus
        from ..can.mapping import load as load_mapping

        self.interface, self.channel, self.bus_why = can_bus_of(rig)
        full = load_mapping(rig.can_bridge.mapping)
        mapped = {i.namespace for i in full.instances}
        self.config = full.select([v.namespace for v in rig.valves if v.namespace in mapped])
        self.path = rig.can_bridge.path
        one_process = host == "one_process" or (host == "auto" and self.interface == "virtual"
                                                and self.path == "in_node")
        self.one_process = one_process
        if one_process:
            self.description = (f"{n} valve nodes in this process (one ROS context), each its own CAN endpoint "
                                f"on {self.bus_why}")
        elif self.path == "in_node":
            self.description = f"{n} valve node processes, each its own CAN endpoint on {self.bus_why}"
        else:
            where = "a thread of this process" if self.interface == "virtual" else "a process"
            self.description = (f"{n} valve node processes behind can_bridge_node in {where} (ROS topics) "
                                f"on {self.bus_why}")

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> RigSession:
        from .status import DiagnosticsMonitor

        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            if self.one_process:
                from .host import InProcessHost

                extra = {ns: self.rig.can_bridge.node_arguments(ns, self.interface, self.channel)
                         for ns in in_node_namespaces(self.rig)} if self.can else {}
                self.host = InProcessHost(self.rig, extra)
            else:
                rig = self.rig
                if self.path == "bridge":
                    rig.can_bridge.interface, rig.can_bridge.channel = self.interface, self.channel
                    rig.can_bridge.extra = {**rig.can_bridge.extra,
                                            "namespaces": [i.namespace for i in self.config.instances]}
                    rig.can_bridge.enabled = self.interface != "virtual"  # virtual: the bridge runs here
                self.supervisor = Supervisor(rig, self.log_dir)
                self.supervisor.start()
                if self.path == "bridge" and self.interface == "virtual":
                    from ..nodes.can_bridge_node import BridgeThread

                    self.bridge_thread = BridgeThread(interface=self.interface, channel=self.channel,
                                                      mapping_file=str(self.config.path),
                                                      namespaces=[i.namespace for i in self.config.instances])
            if self._want_monitor:
                self.monitor = DiagnosticsMonitor(f"rig_session_{os.getpid()}")
            if self.supervisor is not None and self.monitor is not None:
                self.supervisor.on_down = self.monitor.announce_down
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Stop the ECU (:meth:`open_ecu`), its bus, the monitor, the nodes."""
        ecu, self._ecu = self._ecu, None
        if ecu is not None:
            ecu.close()
            ecu.bus.shutdown()
        restore_scheduling(self._moved_threads)
        self._moved_threads = []
        if self.monitor is not None:
            self.monitor.close()
            self.monitor = None
        if self.bridge_thread is not None:
            self.bridge_thread.stop()
            self.bridge_thread = None
        if self.host is not None:
            self.host.stop()
            self.host = None
        if self.supervisor is not None:
            self.supervisor.stop()
            self.supervisor = None

    def __enter__(self) -> RigSession:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- use -------------------------------------------------------------------------------
    def open_bus(self, **kwargs: Any) -> Any:
        """A python-can bus on the rig's CAN bus (for an ECU); the caller shuts it down."""
        from ..can.bus import open_python_can_bus

        self._need_can("open_bus")
        return open_python_can_bus(self.interface, self.channel, **kwargs)

    def open_ecu(self, **ecu_options: Any) -> Any:
        """An :class:`~valve_emulators.can.ecu.EcuEmulator` for the rig's instances on the rig's bus
        (``ecu_options``: ``history``, ``record``); :meth:`stop` closes it and its bus.

        Its sending thread runs at :meth:`ecu_priority` (a real ECU does not share the valves' CPU), and
        this process hands the GIL over within 0.2 ms (the ECU's receive thread decodes every status
        frame), as a valve node's does; the process's other Python threads (this one, the diagnostics
        monitor, valve nodes hosted here) run at ``SCHED_FIFO`` 5 below the ECU until :meth:`stop`, so none
        of them holds the GIL while starved (:func:`~valve_emulators.process.fifo_python_threads`).
        """
        from ..can.ecu import EcuEmulator
        from ..process import feeder_priority, fifo_python_threads
        from .host import SWITCH_INTERVAL_S

        self._need_can("open_ecu")
        options = {"realtime_priority": self.ecu_priority(), **ecu_options}
        if options["realtime_priority"] > 0:
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._ecu = EcuEmulator(self.open_bus(), self.config, **options)
        self._moved_threads += fifo_python_threads(feeder_priority(options["realtime_priority"], 5))
        return self._ecu

    def ecu_priority(self) -> int:
        """5 below the lowest real-time priority of the rig's valve nodes (below their feeders); 0 if any
        runs at normal priority."""
        from ..process import feeder_priority

        prios = [int(v.settings.get("realtime_priority", 0) or 0) for v in self.rig.valves]
        return feeder_priority(min(prios), 5) if prios else 0

    def poll(self) -> list[str]:
        """Supervisor events (restarts, deaths); none in one process."""
        return self.supervisor.poll() if self.supervisor is not None else []

    def wait_live(self, ecu: Any, timeout: float) -> None:
        """Until every instance's status frames arrive without Stale and Fault (RuntimeError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        names = [i.namespace for i in self.config.instances]
        while True:
            missing = [ns for ns in names if (r := ecu.latest(ns)) is None or r.stale or r.fault]
            if not missing:
                return
            for event in self.poll():
                print(event, flush=True)
            if time.monotonic() > deadline:
                raise RuntimeError(f"no live status frames within {timeout:g} s from {', '.join(missing)}; "
                                   f"see the logs in {self.log_dir}")
            time.sleep(0.05)

    def _need_can(self, what: str) -> None:
        if not self.can:
            raise RuntimeError(f"{self.rig.name}: {what} needs a rig with a CAN bus (this one is ROS topics only)")

    def child(self, namespace: str) -> Any:
        """The supervised process (:class:`~.supervisor.Child`) of the valve node in ``namespace``; None in
        this process."""
        for child in self.supervisor.children if self.supervisor else []:
            if child.namespace == namespace:
                return child
        return None

    def node_names(self) -> list[str]:
        return [v.node_name for v in self.rig.valves]

    def pid_of(self, node_name: str) -> int | None:
        """The process of a valve node (this process when hosted here)."""
        if self.host is not None:
            return os.getpid()
        for child in self.supervisor.children if self.supervisor else []:
            if child.name == node_name:
                return child.pid
        return None

    def restarts(self, node_name: str) -> int:
        for child in self.supervisor.children if self.supervisor else []:
            if child.name == node_name:
                return len(child.restarts) + (1 if child.state == "failed" else 0)
        return 0
