"""``valve-emulators ecu VALVE``: an ECU emulator on the CAN bus.

Sends the valve's command frame (E2E protected, at the DBC cycle time) with
a command profile and prints the decoded status frames. With ``--local``
the valve and the bridge run in this process (no ROS, no hardware; on the
python-can virtual bus when there is no vcan0); otherwise start the valve
node and ``can_bridge_node`` first.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING

from ..params import ParameterError, parse_assignments
from .common import fail, non_negative_float, positive_float

if TYPE_CHECKING:  # python-can and cantools load only when the command runs
    import can

    from ..can.ecu import EcuEmulator
    from ..can.logs import BusRecorder
    from ..can.mapping import BridgeConfig, InstanceConfig

PROFILES = ("step", "ramp", "sine", "hold")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ecu", help="drive a valve over CAN like an ECU and print its status frames",
        description="Send command frames (alive counter + CRC, DBC cycle time) for one valve instance and print "
        "its status frames. --local runs the valve and the bridge in this process.")
    p.add_argument("valve", help="valve name (the mapping's valves:) or an instance namespace such as /front_axle")
    p.add_argument("--namespace", default=None, help="instance namespace (default: the mapping's first of VALVE)")
    p.add_argument("--mapping", default=None, metavar="F.yaml", help="mapping file (default: config/can_bridge.yaml)")
    p.add_argument("--interface", default=None, help="python-can interface (default: socketcan if vcan0 exists, "
                   "else virtual with --local)")
    p.add_argument("--channel", default=None, help="python-can channel (default: vcan0)")
    p.add_argument("--local", action="store_true", help="run the valve and the bridge in this process")
    p.add_argument("--profile", choices=PROFILES, default="step",
                   help="command profile of --signal: step (to --value at --at s), ramp (0 to --value over "
                   "--period s, repeated), sine (--value amplitude around the default, --period s), hold")
    p.add_argument("--signal", default=None, help="command signal the profile moves (default: the first)")
    p.add_argument("--value", type=float, default=None, help="profile target/amplitude (default: 30 %% of the range)")
    p.add_argument("--at", type=non_negative_float, default=0.5, help="step time (s)")
    p.add_argument("--period", type=positive_float, default=2.0, help="ramp/sine period (s)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="hold another command signal at VALUE (repeatable), e.g. --set supply_pressure=8e5")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="seconds to run (default 5; with --replay: until the log ends)")
    p.add_argument("--log", metavar="FILE", default=None,
                   help="record every frame on the bus (commands and status, as candump -L sees it) to FILE: "
                   ".log (candump -L), .asc or .blf (python-can's writers, by the suffix)")
    p.add_argument("--write-sent", metavar="FILE", default=None,
                   help="write the command frames this ECU sent (with their send times) to FILE (.log/.asc/.blf): "
                   "a log that --replay sends again")
    p.add_argument("--replay", metavar="FILE", default=None,
                   help="instead of the profile, send the frames of the log FILE (.log/.asc/.blf) at their "
                   "recorded spacing, like canplayer; the mapping's status frames in it are left out (the valves "
                   "send their own) unless --replay-all")
    p.add_argument("--replay-all", action="store_true", help="with --replay: send every frame of the log")
    p.add_argument("--replay-speed", type=positive_float, default=1.0, metavar="X",
                   help="with --replay: X times the recorded speed (default 1)")
    p.add_argument("--print-rate", type=positive_float, default=10.0, help="status lines per second")
    p.set_defaults(func=run)


def _profile(name: str, base: float, target: float, at: float, period: float):  # noqa: ANN202
    def f(t: float) -> float:
        if name == "step":
            return target if t >= at else base
        if name == "ramp":
            return base + (target - base) * ((t % period) / period)
        if name == "sine":
            return base + (target - base) * math.sin(2.0 * math.pi * t / period)
        return base

    return f


def run(args: argparse.Namespace) -> int:
    import can

    from ..can.ecu import EcuEmulator, choose_bus, command_defaults
    from ..can.logs import BusRecorder, LogFileError, write_log
    from ..can.mapping import MappingError
    from ..can.mapping import load as load_mapping

    try:
        config = load_mapping(args.mapping)
    except MappingError as exc:
        return fail(str(exc))
    if args.namespace or args.valve.startswith("/"):
        try:
            inst = config.instance(args.namespace or args.valve)
        except MappingError as exc:
            return fail(str(exc))
    else:
        inst = next((i for i in config.instances if i.valve == args.valve), None)
        if inst is None:
            return fail(f"no instance of {args.valve!r} in the mapping; valves: "
                        f"{', '.join(sorted({i.valve for i in config.instances}))}")
    specs = {s.topic: s for s in inst.command.signals}
    signal = args.signal or inst.command.signals[0].topic
    if signal not in specs:
        return fail(f"{inst.namespace} has no command signal {signal!r}; valid: {', '.join(specs)}")
    try:
        held = {k: float(v) for k, v in parse_assignments(args.set).items()}
    except (ParameterError, ValueError) as exc:
        return fail(str(exc))
    unknown = sorted(set(held) - set(specs))
    if unknown:
        return fail(f"--set: no command signals {unknown}; valid: {', '.join(specs)}")
    spec = specs[signal]
    base = {**command_defaults(inst), **held}
    target = args.value if args.value is not None else base[signal] + 0.3 * (spec.maximum - base[signal])
    shape = _profile(args.profile, base[signal], target, args.at, args.period)

    interface, channel = args.interface, args.channel
    if interface is None:
        interface, auto_channel, why = choose_bus(channel or "vcan0")
        if interface == "virtual" and not args.local:
            return fail(f"{why}\nwithout a CAN interface use --local (valve and bridge in this process)")
        channel = channel or auto_channel
        print(f"bus: {why}")
    channel = channel or "vcan0"
    rig = None
    if args.local:
        from ..can.local import LocalRig

        try:
            rig = LocalRig(config, interface=interface, channel=channel, namespaces=[inst.namespace]).start()
        except ValueError as exc:
            return fail(str(exc))
        print(f"local: {inst.valve} runtime and CAN bridge in this process on {interface} {channel}")
    try:
        bus = can.Bus(interface=interface, channel=channel)
    except Exception as exc:  # each python-can backend has its own errors
        if rig is not None:
            rig.stop()
        return fail(f"cannot open {interface} {channel}: {exc}")
    ecu = EcuEmulator(bus, config, namespaces=[inst.namespace], record=args.write_sent is not None)
    ecu.set_values(inst.namespace, base)
    statuses = ", ".join(f"{s.name} {s.label}" for s in inst.statuses)
    recorder = None
    if args.log:
        try:
            recorder = BusRecorder(args.log, interface, channel)
        except Exception as exc:  # a bad file name (LogFileError) or any python-can backend error
            _close(ecu, bus, rig)
            return fail(f"--log: {exc}")
        print(f"logging the bus to {args.log}")
    if args.replay:
        return _replay(args, ecu, inst, config, bus, rig, recorder)
    print(f"{inst.namespace} ({inst.valve}): {inst.command.name} {inst.command.label} every "
          f"{inst.command.send_period_s * 1e3:g} ms; status {statuses}; "
          f"{args.profile} of {signal} [{spec.unit}] {base[signal]:g} -> {target:g}")
    if args.profile == "hold":  # nothing changes: python-can's cyclic task (the broadcast manager on SocketCAN)
        if args.write_sent:
            _close(ecu, bus, rig, recorder)
            return fail("--write-sent records the frames one by one: use a profile other than hold (or --log)")
        ecu.start_periodic()
    else:
        ecu.start(profile=lambda t: {inst.namespace: {signal: spec.clip(shape(t))}})
    t_end = time.monotonic() + (5.0 if args.duration is None else args.duration)
    try:
        while time.monotonic() < t_end:
            time.sleep(1.0 / args.print_rate)
            _print_line(ecu, inst.namespace, signal)
    except KeyboardInterrupt:
        pass
    finally:
        _close(ecu, bus, rig, recorder)
    if args.write_sent:
        try:
            n = write_log(args.write_sent, ecu.sent_frames())
        except LogFileError as exc:
            return fail(f"--write-sent: {exc}")
        print(f"wrote {n} command frames to {args.write_sent}")
    return _summary(ecu, inst.namespace)


def _close(ecu: EcuEmulator, bus: can.BusABC, rig: object | None, recorder: BusRecorder | None = None) -> None:
    ecu.close()
    if recorder is not None:
        n = recorder.stop()
        print(f"logged {n} frames to {recorder.path}")
    bus.shutdown()
    if rig is not None:
        rig.stop()


def _summary(ecu: EcuEmulator, ns: str) -> int:
    stats = ecu.stats[ns]
    sent = f"sent {stats.commands_sent} command frames" if stats.commands_sent else "commands by send_periodic"
    print(f"{sent}, received {stats.status_frames} status frames"
          + (f", status E2E errors {stats.status_errors}" if stats.status_errors else ""))
    return 0 if stats.status_frames else 1


def _replay(args: argparse.Namespace, ecu: EcuEmulator, inst: InstanceConfig, config: BridgeConfig,
            bus: can.BusABC, rig: object | None, recorder: BusRecorder | None) -> int:
    """``--replay``: the log's frames onto the bus (canplayer-like), the valve's status printed as it answers."""
    from ..can.frames import FrameDecoder
    from ..can.logs import LogFileError, replay
    skip = set() if args.replay_all else {(f.frame_id, f.is_extended) for i in config.instances for f in i.statuses}
    decoder = FrameDecoder(inst.command)
    shown: dict[str, float] = {}
    sent = {"n": 0}

    def on_sent(msg: can.Message) -> None:
        if (msg.arbitration_id, msg.is_extended_id) == (inst.command.frame_id, inst.command.is_extended):
            sent["n"] += 1
            values, _reason = decoder.decode(msg.data)
            if values is not None:
                shown.update(values)

    stop = threading.Event()
    result: dict[str, object] = {}

    def worker() -> None:
        try:
            result["counts"] = replay(bus, args.replay, skip_ids=skip, speed=args.replay_speed, stop=stop,
                                      on_sent=on_sent)
        except LogFileError as exc:
            result["error"] = exc

    print(f"{inst.namespace} ({inst.valve}): replaying {args.replay} at {args.replay_speed:g}x"
          + ("" if args.replay_all else " (its status frames left out)"))
    thread = threading.Thread(target=worker, name="can-replay", daemon=True)
    thread.start()
    t_end = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while thread.is_alive() and time.monotonic() < t_end:
            thread.join(1.0 / args.print_rate)
            _print_status(ecu, inst.namespace, shown)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        thread.join(5.0)
        _close(ecu, bus, rig, recorder)
    if "error" in result:
        return fail(f"--replay: {result['error']}")
    counts = result.get("counts", {})
    ecu.stats[inst.namespace].commands_sent = sent["n"]
    print(f"replayed {counts.get('sent', 0)} frames ({counts.get('skipped', 0)} left out, "
          f"{counts.get('send_errors', 0)} send errors)")
    return _summary(ecu, inst.namespace)


def _print_line(ecu: EcuEmulator, ns: str, signal: str) -> None:
    _print_status(ecu, ns, {signal: ecu.command(ns)[signal]})


def _print_status(ecu: EcuEmulator, ns: str, commands: Mapping[str, float]) -> None:
    r = ecu.latest(ns)
    t = time.monotonic() - ecu.t0
    cmd = "  ".join(f"{k}={v:.6g}" for k, v in commands.items()) or "(no command yet)"
    if r is None:
        print(f"t={t:6.2f} s  {cmd}  (no status frame yet)", flush=True)
        return
    flags = ("FAULT " if r.fault else "") + ("STALE " if r.stale else "")
    values: Mapping[str, float] = r.values
    text = "  ".join(f"{k}={v:.6g}" for k, v in values.items())
    print(f"t={t:6.2f} s  {cmd}  | ctr={r.counter:2d} {flags}{text}", flush=True)
    sys.stdout.flush()
