"""``valve-emulators demo``: the emulators running as a bench would run them.

Each valve runs as its own node process (exactly what ``ros2 run
valve_emulators <valve>_node`` starts). By default a scripted ECU in this
process sends the command frames of ``config/valve_emulators.dbc`` over CAN
(SocketCAN ``vcan0`` if present, else python-can's virtual bus) through the
CAN bridge and records the status frames; with ``via="topics"`` it
publishes the commands on the valves' ROS topics and records what they
publish. With ``--in-process`` the same script drives
:class:`~valve_emulators.runtime.ValveRuntime` objects directly, without ROS.
A live one-line status is printed; at the end a CSV per valve and one PNG
are written and their paths printed.

A valve joins the demo with a :class:`Script` named ``SCRIPT`` in its package's
``demo`` module (``valve_emulators/valves/<valve>/demo.py``); :func:`scripts` finds them.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .models import create
from .simulate import COMMAND_PREFIX, signal_units, write_csv


@dataclass
class Display:
    """How one signal is shown to a person (conversion at the edge only)."""

    signal: str
    label: str
    unit: str
    scale: float = 1.0
    offset: float = 0.0

    def __call__(self, si_value: float) -> float:
        return (si_value - self.offset) / self.scale


@dataclass
class Script:
    """A scripted driver for one valve: commands as functions of time."""

    valve: str
    duration: float
    commands: Callable[[float], dict[str, float]]
    shown: list[Display] = field(default_factory=list)
    description: str = ""
    #: how often the driver samples ``commands``; a command is published when
    #: it changes and otherwise every ``keepalive_s`` (the nodes' watchdogs)
    command_rate_hz: float = 100.0
    keepalive_s: float = 0.02
    #: time window of the PNG (None: the whole run)
    plot_window: tuple[float, float] | None = None


def scripts() -> dict[str, Script]:
    """valve name -> its demo script, for every registered valve that has one (registry order)."""
    from .valves import registered

    out = {}
    for name, valve in registered().items():
        script = valve.demo_script()
        if script is not None:
            out[name] = script
    return out


class _Recorder:
    def __init__(self, script: Script, model_inputs: list[str], model_outputs: list[str],
                 units: dict[str, str] | None = None) -> None:
        self.script = script
        self.inputs = model_inputs
        self.outputs = model_outputs
        #: column -> unit of the CSV's units line (the valve model's signals, :func:`.simulate.signal_units`)
        self.units = units if units is not None else signal_units(create(script.valve))
        self.rows: list[list[float]] = []
        self._last = -math.inf
        self.namespace: str | None = None  # the rig instance (CAN demo)

    def add(self, t: float, commands: dict[str, float], outputs: dict[str, float]) -> None:
        if t - self._last < 1.0 / self.script.command_rate_hz:
            return
        self._last = t
        row = [t] + [commands.get(n, math.nan) for n in self.inputs] + [outputs.get(n, math.nan) for n in self.outputs]
        self.rows.append(row)

    def write_csv(self, path: Path) -> None:
        """``simulate``'s CSV format: ``time``, ``command_<input>`` per input, the outputs; the units line."""
        names = [COMMAND_PREFIX + n for n in self.inputs] + self.outputs
        rows = np.array(self.rows, dtype=np.float64).reshape(len(self.rows), 1 + len(names))
        write_csv(path, rows[:, 0], names, rows[:, 1:], self.units)

    def column(self, name: str) -> np.ndarray:
        names = ["time"] + self.inputs + self.outputs
        arr = np.array(self.rows, dtype=float) if self.rows else np.zeros((0, len(names)))
        return arr[:, names.index(name)]


class LiveLine:
    """The demo's live status: one line rewritten in place on a terminal, whole lines elsewhere.

    On a terminal (``stream.isatty()``) every ``tty_period_s`` with a carriage
    return; otherwise (a pipe, a log file, CI) a plain line every
    ``plain_period_s``, so a log holds readable lines rather than one long
    line of carriage returns.
    """

    def __init__(self, stream: TextIO | None = None, *, tty_period_s: float = 0.2,
                 plain_period_s: float = 5.0) -> None:
        self.stream = stream if stream is not None else sys.stdout
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty()) if isatty is not None else False
        self.period_s = tty_period_s if self.tty else plain_period_s
        self._last = -math.inf
        self._open = False  # a terminal line not yet ended

    def due(self, t: float) -> bool:
        return t - self._last >= self.period_s

    def show(self, t: float, total: float, parts: list[str]) -> None:
        line = f"[{t:5.1f}/{total:.0f} s] " + " | ".join(parts)
        if self.tty:
            self.stream.write("\r" + line + " " * 4)
            self._open = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self._last = t

    def message(self, text: str) -> None:
        """A line of its own (an event) between status lines."""
        self.stream.write(("\n" if self._open else "") + text + "\n")
        self.stream.flush()
        self._open = False

    def end(self) -> None:
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def _show(script: Script, values: dict[str, float]) -> str:
    bits = []
    for d in script.shown:
        v = values.get(d.signal, math.nan)
        bits.append(f"{d.label} {d(v):7.3f} {d.unit}")
    return f"{script.valve}: " + "  ".join(bits)


def plot(recorders: list[_Recorder], path: Path) -> None:
    """Write :func:`figure` of ``recorders`` to the PNG ``path``."""
    import matplotlib.pyplot as plt

    fig = figure(recorders)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure(recorders: list[_Recorder]) -> Any:
    """One axis per quantity (each labelled with its unit, with a legend), the axes of a valve stacked on one
    time axis, the valves one below the other (a matplotlib Figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(rec, [d for d in rec.script.shown if d.signal in rec.outputs or d.signal in rec.inputs])
              for rec in recorders]
    rows = sum(max(len(shown), 1) for _, shown in panels)
    fig, axes = plt.subplots(rows, 1, figsize=(10, 1.9 * rows + 0.6), squeeze=False)
    row = 0
    for k, (rec, shown) in enumerate(panels):
        t = rec.column("time")
        window = rec.script.plot_window
        sel = (t >= window[0]) & (t <= window[1]) if window else np.ones(len(t), dtype=bool)
        own = axes[row:row + max(len(shown), 1), 0]
        row += len(own)
        for i, (ax, d) in enumerate(zip(own, shown)):
            kind = "command" if d.signal in rec.inputs else "output"
            ax.plot(t[sel], d(rec.column(d.signal))[sel], color=f"C{(2 * k + i) % 10}",
                    label=f"{d.label}: {kind} {d.signal} [{d.unit}]")
            ax.set_ylabel(f"{d.label} [{d.unit}]")
            ax.legend(loc="upper right", fontsize=8)
            ax.grid(True, alpha=0.3)
            if i:
                ax.sharex(own[0])
            if i < len(shown) - 1:
                ax.tick_params(labelbottom=False)  # the valve's time axis is labelled once, at its bottom
        where = f" (shown: {window[0]:g}-{window[1]:g} s)" if window else ""
        who = f"{rec.namespace} ({rec.script.valve})" if rec.namespace else rec.script.valve
        own[0].set_title(f"{who}: {rec.script.description}{where}", fontsize=9)
        own[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def _due(sent: dict, valve: str, name: str, value: float, t: float, keepalive: float) -> bool:
    """Publish a command when it changes, else every ``keepalive`` seconds."""
    last = sent.get((valve, name))
    if last is None or last[1] != value or t - last[0] >= keepalive:
        sent[(valve, name)] = (t, value)
        return True
    return False


def _run_in_process(scripts: list[Script], duration: float, tick: float) -> list[_Recorder]:
    from .runtime import ValveRuntime

    runtimes = []
    for s in scripts:
        model = create(s.valve)
        nd = model.node_defaults
        rt = ValveRuntime(model, rate_hz=float(nd["rate_hz"].value), publish_rate_hz=float(nd["publish_rate_hz"].value),
                          input_timeout_s=float(nd["input_timeout_s"].value))
        runtimes.append(rt)
    recs = [_Recorder(s, rt.model.input_names(), rt.model.output_names()) for s, rt in zip(scripts, runtimes)]
    for rt in runtimes:
        rt.start()
    t0 = time.monotonic()
    live = LiveLine()
    sent: dict = {}
    try:
        while (t := time.monotonic() - t0) < duration:
            parts = []
            for s, rt, rec in zip(scripts, runtimes, recs):
                cmds = s.commands(t)
                for name, value in cmds.items():
                    if _due(sent, s.valve, name, value, t, s.keepalive_s):
                        rt.submit(name, value)
                outs = rt.outputs()
                rec.add(t, cmds, outs)
                parts.append(_show(s, {**cmds, **outs}) + f"  {rt.ticks / max(t, 1e-3):.0f} Hz")
            if t > 0.2 and live.due(t):
                live.show(t, duration, parts)
            time.sleep(max(0.0, tick - (time.monotonic() - t0 - t)))
    finally:
        for rt in runtimes:
            rt.stop()
    live.end()
    return recs


def _run_processes(scripts: list[Script], duration: float, tick: float, log_dir: Path) -> list[_Recorder]:
    """``--via topics``: one node process per valve in the root namespace (as ``ros2 run valve_emulators
    <valve>_node``), no CAN bus, driven over the valves' topics."""
    from .rig.config import BridgeSpec, RigSpec, SupervisorSpec, ValveInstance
    from .rig.session import RigSession

    rig = RigSpec("demo_topics", None, [ValveInstance(s.valve, "/") for s in scripts], BridgeSpec(), SupervisorSpec())
    session = RigSession(rig, log_dir).start()
    try:
        return _drive_over_topics(session, scripts, duration, tick, log_dir)
    finally:
        session.stop()


def _drive_over_topics(session: Any, scripts: list[Script], duration: float, tick: float,
                       log_dir: Path) -> list[_Recorder]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import FluidPressure

    from .nodes.messages import message_type, scalar_message

    rclpy.init()
    node = rclpy.create_node("valve_emulators_demo")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    latest: dict[str, dict[str, float]] = {s.valve: {} for s in scripts}
    pubs: dict[str, dict[str, tuple]] = {}
    recs = []
    for s in scripts:
        model = create(s.valve)
        recs.append(_Recorder(s, model.input_names(), model.output_names()))
        pubs[s.valve] = {}
        for sig in model.inputs:
            mt = message_type(sig)
            pubs[s.valve][sig.name] = (node.create_publisher(mt, sig.name, 10), mt)
        for sig in model.outputs:
            mt = message_type(sig)

            def cb(msg: object, valve: str = s.valve, name: str = sig.name, mt: type = mt) -> None:
                latest[valve][name] = msg.fluid_pressure if mt is FluidPressure else msg.data

            node.create_subscription(mt, sig.name, cb, 1)  # only the newest value matters

    try:
        print("waiting for the valve nodes (ROS discovery) ...", flush=True)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            ready = all(p.get_subscription_count() > 0 for s in scripts for p, _ in pubs[s.valve].values()
                        if p.topic_name.rsplit("/", 1)[-1] in s.commands(0.0))
            if ready and all(latest[s.valve] for s in scripts):
                break
            for child in session.supervisor.children:
                if not child.running():
                    raise RuntimeError(f"{child.name} exited with {child.proc.returncode}; see {child.log_path}")
        else:
            raise RuntimeError(f"valve nodes not discovered within 60 s; see the logs in {log_dir}")
        t0 = time.monotonic()
        live = LiveLine()
        sent: dict = {}
        while (t := time.monotonic() - t0) < duration:
            parts = []
            for s, rec in zip(scripts, recs):
                cmds = s.commands(t)
                for name, value in cmds.items():
                    if not _due(sent, s.valve, name, value, t, s.keepalive_s):
                        continue
                    pub, mt = pubs[s.valve][name]
                    pub.publish(scalar_message(mt, value))
                rec.add(t, cmds, latest[s.valve])
                rate = session.monitor.get(f"/{s.valve}").values.get("tick_rate_achieved_hz", "?")
                parts.append(_show(s, {**cmds, **latest[s.valve]}) + f"  {rate} Hz")
            if live.due(t):
                live.show(t, duration, parts)
            end = t0 + t + tick
            while (rem := end - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=rem)
        live.end()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return recs


@dataclass
class CanRun:
    """What a demo over CAN recorded: per instance, the frames the ECU sent and received."""

    recorders: list[_Recorder]
    description: str
    sent: dict[str, list[tuple[float, bytes]]]
    statuses: dict[str, list[tuple[float, dict[str, float]]]]
    config: object  # the BridgeConfig of the rig's instances
    rig: object  # the RigSpec
    #: per instance, the wall-clock instant of its node's grid index 0 (its diagnostics), None if unknown
    grids: dict[str, float | None] = field(default_factory=dict)


def _run_over_can(scripts: list[Script], duration: float, tick: float, log_dir: Path,
                  rig_file: str = "rig_default.yaml", can_log: Path | None = None, bus: str | None = None) -> CanRun:
    """The rig of ``rig_file`` (default: ``config/rig_default.yaml``), driven over CAN.

    Every instance of a valve in ``scripts`` is driven by that valve's script
    from an ECU emulator in this process; the rig runs as
    :class:`~.rig.session.RigSession` runs it (with SocketCAN: node processes,
    each its own CAN endpoint; on python-can's virtual bus: the nodes in this
    process). The recorded outputs are what the status frames carry (DBC
    scaling and all); every frame sent and received is kept for ``--check``.
    """
    from .rig.config import load_rig
    from .rig.session import RigSession

    rig = load_rig(rig_file)
    by_valve = {s.valve: s for s in scripts}
    rig.valves = [inst for inst in rig.valves if inst.valve in by_valve]
    missing = sorted(set(by_valve) - {inst.valve for inst in rig.valves})
    if missing:
        raise RuntimeError(f"{rig_file}: the rig has no {', '.join(missing)}")
    if not rig.can_bridge.enabled:
        raise RuntimeError(f"{rig_file}: the rig has no CAN bus")
    session = RigSession(rig, log_dir, bus=bus)
    print(f"CAN: {session.description}", flush=True)
    print(f"rig {rig_file}: " + ", ".join(f"{inst.namespace} ({inst.valve})" for inst in rig.valves), flush=True)
    live = LiveLine()
    recorder = None
    try:
        session.start()
        if can_log is not None:  # every frame on the bus, from a bus of its own (candump's view)
            from .can.logs import BusRecorder

            recorder = BusRecorder(can_log, session.interface, session.channel)
        ecu = session.open_ecu(record=True)
        config = session.config
        recs = []
        for inst in rig.valves:
            cfg = config.instance(inst.namespace)
            rec = _Recorder(by_valve[inst.valve], cfg.command_topics, cfg.status_topics)
            rec.namespace = inst.namespace
            recs.append(rec)
            ecu.set_values(inst.namespace, rec.script.commands(0.0))
        ecu.start()
        print("waiting for live status frames from every valve ...", flush=True)
        session.wait_live(ecu, 300.0)  # six nodes loading their compiled kernels on two cores
        # what each valve has held since it came up: where the offline replay starts, settled
        held = {ns: log[-1:] for ns, log in ecu.records()[0].items()}
        ecu.clear_records()
        t0 = time.monotonic()
        # the ECU evaluates each script as it sends that instance's frame (at its DBC cycle)
        ecu.drive({rec.namespace: rec.script.commands for rec in recs}, t0)
        frames0 = {inst.namespace: ecu.stats[inst.namespace].status_frames for inst in rig.valves}
        while (t := time.monotonic() - t0) < duration:
            parts = []
            for e in session.poll():
                live.message(e)
            for rec in recs:
                ns, s = rec.namespace, rec.script
                cmds = ecu.command(ns)
                reading = ecu.latest(ns)
                outs = dict(reading.values) if reading is not None else {}
                rec.add(t, ecu.command(ns), outs)
                if live.due(t):
                    rate = (ecu.stats[ns].status_frames - frames0[ns]) / max(t, 1e-3)
                    flags = "".join(f for f, on in (("F", reading.fault), ("S", reading.stale)) if on) \
                        if reading else "?"
                    parts.append(f"{ns} " + _show(s, {**cmds, **outs}).split(": ", 1)[1]
                                 + f" {rate:.0f}/s{' ' + flags if flags else ''}")
            if parts:
                live.show(t, duration, parts)
            time.sleep(max(0.0, tick - (time.monotonic() - t0 - t)))
        live.end()
        sent, statuses = ecu.records()
        elapsed = time.monotonic() - t0
        shares = [f"{ns} {len(v) * config.instance(ns).command.send_period_s / elapsed:.1%}"
                  for ns, v in sent.items()]
        print(f"ECU ({ecu.scheduling}): command frames at this share of their DBC cycle: {', '.join(shares)}",
              flush=True)
        sent = {ns: held[ns] + v for ns, v in sent.items()}
        grids = _grids(session, rig)
        t0_wall = time.time() - (time.monotonic() - t0)
        for rec in recs:  # the CSV: every status frame, with the newest command sent before it
            rec.rows = _frame_rows(config.instance(rec.namespace), sent[rec.namespace], statuses[rec.namespace],
                                   t0_wall)
        return CanRun(recs, session.description, sent, statuses, config, rig, grids)
    finally:
        if recorder is not None:
            print(f"logged {recorder.stop()} CAN frames to {can_log}", flush=True)
        session.stop()


def _grids(session: object, rig: object) -> dict[str, float | None]:
    """Each instance's grid (``grid_origin_unix_s`` in its node's newest diagnostics), for ``--check``."""
    snap = session.monitor.all() if session.monitor is not None else {}
    out: dict[str, float | None] = {}
    for inst in rig.valves:
        st = snap.get(inst.node_name)
        try:
            out[inst.namespace] = float(st.values["grid_origin_unix_s"]) if st is not None else None
        except (KeyError, ValueError):
            out[inst.namespace] = None
    return out


def _frame_rows(inst: object, sent: list[tuple[float, bytes]], statuses: list[tuple[float, dict[str, float]]],
                t0_wall: float) -> list[list[float]]:
    """One row per status frame: time since the start, the newest command sent before it, the status values."""
    from .can.fidelity import command_values

    if not sent:
        return []
    times, values = command_values(inst, sent)
    outs = inst.status_topics
    rows = []
    for t, status in statuses:
        i = int(np.searchsorted(times, t, side="right")) - 1
        if i < 0 or t < t0_wall:
            continue
        rows.append([t - t0_wall, *values[i], *(status.get(n, math.nan) for n in outs)])
    return rows


def check(run: CanRun, goal: float = 0.01) -> tuple[str, bool]:
    """The rig against ``simulate`` of its recorded commands (:mod:`.can.fidelity`); (table, all met)."""
    from .can.fidelity import compare, format_table
    from .rig.config import instance_model

    rows = []
    for inst in run.rig.valves:
        model, rate = instance_model(inst)
        ns = inst.namespace
        rows += compare(run.config.instance(ns), model, rate, run.sent[ns], run.statuses[ns],
                        grid_origin=run.grids.get(ns))
    ok = all(r.rms_share <= goal for r in rows)
    return format_table(rows, goal), ok


def run(valves: list[str], out_dir: Path, *, duration: float | None = None, in_process: bool = False,
        tick: float = 0.01, via: str = "can", check_goal: float | None = None,
        can_log: Path | None = None, bus: str | None = None) -> list[Path]:
    """Run the demo; returns the files written.

    ``bus`` (over CAN only): the CAN bus instead of the rig file's
    (:data:`~.rig.session.BUS_CHOICES`; ``udp_loopback``: node processes
    without kernel CAN).

    ``can_log`` (over CAN only): record every frame on the bus to that file
    (``.log`` candump -L, ``.asc``, ``.blf``: :mod:`.can.logs`).

    ``check_goal`` (over CAN only): compare the status frames with ``simulate``
    of the recorded commands and raise :class:`CheckFailedError` (after writing
    everything) if any signal's RMS error exceeds that share of its range.
    """
    available = scripts()
    unknown = [v for v in valves if v not in available]
    if unknown:
        raise ValueError(f"no demo script for {', '.join(unknown)}; valid: {', '.join(sorted(available))}")
    if bus is not None and (in_process or via != "can"):
        raise ValueError("--bus chooses the CAN bus: it needs --via can (and no --in-process)")
    if can_log is not None and (in_process or via != "can"):
        raise ValueError("--can-log records the CAN bus: it needs --via can (and no --in-process)")
    chosen = [available[v] for v in valves]
    total = duration or max(s.duration for s in chosen)
    if in_process or via != "can":  # over CAN the ECU samples the scripts at its frame cycles
        tick = min(tick, *(1.0 / s.command_rate_hz for s in chosen))
    out_dir.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for s in chosen:
        print(f"{s.valve}: {s.description}")
    if in_process:
        print("mode: in-process (ValveRuntime, no ROS)")
        recs = _run_in_process(chosen, total, tick)
    else:
        how = "commands over CAN from an ECU emulator" if via == "can" else "commands on the ROS topics"
        print(f"mode: {how}, ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, "
              f"discovery {os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
        if via == "can":
            can_run = _run_over_can(chosen, total, tick, out_dir, can_log=can_log, bus=bus)
            recs = can_run.recorders
        else:
            recs = _run_processes(chosen, total, tick, out_dir)
    written = []
    seen: set[str] = set()
    for rec in recs:
        name = rec.script.valve
        if name in seen:  # a second instance of a valve: named by its namespace
            name += "_" + (rec.namespace or "").strip("/").replace("/", "_")
        seen.add(rec.script.valve)
        path = out_dir / f"demo_{name}.csv"
        rec.write_csv(path)
        written.append(path)
    png = out_dir / "demo.png"
    plot(recs, png)
    written.append(png)
    if can_log is not None:
        written.append(can_log)
    if check_goal is not None:
        if via != "can" or in_process:
            raise ValueError("--check compares the CAN status frames with simulate: it needs --via can")
        table, ok = check(can_run, check_goal)
        report = out_dir / "demo_check.md"
        report.write_text(f"# demo --check: the rig against simulate of its recorded commands\n\n"
                          f"{can_run.description}\n\n{table}\n")
        written.append(report)
        print(table)
        if not ok:
            raise CheckFailedError(f"the rig departs from the offline physics by more than {check_goal:.0%} of a "
                              f"signal's range (see {report})", written)
    return written


class CheckFailedError(RuntimeError):
    """``demo --check`` measured a departure beyond its goal (the files are written)."""

    def __init__(self, message: str, written: list[Path]) -> None:
        super().__init__(message)
        self.written = written
