"""``valve-emulators simulate VALVE --inputs IN.csv --out OUT.csv``."""

from __future__ import annotations

import argparse
import re
import time

import numpy as np

from ..params import ParameterError, check_setting, parse_scalar
from ..simulate import (
    Trace,
    TraceError,
    check_inputs,
    check_run,
    from_command_columns,
    read_csv,
    signal_hint,
    signal_units,
    simulate,
    write_trace,
)
from .common import add_model_arguments, fail, model_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="replay an input CSV through the node's fixed-rate stepper",
        description="Replay IN.csv (time + one column per input signal, SI, held between samples) through "
        "the same fixed-rate stepper the node uses; write every output signal, one row per tick (or per N ticks, "
        "--every N). A CSV written "
        "by `valve-emulators demo` is accepted as it is: its command_<input> columns are the inputs, its recorded "
        "outputs are left out.",
    )
    add_model_arguments(p)
    p.add_argument("--inputs", required=True, metavar="IN.csv",
                   help="input trace: a 'time' column (s, strictly increasing) and one column per input signal "
                   "named like its topic, SI units, pressures absolute Pa (or a demo CSV with command_<input> "
                   "columns); '#' lines are comments; a units line after the header ('# units: time=s,"
                   "pedal_travel=m,...') is checked: a column in another unit than the valve's is refused")
    p.add_argument("--out", required=True, metavar="OUT.csv",
                   help="output trace written: 'time' and every output signal, one row per tick plus the "
                   "initial state, the units line after the header, each value exact (the shortest digits "
                   "that read back as the same double); a name "
                   "ending .npz writes the same columns as a numpy archive instead (np.load(OUT)['time'], "
                   "exact, no text formatting)")
    p.add_argument("--every", default="1", metavar="N",
                   help="write the initial state and every Nth tick after it (default 1: every tick); the "
                   "stepping still runs every tick, only the output is thinned")
    p.add_argument("--rate", default=None, metavar="HZ",
                   help="tick rate, 1-100000 Hz (default: rate_hz of --params, else the valve's node rate)")
    p.set_defaults(func=run)


def parse_every(text: str) -> int:
    """``--every N``: a whole number >= 1, else ValueError naming the option."""
    if not re.fullmatch(r"\s*[0-9]+\s*", text) or int(text) < 1:
        raise ValueError(f"--every {text}: need a whole number of ticks >= 1")
    return int(text)


def run(args: argparse.Namespace) -> int:
    try:
        every = parse_every(args.every)
        model = model_from_args(args)
        if args.rate is not None:
            rate = check_setting("rate_hz", parse_scalar(args.rate, f"--rate {args.rate}"), f"--rate {args.rate}")
        elif "rate_hz" in model.file_settings:
            rate = float(model.file_settings["rate_hz"].value)
        else:
            rate = None
    except (ParameterError, ValueError) as exc:
        return fail(str(exc))
    try:
        trace = read_csv(args.inputs, model)
        commands = from_command_columns(trace, model)
    except TraceError as exc:
        return fail(f"{exc}; {signal_hint(model)}")
    note = ""
    if commands is not trace:  # the demo's CSV: replay its commands, leave its recorded outputs out
        recorded = [n for n in model.output_names() if n in commands.columns]
        trace = Trace(commands.time, {k: v for k, v in commands.columns.items() if k not in recorded})
        note = f" (inputs from the command_* columns; {len(recorded)} recorded output column(s) left out)"
    try:
        u = check_inputs(model, trace)
    except TraceError as exc:
        return fail(f"{args.inputs}: {exc}")
    try:
        check_run(model, float(trace.time[0]), float(trace.time[-1] - trace.time[0]), rate or model.default_rate_hz)
    except TraceError as exc:
        return fail(f"{args.inputs}: {exc}")
    t_wall = time.perf_counter()
    res = simulate(model, trace.time, u, rate)
    wall = time.perf_counter() - t_wall
    try:
        write_trace(args.out, res.time[::every], res.output_names, res.outputs[::every], signal_units(model))
    except OSError as exc:
        return fail(f"{args.out}: {exc.strerror or exc}")
    failed = int(np.count_nonzero(res.status == 2))
    span = res.time[-1] - res.time[0]
    thinned = f" (every {every} ticks)" if every > 1 else ""
    failures = f"; {failed} failed tick(s) reset to rest" if failed else ""
    print(f"{model.name}: {len(res.time) - 1} ticks at {res.stepper.rate_hz:g} Hz ({span:g} s simulated in "
          f"{wall:.2f} s wall) -> {args.out}{thinned}{note}{failures}")
    return 0
