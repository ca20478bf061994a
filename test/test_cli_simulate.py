"""``valve-emulators simulate``: the replay contract and its error messages."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from valve_emulators.cli import main
from valve_emulators.models import create
from valve_emulators.simulate import read_csv, simulate

SUPPLY = 928696.2279338399


def write(path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def test_replay_writes_every_output_one_row_per_tick(tmp_path):
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"],
                [[0.0, 0.0, SUPPLY], [0.1, 0.005, SUPPLY], [0.5, 0.005, SUPPLY]])
    out = tmp_path / "out.csv"
    assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(out), "--rate", "500"]) == 0
    trace = read_csv(out)
    model = create("brake_valve")
    assert list(trace.columns) == model.output_names()
    assert len(trace) == 0.5 * 500 + 1
    assert np.allclose(np.diff(trace.time), 1 / 500)
    assert trace.columns["delivery_pressure"][-1] > 101325.0 + 10 * 6894.76  # 0.2 in applies


def test_the_cli_uses_the_same_stepper_as_the_library(tmp_path):
    t = np.array([0.0, 0.05, 0.3])
    u = np.array([[0.0, SUPPLY], [0.006, SUPPLY], [0.006, SUPPLY]])
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"], np.column_stack([t, u]).tolist())
    out = tmp_path / "out.csv"
    assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(out)]) == 0
    ref = simulate(create("brake_valve"), t, u)
    got = read_csv(out).columns["delivery_pressure"]
    assert np.array_equal(got, ref.column("delivery_pressure"))


def test_every_n_writes_the_initial_state_and_every_nth_tick_of_the_full_run(tmp_path, capsys):
    t = np.array([0.0, 0.05, 0.3])
    u = np.array([[0.0, SUPPLY], [0.006, SUPPLY], [0.006, SUPPLY]])
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"], np.column_stack([t, u]).tolist())
    assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(tmp_path / "full.csv")]) == 0
    full = read_csv(tmp_path / "full.csv")
    for n in (1, 7, 300, 301, 1000):
        out = tmp_path / f"every{n}.csv"
        assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(out), "--every", str(n)]) == 0
        got = read_csv(out)
        assert np.array_equal(got.time, full.time[::n])
        assert len(got) == 300 // n + 1
        for name, col in full.columns.items():
            assert np.array_equal(got.columns[name], col[::n]), (n, name)
    assert "(every 7 ticks)" in capsys.readouterr().out


def test_out_npz_holds_the_csv_s_columns_bit_for_bit(tmp_path):
    t = np.array([0.0, 0.05, 0.3])
    u = np.array([[0.0, SUPPLY], [0.006, SUPPLY], [0.006, SUPPLY]])
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"], np.column_stack([t, u]).tolist())
    for name, extra in (("a", []), ("b", ["--every", "4"])):
        csv_out, npz_out = tmp_path / f"{name}.csv", tmp_path / "sub" / f"{name}.NPZ"
        assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(csv_out), *extra]) == 0
        assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(npz_out), *extra]) == 0
        ref = read_csv(csv_out)
        with np.load(npz_out) as got:
            assert list(got.keys()) == ["time", *ref.columns]
            assert np.array_equal(got["time"], ref.time)
            for col, values in ref.columns.items():
                assert got[col].dtype == np.float64 and np.array_equal(got[col], values, equal_nan=True), col


@pytest.mark.parametrize("every", ["0", "-1", "x", "1.5", "", "1_0"])
def test_every_other_than_a_whole_number_from_1_exits_2(tmp_path, capsys, every):
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"], [[0, 0, SUPPLY], [0.01, 0, SUPPLY]])
    rc = main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(tmp_path / "o.csv"), "--every", every])
    err = capsys.readouterr().err
    assert rc == 2 and f"--every {every}: need a whole number of ticks >= 1" in err, err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("header,rows,message", [
    (["time", "pedal_travel", "supply_pressure", "pedal_force"], [[0, 0, SUPPLY, 1]], "unknown column.*pedal_force"),
    (["time", "pedal_travel"], [[0, 0]], "missing input column.*supply_pressure"),
    (["time", "pedal_travel", "supply_pressure"], [[0, 0, SUPPLY], [0.2, 0, SUPPLY], [0.1, 0, SUPPLY]],
     "strictly increasing"),
    (["pedal_travel", "supply_pressure"], [[0, SUPPLY]], "no 'time' column"),
    (["time", "pedal_travel", "supply_pressure"], [[0, 0.5, SUPPLY]], "pedal_travel=0.5 m outside"),
])
def test_bad_traces_exit_2_naming_the_valid_signals(tmp_path, capsys, header, rows, message):
    inp = write(tmp_path / "in.csv", header, rows)
    rc = main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert rc == 2
    import re

    assert re.search(message, err), err
    if "column" in message:
        assert "valid input signals for brake_valve: time, pedal_travel, supply_pressure" in err


def test_unknown_valve_and_parameter_exit_2(tmp_path, capsys):
    inp = write(tmp_path / "in.csv", ["time", "pedal_travel", "supply_pressure"], [[0, 0, SUPPLY]])
    assert main(["simulate", "no_such_valve", "--inputs", str(inp), "--out", str(tmp_path / "o.csv")]) == 2
    assert "valid: brake_valve" in capsys.readouterr().err
    assert main(["simulate", "brake_valve", "--inputs", str(inp), "--out", str(tmp_path / "o.csv"),
                 "--set", "D99=1"]) == 2


def test_python_dash_m_is_the_same_entry_point():
    out = subprocess.run([sys.executable, "-m", "valve_emulators", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "simulate" in out.stdout


def test_bench_replay_prints_one_row_per_option_set(capsys):
    from valve_emulators.replaybench import main as bench_replay
    from valve_emulators.replaybench import simulate_argv

    assert simulate_argv("ehpv", Path("in.csv"), Path("/w/o1"), "--every 10 --out OUT.npz") == [
        "simulate", "ehpv", "--inputs", "in.csv", "--out", "/w/o1.npz", "--every", "10"]
    assert simulate_argv("ehpv", Path("in.csv"), Path("/w/o0"), "")[-1] == "/w/o0.csv"
    assert bench_replay(["brake_valve", "--short", "0.05", "--long", "0.1", "--repeat", "1",
                         "--with", "", "--with", "--every 3 --out OUT.npz"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| brake_valve |")]
    assert [r.split(" | ")[1] for r in rows] == ["(default)", "--every 3 --out OUT.npz"]
    with pytest.raises(RuntimeError, match="exited 2"):
        bench_replay(["brake_valve", "--short", "0.05", "--long", "0.1", "--repeat", "1", "--with", "--every 0"])
