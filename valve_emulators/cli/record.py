"""``valve-emulators record OUT``: the rig's topics to rosbag2 (MCAP) in a process of its own."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from .common import fail, non_negative_float, positive_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record the rig's topics to a rosbag2 bag (MCAP) with rosbags",
                       description="Record every valve topic (or --topics) to the new bag directory OUT until Ctrl-C, "
                       "SIGTERM, --duration or a nearly full disk; the bag stays valid in every case.")
    p.add_argument("out", metavar="OUT", help="bag directory to create")
    p.add_argument("--topics", nargs="*", default=None,
                   help="topic names, or prefixes ending in / (e.g. /truck/primary/); default: all valve topics")
    p.add_argument("--duration", type=positive_float, default=None, help="seconds to record")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="rosbag2 storage format (default mcap)")
    p.add_argument("--reserve-mb", type=non_negative_float, default=4.0,
                   help="disk space kept free to close the bag cleanly when the disk fills (MiB)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..record import Recorder

    try:
        rec = Recorder(args.out, topics=args.topics, storage=args.storage, reserve_bytes=int(args.reserve_mb * 2**20))
    except FileExistsError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot record to {args.out}: {exc}", 1)
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        stop["now"] = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    rec.start()
    t0 = time.monotonic()
    last = 0.0
    try:
        while not stop["now"] and not rec.stopped:
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            if time.monotonic() - last > 1.0:
                print(f"\rrecording {len(rec._subscribed)} topics, {rec.stats.messages} messages", end="",
                      file=sys.stderr, flush=True)
                last = time.monotonic()
            time.sleep(0.05)
    finally:
        stats = rec.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print(file=sys.stderr)
    print(f"{args.out}: {stats.messages} messages on {len(stats.per_topic)} topics"
          + (f", {stats.dropped} dropped" if stats.dropped else "")
          + (f"; stopped: {stats.stopped_because}" if stats.stopped_because else ""))
    return 1 if stats.stopped_because else 0
