"""The gap command: CSV and rosbag2 (MCAP) input, JSON and report output, exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from valve_emulators.cli import main
from valve_emulators.gap import GapInputError, benchmark, load
from valve_emulators.gap.data import save_csv
from valve_emulators.gap.effects import catalogue
from valve_emulators.models import create


@pytest.fixture(scope="module")
def case():
    model = create("brake_valve")
    return benchmark.make_case(model, 0, catalogue(["sensor_offset"])[0], np.random.default_rng(41))


@pytest.fixture(scope="module")
def csv_pair(case, tmp_path_factory):
    model = create("brake_valve")
    d = tmp_path_factory.mktemp("csv")
    return save_csv(case.train, d / "train.csv", model), save_csv(case.heldout, d / "heldout.csv", model)


@pytest.mark.slow
def test_csv_with_heldout_gives_documented_json_and_a_report(csv_pair, tmp_path, capsys):
    train, heldout = csv_pair
    out = tmp_path / "gap.json"
    rep = tmp_path / "report"
    rc = main(["gap", "brake_valve", str(train), "--heldout", str(heldout), "--json", str(out), "--report", str(rep),
               "--effects", "sensor_offset,sensor_gain,input_delay,seal_leakage", "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["valve"] == "brake_valve"
    assert doc["baseline"]["gap"] > 0
    assert isinstance(doc["localization"], list) and {d["kind"] for d in doc["localization"]} >= {
        "output", "regime", "window", "band", "signature"}
    for c in doc["candidates"]:
        assert {"effect", "params", "train_gap", "heldout_gap", "heldout_reduction", "score"} <= set(c)
    assert doc["verdict"]["status"] == "explained" and doc["verdict"]["effect"] == "sensor_offset"
    assert {"status", "effect", "heldout_reduction"} <= set(doc["verdict"])
    for name in ("report.md", "traces.png", "regimes.png", "ranking.png"):
        assert (rep / name).stat().st_size > 0
    assert "sensor_offset" in (rep / "report.md").read_text()


def test_a_single_trace_is_split_into_contiguous_blocks_and_says_how(csv_pair, tmp_path, capsys):
    train, _ = csv_pair
    out = tmp_path / "gap.json"
    rc = main(["gap", "brake_valve", str(train), "--json", str(out), "--effects", "sensor_offset", "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert "contiguous" in doc["data"]["split"]
    roles = [b["role"] for b in doc["data"]["blocks"]]
    assert roles == ["train", "heldout"]
    b_tr, b_ho = doc["data"]["blocks"]
    assert b_tr["t_end"] < b_ho["t_start"]


def _write_bag(path, recording, model, storage):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    fluid = ts.types["sensor_msgs/msg/FluidPressure"]
    header = ts.types["std_msgs/msg/Header"]
    stamp = ts.types["builtin_interfaces/msg/Time"]
    f64 = ts.types["std_msgs/msg/Float64"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        signals = [(s.name, s.unit, recording.inputs[:, j]) for j, s in enumerate(model.inputs)]
        signals += [(s, next(o.unit for o in model.outputs if o.name == s), recording.measured[s])
                    for s in recording.measured]
        for name, unit, values in signals:
            kind = "sensor_msgs/msg/FluidPressure" if unit == "Pa" else "std_msgs/msg/Float64"
            conn = w.add_connection(f"/rig/front_axle/{name}", kind, typestore=ts)
            for t, v in zip(recording.time, values):
                ns = int(round((100.0 + t) * 1e9))
                if unit == "Pa":
                    msg = fluid(header=header(stamp=stamp(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""),
                                fluid_pressure=float(v), variance=0.0)
                else:
                    msg = f64(data=float(v))
                w.write(conn, ns, ts.serialize_cdr(msg, kind))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbag2_recording_reads_like_the_csv(case, tmp_path, storage):
    model = create("brake_valve")
    short = case.train.slice(0, 3000)
    bag = tmp_path / f"bag_{storage}"
    _write_bag(bag, short, model, storage)
    rec = load(bag, model)
    assert any("rosbag2 topics" in n for n in rec.notes)
    n = min(len(rec), len(short))
    assert n >= len(short) - 2
    np.testing.assert_allclose(rec.inputs[:n], short.inputs[:n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.measured["delivery_pressure"][:n], short.measured["delivery_pressure"][:n],
                               rtol=0, atol=1e-6)


def test_rosbag2_mcap_through_the_command(case, tmp_path):
    model = create("brake_valve")
    bag = tmp_path / "bag"
    _write_bag(bag, case.train, model, "mcap")
    out = tmp_path / "gap.json"
    assert main(["gap", "brake_valve", str(bag), "--json", str(out), "--effects", "sensor_offset", "--quiet"]) == 0
    assert json.loads(out.read_text())["verdict"]["effect"] == "sensor_offset"


def _csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(repr(float(x)) for x in r) for r in rows) + "\n")
    return path


def test_unusable_input_exits_2_with_a_message(tmp_path, capsys):
    t = np.arange(3000) / 1000.0
    travel = 0.004 * (t > 1.0)
    supply = np.full_like(t, 928696.0)
    p = np.full_like(t, 101325.0)
    # missing input column
    f = _csv(tmp_path / "a.csv", ["time", "pedal_travel", "delivery_pressure"], zip(t, travel, p))
    assert main(["gap", "brake_valve", str(f), "--quiet"]) == 2
    assert "missing input column(s) supply_pressure" in capsys.readouterr().err
    # no measured output
    f = _csv(tmp_path / "b.csv", ["time", "pedal_travel", "supply_pressure"], zip(t, travel, supply))
    assert main(["gap", "brake_valve", str(f), "--quiet"]) == 2
    assert "no measured output" in capsys.readouterr().err
    # NaN-ridden output
    bad = p.copy()
    bad[::2] = np.nan
    f = _csv(tmp_path / "c.csv", ["time", "pedal_travel", "supply_pressure", "delivery_pressure"],
             zip(t, travel, supply, bad))
    assert main(["gap", "brake_valve", str(f), "--quiet"]) == 2
    assert "non-finite" in capsys.readouterr().err
    # too short to split
    f = _csv(tmp_path / "d.csv", ["time", "pedal_travel", "supply_pressure", "delivery_pressure"],
             zip(t[:1500], travel[:1500], supply[:1500], p[:1500]))
    assert main(["gap", "brake_valve", str(f), "--quiet"]) == 2
    assert "too short to split" in capsys.readouterr().err
    # unknown effect, unknown valve
    f = _csv(tmp_path / "e.csv", ["time", "pedal_travel", "supply_pressure", "delivery_pressure"],
             zip(t, travel, supply, p))
    assert main(["gap", "brake_valve", str(f), "--effects", "gremlins", "--quiet"]) == 2
    assert "valid:" in capsys.readouterr().err
    assert main(["gap", "no_such_valve", str(f), "--quiet"]) == 2
    with pytest.raises(GapInputError, match="no such file"):
        load(tmp_path / "missing.csv", create("brake_valve"))


@pytest.mark.slow
def test_gap_benchmark_command_prints_the_confusion_table(capsys):
    assert main(["gap", "benchmark", "--valve", "servo_valve", "--cases", "2", "--seed", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| truth \\ verdict |" in out
    assert "top-1 accuracy" in out and "false alarms on clean cases" in out
    assert main(["gap", "benchmark", "--valve", "nope", "--quiet"]) == 2
