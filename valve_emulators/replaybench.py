"""``valve-emulators bench replay [VALVE ...]``: ``simulate`` end to end beside the stepping alone.

For each valve its benchmark scenario (``bench_scenario``, one input row per
tick at the node's rate, repeated to length) is written as an input CSV of
``--short`` and of ``--long`` simulated seconds, and both are replayed in
this process:

* end to end: ``valve-emulators simulate VALVE --inputs IN.csv --out
  OUT.csv`` (CSV read, input checks, stepping, CSV write);
* stepping alone: :func:`valve_emulators.simulate.simulate` on the same
  arrays.

Each real-time factor is the difference of the two runs, ``(long - short)
simulated s / (wall(long) - wall(short))``, so start-up and the model's
settling at rest (the same in both) drop out; each wall time is the best of
``--repeat`` runs. Timing lives here, never in pass/fail tests.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .bench import all_valves, machine_description, scenario
from .models import create
from .simulate import simulate, write_csv


def scenario_trace(valve: str, seconds: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(time, inputs, input names): the valve's bench scenario repeated to ``seconds``, one row per tick."""
    model = create(valve)
    _, u = scenario(model)
    rate = model.default_rate_hz
    n = int(round(seconds * rate)) + 1
    return np.arange(n) / rate, u[np.arange(n) % len(u)], model.input_names()


def _best(f: Callable[[], object], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def measure(valve: str, short: float = 2.0, long: float = 22.0, repeat: int = 2,
            work: Path | None = None) -> dict[str, float]:
    """Real-time factors of ``simulate`` end to end and of the stepping alone (see the module docstring)."""
    from .cli import main

    work = Path(work or tempfile.mkdtemp(prefix="replay_bench_"))
    model = create(valve)
    walls: dict[str, dict[float, float]] = {"end_to_end": {}, "stepping": {}}
    simulate(model, *scenario_trace(valve, 0.05)[:2])  # load the compiled kernels outside the timing
    for seconds in (short, long):
        t, u, names = scenario_trace(valve, seconds)
        inp, out = work / f"{valve}_{seconds:g}s.csv", work / f"{valve}_{seconds:g}s_out.csv"
        write_csv(inp, t, names, u)
        argv = ["simulate", valve, "--inputs", str(inp), "--out", str(out)]
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            walls["end_to_end"][seconds] = _best(lambda argv=argv: main(argv), repeat)
        walls["stepping"][seconds] = _best(lambda t=t, u=u: simulate(model, t, u), repeat)
    span = long - short
    return {k: span / max(w[long] - w[short], 1e-9) for k, w in walls.items()}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="valve-emulators bench replay", description=__doc__.split("\n\n")[0])
    p.add_argument("valves", nargs="*", metavar="VALVE", help=f"valves (default: {', '.join(all_valves())})")
    p.add_argument("--short", type=float, default=2.0, help="simulated seconds of the short run (default 2)")
    p.add_argument("--long", type=float, default=22.0, help="simulated seconds of the long run (default 22)")
    p.add_argument("--repeat", type=int, default=2, help="runs of each, the best counts (default 2)")
    args = p.parse_args(argv)
    valves = args.valves or all_valves()
    unknown = [v for v in valves if v not in all_valves()]
    if unknown or not 0 < args.short < args.long or args.repeat < 1:
        p.error(f"unknown valve(s) {', '.join(unknown)}; valid: {', '.join(all_valves())}" if unknown
                else "need 0 < --short < --long and --repeat >= 1")
    print(f"machine: {machine_description()}\n")
    print(f"real-time factor as the difference of a {args.short:g} s and a {args.long:g} s run "
          f"(best of {args.repeat})\n")
    print("| valve | simulate end to end (CSV in and out) | stepping alone | end to end / stepping |")
    print("|---|---|---|---|")
    for valve in valves:
        r = measure(valve, args.short, args.long, args.repeat)
        print(f"| {valve} | {r['end_to_end']:.1f} | {r['stepping']:.1f} | "
              f"{r['end_to_end'] / r['stepping']:.0%} |", flush=True)
    return 0
