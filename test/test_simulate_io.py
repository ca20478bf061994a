"""``simulate``'s CSV I/O in bulk: the writer's bytes and the reader's traces equal to row by row; the
reader's messages; the input check in one numpy pass equal to the per-value check."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from valve_emulators import simulate as sim
from valve_emulators.models import VALVES, create
from valve_emulators.simulate import Trace, TraceError, check_inputs, read_csv, write_csv

SPECIALS = [0.0, -0.0, 1e-05, 1e-4, 1e16, 1e15, 123456789012345678.0, 5e-324, 2.2250738585072014e-308,
            1.7976931348623157e308, math.pi, 0.1 + 0.2, math.inf, -math.inf, math.nan, -1.5, 3.0]


def _reference_write(path: Path, time: np.ndarray, names: list[str], values: np.ndarray) -> None:
    """What write_csv wrote before it went in bulk: csv.writer with repr of every value."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", *names])
        for t, row in zip(time, values):
            w.writerow([repr(float(t)), *(repr(float(v)) for v in row)])


def _random_values(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    mant = rng.standard_normal(shape)
    return mant * 10.0 ** rng.integers(-12, 18, shape)


@pytest.mark.parametrize("fast", [True, False])
def test_write_csv_writes_the_bytes_csv_writer_with_repr_wrote_for_blocks_with_nan_or_without_orjson(
        tmp_path, monkeypatch, fast):
    """A block with a NaN or an infinity, and every block without orjson, is written with ``repr``
    (a finite block with orjson: the same digits, ``test_csv_units.py``)."""
    if not fast:
        monkeypatch.setattr(sim, "orjson", None)
    rng = np.random.default_rng(3)
    values = _random_values(rng, (400, 5))
    values[:len(SPECIALS), 0] = SPECIALS
    values[len(SPECIALS):2 * len(SPECIALS), 1] = SPECIALS
    time = np.arange(400) / 1000.0
    names = ["delivery_pressure", "a", "b", "c", "d"]
    ours, ref = tmp_path / "ours.csv", tmp_path / "ref.csv"
    write_csv(ours, time, names, values)
    _reference_write(ref, time, names, values)
    assert ours.read_bytes() == ref.read_bytes()


def test_written_values_read_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(4)
    values = _random_values(rng, (300, 3))
    values[:len(SPECIALS), 2] = SPECIALS
    time = np.cumsum(rng.random(300)) + 0.1
    write_csv(tmp_path / "x.csv", time, ["a", "b", "c"], values)
    trace = read_csv(tmp_path / "x.csv")
    assert np.array_equal(trace.time, time)
    got = np.column_stack([trace.columns[n] for n in "abc"])
    assert np.array_equal(got, values, equal_nan=True)
    assert np.array_equal(np.signbit(got), np.signbit(values))


MALFORMED = [
    ("time,a\n0,1\n1\n", r"f.csv:3: 1 fields, header has 2"),
    ("time,a\n0,1\n1,x\n", r"f.csv:3: a = .x. is not a number"),
    ("time,a\n0,1\n1,2,3\n", r"f.csv:3: 3 fields, header has 2"),
    ("a,b\n0,1\n", r"no 'time' column"),
    ("time,a,a\n0,1,2\n", r"duplicate column names"),
    ("# only a comment\n", r"empty file"),
    ("time,a\n", r"no data rows"),
]


@pytest.mark.parametrize("text, message", MALFORMED)
def test_malformed_files_keep_the_row_reader_s_messages(tmp_path, text, message):
    path = tmp_path / "f.csv"
    path.write_text(text)
    with pytest.raises(TraceError, match=message):
        read_csv(path)


# -- the reader: in bulk for a plain file, the same trace as row by row -------------------------------
def _outcome(read, path: Path) -> tuple[str, object]:
    try:
        trace = read(path)
    except TraceError as exc:
        return "error", str(exc)
    return "trace", (list(trace.columns), trace.time.tobytes(), [c.tobytes() for c in trace.columns.values()],
                     trace.units)


def test_a_plain_file_is_read_in_bulk_bit_for_bit_as_row_by_row(tmp_path):
    rng = np.random.default_rng(6)
    values = _random_values(rng, (20_000, 3))
    time = np.cumsum(rng.random(20_000))
    path = tmp_path / "plain.csv"
    write_csv(path, time, ["a", "b", "c"], values)
    assert sim._read_plain_csv(path) is not None  # the bulk path, not the fallback
    assert _outcome(read_csv, path) == _outcome(sim._read_rows, path)


@pytest.mark.parametrize("text", [
    "time,a\n0,1\n1,2\n", "\ufefftime,a\r\n0,1\r\n1,2\r\n", "time,a\n0,1\n1,2", "time,a\n+0,-1\n.5,5.\n1.e3,1E+05\n",
    "a,time\n1,0\n", "time\n0\n1\n", "time,a\n-0,-0.0\n1,1e-400\n2,1e400\n",
])
def test_plain_files_take_the_bulk_path(tmp_path, text):
    path = tmp_path / "f.csv"
    path.write_bytes(text.encode())
    assert sim._read_plain_csv(path) is not None
    assert _outcome(read_csv, path) == _outcome(sim._read_rows, path)


@pytest.mark.parametrize("text", [
    "# c\ntime,a\n0,1\n", "time,a\n0,1\n\n1,2\n", "time,a\n0,nan\n", "time,a\n0,inf\n", "time,a\n0, 1\n",
    'time,a\n0,"1"\n', "time,a\n0,\n", "time,a\n0,1\r1,2\n", "time,a\n0,1,2\n", "time,a\n0\n", "time,a\n0,1e\n",
    "time,a\n0,1.2.3\n", "time,a\n0,--1\n", "time,a b\n0,1\n", "time,a\n", "time,a,a\n0,1,2\n", "a,b\n0,1\n",
    "time,a\n0,1\n1,2\n#c\n", "time,a\n0,1\n1,2\r", "time,a\n0,1_0\n", "time,a\n0,e5\n", "time,a\n0,.\n", "",
])
def test_anything_else_goes_to_the_row_reader(tmp_path, text):
    path = tmp_path / "f.csv"
    path.write_bytes(text.encode())
    assert sim._read_plain_csv(path) is None
    assert _outcome(read_csv, path) == _outcome(sim._read_rows, path)


def test_the_row_and_line_limits_hold_in_bulk(tmp_path, monkeypatch):
    path = tmp_path / "f.csv"
    path.write_bytes(b"time,a\n0,1\n1,2\n2,3\n")
    monkeypatch.setattr(sim, "MAX_ROWS", 2)
    assert sim._read_plain_csv(path) is None
    with pytest.raises(TraceError, match="more than 2 data rows"):
        read_csv(path)
    monkeypatch.setattr(sim, "MAX_ROWS", 3)
    monkeypatch.setattr(sim, "MAX_LINE_BYTES", 4)
    assert sim._read_plain_csv(path) is None
    with pytest.raises(TraceError, match="line longer than 4 bytes"):
        read_csv(path)


_plain_cell = st.one_of(st.floats().map(repr),
                        st.floats(allow_nan=False, allow_infinity=False).map(lambda v: f"{v:.9e}"),
                        st.text(alphabet="0123456789+-.eE", max_size=6))


@pytest.mark.slow
@settings(max_examples=400, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(rows=st.lists(st.lists(_plain_cell, min_size=1, max_size=4), min_size=1, max_size=8),
       crlf=st.booleans(), final_newline=st.booleans(),
       units=st.sampled_from(["", "# units: time=s,a=Pa\n", "#units:a=m^3/s , b = N m\r\n", "# units: b\n",
                              "# units: time=s,zz=Pa\n", "# Units: a=Pa,a=Pa\n", "# a comment\n"]))
def test_bulk_and_row_reader_agree_on_any_rows_of_plain_characters(tmp_path_factory, rows, crlf, final_newline,
                                                                      units):
    end = "\r\n" if crlf else "\n"
    text = "time,a,b\n" + units + end.join(",".join(r) for r in rows) + (end if final_newline else "")
    path = tmp_path_factory.getbasetemp() / "plain_fuzz.csv"
    path.write_bytes(text.encode())
    assert _outcome(read_csv, path) == _outcome(sim._read_rows, path)


# -- the input check in one pass --------------------------------------------------------------------
def _reference_check(model, trace: Trace) -> str | None:
    """What check_inputs refused before it went in one pass: the first bad row of the first bad column."""
    for name in model.input_names():
        col = trace.columns[name]
        bad = [i for i in range(len(col)) if model.check_input(name, float(col[i])) is not None]
        if bad:
            return f"row {bad[0] + 2}: {model.check_input(name, float(col[bad[0]]))}"
    return None


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_the_input_check_in_one_pass_refuses_what_the_per_value_check_refuses(valve):
    model = create(valve)
    rng = np.random.default_rng(7)
    for sig in model.inputs:
        lo, hi = sig.minimum, sig.maximum
        edges = np.array([lo, hi, np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf), np.nan, np.inf, -np.inf,
                          -0.0, 0.0, sig.default, 5e-324, -1e308, 1e308])
        span = (hi - lo) if np.isfinite(hi - lo) else 1e7
        base = lo if np.isfinite(lo) else sig.default - span / 2
        values = np.concatenate([edges, base + span * rng.uniform(-0.2, 1.2, 200)])
        per_value = np.array([model.check_input(sig.name, float(v)) is not None for v in values])
        first = model.first_refused_input(sig.name, values)
        assert first == (int(np.argmax(per_value)) if per_value.any() else None), sig.name
        for i in range(len(values)):
            one = model.first_refused_input(sig.name, values[i:i + 1])
            assert (one is not None) == per_value[i], (sig.name, values[i])
    n = 300
    for trial in range(40):  # whole traces, zero to several bad values in several columns: the same message
        cols = {s.name: np.full(n, s.default) for s in model.inputs}
        for _ in range(trial % 4):
            sig = model.inputs[rng.integers(len(model.inputs))]
            cols[sig.name][rng.integers(n)] = rng.choice([np.nan, np.inf, sig.minimum - 1.0, sig.maximum * 2 + 1.0])
        trace = Trace(np.arange(n) / 1000.0, cols)
        expected = _reference_check(model, trace)
        if expected is None:
            assert np.array_equal(check_inputs(model, trace), np.column_stack(list(cols.values())))
        else:
            with pytest.raises(TraceError) as err:
                check_inputs(model, trace)
            assert str(err.value) == expected
