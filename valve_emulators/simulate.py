"""Offline replay of an input trace through the node's own fixed-rate stepper.

CSV format (both directions): a header row, a ``time`` column in seconds
(strictly increasing), then one column per signal named exactly like the
topic, values in SI units (pressures absolute Pa). Inputs are held between
samples; a sample that falls inside a tick splits the tick there (the same
sub-tick event mechanism the node uses for message receive times).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .models.base import ValveModel
from .stepper import FixedRateStepper


class TraceError(ValueError):
    """An input trace that cannot be replayed (the message says why)."""


@dataclass
class Trace:
    """Columns of a CSV trace: ``time`` plus named signals."""

    time: np.ndarray
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.time)


def read_csv(path: str | Path) -> Trace:
    """Read a trace; raises :class:`TraceError` for anything malformed.

    A plain file (no quotes, numbers in every field) is parsed in bulk
    (:func:`_read_plain`); anything else, and every malformed file, by the
    row-by-row reader below, which gives the error messages.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            text = fh.read()
    except OSError as exc:
        raise TraceError(f"{path}: {exc.strerror or exc}") from exc
    fast = _read_plain(text)
    return fast if fast is not None else _read_rows(path, text)


def _read_rows(path: Path, text: str) -> Trace:
    """The row-by-row reader: every file, every error message."""
    rows = list(csv.reader(io.StringIO(text, newline="")))
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise TraceError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    if "time" not in header:
        raise TraceError(f"{path}: no 'time' column (header: {', '.join(header)})")
    if len(set(header)) != len(header):
        raise TraceError(f"{path}: duplicate column names in {header}")
    data = []
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TraceError(f"{path}:{lineno}: {len(row)} fields, header has {len(header)}")
        try:
            data.append([float(v) if v.strip() != "" else math.nan for v in row])
        except ValueError as exc:
            raise TraceError(f"{path}:{lineno}: not a number ({exc})") from exc
    if not data:
        raise TraceError(f"{path}: no data rows")
    return _trace(header, np.array(data, dtype=np.float64))


def _trace(header: list[str], arr: np.ndarray) -> Trace:
    cols = {h: arr[:, i] for i, h in enumerate(header)}
    time = cols.pop("time")
    return Trace(time, cols)


def _read_plain(text: str) -> Trace | None:
    """The trace of ``text`` in bulk, or None where the row-by-row reader must decide.

    Only for what ``csv.reader`` splits at every comma (no quote character,
    no bare carriage return), with the same comment and blank-line rules, a
    usable header and as many fields in every row; the values go through
    ``float`` exactly as row by row, all at once (an empty field, which the
    row reader takes as NaN, or a bad number: None).
    """
    if '"' in text or "\r" in text.replace("\r\n", "\n"):
        return None
    lines = [ln for ln in text.replace("\r\n", "\n").split("\n") if ln and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        return None
    header = [h.strip() for h in lines[0].split(",")]
    n = len(header)
    if "time" not in header or len(set(header)) != n:
        return None
    body = lines[1:]
    if any(ln.count(",") != n - 1 for ln in body):
        return None
    fields = ",".join(body).split(",")
    try:
        arr = np.fromiter(map(float, fields), dtype=np.float64, count=len(fields))
    except ValueError:
        return None
    return _trace(header, arr.reshape(len(body), n))


def write_csv(path: str | Path, time: np.ndarray, names: list[str], values: np.ndarray) -> None:
    """``time`` and ``values`` (one row per time) under a header, each value as ``repr(float)``.

    The same bytes as ``csv.writer`` with ``repr`` of every value (the
    shortest text that reads back as the same double), written in bulk.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = np.column_stack([np.asarray(time, dtype=np.float64), np.asarray(values, dtype=np.float64)])
    header = io.StringIO()
    csv.writer(header).writerow(["time", *names])
    fmt = ",".join(["%r"] * table.shape[1]) + "\r\n"
    with path.open("w", newline="") as fh:
        fh.write(header.getvalue())
        fh.writelines(fmt % tuple(row) for row in table.tolist())


#: the demo's CSV names the commanded inputs ``command_<input>`` (and its outputs by their own names)
COMMAND_PREFIX = "command_"


def from_command_columns(trace: Trace, model: ValveModel) -> Trace:
    """The demo's CSV as a replay trace: its ``command_<input>`` columns become the inputs.

    A trace without such columns is returned as it is. A NaN in a command
    column means the demo had not commanded that input (the valve held its
    value): the input's default before the first command, the last command
    after it. Every other column is kept (``gap`` reads the outputs there).
    """
    inputs = model.input_names()
    commanded = [n for n in inputs if COMMAND_PREFIX + n in trace.columns]
    if not commanded:
        return trace
    both = [n for n in commanded if n in trace.columns]
    if both:
        raise TraceError(f"both {', '.join(both)} and {', '.join(COMMAND_PREFIX + n for n in both)} are columns: "
                         f"name each input once")
    defaults = {s.name: s.default for s in model.inputs}
    columns = {}
    for name, col in trace.columns.items():
        base = name[len(COMMAND_PREFIX):] if name.startswith(COMMAND_PREFIX) else None
        if base in defaults:
            columns[base] = _held(col, defaults[base])
        else:
            columns[name] = col
    return Trace(trace.time, columns)


def _held(values: np.ndarray, default: float) -> np.ndarray:
    """``values`` with every NaN replaced by the last value before it (``default`` before the first)."""
    ok = ~np.isnan(values)
    if ok.all():
        return values
    last = np.maximum.accumulate(np.where(ok, np.arange(len(values)), -1))
    return np.where(last >= 0, values[np.maximum(last, 0)], default)


def signal_hint(model: ValveModel) -> str:
    return f"valid input signals for {model.name}: time, {', '.join(model.input_names())}"


def check_inputs(model: ValveModel, trace: Trace, *, allow_extra: bool = False) -> np.ndarray:
    """Validate ``trace`` against the model's inputs; returns the input matrix."""
    valid = model.input_names()
    unknown = [c for c in trace.columns if c not in valid]
    missing = [c for c in valid if c not in trace.columns]
    hint = signal_hint(model)
    if unknown and not allow_extra:
        raise TraceError(f"unknown column(s) {', '.join(unknown)}; {hint}")
    if missing:
        raise TraceError(f"missing input column(s) {', '.join(missing)}; {hint}")
    t = trace.time
    if not np.all(np.isfinite(t)):
        raise TraceError("time column has non-numeric or non-finite values")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 1
        raise TraceError(f"time must be strictly increasing (row {bad + 1}: {t[bad]} after {t[bad - 1]})")
    u = np.column_stack([trace.columns[n] for n in valid])
    for j, name in enumerate(valid):
        bad = [i for i in range(len(t)) if model.check_input(name, float(u[i, j])) is not None]
        if bad:
            raise TraceError(f"row {bad[0] + 2}: {model.check_input(name, float(u[bad[0], j]))}")
    return u


@dataclass
class SimulationResult:
    time: np.ndarray
    outputs: np.ndarray
    output_names: list[str]
    status: np.ndarray
    stepper: FixedRateStepper

    def column(self, name: str) -> np.ndarray:
        return self.outputs[:, self.output_names.index(name)]


def simulate(model: ValveModel, time: np.ndarray, inputs: np.ndarray, rate_hz: float | None = None,
             *, duration: float | None = None, **stepper_options: float) -> SimulationResult:
    """Replay ``inputs[k]`` (held from ``time[k]``) through a FixedRateStepper.

    The model starts settled at the first row's inputs (``rest_state``) and
    runs from ``time[0]`` to ``time[-1]`` (or ``time[0] + duration``). Returns
    one output row per tick, including the initial state at ``time[0]``.
    ``stepper_options`` (``rtol``, ``max_attempts``) go to the stepper.
    """
    rate = float(rate_hz or model.default_rate_hz)
    time = np.asarray(time, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64).reshape(len(time), -1)
    t0 = float(time[0])
    span = float(time[-1] - t0) if duration is None else float(duration)
    n_ticks = int(math.ceil(span * rate - 1e-9)) if span > 0 else 0
    rest = model.rest_state(model.fail_safe_inputs(inputs[0]))
    stepper = FixedRateStepper(model, rate, inputs=inputs[0], rest_state=rest, **stepper_options)
    stepper.reset(model.rest_state(inputs[0]), time=t0)
    y0 = stepper.outputs()
    ybuf, status = stepper.run(n_ticks, time[1:], inputs[1:])
    times = t0 + np.arange(n_ticks + 1) / rate
    return SimulationResult(times, np.vstack([y0[None, :], ybuf]), model.output_names(),
                            np.concatenate([[0], status]), stepper)
