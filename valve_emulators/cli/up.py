"""``valve-emulators up RIG.yaml``: start a whole rig from one file and supervise it."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from .common import fail, positive_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start a rig (valves, namespaces, CAN bridge) from one file and supervise it",
                       description="Start every node of RIG.yaml in its own process, restart crashed ones (with a "
                       "limit), print a live status table, and stop everything cleanly on Ctrl-C or SIGTERM.")
    p.add_argument("rig", nargs="?", default="rig_default.yaml", help="rig file (default: config/rig_default.yaml)")
    p.add_argument("--duration", type=positive_float, default=None, help="stop by itself after this many seconds")
    p.add_argument("--logs", default=None, metavar="DIR", help="node logs (default: ./rig_logs/<rig name>)")
    p.add_argument("--check", action="store_true", help="validate the rig file and print the commands; start nothing")
    p.add_argument("--no-status", action="store_true", help="no live status table (events only)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..rig.config import RigError, load_rig

    try:
        rig = load_rig(args.rig)
    except RigError as exc:
        return fail(f"{exc}; nothing was started")
    from ..rig.supervisor import Supervisor

    logs = Path(args.logs) if args.logs else Path("rig_logs") / rig.name
    sup = Supervisor(rig, logs)
    if args.check:
        for c in sup.children:
            print(f"{c.name}: {' '.join(c.argv)}")
        return 0
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        stop["now"] = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    monitor = None
    tty = sys.stdout.isatty() and not args.no_status
    try:
        sup.start()
        for e in sup.events:
            print(e, flush=True)
        try:
            from ..rig.status import DiagnosticsMonitor

            monitor = DiagnosticsMonitor()
            sup.on_down = monitor.announce_down  # the CAN bridge flags that valve Stale at once
        except ImportError:  # no rclpy: supervise without the diagnostics columns
            monitor = None
        from ..rig.status import table

        t0 = time.monotonic()
        last_table = t0 if not tty else 0.0
        drawn = 0
        while not stop["now"]:
            for e in sup.poll():
                print(("\n" if drawn else "") + e, flush=True)
                drawn = 0
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                if not args.no_status:
                    print("\n".join(table(sup, monitor)), flush=True)
                break
            if now - last_table >= (1.0 if tty else 5.0) and not args.no_status:
                rows = table(sup, monitor)
                if tty and drawn:
                    sys.stdout.write(f"\x1b[{drawn}F")
                sys.stdout.write("\n".join(r + "\x1b[K" if tty else r for r in rows) + "\n")
                sys.stdout.flush()
                drawn = len(rows) if tty else 0
                last_table = now
            time.sleep(0.005)  # a dead node is seen (and announced) within 5 ms
    finally:
        print("stopping the rig ...", flush=True)
        if monitor is not None:
            monitor.close()
        sup.stop()
        for s, h in old.items():
            signal.signal(s, h)
        codes = {c.name: c.last_exit for c in sup.children}
        print("stopped: " + ", ".join(f"{n} ({rc})" for n, rc in codes.items()), flush=True)
    limit = rig.supervisor.max_restarts
    failed = [c.name for c in sup.children if c.restarts and len(c.restarts) >= limit]
    return 1 if failed else 0
