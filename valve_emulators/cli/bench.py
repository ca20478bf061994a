"""``valve-emulators bench [TARGET ...]``: speed tables (never a pass/fail test).

Targets are valve names (default: every registered valve) or one of the
extra benchmarks in :data:`EXTRA_BENCHES`, each a module function that takes
the remaining command-line arguments and returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable

from ..bench import all_valves, bench_valve, format_rows, machine_description, speedups
from ..models import model_class
from .common import fail, positive_float

#: name -> "module:function(argv) -> int" (the CAN bridge and the rig add theirs)
EXTRA_BENCHES: dict[str, str] = {
    "soak": "valve_emulators.soak:main",
    "can": "valve_emulators.can.bench:main",
    "node": "valve_emulators.nodecost:main",
    "replay": "valve_emulators.replaybench:main",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="real-time factor and tick times per valve vs solve_ivp",
                       description="Benchmark the compiled stepper against solve_ivp (Radau, BDF, LSODA) tick by "
                       "tick, side by side in one run, on each valve's benchmark scenario.")
    p.add_argument("targets", nargs="*", metavar="TARGET",
                   help=f"valves ({', '.join(all_valves())}) or extra benchmarks ({', '.join(EXTRA_BENCHES) or '-'})")
    p.add_argument("--seconds", type=positive_float, default=None, help="simulated seconds for the compiled stepper")
    p.add_argument("--window", type=float, nargs=2, default=None, metavar=("START", "END"),
                   help="scenario window (s) of the Radau rtol=1e-8 reference and the solve_ivp baselines "
                   "(default: the valve's BENCH_WINDOW; the reference costs about a minute per simulated second)")
    p.set_defaults(func=run, accepts_extra=True)  # the extra benchmarks take their own options


def _extra(name: str, argv: list[str]) -> int:
    module, _, func = EXTRA_BENCHES[name].partition(":")
    return int(getattr(importlib.import_module(module), func)(argv) or 0)


def extra_bench(argv: list[str]) -> Callable[[], int] | None:
    """``bench NAME ...`` of an extra benchmark, to run with its own parser (its ``--help`` included); else None."""
    if len(argv) >= 2 and argv[0] == "bench" and argv[1] in EXTRA_BENCHES:
        return lambda: _extra(argv[1], argv[2:])
    return None


def run(args: argparse.Namespace) -> int:
    targets = list(args.targets)
    if targets and targets[0] in EXTRA_BENCHES:
        return _extra(targets[0], targets[1:] + list(args.extra))
    if args.extra:
        return fail(f"unrecognized arguments: {' '.join(args.extra)}")
    valves = targets or all_valves()
    unknown = [v for v in valves if v not in all_valves()]
    if unknown:
        return fail(f"unknown bench target(s) {', '.join(unknown)}; valid: "
                    f"{', '.join(all_valves() + sorted(EXTRA_BENCHES))}")
    rows = []
    for valve in valves:
        for variant in sorted(model_class(valve).variants) or [None]:
            print(f"benchmarking {valve}{f' ({variant})' if variant else ''} ...", flush=True)
            rows += bench_valve(valve, seconds=args.seconds, variant=variant,
                                window=tuple(args.window) if args.window else None)
    print(f"\nmachine: {machine_description()}\n")
    print(format_rows(rows))
    print()
    for valve, ratio in speedups(rows).items():
        print(f"{valve}: compiled stepper {ratio:.0f}x the real-time factor of the best solve_ivp variant")
    return 0
