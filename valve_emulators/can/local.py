"""Valve runtimes on a CAN bus without a ROS hop: the HIL path, and the bridge without ROS.

:func:`connect_runtime` joins one :class:`~valve_emulators.runtime.ValveRuntime`
to one instance of a :class:`~.bridge.CanBridge` endpoint: accepted command
frames go straight into the runtime's inbox with their receive timestamps
(the edge lands inside the tick it arrived in), and every status frame is
sent by the runtime's real-time loop at the end of the tick it describes
(:mod:`.compiled`) or, where the loop cannot, updated from the output thread
once per status cycle, on grid ticks. A valve node with a CAN interface
does exactly this for its own instance (:mod:`valve_emulators.nodes.valve_node`).

:class:`LocalRig` runs a runtime for every instance of a mapping whose valve
is registered, and one endpoint between them and the bus, without ROS:
``valve-emulators ecu --local`` and the tests use it; on the python-can
``virtual`` interface it needs no kernel CAN at all (the ECU must then be in
the same process).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

from ..models import VALVES, create
from ..runtime import ValveRuntime
from . import compiled
from .bridge import CanBridge, failsafe_period_s
from .mapping import BridgeConfig, InstanceConfig
from .mapping import load as load_mapping

#: how often the endpoint's view of a status frame the real-time loop sends is refreshed (Hz; at least
#: four times per output timeout)
VIEW_RATE_HZ = 20.0


class RuntimeLink:
    """:class:`~.bridge.ValveLink` into in-process runtimes, by namespace: every frame, at its receive time."""

    coalesce = False

    def __init__(self, runtimes: Mapping[str, ValveRuntime]) -> None:
        self.runtimes = dict(runtimes)
        self.rejected: dict[str, str] = {}

    def publish_command(self, instance: InstanceConfig, values: Mapping[str, float], t_recv_ns: int) -> None:
        rt = self.runtimes.get(instance.namespace)
        if rt is None:
            return
        for name, value in values.items():
            reason = rt.submit_ns(name, value, t_recv_ns)
            if reason is not None:
                self.rejected[instance.namespace] = reason


def transmit_mode(interface: str) -> str:
    """``periodic`` where the kernel's broadcast manager sends (SocketCAN), else ``direct``.

    Without a broadcast manager a cyclic task is a Python thread; the
    runtime's real-time thread, which updates the frame every cycle anyway,
    sends it itself instead (one thread fewer, the data never older than the
    newest tick).
    """
    return "periodic" if interface == "socketcan" else "direct"


def status_alignment_s(rate_hz: float) -> float:
    """Start the broadcast manager's cycle one tick after the first update (see :class:`~.bridge.CanBridge`)."""
    return 1.0 / rate_hz


def connect_runtime(bridge: CanBridge, namespace: str, runtime: ValveRuntime, *, from_loop: bool = True,
                    receive_in_loop: bool = True) -> list[str]:
    """Status frames of ``namespace`` from ``runtime``, one output-thread sink per frame; its commands into it.

    With ``receive_in_loop`` the command frame, where the loop can check it
    (:func:`.compiled.command_unsupported`), is described to the runtime's
    receiver: if this endpoint serves this runtime alone and the bus is a
    socket, the real-time loop reads and applies it itself
    (:meth:`.bridge.CanBridge.receive_in_loop`); else the endpoint's receive
    thread puts it into the runtime's inbox.

    With ``from_loop`` every frame the compiled loop can pack
    (:func:`.compiled.unsupported`) is sent by the real-time loop itself at
    the end of the tick it describes, where the bus is a socket the loop can
    write (``udp_loopback``); the sink then only keeps the endpoint's
    view (flags, Stale, counts) at :data:`VIEW_RATE_HZ` (at the frame's cycle
    it cost a 1 kHz node more than its real-time thread: docs/realtime.md).
    Elsewhere the sink sends it at the frame's cycle.

    Returns warnings (a status cycle that is not a whole number of ticks
    drifts against the broadcast manager's cycle).
    """
    inst = bridge.config.instance(namespace)
    names = runtime.model.output_names()
    missing = sorted(set(inst.status_topics) - set(names))
    if missing:
        raise ValueError(f"{namespace}: the {inst.valve} model has no outputs {missing}")
    warnings = []
    for frame in inst.statuses:
        topics = [s.topic for s in frame.signals]
        index = [(names.index(t), t) for t in topics]
        ticks = frame.cycle_s * runtime.rate_hz
        if abs(ticks - round(ticks)) > 1e-6 or round(ticks) < 1:
            warnings.append(f"{namespace} {frame.name}: cycle {frame.cycle_s * 1e3:g} ms is not a whole number "
                            f"of {1e3 / runtime.rate_hz:g} ms ticks; its data will be up to a cycle older")

        def sink(t: float, y: Any, ns: str = inst.namespace, index: list = index) -> None:
            bridge.update_outputs(ns, {topic: float(y[i]) for i, topic in index},
                                  age_s=_age(runtime, t))

        handle = runtime.add_sink(1.0 / frame.cycle_s, sink, f"CAN {frame.name}")
        if from_loop and compiled.unsupported(frame) is None:
            row = runtime.add_frame(1.0 / frame.cycle_s)
            compiled.describe(runtime.transmitter, row, frame, dict((t, i) for i, t in index))

            # while the loop sends the frame the sink only keeps the endpoint's view (Stale, counts, the
            # values for a hand-over): a few times per output timeout, not at the frame's cycle
            view = min(1.0 / frame.cycle_s, max(VIEW_RATE_HZ, 4.0 / inst.output_timeout_s))

            def on_armed(armed: bool, handle: Any = handle, rate: float = 1.0 / frame.cycle_s,
                         view: float = view) -> None:
                runtime.set_sink_rate(handle, view if armed else rate)

            bridge.send_from_loop(namespace, frame.name, runtime.transmitter, row, on_armed=on_armed)
    command = inst.command
    inputs_named = {s.topic for s in command.signals} <= set(runtime.model.input_names())
    if receive_in_loop and inputs_named and compiled.command_unsupported(command) is None:
        model = runtime.model
        row = runtime.add_command_frame()
        inputs = {n: i for i, n in enumerate(model.input_names())}
        bounds = {s.name: (float(s.minimum), float(s.maximum)) for s in model.inputs}
        compiled.describe_command(runtime.receiver, row, command, inputs, bounds, inst.fail_safe,
                                  inst.command_timeout_s, failsafe_period_s(command))
        bridge.receive_in_loop(namespace, runtime.receiver, row)
    return warnings


def _age(runtime: ValveRuntime, model_time: float) -> float:
    age = time.monotonic() - runtime.wall_time(model_time)
    return age if math.isfinite(age) else 0.0


class LocalRig:
    """Valve runtimes + one CAN endpoint on one bus, in this process.

    Instances whose valve is not registered (not on this branch) are left
    out and listed in :attr:`skipped`. Rates: each valve's parameter file,
    unless ``rate_hz``/``publish_rate_hz`` (all) or ``node_settings``
    (``{namespace: {"rate_hz": .., "publish_rate_hz": ..}}``) say otherwise.
    """

    def __init__(
        self,
        config: BridgeConfig | None = None,
        *,
        interface: str = "virtual",
        channel: str = "valve_emulators",
        namespaces: list[str] | None = None,
        rate_hz: float | None = None,
        publish_rate_hz: float | None = None,
        bus_kwargs: Mapping[str, Any] | None = None,
        node_settings: Mapping[str, Mapping[str, float]] | None = None,
    ) -> None:
        config = (config or load_mapping()).select(namespaces)
        self.skipped = [i.namespace for i in config.instances if i.valve not in VALVES]
        kept = [i.namespace for i in config.instances if i.valve in VALVES]
        if not kept:
            raise ValueError(f"no instance with a registered valve (registered: {', '.join(sorted(VALVES))})")
        self.config = config.select(kept)
        self.runtimes: dict[str, ValveRuntime] = {}
        for inst in self.config.instances:
            model = create(inst.valve)
            nd = model.node_defaults
            own = dict((node_settings or {}).get(inst.namespace, {}))
            rate = own.get("rate_hz") or rate_hz or model.node_rate_hz
            pub = (own.get("publish_rate_hz") or publish_rate_hz
                   or (nd["publish_rate_hz"].value if "publish_rate_hz" in nd else rate))
            timeout = nd["input_timeout_s"].value if "input_timeout_s" in nd else 0.5
            self.runtimes[inst.namespace] = ValveRuntime(model, rate_hz=float(rate),
                                                         publish_rate_hz=min(float(pub), float(rate)),
                                                         input_timeout_s=float(timeout))
        self.link = RuntimeLink(self.runtimes)
        fastest = max(rt.rate_hz for rt in self.runtimes.values())
        self.bridge = CanBridge(self.config, self.link, interface=interface, channel=channel, bus_kwargs=bus_kwargs,
                                transmit=transmit_mode(interface), align_status_s=status_alignment_s(fastest))
        self.warnings: list[str] = []
        for ns, rt in self.runtimes.items():
            self.warnings += connect_runtime(self.bridge, ns, rt)
        self.interface = interface
        self.channel = channel

    def start(self) -> LocalRig:
        for rt in self.runtimes.values():
            rt.start()
        self.bridge.start()
        return self

    def stop(self) -> None:
        self.bridge.stop()
        for rt in self.runtimes.values():
            rt.stop()

    def __enter__(self) -> LocalRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
