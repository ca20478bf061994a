#!/usr/bin/env python3
"""`simulate` end to end with the CSV reader and writer of an older revision beside this tree's, in one run.

A benchmark, not a test: for each valve, the bench replay scenario (`valve-emulators bench replay`,
one input row per tick) of --short and --long simulated seconds is replayed by the same CLI
(`valve-emulators simulate VALVE --inputs IN.csv --out OUT.csv`), once with `read_csv` / `write_trace`
of `valve_emulators/simulate.py` at REV (loaded from `git show REV:...`; its input file written by its
own writer, so its bulk reader takes it) and once with this tree's (input with the units line), and
the stepping alone beside both. Real-time factors as bench replay computes them (difference of the
long and the short run, best of --repeat, all runs of a valve interleaved); both output files must
hold the same doubles, bit for bit, or it stops.

    .venv/bin/python tools/csv_io_ab.py [--rev 1f1bee6] [--repeat 4] [VALVE ...]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from valve_emulators import simulate as new
from valve_emulators.bench import all_valves, machine_description
from valve_emulators.cli import main as cli_main
from valve_emulators.cli import simulate as cli_sim
from valve_emulators.models import create
from valve_emulators.replaybench import scenario_trace

ROOT = Path(__file__).resolve().parent.parent


def load_old(rev: str, work: Path):  # noqa: ANN201 - a module
    src = subprocess.run(["git", "show", f"{rev}:valve_emulators/simulate.py"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    path = work / "old_simulate.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("valve_emulators._simulate_at_rev", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def measure(valve: str, old, short: float, long: float, repeat: int, work: Path) -> dict[str, float]:  # noqa: ANN001
    model = create(valve)
    new.simulate(model, *scenario_trace(valve, 0.05)[:2])  # compiled kernels loaded outside the timing
    io_new = (cli_sim.read_csv, cli_sim.write_trace)
    io_old = (lambda path, model=None: old.read_csv(path),
              lambda path, t, names, values, units=None: old.write_trace(path, t, names, values))
    runs: dict[str, dict[float, Callable[[], None]]] = {"stepping": {}, "before": {}, "after": {}}

    def cli(io: tuple, argv: list[str]) -> None:
        cli_sim.read_csv, cli_sim.write_trace = io
        try:
            if cli_main(argv) != 0:
                raise RuntimeError(f"simulate {argv} failed")
        finally:
            cli_sim.read_csv, cli_sim.write_trace = io_new

    for s in (short, long):
        t, u, names = scenario_trace(valve, s)
        a, b = work / f"{valve}_{s:g}_before.csv", work / f"{valve}_{s:g}_after.csv"
        old.write_csv(a, t, names, u)
        new.write_csv(b, t, names, u, new.signal_units(model))
        runs["stepping"][s] = lambda t=t, u=u: new.simulate(model, t, u)
        runs["before"][s] = lambda a=a: cli(io_old, ["simulate", valve, "--inputs", str(a), "--out",
                                                     str(work / "out_before.csv")])
        runs["after"][s] = lambda b=b: cli(io_new, ["simulate", valve, "--inputs", str(b), "--out",
                                                    str(work / "out_after.csv")])
    walls = {k: {s: np.inf for s in (short, long)} for k in runs}
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        for _ in range(repeat):
            for k, f in runs.items():
                for s, run in f.items():
                    t0 = time.perf_counter()
                    run()
                    walls[k][s] = min(walls[k][s], time.perf_counter() - t0)
    before, after = old.read_csv(work / "out_before.csv"), new.read_csv(work / "out_after.csv")
    same = np.array_equal(before.time, after.time) and before.columns.keys() == after.columns.keys() and all(
        before.columns[n].tobytes() == after.columns[n].tobytes() for n in before.columns)
    if not same:
        raise SystemExit(f"{valve}: the two output files differ")
    return {k: (long - short) / (w[long] - w[short]) for k, w in walls.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("valves", nargs="*", metavar="VALVE")
    ap.add_argument("--rev", default="1f1bee6", help="revision whose simulate.py reader/writer is 'before'")
    ap.add_argument("--short", type=float, default=2.0)
    ap.add_argument("--long", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=4)
    args = ap.parse_args()
    print(f"machine: {machine_description()}; before = CSV I/O of {args.rev}, after = this tree; "
          f"best of {args.repeat}\n")
    print("| valve | stepping alone | end to end, before | share | end to end, after | share | after / before |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="csv_io_ab_") as tmp:
        old = load_old(args.rev, Path(tmp))
        for valve in args.valves or all_valves():
            with tempfile.TemporaryDirectory(dir=tmp) as sub:
                r = measure(valve, old, args.short, args.long, args.repeat, Path(sub))
            print(f"| {valve} | {r['stepping']:.1f} | {r['before']:.1f} | {r['before'] / r['stepping']:.0%} | "
                  f"{r['after']:.1f} | {r['after'] / r['stepping']:.0%} | {r['after'] / r['before']:.2f}x |",
                  flush=True)


if __name__ == "__main__":
    main()
