"""CLI conventions: help for every command and option, --version, extra benchmarks' own help, the demo's
CSV accepted by simulate and gap, the demo's live line on a terminal and elsewhere."""

from __future__ import annotations

import argparse
import csv
import io
import math

import numpy as np
import pytest

from valve_emulators import __version__
from valve_emulators.cli import build_parser, main
from valve_emulators.demo import LiveLine
from valve_emulators.models import create
from valve_emulators.simulate import TraceError, from_command_columns, read_csv, simulate


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"valve-emulators {__version__}"


def test_every_command_and_option_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        if not p.description:
            missing.append(f"{name}: no description")
        missing += [f"{name} {a.option_strings or a.dest}" for a in p._actions if not a.help]
    assert not missing, missing


@pytest.mark.parametrize("command", [["validate"], ["simulate"]])
def test_validate_and_simulate_explain_themselves(capsys, command):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    out = capsys.readouterr().out
    if command == ["validate"]:
        assert "published" in out and "Exit 0" in out
    else:
        assert "--inputs IN.csv   input trace" in out and "--out OUT.csv     output trace" in out


@pytest.mark.parametrize("name", ["soak", "can", "node", "replay"])
def test_an_extra_benchmark_s_help_is_its_own(capsys, name):
    with pytest.raises(SystemExit) as exc:
        main(["bench", name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: valve-emulators bench {name} ")
    assert "--window" not in out  # an option of bench itself


SUPPLY = next(s.default for s in create("brake_valve").inputs if s.name == "supply_pressure")


def _demo_csv(path, supply_column=None):
    """A CSV as `demo` writes it: command_<input> columns, then the recorded outputs."""
    t = np.arange(0.0, 2.5, 0.01)
    pedal = np.clip((t - 0.5) * 0.004, 0.0, 0.004)
    supply = np.full_like(t, math.nan) if supply_column is None else supply_column
    outputs = create("brake_valve").output_names()
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "command_pedal_travel", "command_supply_pressure", *outputs])
        for k in range(len(t)):
            w.writerow([t[k], pedal[k], supply[k], *[101325.0 + k] * len(outputs)])
    return t, pedal


def test_simulate_replays_the_demo_csv_s_commands(tmp_path, capsys):
    t, pedal = _demo_csv(tmp_path / "demo_brake_valve.csv")  # supply never commanded (NaN): the default
    out = tmp_path / "out.csv"
    assert main(["simulate", "brake_valve", "--inputs", str(tmp_path / "demo_brake_valve.csv"),
                 "--out", str(out)]) == 0
    assert "inputs from the command_* columns; 11 recorded output column(s) left out" in capsys.readouterr().out
    model = create("brake_valve")
    ref = simulate(model, t, np.column_stack([pedal, np.full_like(t, SUPPLY)]))
    assert np.array_equal(read_csv(out).columns["delivery_pressure"], ref.column("delivery_pressure"))


def test_gap_reads_the_demo_csv_s_commands_as_its_inputs(tmp_path):
    from valve_emulators.gap import load

    supply = np.full(250, math.nan)
    supply[100:] = 8.0e5  # commanded from row 100 on: the default before it
    t, pedal = _demo_csv(tmp_path / "demo.csv", supply)
    rec = load(tmp_path / "demo.csv", create("brake_valve"))
    assert set(rec.measured) == set(create("brake_valve").output_names())
    k = np.searchsorted(rec.time, [0.2, 0.995, 1.2])
    assert np.allclose(rec.inputs[k, 1], [SUPPLY, SUPPLY, 8.0e5])
    assert np.allclose(rec.inputs[k, 0], np.interp(rec.time[k], t, pedal), atol=4e-5)


def test_command_columns_fill_and_refuse_a_doubly_named_input():
    from valve_emulators.simulate import Trace

    model = create("brake_valve")
    trace = Trace(np.arange(4.0), {"command_pedal_travel": np.array([math.nan, 0.001, math.nan, 0.002]),
                                   "command_supply_pressure": np.full(4, 8e5), "delivery_pressure": np.zeros(4)})
    got = from_command_columns(trace, model)
    assert list(got.columns) == ["pedal_travel", "supply_pressure", "delivery_pressure"]
    assert np.array_equal(got.columns["pedal_travel"], [0.0, 0.001, 0.001, 0.002])  # default, then held
    plain = Trace(np.arange(2.0), {"pedal_travel": np.zeros(2), "supply_pressure": np.full(2, 8e5)})
    assert from_command_columns(plain, model) is plain
    both = Trace(np.arange(2.0), {"pedal_travel": np.zeros(2), "command_pedal_travel": np.zeros(2)})
    with pytest.raises(TraceError, match="name each input once"):
        from_command_columns(both, model)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_live_line_is_whole_lines_off_a_terminal_and_one_line_on_it():
    plain = LiveLine(io.StringIO())
    shown = [t for t in np.arange(0.0, 30.0, 0.01) if plain.due(t) and (plain.show(t, 30.0, ["a 1.0", "b 2"])
                                                                          or True)]
    plain.message("an event")
    plain.end()
    text = plain.stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(shown) == 6 and len(lines) == 7  # every 5 s, then the event
    assert lines[1] == "[  5.0/30 s] a 1.0 | b 2" and lines[-1] == "an event"

    term = LiveLine(_Terminal())
    for t in np.arange(0.0, 1.0, 0.01):
        if term.due(t):
            term.show(t, 30.0, ["a"])
    term.end()
    out = term.stream.getvalue()
    assert out.count("\r") == 5 and out.count("\n") == 1  # every 0.2 s in place, one line ended
