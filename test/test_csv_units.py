"""One CSV format for demo, simulate and gap: the units line after the header, written from the model's
signal declarations, checked by every reader that knows the model; files without it still read."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from valve_emulators import simulate as sim
from valve_emulators.cli import main
from valve_emulators.gap.data import GapInputError, load
from valve_emulators.models import VALVES, create
from valve_emulators.simulate import (
    TraceError,
    from_command_columns,
    read_csv,
    signal_units,
    write_csv,
)


def _brake_inputs(seconds: float = 3.0, rate: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(seconds * rate) + 1) / rate
    pedal = np.clip((t - 0.5) * 0.01, 0.0, 0.012)
    supply = np.full_like(t, 101325.0 + 120 * 6894.757)
    return t, np.column_stack([pedal, supply])


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_signal_units_are_the_model_s_declarations(valve):
    model = create(valve)
    units = signal_units(model)
    assert units["time"] == "s"
    for s in (*model.inputs, *model.outputs):
        assert units[s.name] == s.unit
    for s in model.inputs:
        assert units["command_" + s.name] == s.unit


def test_the_units_line_follows_the_header_and_reads_back(tmp_path):
    model = create("brake_valve")
    t, u = _brake_inputs(0.01)
    path = tmp_path / "in.csv"
    write_csv(path, t, model.input_names(), u, signal_units(model))
    lines = path.read_text().splitlines()
    assert lines[0] == "time,pedal_travel,supply_pressure"
    assert lines[1] == "# units: time=s,pedal_travel=m,supply_pressure=Pa"
    trace = read_csv(path, model)
    assert trace.units == {"time": "s", "pedal_travel": "m", "supply_pressure": "Pa"}
    assert np.array_equal(trace.columns["pedal_travel"], u[:, 0])


def test_a_file_with_the_units_line_is_still_read_in_bulk_as_row_by_row(tmp_path):
    rng = np.random.default_rng(8)
    values = rng.standard_normal((5000, 3)) * 10.0 ** rng.integers(-9, 7, (5000, 3))
    path = tmp_path / "u.csv"
    write_csv(path, np.arange(5000) / 1e3, ["a", "b", "c"], values, {"a": "Pa", "b": "m^3/s", "c": "N m"})
    bulk = sim._read_plain_csv(path)
    assert bulk is not None  # not sent to the row reader
    rows = sim._read_rows(path)
    assert bulk.units == rows.units == {"time": "s", "a": "Pa", "b": "m^3/s", "c": "N m"}
    assert np.array_equal(bulk.time, rows.time)
    for n in "abc":
        assert np.array_equal(bulk.columns[n], rows.columns[n])
        assert np.array_equal(bulk.columns[n], values[:, "abc".index(n)])


def test_numpy_reads_the_format_as_documented(tmp_path):
    model = create("brake_valve")
    t, u = _brake_inputs(0.05)
    path = tmp_path / "in.csv"
    write_csv(path, t, model.input_names(), u, signal_units(model))
    arr = np.genfromtxt(path, delimiter=",", names=True)  # the units line is a comment
    assert arr.dtype.names == ("time", "pedal_travel", "supply_pressure")
    assert np.array_equal(arr["pedal_travel"], u[:, 0]) and np.array_equal(arr["time"], t)
    plain = np.loadtxt(path, delimiter=",", skiprows=1)
    assert np.array_equal(plain[:, 1:], u)


def _with_units_line(path: Path, line: str) -> Path:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + line + "\n" + "".join(lines[2:] if lines[1].startswith("#") else lines[1:]))
    return path


def test_a_unit_other_than_the_model_s_is_refused_naming_column_found_and_expected(tmp_path, capsys):
    model = create("brake_valve")
    t, u = _brake_inputs()
    path = tmp_path / "psi.csv"
    write_csv(path, t, model.input_names(), u, signal_units(model))
    _with_units_line(path, "# units: time=s,pedal_travel=m,supply_pressure=psi")
    message = r"column supply_pressure: unit 'psi' in the units line, brake_valve expects 'Pa'"
    with pytest.raises(TraceError, match=message):
        read_csv(path, model)
    assert read_csv(path).units["supply_pressure"] == "psi"  # without a model nothing to judge against
    assert main(["simulate", "brake_valve", "--inputs", str(path), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "psi.csv" in err and "column supply_pressure: unit 'psi'" in err and "expects 'Pa'" in err
    assert not (tmp_path / "o.csv").exists()
    with pytest.raises(GapInputError, match=message):
        load(path, model)
    # the demo's command column and the time column are judged too
    demo = tmp_path / "demo.csv"
    write_csv(demo, t, ["command_pedal_travel", "command_supply_pressure"], u, {"command_pedal_travel": "mm"})
    with pytest.raises(TraceError, match=r"column command_pedal_travel: unit 'mm' in the units line, "
                                         r"brake_valve expects 'm'"):
        read_csv(demo, model)
    _with_units_line(demo, "# units: time=ms")
    with pytest.raises(TraceError, match=r"column time: unit 'ms' in the units line, brake_valve expects 's'"):
        read_csv(demo, model)


@pytest.mark.parametrize("line, message", [
    ("# units: time=s,nope=Pa", r"units line names nope, not column\(s\) of the header"),
    ("# units: time=s,pedal_travel", r"units line: 'pedal_travel' is not column=unit"),
    ("# units: time=s,pedal_travel=", r"units line: 'pedal_travel=' is not column=unit"),
    ("# units: time=s,time=s", r"units line: time given twice"),
])
def test_a_malformed_units_line_is_refused_with_the_row_reader_s_message(tmp_path, line, message):
    path = tmp_path / "bad.csv"
    path.write_text(f"time,pedal_travel,supply_pressure\n{line}\n0,0,1e5\n0.001,0,1e5\n")
    assert sim._read_plain_csv(path) is None  # the row reader gives the message
    with pytest.raises(TraceError, match=message):
        read_csv(path)


def test_a_units_line_after_a_data_row_or_twice_is_refused(tmp_path):
    path = tmp_path / "late.csv"
    path.write_text("time,a\n0,1\n# units: time=s,a=Pa\n1,2\n")
    with pytest.raises(TraceError, match=r"late.csv:3: units line after the first data row"):
        read_csv(path)
    path.write_text("time,a\n# units: time=s\n# units: a=Pa\n1,2\n")
    with pytest.raises(TraceError, match=r"a second units line"):
        read_csv(path)


def test_a_units_line_before_the_header_reads_too(tmp_path):
    path = tmp_path / "first.csv"
    path.write_text("# units: time=s,pedal_travel=m,supply_pressure=Pa\ntime,pedal_travel,supply_pressure\n"
                    "0,0,1e5\n0.001,0.001,1e5\n")
    trace = read_csv(path, create("brake_valve"))
    assert trace.units["pedal_travel"] == "m" and trace.columns["pedal_travel"][1] == 0.001


def test_old_files_without_units_are_read_as_si(tmp_path):
    model = create("brake_valve")
    t, u = _brake_inputs()
    path = tmp_path / "old.csv"
    write_csv(path, t, model.input_names(), u)  # no units: the format before the units line
    assert not path.read_text().splitlines()[1].startswith("#")
    assert read_csv(path, model).units == {}
    assert main(["simulate", "brake_valve", "--inputs", str(path), "--out", str(tmp_path / "out.csv")]) == 0
    out = read_csv(tmp_path / "out.csv", model)
    assert out.units == {"time": "s", **{s.name: s.unit for s in model.outputs}}
    # and gap reads an old file: simulate's outputs beside the inputs, no units line
    both = tmp_path / "old_gap.csv"
    y = out.columns["delivery_pressure"]
    write_csv(both, out.time, [*model.input_names(), "delivery_pressure"],
              np.column_stack([np.interp(out.time, t, u[:, 0]), np.full_like(y, u[0, 1]), y]))
    assert load(both, model).measured["delivery_pressure"].size == len(y)


@pytest.mark.slow
def test_demo_csv_to_simulate_to_gap_round_trip(tmp_path, capsys):
    model = create("brake_valve")
    out = tmp_path / "demo"
    assert main(["demo", "brake_valve", "--duration", "3", "--out", str(out), "--in-process"]) == 0
    demo_csv = out / "demo_brake_valve.csv"
    lines = demo_csv.read_text().splitlines()
    assert lines[0].startswith("time,command_pedal_travel,command_supply_pressure,delivery_pressure")
    assert lines[1].startswith("# units: time=s,command_pedal_travel=m,command_supply_pressure=Pa,"
                               "delivery_pressure=Pa,delivery_flow=m^3/s")
    demo = read_csv(demo_csv, model)
    assert set(demo.units) == {"time", *demo.columns}
    # simulate replays the demo's file as it is and writes its outputs with their units
    replay = tmp_path / "replay.csv"
    assert main(["simulate", "brake_valve", "--inputs", str(demo_csv), "--out", str(replay)]) == 0
    sim_out = read_csv(replay, model)
    assert sim_out.units == {"time": "s", **{s.name: s.unit for s in model.outputs}}
    # gap reads the demo's file (measured outputs, units checked) ...
    rec = load(demo_csv, model)
    measured = rec.measured["delivery_pressure"]  # the demo samples slower than the ticks: each on its tick
    assert np.isfinite(measured).sum() >= 200
    assert set(measured[np.isfinite(measured)]) <= set(demo.columns["delivery_pressure"])
    # ... and simulate's outputs beside the demo's commands, written in the same format
    commands = from_command_columns(demo, model)
    ins = np.column_stack([np.interp(sim_out.time, commands.time, commands.columns[n]) for n in
                           model.input_names()])
    names = [*model.input_names(), "delivery_pressure"]
    gap_csv = tmp_path / "gap.csv"
    write_csv(gap_csv, sim_out.time, names, np.column_stack([ins, sim_out.columns["delivery_pressure"]]),
              signal_units(model))
    assert read_csv(gap_csv).units == {"time": "s", "pedal_travel": "m", "supply_pressure": "Pa",
                                       "delivery_pressure": "Pa"}
    rec2 = load(gap_csv, model)
    assert np.allclose(rec2.measured["delivery_pressure"][:10], sim_out.columns["delivery_pressure"][:10])


# -- the writer: exact at C speed ------------------------------------------------------------------
def _digits(text: str) -> str:
    mant = text.split("e")[0].lstrip("-").replace(".", "")
    return mant.lstrip("0").rstrip("0") or "0"


def test_fast_writer_values_are_exact_with_repr_s_shortest_digits(tmp_path):
    assert sim.orjson is not None  # the declared requirement, so the fast path is what is measured
    rng = np.random.default_rng(11)
    bits = rng.integers(0, 2**64 - 1, 60_000, dtype=np.uint64).view(np.float64)
    decades = rng.standard_normal(60_000) * 10.0 ** rng.integers(-12, 18, 60_000)
    values = np.concatenate([bits[np.isfinite(bits)][:50_000], decades[:50_000]]).reshape(-1, 4)
    values[:6, 0] = [0.0, -0.0, 5e-324, 1.7976931348623157e308, 1e-5, 1e16]
    time = np.arange(len(values)) / 1000.0
    path = tmp_path / "fast.csv"
    write_csv(path, time, ["a", "b", "c", "d"], values)
    body = path.read_bytes().split(b"\r\n")[1:-1]
    assert len(body) == len(values)
    texts = [f for line in body for f in line.decode().split(",")]
    flat = np.column_stack([time, values]).ravel()
    assert all(_digits(s) == _digits(repr(v)) for s, v in zip(texts, flat.tolist()))
    back = read_csv(path)
    got = np.column_stack([back.columns[n] for n in "abcd"])
    assert np.array_equal(got.view(np.uint64), values.view(np.uint64))  # bit for bit, -0.0 included
    assert np.array_equal(back.time, time)


def test_a_block_with_nan_or_inf_is_written_as_repr_and_reads_back(tmp_path):
    values = np.array([[1.5, math.nan], [math.inf, -math.inf], [0.1, 2.0]])
    path = tmp_path / "nan.csv"
    write_csv(path, np.arange(3.0), ["a", "b"], values)
    assert path.read_text().splitlines()[1:] == ["0.0,1.5,nan", "1.0,inf,-inf", "2.0,0.1,2.0"]
    back = read_csv(path)
    assert np.array_equal(np.column_stack([back.columns["a"], back.columns["b"]]), values, equal_nan=True)


def test_without_orjson_the_writer_writes_the_same_values(tmp_path, monkeypatch):
    rng = np.random.default_rng(12)
    values = rng.standard_normal((3000, 3)) * 10.0 ** rng.integers(-9, 9, (3000, 3))
    fast, slow = tmp_path / "fast.csv", tmp_path / "slow.csv"
    write_csv(fast, np.arange(3000) / 1e3, ["a", "b", "c"], values, {"a": "Pa"})
    monkeypatch.setattr(sim, "orjson", None)
    write_csv(slow, np.arange(3000) / 1e3, ["a", "b", "c"], values, {"a": "Pa"})
    a, b = read_csv(fast), read_csv(slow)
    assert a.units == b.units and all(np.array_equal(a.columns[n], b.columns[n]) for n in "abc")
    assert slow.read_text().splitlines()[2].split(",")[1] == repr(float(values[0, 0]))


@pytest.mark.parametrize("text", [
    "time,a\n-0,1\n1,-0\n2,-0e0\n",  # JSON reads the integer -0 as 0: the fast parse must not
    "time,a\n0,1\n1,+2\n",  # not JSON: float field by field, still in bulk
    "time,a\n0,123456789012345678901234567890\n1,9007199254740993\n2,2.4703282292062328e-324\n",
])
def test_the_bulk_parse_reads_every_number_as_float_does(tmp_path, text):
    path = tmp_path / "n.csv"
    path.write_text(text)
    bulk = sim._read_plain_csv(path)
    assert bulk is not None
    rows = sim._read_rows(path)
    assert bulk.time.tobytes() == rows.time.tobytes() and bulk.columns["a"].tobytes() == rows.columns["a"].tobytes()
    want = [float(line.split(",")[1]) for line in text.splitlines()[1:]]
    assert bulk.columns["a"].tobytes() == np.array(want).tobytes()
