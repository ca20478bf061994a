"""Offline replay of an input trace through the node's own fixed-rate stepper.

CSV format (both directions, and the demo's and ``gap``'s): a header row, a
``time`` column in seconds (strictly increasing), then one column per signal
named exactly like the topic, values in SI units (pressures absolute Pa).
The line after the header may declare the units, ``# units: time=s,
delivery_pressure=Pa,...`` (:data:`UNITS_TAG`): every writer here writes it
from the model's signal declarations, every reader that knows the model
refuses a column whose declared unit is not the model's
(:func:`check_units`); a file without it (older files, hand-written ones) is
read as SI. Inputs are held between samples; a sample that falls inside a
tick splits the tick there (the same sub-tick event mechanism the node uses
for message receive times).
"""

from __future__ import annotations

import codecs
import csv
import io
import math
import re
from array import array
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .models.base import ValveModel
from .params import check_setting
from .stepper import FixedRateStepper

try:  # the fast exact float formatting of write_csv (a declared requirement; without it, repr row by row)
    import orjson
except ImportError:  # pragma: no cover - orjson is in setup.py's install_requires
    orjson = None


class TraceError(ValueError):
    """An input trace that cannot be replayed (the message says why)."""


@dataclass
class Trace:
    """Columns of a CSV trace: ``time`` plus named signals; ``units`` as the file's units line declared them
    (column -> unit, ``time`` included; empty for a file without one)."""

    time: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time)


#: ``simulate`` holds every output of every tick: at most this much (so a trace
#: whose time column spans years is refused, not allocated)
MAX_OUTPUT_BYTES = 256 * 2**20
#: input rows read at most (each row is held as 8 bytes per column)
MAX_ROWS = 5_000_000
#: longest CSV line read
MAX_LINE_BYTES = 2**20
#: a tick is placed to this fraction of itself: larger times cannot be resolved in float64
TIME_RESOLUTION_TICKS = 1e-3
_NUMBER = re.compile(r"^\s*[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|inf|infinity|nan)\s*$",
                     re.IGNORECASE)


#: the comment line that declares the columns' units: ``# units: time=s,delivery_pressure=Pa``
UNITS_TAG = "# units:"
_UNITS_LINE = re.compile(r"^\s*#\s*units\s*:(.*)$", re.IGNORECASE | re.DOTALL)
_UNITS_LINE_BYTES = re.compile(rb"#[ \t]*units[ \t]*:([^\r\n]*)\r?\n", re.IGNORECASE)
_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def signal_units(model: ValveModel) -> dict[str, str]:
    """Column -> unit of every column a trace of ``model`` can have: ``time`` (s), each input and output
    (its :class:`~valve_emulators.models.base.Signal` unit, the DBC's too) and the demo's ``command_<input>``."""
    units = {"time": "s"}
    units.update({s.name: s.unit for s in (*model.inputs, *model.outputs)})
    units.update({COMMAND_PREFIX + s.name: s.unit for s in model.inputs})
    return units


def units_line(names: list[str], units: Mapping[str, str]) -> str:
    """The units line (no line end) of the columns ``names`` that ``units`` has a unit for."""
    pairs = []
    for n in names:
        if n in units:
            u = str(units[n]).strip()
            if not u or any(c in u for c in ",=\r\n"):
                raise ValueError(f"unit {units[n]!r} of {n}: need a non-empty unit without ',', '=' or a line end")
            pairs.append(f"{n}={u}")
    return f"{UNITS_TAG} {','.join(pairs)}"


def parse_units(text: str, where: str) -> dict[str, str] | None:
    """The ``column -> unit`` of a units line, None if ``text`` is not one; TraceError if it is malformed."""
    m = _UNITS_LINE.match(text.rstrip("\r\n"))
    if m is None:
        return None
    units: dict[str, str] = {}
    for pair in m.group(1).split(","):
        name, eq, unit = (p.strip() for p in pair.partition("="))
        if not eq or not _COLUMN_NAME.fullmatch(name) or not unit:
            raise TraceError(f"{where}: units line: {pair.strip()[:40]!r} is not column=unit "
                             f"(e.g. '{UNITS_TAG} time=s,delivery_pressure=Pa')")
        if name in units:
            raise TraceError(f"{where}: units line: {name} given twice")
        units[name] = " ".join(unit.split())
    return units


def _check_units_columns(units: dict[str, str], header: list[str], where: str) -> None:
    unknown = [n for n in units if n not in header]
    if unknown:
        raise TraceError(f"{where}: units line names {', '.join(unknown)}, not column(s) of the header "
                         f"({', '.join(header)})")


def check_units(trace: Trace, model: ValveModel, source: str | Path = "") -> None:
    """TraceError unless every unit the file declared is the model's for that column (:func:`signal_units`).

    Columns the model does not know are not judged here (the input check refuses or ``gap`` ignores
    them); a file without a units line passes (read as SI).
    """
    expected = signal_units(model)
    for name, found in trace.units.items():
        want = expected.get(name)
        if want is not None and found != want:
            where = f"{source}: " if source else ""
            raise TraceError(f"{where}column {name}: unit {found!r} in the units line, {model.name} expects "
                             f"{want!r} (SI; pressures absolute Pa): convert the column to {want} and declare it "
                             "so")


def _text_lines(fh: BinaryIO, path: Path) -> Iterator[str]:
    """The file's lines as text: UTF-8 (a leading BOM dropped), each line bounded."""
    lineno = 0
    while True:
        raw = fh.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        lineno += 1
        if len(raw) > MAX_LINE_BYTES:
            raise TraceError(f"{path}:{lineno}: line longer than {MAX_LINE_BYTES} bytes")
        if lineno == 1 and raw.startswith(codecs.BOM_UTF8):
            raw = raw[len(codecs.BOM_UTF8):]
        try:
            yield raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise TraceError(f"{path}:{lineno}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at column "
                             f"{exc.start + 1})") from None


#: files up to this size are first tried in bulk (:func:`_read_plain_csv`)
MAX_BULK_READ_BYTES = 64 * 2**20
_HEADER = re.compile(rb"[A-Za-z_][A-Za-z0-9_]*(?:,[A-Za-z_][A-Za-z0-9_]*)*\r?\n")
_PLAIN_BODY = b"0123456789+-.eE,\r\n"  # every byte of a plain data row
_BULK_BLOCK_LINES = 8192


def _read_plain_csv(path: Path) -> Trace | None:
    """The common file in bulk, or None for anything the row reader must judge.

    Plain means: a header of identifier-like names including a unique
    ``time``, then only rows of exactly that many decimal numbers (digits,
    sign, point, exponent; no blanks, comments, quotes, ``nan`` or ``inf``),
    each line within :data:`MAX_LINE_BYTES`, at most :data:`MAX_ROWS` rows.
    Every such number matches :data:`_NUMBER` and ``float`` reads it as the
    row reader does; any field ``float`` refuses sends the file to the row
    reader, which gives the message. Returns the same trace as the row reader.
    """
    try:
        if path.stat().st_size > MAX_BULK_READ_BYTES:
            return None
        data = path.read_bytes()
    except OSError:
        return None  # the row reader reports it
    bom = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    head = _HEADER.match(data, bom)
    if head is None or head.end() > MAX_LINE_BYTES:
        return None
    header = data[bom:head.end()].rstrip(b"\r\n").decode("ascii").split(",")
    units: dict[str, str] = {}
    declared = _UNITS_LINE_BYTES.match(data, head.end())
    if declared is not None:  # the units line right after the header; any problem: the row reader says it
        try:
            units = parse_units(data[declared.start():declared.end()].decode("utf-8"), str(path)) or {}
            _check_units_columns(units, header, str(path))
        except (TraceError, UnicodeDecodeError):
            return None
        if declared.end() - head.end() > MAX_LINE_BYTES:
            return None
    body = data[head.end() if declared is None else declared.end():]
    if "time" not in header or len(set(header)) != len(header) or not body or body.translate(None, _PLAIN_BODY):
        return None
    if body.endswith(b"\r"):
        return None  # a lone carriage return: the csv module's line rules apply
    if not body.endswith(b"\n"):
        body += b"\n"
    raw = np.frombuffer(body, dtype=np.uint8)
    ends = np.flatnonzero(raw == ord("\n"))
    if len(ends) > MAX_ROWS:
        return None
    k = len(header)
    table = np.empty((len(ends), k))
    start = 0
    for first in range(0, len(ends), _BULK_BLOCK_LINES):
        e = ends[first:first + _BULK_BLOCK_LINES]
        stop = int(e[-1]) + 1
        block, b, e = body[start:stop], raw[start:stop], e - start
        starts = np.concatenate([[0], e[:-1] + 1])
        returns = np.flatnonzero(b == ord("\r"))
        if (np.any(b[returns + 1] != ord("\n"))  # a lone carriage return: the csv module's line rules apply
                or np.any(e - starts + 1 > MAX_LINE_BYTES)
                or np.any(np.add.reduceat(b == ord(","), starts, dtype=np.intp) != k - 1)):
            return None
        numbers = _parse_numbers(block.replace(b"\r", b"").replace(b"\n", b","))
        if numbers is None or numbers.size != len(e) * k:
            return None
        table[first:first + len(e)] = numbers.reshape(-1, k)
        start = stop
    cols = {h: table[:, j].copy() for j, h in enumerate(header)}
    time = cols.pop("time")
    return Trace(time, cols, units)


def _parse_numbers(fields: bytes) -> np.ndarray | None:
    """The comma-terminated numbers ``fields`` (``b"1.5,-2,"``) as float64, each as ``float`` reads it; None if
    ``float`` refuses one.

    In one ``orjson`` parse (a JSON array: correctly rounded, as ``float``) where the text is JSON numbers;
    anything JSON does not have (``+1``, ``.5``, ``5.``, ``01``, ``1e400``) with ``float`` field by field. The
    one JSON number ``float`` reads otherwise, the integer ``-0`` (JSON: 0, ``float``: -0.0), goes there too.
    """
    if orjson is not None and b",-0," not in b"," + fields:
        try:
            return np.array(orjson.loads(b"[" + fields[:-1] + b"]"), dtype=np.float64)
        except (orjson.JSONDecodeError, OverflowError, ValueError, TypeError):
            pass  # float says what it makes of it
    items = fields.split(b",")[:-1]
    try:
        return np.fromiter(map(float, items), np.float64, len(items))
    except ValueError:
        return None


def read_csv(path: str | Path, model: ValveModel | None = None) -> Trace:
    """Read a trace; raises :class:`TraceError` for anything malformed.

    Numbers are plain decimal (``1e30``, ``.5``, ``nan``, ``inf``; no digit
    separators); an empty field is NaN. At most :data:`MAX_ROWS` data rows.
    A units line (:data:`UNITS_TAG`, before the first data row) goes to
    :attr:`Trace.units`; with ``model`` every declared unit is checked
    against it (:func:`check_units`). A plain file, with or without the
    units line after its header, is read in bulk (:func:`_read_plain_csv`),
    anything else row by row; both give the same trace.
    """
    path = Path(path)
    plain = _read_plain_csv(path)
    trace = plain if plain is not None else _read_rows(path)
    if model is not None:
        check_units(trace, model, path)
    return trace


def _read_rows(path: Path) -> Trace:
    """:func:`read_csv` row by row: every check, and the message of the first failing one."""
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise TraceError(f"{path}: {exc.strerror or exc}") from exc
    header: list[str] | None = None
    columns: list[array] = []
    units: dict[str, str] | None = None
    lineno = 0
    with fh:
        reader = csv.reader(_text_lines(fh, path))
        try:
            for row in reader:
                lineno = reader.line_num
                if not row or row[0].lstrip().startswith("#"):
                    declared = parse_units(",".join(row), f"{path}:{lineno}") if row else None
                    if declared is not None:
                        if columns and len(columns[0]):
                            raise TraceError(f"{path}:{lineno}: units line after the first data row (put it "
                                             "right after the header)")
                        if units is not None:
                            raise TraceError(f"{path}:{lineno}: a second units line")
                        units = declared
                        if header is not None:
                            _check_units_columns(units, header, f"{path}:{lineno}")
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    if "time" not in header:
                        raise TraceError(f"{path}:{lineno}: no 'time' column (header: {', '.join(header)})")
                    if len(set(header)) != len(header):
                        raise TraceError(f"{path}:{lineno}: duplicate column names in {header}")
                    columns = [array("d") for _ in header]
                    if units is not None:
                        _check_units_columns(units, header, f"{path}:{lineno}")
                    continue
                if len(row) != len(header):
                    raise TraceError(f"{path}:{lineno}: {len(row)} fields, header has {len(header)}")
                if len(columns[0]) >= MAX_ROWS:
                    raise TraceError(f"{path}:{lineno}: more than {MAX_ROWS} data rows (simulate's input limit)")
                for col, name, v in zip(columns, header, row):
                    if v.strip() == "":
                        col.append(math.nan)
                    elif _NUMBER.match(v):
                        col.append(float(v))
                    else:
                        raise TraceError(f"{path}:{lineno}: {name} = {v.strip()[:40]!r} is not a number")
        except csv.Error as exc:
            raise TraceError(f"{path}:{reader.line_num}: not CSV ({exc})") from None
        except OSError as exc:
            raise TraceError(f"{path}: {exc.strerror or exc}") from exc
    if header is None:
        raise TraceError(f"{path}: empty file")
    if not len(columns[0]):
        raise TraceError(f"{path}: no data rows")
    cols = {h: np.frombuffer(c, dtype=np.float64).copy() for h, c in zip(header, columns)}
    time = cols.pop("time")
    return Trace(time, cols, units or {})


#: rows formatted at a time by :func:`write_csv` (bounds the text held in memory)
_WRITE_BLOCK_ROWS = 16384


def _format_rows(block: np.ndarray) -> bytes:
    """The CSV rows of ``block`` (2-D float64), each value the shortest digits that read back as the same double.

    Finite blocks in one ``orjson`` call (Ryu-style shortest round trip, C speed): Python's ``repr`` digits,
    written ``1e-7`` where ``repr`` writes ``1e-07`` and positionally between 1e-6 and 1e-4
    (``0.0000181`` for ``1.81e-05``). A block with a NaN or infinity (which orjson writes as ``null``), or any
    block without orjson, in ``repr`` (``nan``, ``inf``, ``-inf``) row by row.
    """
    if orjson is not None and block.size and np.isfinite(block).all():
        text = orjson.dumps(np.ascontiguousarray(block), option=orjson.OPT_SERIALIZE_NUMPY)
        return text[2:-2].replace(b"],[", b"\r\n") + b"\r\n"
    fmt = ",".join(["%r"] * block.shape[1]) + "\r\n"
    return "".join(fmt % tuple(row) for row in block.tolist()).encode("ascii")


def write_csv(path: str | Path, time: np.ndarray, names: list[str], values: np.ndarray,
              units: Mapping[str, str] | None = None) -> None:
    """``time`` and ``values`` (one row per time) under a header, each value exact (:func:`_format_rows`).

    With ``units`` (column -> unit, e.g. :func:`signal_units` of the model) the line after the header
    declares the unit of ``time`` and of every named column that has one (:func:`units_line`). Every value
    reads back (``float``, numpy, this module's readers) as the same double, bit for bit; lines end in
    ``\\r\\n`` as ``csv.writer``'s do.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = np.column_stack([np.asarray(time, dtype=np.float64), np.asarray(values, dtype=np.float64)])
    header = io.StringIO()
    csv.writer(header).writerow(["time", *names])
    if units is not None:
        header.write(units_line(["time", *names], {"time": "s", **units}) + "\r\n")
    with path.open("wb") as fh:
        fh.write(header.getvalue().encode("utf-8"))
        for first in range(0, len(table), _WRITE_BLOCK_ROWS):
            fh.write(_format_rows(table[first:first + _WRITE_BLOCK_ROWS]))


def write_trace(path: str | Path, time: np.ndarray, names: list[str], values: np.ndarray,
                units: Mapping[str, str] | None = None) -> None:
    """:func:`write_csv` (with its units line from ``units``), or for a path ending ``.npz`` numpy's archive
    of one float64 array per column.

    The archive holds ``time`` and each of ``names`` (``np.load(path)["time"]``),
    every value exact, written without formatting a number (SI, as the CSV; no units in it).
    """
    path = Path(path)
    if path.suffix.lower() != ".npz":
        write_csv(path, time, names, values, units)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    values = np.asarray(values, dtype=np.float64).reshape(len(time), len(names))
    columns = {"time": np.asarray(time, dtype=np.float64), **{n: values[:, j] for j, n in enumerate(names)}}
    with path.open("wb") as fh:
        np.savez(fh, **columns)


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
    units = {}
    for name, unit in trace.units.items():
        base = name[len(COMMAND_PREFIX):] if name.startswith(COMMAND_PREFIX) else None
        units[base if base in defaults else name] = unit
    return Trace(trace.time, columns, units)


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
        bad = model.first_refused_input(name, u[:, j])
        if bad is not None:
            raise TraceError(f"row {bad + 2}: {model.check_input(name, float(u[bad, j]))}")
    return u


def check_run(model: ValveModel, t0: float, span: float, rate_hz: float) -> int:
    """Ticks of a run of ``span`` s from ``t0`` at ``rate_hz``, or TraceError beyond the limits.

    The limits: outputs of every tick within :data:`MAX_OUTPUT_BYTES`; times
    small enough that float64 places a tick to :data:`TIME_RESOLUTION_TICKS`.
    """
    if not (math.isfinite(t0) and math.isfinite(span) and span >= 0.0):
        raise TraceError(f"time span {span!r} s from {t0!r} s is not a finite, non-negative span")
    t_max = TIME_RESOLUTION_TICKS / rate_hz / np.finfo(np.float64).eps
    t_end = max(abs(t0), abs(t0 + span))
    if t_end > t_max:
        raise TraceError(f"time {t_end:g} s is too large to place a {1.0 / rate_hz:g} s tick to "
                         f"{TIME_RESOLUTION_TICKS:g} of a tick in float64 (|time| must stay below {t_max:.3g} s at "
                         f"{rate_hz:g} Hz); shift the time column to start near 0")
    ticks = math.ceil(span * rate_hz - 1e-9) if span > 0 else 0
    row_bytes = 8 * (len(model.outputs) + 2)
    max_ticks = MAX_OUTPUT_BYTES // row_bytes - 1
    if ticks > max_ticks:
        raise TraceError(f"{span:g} s at {rate_hz:g} Hz is {ticks} ticks ({ticks * row_bytes / 2**30:.3g} GiB of "
                         f"outputs); simulate holds at most {MAX_OUTPUT_BYTES // 2**20} MiB of outputs, {max_ticks} "
                         f"ticks of {model.name} ({max_ticks / rate_hz:g} s at {rate_hz:g} Hz): split the trace or "
                         "lower the rate")
    return int(ticks)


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
    rate = check_setting("rate_hz", rate_hz or model.default_rate_hz, "simulate")
    time = np.asarray(time, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64).reshape(len(time), -1)
    t0 = float(time[0])
    span = float(time[-1] - t0) if duration is None else float(duration)
    n_ticks = check_run(model, t0, span, rate)
    rest = model.rest_state(model.fail_safe_inputs(inputs[0]))
    stepper = FixedRateStepper(model, rate, inputs=inputs[0], rest_state=rest, **stepper_options)
    stepper.reset(model.rest_state(inputs[0]), time=t0)
    y0 = stepper.outputs()
    ybuf, status = stepper.run(n_ticks, time[1:], inputs[1:])
    times = t0 + np.arange(n_ticks + 1) / rate
    return SimulationResult(times, np.vstack([y0[None, :], ybuf]), model.output_names(),
                            np.concatenate([[0], status]), stepper)
