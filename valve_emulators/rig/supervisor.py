"""Start, watch, restart and stop a rig's node processes.

Every node runs in a process of its own, in a session of its own (a Ctrl-C
at the terminal reaches only the supervisor, which then stops the nodes in
order) and with ``PR_SET_PDEATHSIG`` set, so that even a supervisor killed
with SIGKILL leaves no orphan behind. A node that exits unexpectedly is
reported and restarted, at most ``max_restarts`` times within
``restart_window_s``; after that it stays down and is reported as failed.
Stopping sends SIGINT (rclpy's clean shutdown), then SIGTERM, then SIGKILL,
and finally removes the DDS shared-memory segments that killed processes
leave in /dev/shm (``fastdds shm clean``).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .config import RigSpec

_PR_SET_PDEATHSIG = 1


#: set by the supervisor in a child's environment: the pid the child must die with
PARENT_ENV = "VALVE_EMULATORS_SUPERVISOR_PID"


def die_with_supervisor() -> None:
    """In a supervised node, first thing in ``main``: SIGTERM when the supervisor dies.

    The child sets its own ``PR_SET_PDEATHSIG`` instead of a ``preexec_fn``: with one,
    ``subprocess`` must fork (copying the page tables of a supervisor that may host the
    CAN bridge, which stalls every thread of it for tens of ms at each restart); without,
    it vforks. A supervisor that died before this call is caught by the ppid check.
    """
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        return
    if os.getppid() != int(parent):
        os.kill(os.getpid(), signal.SIGTERM)


def executable(name: str) -> list[str]:
    """The console script ``name`` of this installation (what ``ros2 run`` runs).

    Without one (a source tree, a valve of your own registered without a
    script), a valve's node ``<valve>_node`` runs as the generic node module
    with the valve's name, any other node as its module.
    """
    script = Path(sys.executable).parent / name
    if script.exists():
        return [str(script)]
    found = shutil.which(name)
    if found:
        return [found]
    if (Path(__file__).resolve().parent.parent / "nodes" / f"{name}.py").exists() or not name.endswith("_node"):
        return [sys.executable, "-m", f"valve_emulators.nodes.{name}"]
    # the node process resolves the valve in its own registry (its environment may hold valves this one does not)
    return [sys.executable, "-m", "valve_emulators.nodes.valve_node", name.removesuffix("_node")]


@dataclass
class Child:
    """One supervised node process."""

    name: str  # fully qualified node name, e.g. /truck/primary/brake_valve
    argv: list[str]
    log_path: Path | None = None
    proc: subprocess.Popen | None = None
    state: str = "stopped"  # starting | running | restarting | failed | stopped
    starts: int = 0
    restarts: deque = field(default_factory=deque)
    last_exit: int | None = None
    started_at: float = 0.0
    namespace: str | None = None  # valve nodes: the instance namespace

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    @property
    def log(self) -> Path | None:
        return self.log_path

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> str:
        """What the process printed (its log file)."""
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""


def can_bus_of(rig: RigSpec) -> tuple[str, str, str]:
    """``(interface, channel, why)`` of the rig's CAN bus (``auto``: :func:`~..can.ecu.choose_bus`)."""
    from ..can.bus import UDP_LOOPBACK
    from ..can.ecu import choose_bus

    spec = rig.can_bridge
    if spec.interface == "auto":
        return choose_bus(spec.channel)
    if spec.interface == UDP_LOOPBACK:
        return (spec.interface, spec.channel, f"udp_loopback {spec.channel} (CAN frames as UDP multicast on this "
                                               f"host's loopback: between processes, no kernel CAN needed)")
    return spec.interface, spec.channel, f"{spec.interface} {spec.channel} (the rig file's)"


def in_node_namespaces(rig: RigSpec) -> list[str]:
    """The valve namespaces that are CAN endpoints of their own (path: in_node, in the mapping)."""
    spec = rig.can_bridge
    if not (spec.enabled and spec.path == "in_node"):
        return []
    from ..can.mapping import load as load_mapping

    mapped = {i.namespace for i in load_mapping(spec.mapping).instances}
    return [v.namespace for v in rig.valves if v.namespace in mapped]


@dataclass
class NodeProcessSpec:
    """One node process of a rig: what ``up`` starts and ``rig.launch.py`` launches."""

    name: str
    executable: str
    namespace: str | None
    ros_arguments: list[str]  # starting with --ros-args


def node_processes(rig: RigSpec) -> tuple[list[NodeProcessSpec], list[str]]:
    """The rig's node processes, and warnings.

    With ``can: {path: in_node}`` every valve node of the mapping gets the
    ``can_*`` parameters that make it its own CAN endpoint. That needs a bus
    that crosses processes (SocketCAN, a vendor adapter): on python-can's
    ``virtual`` bus (``auto`` on a host with neither the channel nor ``udp_loopback``) the nodes start
    without CAN, and a warning says so (``demo`` and ``bench`` then host the
    valve nodes and their ECU in one process instead: :class:`~.session.RigSession`).
    """
    warnings = []
    in_node = set(in_node_namespaces(rig))
    interface = channel = ""
    if in_node:
        interface, channel, why = can_bus_of(rig)
        if interface == "virtual":
            warnings.append(f"CAN: {why}; python-can's virtual bus does not cross processes, so the valve nodes "
                            f"start without their CAN endpoints (topics only). valve-emulators demo and bench host "
                            f"the valve nodes and an ECU in one process on it instead")
            in_node = set()
    out = []
    for inst in rig.valves:
        args = inst.ros_arguments()
        if inst.namespace in in_node:
            args += rig.can_bridge.node_arguments(inst.namespace, interface, channel)
        out.append(NodeProcessSpec(inst.node_name, inst.executable, inst.namespace, args))
    if rig.can_bridge.enabled and rig.can_bridge.path == "bridge":
        out.append(NodeProcessSpec("/can_bridge", "can_bridge_node", None, rig.can_bridge.ros_arguments()))
    return out, warnings


class Supervisor:
    """Run the processes of a :class:`~valve_emulators.rig.config.RigSpec` (see :func:`node_processes`)."""

    def __init__(self, rig: RigSpec, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.rig = rig
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        if rig.ros_domain_id is not None:
            self.env["ROS_DOMAIN_ID"] = str(rig.ros_domain_id)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.children: list[Child] = []
        specs, self.warnings = node_processes(rig)
        for spec in specs:
            log = log_dir / f"{spec.name.strip('/').replace('/', '.')}.log"
            self.children.append(Child(spec.name, executable(spec.executable) + spec.ros_arguments, log,
                                       namespace=spec.namespace))
        self.events: list[str] = list(self.warnings)
        #: called with the namespace of a valve node seen dead, before it is restarted
        #: (``up`` announces it to the CAN bridge: DiagnosticsMonitor.announce_down)
        self.on_down: Callable[[str], None] | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def _spawn(self, child: Child) -> None:
        log = open(child.log_path, "a") if child.log_path else subprocess.DEVNULL  # noqa: SIM115
        child.proc = subprocess.Popen(child.argv, env={**self.env, PARENT_ENV: str(os.getpid())}, stdout=log,
                                      stderr=subprocess.STDOUT, start_new_session=True)
        if log is not subprocess.DEVNULL:
            log.close()
        child.starts += 1
        child.started_at = time.monotonic()
        child.state = "running"

    def start(self) -> None:
        for child in self.children:
            self._spawn(child)
            self.events.append(f"started {child.name} (pid {child.pid})")

    def poll(self) -> list[str]:
        """Restart nodes that died (within the limit); returns what happened."""
        happened: list[str] = []
        now = time.monotonic()
        sup = self.rig.supervisor
        for child in self.children:
            if child.state != "running" or child.proc is None:
                continue
            rc = child.proc.poll()
            if rc is None:
                continue
            child.last_exit = rc
            if self.on_down is not None and child.namespace is not None:
                try:
                    self.on_down(child.namespace)
                except Exception as exc:  # never let a notification stop the supervision
                    happened.append(f"announcing {child.name} down failed: {exc}")
            while child.restarts and now - child.restarts[0] > sup.restart_window_s:
                child.restarts.popleft()
            how = f"signal {-rc}" if rc < 0 else f"exit code {rc}"
            if len(child.restarts) >= sup.max_restarts:
                child.state = "failed"
                happened.append(f"{child.name} died ({how}); {sup.max_restarts} restarts within "
                                f"{sup.restart_window_s:g} s already: left down, see {child.log_path}")
                continue
            child.restarts.append(now)
            self._spawn(child)
            happened.append(f"{child.name} died ({how}); restarted (pid {child.pid}, "
                            f"restart {len(child.restarts)}/{sup.max_restarts})")
        self.events += happened
        return happened

    def stop(self) -> None:
        """SIGINT, then SIGTERM, then SIGKILL; then clean DDS shared memory."""
        timeout = self.rig.supervisor.stop_timeout_s
        live = [c for c in self.children if c.running()]
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            for c in live:
                try:
                    c.proc.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while live and time.monotonic() < deadline:
                live = [c for c in live if c.running()]
                time.sleep(0.05)
            if not live:
                break
        for c in self.children:
            if c.proc is not None:
                c.proc.poll()
                c.last_exit = c.proc.returncode
            c.state = "stopped"
        clean_shared_memory()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to one node (fault injection)."""
        for c in self.children:
            if c.name == name and c.proc is not None:
                c.proc.send_signal(sig)
                return
        raise KeyError(name)

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.running()]


def clean_shared_memory() -> None:
    """Remove Fast DDS shared-memory segments whose owners are gone."""
    tool = Path(sys.executable).parent / "fastdds"
    cmd = [str(tool)] if tool.exists() else ([shutil.which("fastdds")] if shutil.which("fastdds") else None)
    if cmd is None:
        return
    try:
        subprocess.run(cmd + ["shm", "clean"], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        pass
