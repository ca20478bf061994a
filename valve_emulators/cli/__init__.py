"""``valve-emulators``: one command-line entry point, one module per subcommand.

Each subcommand module defines ``register(subparsers)`` that adds its parser
and sets ``func`` (returns the exit code). Exit codes: 0 success, 2 unusable
input (with a message naming what is valid), 1 anything else.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

from .. import __version__

SUBCOMMANDS = ("simulate", "validate", "bench", "demo", "up", "record", "gap", "ecu")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="valve-emulators",
        description="Real-time HIL emulators of fluid-power valves (ROS 2 nodes, offline replay, benchmarks).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from .bench import extra_bench

    extra = extra_bench(argv)  # `bench soak --help` is soak's help: the extra benchmark parses its own options
    if extra is not None:
        return _guarded(extra)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if rest and not getattr(args, "accepts_extra", False):
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.extra = rest
    return _guarded(lambda: args.func(args))


def _guarded(run: Callable[[], int | None]) -> int:
    try:
        return int(run() or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
