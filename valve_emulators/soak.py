"""``valve-emulators bench soak``: a rig driven over CAN for minutes, measured against the HIL goals.

Starts a rig (default: the default rig's six valves: two brake valves and two
EHPVs at 1 kHz, a servo valve and an EPVA at 2 kHz), each valve node its own
CAN endpoint, as :class:`~valve_emulators.rig.session.RigSession` runs it
(node processes on SocketCAN; all in this process on python-can's virtual bus
when there is no vcan0, which the report says). An ECU emulator in this
process sends every instance's command frame at its DBC cycle with the
instance's demo profile (repeated) and checks every status frame. Every
``sample_s`` it records each node's ``/diagnostics`` and resident memory.

The report, per node, over the measured window (after start-up):

* model time against wall time: the share of ticks that ended more than one
  tick after the wall instant their model time stands for (the goal "within
  1 tick at p99.9" is a share of at most 0.1 %), the worst lag, late ticks
  caught up and time jumps;
* watchdog trips, command timeouts (Fault), outputs stale (Stale), commands
  lost (sent by the ECU, never received) or dropped by the endpoint, status
  frames lost (counter jumps at the ECU) and received against what the DBC
  cycle asks for;
* CPU of the node's process beside its model's own compute, and the RSS slope.

``--sweep`` runs 1, 2, 3, ... copies of the rig's valves for a shorter time
each, to show how many this machine holds at those goals.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .cli.common import fail, positive_float, positive_ints
from .rig.config import RigError, RigSpec, load_rig, parse_rig

DEFAULT_VALVES = ("brake_valve", "brake_valve", "ehpv", "ehpv", "servo_valve", "epva")
LAG_GOAL_SHARE = 0.001  # p99.9 of the ticks within one tick of wall time


@dataclass
class NodeSamples:
    """One valve node over the soak (cumulative counters at the first and the newest sample)."""

    name: str
    namespace: str
    valve: str
    nominal_hz: float
    first: dict[str, float] = field(default_factory=dict)
    last: dict[str, float] = field(default_factory=dict)
    worst_lag_s: float = 0.0
    rates: list[float] = field(default_factory=list)
    rss_kb: list[tuple[float, int]] = field(default_factory=list)
    cpu: list[tuple[float, float]] = field(default_factory=list)  # (wall s, process CPU s)
    restarts: int = 0
    # CAN, as the ECU saw it
    status_cycle_s: float = 0.0
    status_frames: int = 0
    status_errors: dict[str, int] = field(default_factory=dict)
    flagged_frames: int = 0  # status frames with Fault or Stale
    commands_sent: int = 0  # since the ECU started
    commands_received: float = 0.0  # by the endpoint, since it started (before the ECU)

    def delta(self, key: str) -> float:
        return self.last.get(key, 0.0) - self.first.get(key, 0.0)


_NODE_KEYS = ("ticks", "late_ticks", "time_jumps", "ticks_beyond_one_tick_lag", "watchdog_trips",
              "late_input_events", "solver_resets")
_CAN_KEYS = ("frames_in", "frames_valid", "command_timeouts")


def _rss_kb(pid: int | None) -> int | None:
    if pid is None:
        return None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _cpu_s(pid: int | None) -> float | None:
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def soak_rig(valves: tuple[str, ...], realtime_priority: int = 50, copies: int = 1) -> RigSpec:
    """A rig of ``valves`` (``copies`` times), each its own CAN endpoint on the shipped frames at ID offsets."""
    import tempfile

    import yaml

    from .can.mapping import further_instance_offset
    from .can.mapping import load as load_mapping
    from .params import config_dir

    shipped = load_mapping()
    first = {inst.valve: inst.namespace for inst in reversed(shipped.instances)}
    extra = {"realtime_priority": float(realtime_priority)} if realtime_priority else {}
    entries, instances = [], []
    count: dict[str, int] = {}
    for c in range(copies):
        for i, v in enumerate(valves):
            ns = f"/soak/{v}_{c * len(valves) + i}"
            entries.append({"valve": v, "namespace": ns, **extra})
            k = count.get(v, 0)
            count[v] = k + 1
            entry: dict[str, Any] = {"namespace": ns, "valve": v}
            if k:  # J1939 (EPVA): the next destination / source address; 11-bit: the next pair of IDs
                entry["id_offset"] = further_instance_offset(shipped.instance(first[v]), k)
            instances.append(entry)
    mapping = Path(tempfile.mkdtemp(prefix="soak_")) / "can_mapping.yaml"
    mapping.write_text(yaml.safe_dump({"extends": str(config_dir() / "can_bridge.yaml"), "instances": instances}))
    return parse_rig({"rig": {"name": "soak", "valves": entries,
                              "can": {"mapping": str(mapping), "interface": "auto", "channel": "vcan0"},
                              "supervisor": {"max_restarts": 0, "restart_window_s": 1.0}}})


def _values(status: Any, keys: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for k in keys:
        try:
            out[k] = float(status.values[k])
        except (KeyError, TypeError, ValueError):
            pass
    return out


def run_soak(rig: RigSpec, *, minutes: float = 10.0, sample_s: float = 10.0,
             log_dir: Path = Path("rig_logs/soak"), quiet: bool = False,
             floors: list[Any] | None = None, bus: str | None = None) -> tuple[list[NodeSamples], str]:
    """Run the soak; returns the samples of every node and where it ran.

    ``floors``, a list, gets one :class:`~valve_emulators.stepper.floor.Floor`
    per tick rate of the rig, run in this process over the measured span at
    the valves' scheduling: the machine's own share of late ticks beside theirs.
    ``bus``: the CAN bus instead of the rig file's (:class:`~.rig.session.RigSession`).
    """
    from .demo import scripts
    from .rig.config import instance_model
    from .rig.session import RigSession

    demo_scripts = scripts()
    session = RigSession(rig, log_dir, bus=bus)
    samples = []
    for inst in rig.valves:
        _, rate = instance_model(inst)
        samples.append(NodeSamples(inst.node_name, inst.namespace, inst.valve, rate))
    if not quiet:
        print(f"soak: {session.description}", flush=True)
    tty = sys.stdout.isatty()
    try:
        session.start()
        ecu = session.open_ecu()
        for s in samples:
            ecu.set_values(s.namespace, demo_scripts[s.valve].commands(0.0))
            s.status_cycle_s = session.config.instance(s.namespace).statuses[0].cycle_s
        # the ECU starts once every endpoint's bus is up: node processes (SocketCAN, udp_loopback) take
        # seconds to start, and what an ECU sends before a valve listens is no loss of the rig's
        deadline = time.monotonic() + 300.0
        while not all(_bus_active(session.monitor.all(), s.name) for s in samples):
            for e in session.poll():
                print(e, flush=True)
            if time.monotonic() > deadline:
                raise RuntimeError("the valves' CAN endpoints did not come up within 300 s; see the logs in "
                                   f"{log_dir}")
            time.sleep(0.1)
        ecu.start()
        session.wait_live(ecu, 300.0)
        time.sleep(2.0)  # the nodes report once a second: a report from after start-up
        ecu.drive({s.namespace: (lambda t, f=demo_scripts[s.valve]: f.commands(t % f.duration)) for s in samples})
        flagged = {s.namespace: 0 for s in samples}

        def on_status(r: Any) -> None:
            flagged[r.namespace] += int(r.fault or r.stale)

        ecu.listeners.append(on_status)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:  # the first sample: every node and its CAN endpoint reporting
            snap = session.monitor.all()
            if all(s.name in snap and any(k.startswith(s.name + ": CAN instance") for k in snap) for s in samples):
                break
            time.sleep(0.2)
        if floors is not None:
            from .stepper.floor import Floor

            priority = max((int(float(v.settings.get("realtime_priority", 0) or 0)) for v in rig.valves), default=0)
            floors += [Floor(hz, priority).start() for hz in sorted({s.nominal_hz for s in samples})]
        t0 = time.monotonic()
        can0 = {s.namespace: (ecu.stats[s.namespace].status_frames, dict(ecu.stats[s.namespace].status_errors),
                              ecu.stats[s.namespace].commands_sent) for s in samples}
        flagged0 = dict(flagged)
        end = t0 + minutes * 60.0
        next_sample = t0
        while True:
            now = time.monotonic()
            if now >= next_sample:
                _sample(session, samples, now - t0, first=next_sample == t0)
                next_sample += sample_s
                if not quiet and now > t0:
                    worst = max((s.delta("ticks_beyond_one_tick_lag") / max(s.delta("ticks"), 1) for s in samples),
                                default=0.0)
                    line = (f"[{(now - t0) / 60:5.1f}/{minutes:g} min] worst node: {worst:.3%} of its ticks more "
                            f"than one tick behind")
                    print("\r" + line if tty else line, end="" if tty else "\n", flush=True)
            for e in session.poll():
                print("\n" + e, flush=True)
            if now >= end:
                break
            time.sleep(min(0.2, max(0.0, min(next_sample, end) - time.monotonic())))
        _sample(session, samples, time.monotonic() - t0, first=False)
        for f in floors or ():
            f.stop()
        for s in samples:
            frames0, errors0, _ = can0[s.namespace]
            st = ecu.stats[s.namespace]
            s.status_frames = st.status_frames - frames0
            s.status_errors = {k: v - errors0.get(k, 0) for k, v in st.status_errors.items() if v - errors0.get(k, 0)}
            s.flagged_frames = flagged[s.namespace] - flagged0[s.namespace]
            s.restarts = session.restarts(s.name)
        # every command frame the ECU ever sent against every one the endpoints received: after the ECU
        # stopped and each node reported once more (its reports are up to a second old)
        ecu.stop()
        stopped = time.monotonic()
        for s in samples:
            s.commands_sent = ecu.stats[s.namespace].commands_sent
        deadline = stopped + 5.0
        while time.monotonic() < deadline:
            snap = session.monitor.all()
            if all((can := next((v for k, v in snap.items() if k.startswith(s.name + ": CAN instance")), None))
                   is not None and can.received > stopped + 0.1 for s in samples):
                break
            time.sleep(0.1)
        for s in samples:
            can = next((v for k, v in session.monitor.all().items() if k.startswith(s.name + ": CAN instance")), None)
            s.commands_received = float(can.values.get("frames_in", "nan")) if can is not None else float("nan")
        if not quiet:
            print()
        return samples, session.description
    finally:
        for f in floors or ():
            f.stop()
        session.stop()


def _bus_active(snap: dict[str, Any], node_name: str) -> bool:
    """The node's CAN endpoint reports its bus up (``active``: its receive filters are in place)."""
    return any(k.startswith(node_name + ": CAN bus") and st.message.startswith("active") for k, st in snap.items())


def _sample(session: Any, samples: list[NodeSamples], t: float, first: bool) -> None:
    snap = session.monitor.all()
    for s in samples:
        st = snap.get(s.name)
        if st is None:
            continue
        values = _values(st, _NODE_KEYS)
        can = next((v for k, v in snap.items() if k.startswith(s.name + ": CAN instance")), None)
        if can is not None:
            values.update(_values(can, _CAN_KEYS))
            values["dropped"] = sum(float(v) for k, v in can.values.items() if k.startswith("dropped."))
        if first:
            s.first = values
        s.last = values
        try:
            s.worst_lag_s = max(s.worst_lag_s, -float(st.values["model_minus_wall_worst_s"]))
            s.rates.append(float(st.values["tick_rate_achieved_hz"]))
        except (KeyError, ValueError):
            pass
        pid = session.pid_of(s.name)
        rss, cpu = _rss_kb(pid), _cpu_s(pid)
        if rss is not None:
            s.rss_kb.append((t, rss))
        if cpu is not None:
            s.cpu.append((t, cpu))


def rss_slope_kb_per_min(points: list[tuple[float, int]]) -> float:
    if len(points) < 4:
        return float("nan")
    pts = points[len(points) // 5:]
    t = np.array([p[0] for p in pts]) / 60.0
    r = np.array([p[1] for p in pts], dtype=float)
    return float(np.polyfit(t, r, 1)[0])


def goals_met(s: NodeSamples) -> list[str]:
    """The goals this node missed (empty: all met)."""
    missed = []
    ticks = max(s.delta("ticks"), 1.0)
    if s.delta("ticks_beyond_one_tick_lag") / ticks > LAG_GOAL_SHARE:
        missed.append("lag")
    if s.delta("time_jumps"):
        missed.append("jumps")
    if s.delta("watchdog_trips") or s.delta("command_timeouts"):
        missed.append("trips")
    if s.flagged_frames:
        missed.append("Fault/Stale")
    if s.delta("dropped") or s.commands_sent != s.commands_received or sum(s.status_errors.values()):
        missed.append("frames")
    window = s.cpu[-1][0] - s.cpu[0][0] if len(s.cpu) > 1 else 0.0
    if window and s.status_frames < 0.99 * window / s.status_cycle_s:
        missed.append("status cycle")  # frames the valve never sent: its output thread woke a cycle late
    return missed


def format_report(samples: list[NodeSamples], minutes: float, where: str, floors: list[Any] = ()) -> str:
    lines = [f"soak: {len(samples)} valve nodes, {minutes:g} min; {where}", "",
             "| node | Hz | ticks > 1 tick behind (goal <= 0.1 %) | worst lag ms | late ticks caught up | time jumps "
             "| watchdog trips / command timeouts | late input events | solver resets |", "|" + "---|" * 9]
    for s in samples:
        ticks = max(s.delta("ticks"), 1.0)
        lines.append(
            f"| {s.name} | {s.nominal_hz:g} | {s.delta('ticks_beyond_one_tick_lag') / ticks:.3%} "
            f"({s.delta('ticks_beyond_one_tick_lag'):.0f} of {ticks:.0f}) | {s.worst_lag_s * 1e3:.2f} "
            f"| {s.delta('late_ticks'):.0f} | {s.delta('time_jumps'):.0f} | {s.delta('watchdog_trips'):.0f} / "
            f"{s.delta('command_timeouts'):.0f} | {s.delta('late_input_events'):.0f} "
            f"| {s.delta('solver_resets'):.0f} |")
    for f in floors:
        lines.append(f"| floor: the same deadlines, no model ({f.scheduling}, this process) | {f.rate_hz:g} "
                     f"| {f.beyond_one_tick():.3%} ({f.hist[64:].sum()} of {f.ticks}) "
                     f"| {f.worst_ticks() / f.rate_hz * 1e3:.2f} | - | - | - | - | - |")
    lines += ["", "| node | commands sent (all) | received | lost | dropped | status frames | DBC cycle asks | lost "
              "(counter jumps) | with Fault or Stale | RSS start / end MB | RSS slope kB/min | process CPU % |",
              "|" + "---|" * 12]
    for s in samples:
        cpu = (100.0 * (s.cpu[-1][1] - s.cpu[0][1]) / (s.cpu[-1][0] - s.cpu[0][0])
               if len(s.cpu) > 1 and s.cpu[-1][0] > s.cpu[0][0] else float("nan"))
        window = s.cpu[-1][0] - s.cpu[0][0] if len(s.cpu) > 1 else float("nan")
        lines.append(
            f"| {s.name} | {s.commands_sent} | {s.commands_received:.0f} "
            f"| {s.commands_sent - s.commands_received:.0f} "
            f"| {s.delta('dropped'):.0f} | {s.status_frames} | {window / s.status_cycle_s:.0f} "
            f"| {sum(s.status_errors.values())} | {s.flagged_frames} "
            f"| {s.rss_kb[0][1] / 1024 if s.rss_kb else float('nan'):.1f} / "
            f"{s.rss_kb[-1][1] / 1024 if s.rss_kb else float('nan'):.1f} | {rss_slope_kb_per_min(s.rss_kb):.1f} "
            f"| {cpu:.1f} |")
    missed = {s.name: goals_met(s) for s in samples}
    bad = {k: v for k, v in missed.items() if v}
    lines += ["", "goals: all met" if not bad else "goals missed: " + "; ".join(f"{k}: {', '.join(v)}"
                                                                               for k, v in bad.items())]
    return "\n".join(lines)


def sweep(valves: tuple[str, ...] = DEFAULT_VALVES, copies: tuple[int, ...] = (1, 2), seconds: float = 60.0,
          log_dir: Path = Path("rig_logs/sweep"), realtime_priority: int = 50, bus: str | None = None) -> str:
    """How many copies of ``valves`` this machine holds at the soak's goals."""
    lines = ["| valves | worst share of ticks > 1 tick behind | floor (no model, same deadlines) | worst lag ms "
             "| time jumps | trips | lost frames | status frames / DBC cycle (worst) | goals |",
             "|---|---|---|---|---|---|---|---|---|"]
    for n in copies:
        rig = soak_rig(valves, realtime_priority, copies=n)
        floors: list[Any] = []
        res, where = run_soak(rig, minutes=seconds / 60.0, sample_s=5.0, log_dir=log_dir / f"x{n}", quiet=True,
                              floors=floors, bus=bus)
        floor = max((f.beyond_one_tick() for f in floors), default=float("nan"))
        share = max(s.delta("ticks_beyond_one_tick_lag") / max(s.delta("ticks"), 1) for s in res)
        worst_lag = max(s.worst_lag_s for s in res)
        jumps = sum(s.delta("time_jumps") for s in res)
        trips = sum(s.delta("watchdog_trips") + s.delta("command_timeouts") for s in res)
        lost = sum(sum(s.status_errors.values()) + s.commands_sent - s.commands_received for s in res)
        ratio = min(s.status_frames * s.status_cycle_s / (s.cpu[-1][0] - s.cpu[0][0]) for s in res
                    if len(s.cpu) > 1)
        ok = "met" if not any(goals_met(s) for s in res) else "missed"
        lines.append(f"| {len(res)} | {share:.3%} | {floor:.3%} | {worst_lag * 1e3:.2f} | {jumps:.0f} | {trips:.0f} "
                     f"| {lost:.0f} | {ratio:.1%} | {ok} |")
        print(lines[-1], flush=True)
    return f"sweep ({where}):\n" + "\n".join(lines)


def main(argv: list[str]) -> int:
    """``valve-emulators bench soak [--minutes M] [--rig FILE | --valves a,b,...] [--sweep]``."""
    import argparse

    from .rig.session import add_bus_option

    p = argparse.ArgumentParser(prog="valve-emulators bench soak", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=positive_float, default=10.0)
    p.add_argument("--rig", default=None, help="a rig file with a can: section (default: the six valves below)")
    p.add_argument("--valves", default=",".join(DEFAULT_VALVES), help="comma-separated valve names, one node each")
    p.add_argument("--sample", type=positive_float, default=10.0, help="seconds between samples")
    p.add_argument("--sweep", action="store_true", help="1, 2, ... copies of the valves: how many the machine holds")
    p.add_argument("--copies", type=positive_ints, default=(1, 2),
                   help="with --sweep: the copies to try (comma-separated)")
    p.add_argument("--sweep-seconds", type=positive_float, default=60.0)
    add_bus_option(p)
    p.add_argument("--realtime-priority", type=int, default=50, metavar="N",
                   help="every node's real-time thread SCHED_FIFO at priority N (default 50, as the default rig; "
                   "without CAP_SYS_NICE it runs SCHED_OTHER and says so); 0: SCHED_OTHER")
    args = p.parse_args(argv)
    valves = tuple(v.strip() for v in args.valves.split(",") if v.strip())
    try:
        rig = load_rig(args.rig) if args.rig else soak_rig(valves, args.realtime_priority)
    except RigError as exc:
        return fail(str(exc))
    if args.sweep:
        print(sweep(valves, args.copies, seconds=args.sweep_seconds,
                    realtime_priority=args.realtime_priority, bus=args.bus))
        return 0
    floors: list[Any] = []
    samples, where = run_soak(rig, minutes=args.minutes, sample_s=args.sample, floors=floors, bus=args.bus)
    report = format_report(samples, args.minutes, where, floors)
    print(report)
    return 0 if "all met" in report else 1


__all__ = ["run_soak", "soak_rig", "sweep", "format_report", "goals_met"]
