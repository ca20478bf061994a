"""``valve-emulators bench replay [VALVE ...]``: ``simulate`` end to end beside the stepping alone.

For each valve its benchmark scenario (``bench_scenario``, one input row per
tick at the node's rate, repeated to length) is written as an input CSV of
``--short`` and of ``--long`` simulated seconds, and both are replayed in
this process:

* end to end: ``valve-emulators simulate VALVE --inputs IN.csv --out
  OUT.csv [OPTIONS]`` (CSV read, input checks, stepping, CSV write), once
  for each ``--with`` set of options (default: none, ``--every 10`` and
  ``--out OUT.npz``, whose name only chooses the format);
* stepping alone: :func:`valve_emulators.simulate.simulate` on the same
  arrays.

Each real-time factor is the difference of the two runs, ``(long - short)
simulated s / (wall(long) - wall(short))``, so start-up and the model's
settling at rest (the same in both) drop out; each wall time is the best of
``--repeat`` runs, the runs of one valve interleaved so a load change on a
shared machine hits every column alike. Timing lives here, never in
pass/fail tests.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .bench import all_valves, machine_description, scenario
from .cli.common import positive_float
from .models import create
from .simulate import signal_units, simulate, write_csv


def scenario_trace(valve: str, seconds: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(time, inputs, input names): the valve's bench scenario repeated to ``seconds``, one row per tick."""
    model = create(valve)
    _, u = scenario(model)
    rate = model.default_rate_hz
    n = int(round(seconds * rate)) + 1
    return np.arange(n) / rate, u[np.arange(n) % len(u)], model.input_names()


#: ``simulate`` options measured by default, one row per valve each
DEFAULT_VARIANTS = ("", "--every 10", "--out OUT.npz")


def simulate_argv(valve: str, inputs: Path, out_stem: Path, options: str) -> list[str]:
    """``simulate`` of ``inputs`` with ``options``; an ``--out NAME`` there only chooses the suffix of ``out_stem``."""
    extra = shlex.split(options)
    suffix = ".csv"
    if "--out" in extra[:-1]:
        i = extra.index("--out")
        suffix = Path(extra[i + 1]).suffix or suffix
        del extra[i:i + 2]
    return ["simulate", valve, "--inputs", str(inputs), "--out", str(out_stem.with_suffix(suffix)), *extra]


def measure(valve: str, short: float = 2.0, long: float = 30.0, repeat: int = 2,
            work: Path | None = None, variants: Sequence[str] = DEFAULT_VARIANTS) -> dict[str, float]:
    """Real-time factors of the stepping alone (key ``"stepping"``) and of ``simulate`` end to end
    with each of ``variants`` (its options as the key; see the module docstring)."""
    if work is None:  # the traces of a 30 s run are tens of MB: gone after the measurement
        with tempfile.TemporaryDirectory(prefix="replay_bench_") as tmp:
            return measure(valve, short, long, repeat, Path(tmp), variants)
    from .cli import main

    model = create(valve)
    simulate(model, *scenario_trace(valve, 0.05)[:2])  # load the compiled kernels outside the timing
    runs: dict[str, dict[float, Callable[[], object]]] = {k: {} for k in ("stepping", *variants)}
    for seconds in (short, long):
        t, u, names = scenario_trace(valve, seconds)
        inp = work / f"{valve}_{seconds:g}s.csv"
        write_csv(inp, t, names, u, signal_units(model))
        runs["stepping"][seconds] = lambda t=t, u=u: simulate(model, t, u)
        for i, options in enumerate(variants):
            argv = simulate_argv(valve, inp, work / f"{valve}_{seconds:g}s_out{i}", options)
            runs[options][seconds] = lambda argv=argv: main(argv)
    walls = {k: {s: np.inf for s in f} for k, f in runs.items()}
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        for _ in range(repeat):
            for k, f in runs.items():
                for seconds, run in f.items():
                    t0 = time.perf_counter()
                    rc = run()
                    walls[k][seconds] = min(walls[k][seconds], time.perf_counter() - t0)
                    if k != "stepping" and rc != 0:
                        raise RuntimeError(f"simulate {valve} {k} exited {rc}")
    span = long - short
    return {k: span / max(w[long] - w[short], 1e-9) for k, w in walls.items()}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="valve-emulators bench replay", description=__doc__.split("\n\n")[0])
    p.add_argument("valves", nargs="*", metavar="VALVE", help=f"valves (default: {', '.join(all_valves())})")
    p.add_argument("--short", type=positive_float, default=2.0, help="simulated seconds of the short run (default 2)")
    p.add_argument("--long", type=positive_float, default=30.0, help="simulated seconds of the long run (default 30)")
    p.add_argument("--repeat", type=int, default=2, help="runs of each, the best counts (default 2)")
    p.add_argument("--with", dest="variants", action="append", metavar="OPTIONS",
                   help="simulate options of one row per valve, e.g. --with='--every 10'; repeatable; '' is "
                   f"the default simulate (default: {' and '.join(repr(v) for v in DEFAULT_VARIANTS)})")
    args = p.parse_args(argv)
    valves = args.valves or all_valves()
    variants = tuple(dict.fromkeys(args.variants)) if args.variants else DEFAULT_VARIANTS
    unknown = [v for v in valves if v not in all_valves()]
    if unknown or not 0 < args.short < args.long or args.repeat < 1:
        p.error(f"unknown valve(s) {', '.join(unknown)}; valid: {', '.join(all_valves())}" if unknown
                else "need 0 < --short < --long and --repeat >= 1")
    print(f"machine: {machine_description()}\n")
    print(f"real-time factor as the difference of a {args.short:g} s and a {args.long:g} s run "
          f"(best of {args.repeat}); share = end to end / stepping alone\n")
    print("| valve | simulate options | stepping alone | simulate end to end | share |")
    print("|---|---|---|---|---|")
    for valve in valves:
        r = measure(valve, args.short, args.long, args.repeat, variants=variants)
        for options in variants:
            print(f"| {valve} | {options or '(default)'} | {r['stepping']:.1f} | {r[options]:.1f} | "
                  f"{r[options] / r['stepping']:.0%} |", flush=True)
    return 0
