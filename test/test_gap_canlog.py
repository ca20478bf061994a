"""Gap inputs a bench engineer has: CAN logs (candump -L, .asc, .blf) decoded with the DBC, bag header stamps."""

from __future__ import annotations

import can
import numpy as np
import pytest

from valve_emulators.can.frames import FrameEncoder
from valve_emulators.can.logs import write_log
from valve_emulators.can.mapping import load as load_mapping
from valve_emulators.gap import GapInputError, load
from valve_emulators.gap.data import is_can_log
from valve_emulators.models import create

RATE = 1000.0
N = 2500  # 2.5 s of 1 kHz frames: enough for the diagnosis's minimum trace


def _known_trace() -> dict[str, np.ndarray]:
    """A brake-valve bench trace: pedal and supply (inputs), delivery pressure and flow (outputs)."""
    t = np.arange(N) / RATE
    return {
        "time": t,
        "pedal_travel": 3.3e-3 + 2.0e-3 * (0.5 - 0.5 * np.cos(2 * np.pi * 0.8 * t)),
        "supply_pressure": 8.0e5 + 3.0e4 * np.sin(2 * np.pi * 0.3 * t),
        "delivery_pressure": 1.0e5 + 4.0e5 * (0.5 - 0.5 * np.cos(2 * np.pi * 0.8 * t - 0.3)),
        "delivery_flow": 0.01 * np.sin(2 * np.pi * 0.8 * t - 0.3),
    }


def _frames(trace: dict[str, np.ndarray], *, t0: float = 1700000000.0, lose: int | None = None,
            corrupt: int | None = None, stale: int | None = None) -> list[can.Message]:
    """The trace as the bridge puts it on the bus: a command frame every ms, the status 0.5 ms later."""
    inst = load_mapping().instance("/brake_valve")
    cmd = FrameEncoder(inst.command)
    status = FrameEncoder(inst.statuses[0])
    out = []
    for k, t in enumerate(trace["time"]):
        cmd.set("pedal_travel", trace["pedal_travel"][k])
        cmd.set("supply_pressure", trace["supply_pressure"][k])
        status.set("delivery_pressure", trace["delivery_pressure"][k])
        status.set("delivery_flow", trace["delivery_flow"][k])
        status.set_flag("Stale", k == stale)
        data_cmd = cmd.next_frame()
        data_st = bytearray(status.next_frame())
        if k == corrupt:
            data_st[2] ^= 0x40  # a bit flipped on the wire: the CRC no longer matches
        if k == lose:
            continue  # both frames of this tick lost by the logger
        out.append(can.Message(timestamp=t0 + t, arbitration_id=inst.command.frame_id,
                               is_extended_id=inst.command.is_extended, data=data_cmd))
        out.append(can.Message(timestamp=t0 + t + 0.5e-3, arbitration_id=inst.statuses[0].frame_id,
                               is_extended_id=inst.statuses[0].is_extended, data=bytes(data_st)))
    return out


def _scale(frame_name: str, signal: str) -> float:
    db = load_mapping().db
    return float(db.get_message_by_name(frame_name).get_signal_by_name(signal).scale)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_a_can_log_gives_the_logged_trace_back_within_the_dbc_resolution(tmp_path, suffix):
    model = create("brake_valve")
    trace = _known_trace()
    path = tmp_path / f"bench{suffix}"
    write_log(path, _frames(trace))  # can.Logger picks the format by the suffix
    assert is_can_log(path)
    rec = load(path, model)
    assert rec.rate_hz == model.default_rate_hz
    # the grid starts at the first status frame (0.5 ms after the first command), one tick per frame
    assert len(rec) == N - 1 or len(rec) == N
    k = np.arange(len(rec))
    np.testing.assert_allclose(rec.time - rec.time[0], k / RATE, atol=1e-9)
    # inputs: the command of the frame 0.5 ms before each tick, held
    for name, sig in (("pedal_travel", "PedalTravel"), ("supply_pressure", "SupplyPressure")):
        j = model.input_names().index(name)
        q = _scale("BrakeValveCommand", sig)
        err = np.abs(rec.inputs[:, j] - trace[name][k])
        assert err.max() <= 0.5 * q * (1 + 1e-9), (name, err.max(), q)
    # outputs: the status frame's value at its own time stamp
    for name, sig in (("delivery_pressure", "DeliveryPressure"), ("delivery_flow", "DeliveryFlow")):
        q = _scale("BrakeValveStatus", sig)
        slope = np.max(np.abs(np.diff(trace[name]))) * RATE
        tol = 0.5 * q + slope * 2e-5  # the formats store time stamps to 1-10 us
        err = np.abs(rec.measured[name] - trace[name][k])
        assert np.nanmax(err) <= tol, (name, np.nanmax(err), q)
    assert any("CAN log" in n and "BrakeValveCommand" in n for n in rec.notes)


def test_bad_frames_are_dropped_lost_frames_do_not_stop_the_decoding(tmp_path):
    model = create("brake_valve")
    trace = _known_trace()
    path = tmp_path / "bench.log"
    write_log(path, _frames(trace, lose=700, corrupt=1200, stale=1500))
    rec = load(path, model)
    notes = " ".join(rec.notes)
    assert "1 status bad_crc" in notes
    assert "counter jumps" in notes
    assert "Stale = 1" in notes
    # the values around the lost and corrupted frames are interpolated from their neighbours, not wrong
    q = _scale("BrakeValveStatus", "DeliveryPressure")
    k = np.arange(len(rec))
    err = np.abs(rec.measured["delivery_pressure"] - trace["delivery_pressure"][k])
    slope = np.max(np.abs(np.diff(trace["delivery_pressure"])))
    assert np.nanmax(err) <= 0.5 * q + 2 * slope


def test_a_log_without_the_valves_frames_names_what_it_expected(tmp_path):
    trace = _known_trace()
    path = tmp_path / "bench.asc"
    write_log(path, _frames(trace)[:400])
    with pytest.raises(GapInputError, match=r"no frame of a servo_valve.*ServoValveCommand"):
        load(path, create("servo_valve"))
    with pytest.raises(GapInputError, match="is a brake_valve, not a servo_valve"):
        load(path, create("servo_valve"), can_namespace="/brake_valve")


def _write_stamped_bag(path, trace, latency):
    """Pressures as sensor_msgs/FluidPressure stamped at sampling, received ``latency`` later; pedal as Float64."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    fluid = ts.types["sensor_msgs/msg/FluidPressure"]
    header = ts.types["std_msgs/msg/Header"]
    stamp = ts.types["builtin_interfaces/msg/Time"]
    f64 = ts.types["std_msgs/msg/Float64"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for name in ("pedal_travel", "supply_pressure", "delivery_pressure"):
            pressure = name != "pedal_travel"
            kind = "sensor_msgs/msg/FluidPressure" if pressure else "std_msgs/msg/Float64"
            conn = w.add_connection(f"/rig/{name}", kind, typestore=ts)
            for k, (t, v) in enumerate(zip(trace["time"], trace[name])):
                sampled = int(round((100.0 + t) * 1e9))
                if pressure:
                    msg = fluid(header=header(stamp=stamp(sec=sampled // 10**9, nanosec=sampled % 10**9),
                                              frame_id=""), fluid_pressure=float(v), variance=0.0)
                    received = sampled + int(latency[k] * 1e9)
                else:
                    msg = f64(data=float(v))
                    received = sampled
                w.write(conn, received, ts.serialize_cdr(msg, kind))


def test_a_bag_is_timed_by_header_stamps_where_messages_have_them(tmp_path):
    model = create("brake_valve")
    trace = _known_trace()
    rng = np.random.default_rng(3)
    latency = 0.004 + rng.uniform(0.0, 0.003, N)  # 4-7 ms transport delay, jittered (receive order kept)
    latency = np.maximum.accumulate(latency + trace["time"]) - trace["time"]
    bag = tmp_path / "stamped"
    _write_stamped_bag(bag, trace, latency)
    rec = load(bag, model)
    k = np.arange(len(rec))
    assert len(rec) >= N - 2
    np.testing.assert_allclose(rec.measured["delivery_pressure"], trace["delivery_pressure"][k], rtol=0, atol=1e-6)
    j = model.input_names().index("supply_pressure")
    np.testing.assert_allclose(rec.inputs[:, j], trace["supply_pressure"][k], rtol=0, atol=1e-6)
    notes = " ".join(rec.notes)
    assert "header.stamp for delivery_pressure, supply_pressure" in notes
    assert "receive time for pedal_travel" in notes
    # timed by the receive stamps the pressure would lag by the latency: 4-7 ms of a 0.8 Hz cosine
    lagged = np.interp(trace["time"][k] - latency[k], trace["time"], trace["delivery_pressure"])
    assert np.max(np.abs(lagged - trace["delivery_pressure"][k])) > 1e3  # Pa: the check above can fail


def test_a_can_log_of_a_benchmark_case_is_diagnosed_through_the_command(tmp_path):
    """A brake-valve case with a sensor offset, logged as the bridge sends it, read by ``gap`` from the .blf."""
    import json

    from valve_emulators.cli import main
    from valve_emulators.gap import benchmark
    from valve_emulators.gap.effects import catalogue

    model = create("brake_valve")
    case = benchmark.make_case(model, 0, catalogue(["sensor_offset"])[0], np.random.default_rng(41))
    rec = case.train
    trace = {"time": rec.time, "delivery_pressure": rec.measured["delivery_pressure"],
             "delivery_flow": np.zeros(len(rec))}
    for j, name in enumerate(model.input_names()):
        trace[name] = rec.inputs[:, j]
    path = tmp_path / "rig.blf"
    write_log(path, _frames(trace))
    out = tmp_path / "gap.json"
    assert main(["gap", "brake_valve", str(path), "--json", str(out), "--effects", "sensor_offset,sensor_gain",
                 "--can-namespace", "/brake_valve", "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["verdict"]["effect"] == "sensor_offset", doc["verdict"]["reason"]
    notes = [n for ns in doc["data"]["notes"].values() for n in ns]
    assert any("CAN log" in n for n in notes)
    # the status frame's delivery flow was sent as a constant 0 (not measured): left out, not scored as a gap
    assert any("constant status signal(s) not scored" in n and "delivery_flow" in n for n in notes)
    assert doc["data"]["signals"] == ["delivery_pressure"]
