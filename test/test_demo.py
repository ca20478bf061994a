"""``valve-emulators demo``: every valve as a node process, driven, recorded, plotted."""

from __future__ import annotations

import importlib.util
import re

import numpy as np
import pytest

from valve_emulators.cli import main
from valve_emulators.demo import scripts
from valve_emulators.models import VALVES, create
from valve_emulators.simulate import read_csv

SCRIPTS = scripts()  # valve -> its package's demo script

pytestmark = pytest.mark.slow  # runs the demo


def test_every_valve_has_a_demo_script():
    assert set(SCRIPTS) == set(VALVES)


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_demo_runs_every_valve_node_and_writes_csv_and_png(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--duration", "8", "--out", str(out)])
    captured = capsys.readouterr()
    printed = captured.out
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in out.glob("*.log"))
    assert rc == 0, f"{captured.err}\n{printed[-2000:]}\n{logs}"
    for valve in VALVES:
        csv = out / f"demo_{valve}.csv"
        assert str(csv.resolve()) in printed
        trace = read_csv(csv)
        assert len(trace) > 100
        first_output = next(c for c in trace.columns if not c.startswith("command_"))
        values = trace.columns[first_output]
        assert np.isfinite(values[len(values) // 2:]).all(), f"{valve}: no outputs received\n{logs}"
    png = out / "demo.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    # driven over CAN, and it says on which bus
    assert "commands over CAN" in printed and "CAN: " in printed and "its own CAN endpoint" in printed
    assert ("SocketCAN interface vcan0" in printed) or ("udp_loopback vcan0" in printed)


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_demo_over_the_ros_topics(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "brake_valve", "--via", "topics", "--duration", "4", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed[-2000:]
    assert "commands on the ROS topics" in printed
    trace = read_csv(out / "demo_brake_valve.csv")
    assert trace.columns["delivery_pressure"].max() > 101325.0 + 5 * 6894.76  # the apply ramp from 1 s


def test_demo_in_process_needs_no_ros(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "brake_valve", "--duration", "3", "--out", str(out), "--in-process"]) == 0
    trace = read_csv(out / "demo_brake_valve.csv")
    assert trace.columns["delivery_pressure"].max() > 101325.0  # the apply ramp started at 1 s
    printed = capsys.readouterr().out
    assert "\r" not in printed and re.search(r"^\[\s+\d\.\d/3 s\] brake_valve: pedal", printed, re.M), printed
    # (not a terminal: whole lines)
    # its CSV replays as it is (the command_* columns are the inputs)
    assert main(["simulate", "brake_valve", "--inputs", str(out / "demo_brake_valve.csv"),
                 "--out", str(tmp_path / "replay.csv")]) == 0
    assert read_csv(tmp_path / "replay.csv").columns["delivery_pressure"].max() > 101325.0


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_the_rig_emulates_the_offline_physics_on_a_short_run(tmp_path):
    """demo --check on 8 s of the default rig's brake valves, EHPVs and servo valve, in one process on
    python-can's virtual bus (`--bus virtual`; udp_loopback: the test below): every status frame against
    `simulate` of the recorded commands.

    A guard against the rig emulating different physics (before the real-time work: 17-36 % of a signal's
    range, a valve at half speed), graded at 5 %. The 1 % goal is the benchmark's (`demo --check`, 30 s,
    docs/realtime.md), not this test's: the age of the data in a status frame depends on how loaded the
    machine is, and the fast signals show it (the brake delivery flow: 1.2-1.4 % on a quiet machine in
    8 s, whose range is a fifth of the 30 s one; 2.02 % in a CI run with the machine fully loaded)."""
    from valve_emulators import demo

    written = demo.run(["brake_valve", "ehpv", "servo_valve"], tmp_path / "demo", duration=8.0, check_goal=0.05,
                       bus="virtual")
    report = next(p for p in written if p.name == "demo_check.md").read_text()
    assert "missed" not in report, report
    assert report.count("| met |") == 13, report  # 2 x 2 brake, 2 x 3 EHPV, 3 servo signals


def test_over_udp_loopback_every_valve_node_is_its_own_process_and_emulates_the_physics(tmp_path, capsys):
    """`demo --bus udp_loopback`: without kernel CAN, each valve node a process of its own with its own
    CAN endpoint (as on SocketCAN), the frames UDP multicast on loopback, the ECU in this process."""
    from valve_emulators import demo

    try:
        demo.run(["brake_valve", "epva"], tmp_path / "demo", duration=6.0, check_goal=0.05, bus="udp_loopback")
    except demo.CheckFailedError:
        pass  # the report says which signal
    out = capsys.readouterr().out
    assert "3 valve node processes, each its own CAN endpoint on udp_loopback" in out, out
    report = (tmp_path / "demo" / "demo_check.md").read_text()
    assert "missed" not in report, report
    assert report.count("| met |") == 7, report  # 2 x 2 brake, 3 EPVA signals
    with pytest.raises(ValueError, match="--bus"):
        demo.run(["brake_valve"], tmp_path / "x", duration=1.0, via="topics", bus="udp_loopback")


def test_the_epva_script_before_its_start_is_its_start():
    """The ECU may evaluate a script a moment before its t0 (it read its clock before ``drive``): the EPVA's
    test index then wrapped to the last test and sent a stray solenoid pulse."""
    epva = SCRIPTS["epva"].commands
    assert epva(-0.0005) == epva(0.0) and epva(0.0)["solenoid_1"] == 0.0


def test_the_figure_has_one_labelled_axis_with_a_legend_per_quantity():
    from valve_emulators.demo import _Recorder, figure

    recs = []
    for valve in ("brake_valve", "servo_valve"):
        model = create(valve)
        rec = _Recorder(SCRIPTS[valve], model.input_names(), model.output_names())
        for k in range(50):
            t = 0.1 * k
            rec.add(t, SCRIPTS[valve].commands(t), {n: 101325.0 + k for n in model.output_names()})
        recs.append(rec)
    fig = figure(recs)
    shown = [d for rec in recs for d in rec.script.shown]
    assert len(fig.axes) == len(shown), "no twin axes: one axis per quantity"
    for ax, d in zip(fig.axes, shown):
        assert ax.get_ylabel() == f"{d.label} [{d.unit}]"
        legend = ax.get_legend()
        assert legend is not None and d.signal in legend.get_texts()[0].get_text()
        assert len(ax.get_lines()) == 1
    assert fig.axes[0].get_title().startswith("brake_valve: ") and fig.axes[2].get_title().startswith("servo_valve")
