"""``simulate``'s CSV writer in bulk: the same bytes as row by row; the reader's messages."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from valve_emulators.simulate import TraceError, read_csv, write_csv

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


def test_write_csv_writes_the_bytes_csv_writer_with_repr_wrote(tmp_path):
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
