#!/usr/bin/env python3
"""The real-time loop's own compute per tick, and numba's dispatch cost of a tuple argument.

A benchmark, not a test. ``rt_chunk`` on the virtual clock (``Kernels.virtual_clock_chunk``: it
never sleeps, so the wall time is the loop's compute), N ticks per valve from rest, the best and the
median of --repeat runs. Run it once per tree to compare two revisions, alternating them::

    PYTHONPATH=/path/to/tree .venv/bin/python tools/rt_loop_cost.py [--ticks 20000] [--repeat 5] [VALVE ...]
    .venv/bin/python tools/rt_loop_cost.py --dispatch

``--dispatch``: two njit functions called from Python side by side, one taking eight arrays, one a
named tuple of them (what ``trbdf2.Workspace`` is): the microseconds numba's dispatch costs a call.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time

import numpy as np


def loop_cost(valves: list[str], ticks: int, repeat: int) -> None:
    from valve_emulators.models import VALVES, load_class
    from valve_emulators.stepper import FixedRateStepper, kernels_for
    from valve_emulators.stepper import realtime as rt

    for name in valves or list(VALVES):
        model = load_class(VALVES[name])()
        kernel = kernels_for(type(model)).virtual_clock_chunk()
        runs = []
        for _ in range(repeat):
            st = FixedRateStepper(model, model.node_rate_hz)
            grid = rt.new_clock(int(round(st.dt * 1e9)), 1_000_000_000, 100)
            grid[rt.CK_K_END] = ticks
            now = np.array([1_000_000_000, 0], dtype=np.int64)  # [virtual instant, ns a reading costs]
            t0 = time.perf_counter()
            st.realtime_chunk(grid, 0.0, rt.Inbox(), rt.new_hist(), now, kernel=kernel)
            runs.append((time.perf_counter() - t0) / ticks * 1e6)
        print(f"{name}: {min(runs):.2f} us/tick (median {statistics.median(runs):.2f}, {ticks} ticks x {repeat})",
              flush=True)


def dispatch_cost(calls: int) -> None:
    import numba

    ws_type = collections.namedtuple("ws_type", "ctl atol xscale jac lu piv work stats")

    @numba.njit
    def flat(x, t0, t1, ctl, atol, xscale, jac, lu, piv, work, stats):  # noqa: ANN001, ANN202
        return x[0] + ctl[0] + stats[0]

    @numba.njit
    def packed(x, t0, t1, ws):  # noqa: ANN001, ANN202
        return x[0] + ws.ctl[0] + ws.stats[0]

    n = 8
    x = np.zeros(n)
    ws = ws_type(np.zeros(20), np.zeros(n), np.zeros(n), np.zeros((n, n)), np.zeros((n, n)),
                 np.zeros(n, np.int64), np.zeros((30, n)), np.zeros(12, np.int64))
    flat(x, 0.0, 1.0, *ws)
    packed(x, 0.0, 1.0, ws)
    for _ in range(2):
        t0 = time.perf_counter()
        for _ in range(calls):
            flat(x, 0.0, 1.0, ws.ctl, ws.atol, ws.xscale, ws.jac, ws.lu, ws.piv, ws.work, ws.stats)
        a = (time.perf_counter() - t0) / calls * 1e6
        t0 = time.perf_counter()
        for _ in range(calls):
            packed(x, 0.0, 1.0, ws)
        b = (time.perf_counter() - t0) / calls * 1e6
        print(f"eight arrays: {a:.2f} us a call; a named tuple of them: {b:.2f} us a call ({calls} calls)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("valves", nargs="*", help="valves (default: every registered one)")
    p.add_argument("--ticks", type=int, default=20000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--dispatch", action="store_true", help="numba's dispatch cost of a tuple argument instead")
    p.add_argument("--calls", type=int, default=200000)
    args = p.parse_args()
    if args.dispatch:
        dispatch_cost(args.calls)
    else:
        loop_cost(args.valves, args.ticks, args.repeat)


if __name__ == "__main__":
    main()
