"""``valve-emulators demo``: the main job on the embedded default."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import fail, positive_float


def register(sub: argparse._SubParsersAction) -> None:
    from ..demo import scripts
    from ..rig.session import add_bus_option

    p = sub.add_parser("demo", help="run the valve emulators with a scripted driver, live status, CSV and PNG",
                       description="Start the default rig (each valve its own node and its own CAN endpoint: node "
                       "processes on SocketCAN vcan0, else on udp_loopback (CAN frames as UDP multicast on this host's "
                       "loopback), else all in this process on python-can's virtual bus; printed at the start), drive "
                       "every valve with a scripted command profile from an "
                       "ECU emulator over CAN, print a live status line, and write a CSV per valve and a PNG plot.")
    p.add_argument("valves", nargs="*", metavar="VALVE", help=f"valves to run (default: {', '.join(scripts())})")
    p.add_argument("--out", default="valve_emulators_demo", metavar="DIR", help="output directory")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="seconds (default: the scripts' length, ~30 s)")
    p.add_argument("--in-process", action="store_true", help="drive the runtimes directly, without ROS")
    p.add_argument("--via", choices=("can", "topics"), default="can",
                   help="can (default): an ECU in this process sends CAN command frames to the valves' own CAN "
                   "endpoints (SocketCAN vcan0 if present, else the python-can virtual bus; printed at the start); "
                   "topics: publish the commands on the valves' ROS topics")
    p.add_argument("--check", nargs="?", type=positive_float, const=0.01, default=None, metavar="SHARE",
                   help="compare what the status frames carried with `simulate` of the recorded commands "
                   "(each at its send instant, on each valve's own tick grid) and fail (exit 1) if any signal's RMS "
                   "difference exceeds SHARE "
                   "of its range (default 0.01 = 1 %%); writes demo_check.md")
    add_bus_option(p)
    p.add_argument("--can-log", metavar="FILE", default=None,
                   help="record every frame on the CAN bus (commands and status) to FILE: .log (candump -L), .asc "
                   "or .blf; `ecu --replay FILE` sends its command frames again")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import demo

    valves = args.valves or list(demo.scripts())
    try:
        files = demo.run(valves, Path(args.out), duration=args.duration, in_process=args.in_process,
                         via=args.via, check_goal=args.check,
                         can_log=Path(args.can_log) if args.can_log else None, bus=args.bus)
    except demo.CheckFailedError as exc:
        print("wrote:")
        for f in exc.written:
            print(f"  {f.resolve()}")
        return fail(str(exc), 1)
    except ValueError as exc:
        return fail(str(exc))
    except RuntimeError as exc:
        return fail(str(exc), 1)
    print("wrote:")
    for f in files:
        print(f"  {f.resolve()}")
    return 0
