"""CAN log files through python-can: candump -L (.log), .asc and .blf written, read, recorded and replayed."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import can
import pytest

from valve_emulators.can.bus import FilteredVirtualBus
from valve_emulators.can.frames import FrameDecoder
from valve_emulators.can.logs import BusRecorder, LogFileError, read_log, replay, write_log
from valve_emulators.can.mapping import load


def _frames(n: int = 12, spacing: float = 0.01) -> list[can.Message]:
    out = []
    for k in range(n):  # an 11-bit command and the EPVA's 29-bit J1939 status, alternating
        ext = k % 2 == 1
        out.append(can.Message(timestamp=1000.0 + k * spacing, arbitration_id=0x0CFF4090 if ext else 0x180,
                               is_extended_id=ext, data=bytes([k, 255 - k, 0, 1, 2, 3, 4, k * 7 % 256])))
    return out


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_every_format_round_trips_ids_data_and_spacing(tmp_path, suffix):
    frames = _frames()
    path = tmp_path / f"bus{suffix}"
    assert write_log(path, frames) == len(frames)
    back = read_log(path)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in frames]
    for a, b in zip(back, frames):
        assert a.timestamp - back[0].timestamp == pytest.approx(b.timestamp - frames[0].timestamp, abs=2e-5)
    if suffix == ".log":  # candump -L, as cantools decode reads it
        first = path.read_text().splitlines()[0]
        assert first.startswith("(1000.000000) ") and " 180#00FF000102030400" in first


def test_unknown_formats_and_missing_files_say_what_works(tmp_path):
    with pytest.raises(LogFileError, match=r"\.log, \.asc, \.blf"):
        write_log(tmp_path / "bus.pcap", _frames())
    with pytest.raises(LogFileError, match="no such file"):
        read_log(tmp_path / "missing.log")


def _collect(bus: can.BusABC, into: list, stop: threading.Event) -> None:
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is not None:
            into.append((time.monotonic(), msg))


def test_replay_keeps_the_recorded_spacing_and_leaves_out_what_it_is_told(tmp_path):
    path = tmp_path / "ecu.asc"
    write_log(path, _frames(n=21, spacing=0.02))  # 0.4 s of frames
    tx = can.Bus(interface="virtual", channel="log-replay-test")
    rx = can.Bus(interface="virtual", channel="log-replay-test")
    got: list = []
    stop = threading.Event()
    reader = threading.Thread(target=_collect, args=(rx, got, stop))
    reader.start()
    try:
        t0 = time.monotonic()
        counts = replay(tx, path, skip_ids={(0x0CFF4090, True)})
        elapsed = time.monotonic() - t0
        time.sleep(0.1)
        fast0 = time.monotonic()
        replay(tx, path, speed=10.0)
        fast = time.monotonic() - fast0
        time.sleep(0.1)
    finally:
        stop.set()
        reader.join()
        tx.shutdown()
        rx.shutdown()
    assert counts == {"sent": 11, "skipped": 10, "send_errors": 0}
    first = [m for _, m in got[:11]]
    assert all(m.arbitration_id == 0x180 and not m.is_extended_id for m in first)
    assert [m.data[0] for m in first] == list(range(0, 21, 2))
    assert elapsed >= 0.39  # the recorded 0.4 s, never faster
    times = [t for t, _ in got[:11]]
    assert times[-1] - times[0] >= 0.35
    assert len(got) == 11 + 21 and fast < elapsed and fast >= 0.039


def test_recorder_logs_a_local_valve_s_bus_and_the_ecu_s_frames_replay(tmp_path):
    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.local import LocalRig

    channel = "log-recorder-test"
    config = load()
    inst = config.instance("/brake_valve")
    rig = LocalRig(config, interface="virtual", channel=channel, namespaces=["/brake_valve"]).start()
    bus = FilteredVirtualBus(channel=channel)
    try:
        with BusRecorder(tmp_path / "bus.log", "virtual", channel) as rec:
            ecu = EcuEmulator(bus, config, namespaces=["/brake_valve"], record=True)
            ecu.set("/brake_valve", pedal_travel=0.004)
            ecu.start()
            assert ecu.wait_status("/brake_valve", lambda r: r.values["delivery_pressure"] > 2.0e5, 20.0)
            ecu.close()
        written = write_log(tmp_path / "sent.blf", ecu.sent_frames())
    finally:
        bus.shutdown()
        rig.stop()
    frames = read_log(tmp_path / "bus.log")
    assert rec.frames == len(frames) > 0
    ids = {m.arbitration_id for m in frames}
    assert {inst.command.frame_id, inst.statuses[0].frame_id} <= ids  # both directions, as candump sees them
    commands = [m for m in frames if m.arbitration_id == inst.command.frame_id]
    assert len(commands) == ecu.stats["/brake_valve"].commands_sent == written
    sent = read_log(tmp_path / "sent.blf")
    assert [bytes(m.data) for m in sent] == [bytes(m.data) for m in commands]
    decoder = FrameDecoder(inst.command)
    assert all(decoder.decode(m.data)[1] is None for m in sent)  # valid CRC, counters in sequence


@pytest.mark.slow
def test_ecu_cli_records_the_bus_and_replays_its_commands(tmp_path):
    def ecu(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "valve_emulators", "ecu", "brake_valve", "--local",
                               "--interface", "virtual", "--channel", "ecu-log-cli", "--print-rate", "2", *extra],
                              capture_output=True, text=True, timeout=180)

    first = ecu("--duration", "1.5", "--at", "0.2", "--log", str(tmp_path / "bus.log"),
                "--write-sent", str(tmp_path / "sent.asc"))
    assert first.returncode == 0, first.stdout + first.stderr
    assert "wrote" in first.stdout and "logged" in first.stdout
    again = ecu("--replay", str(tmp_path / "sent.asc"), "--log", str(tmp_path / "replayed.blf"))
    assert again.returncode == 0, again.stdout + again.stderr
    assert "replayed" in again.stdout
    inst = load().instance("/brake_valve")
    sent = [bytes(m.data) for m in read_log(tmp_path / "sent.asc")]
    seen = read_log(tmp_path / "replayed.blf")
    assert [bytes(m.data) for m in seen if m.arbitration_id == inst.command.frame_id] == sent
    decoder = FrameDecoder(inst.statuses[0])
    pressures = [v["delivery_pressure"] for m in seen if m.arbitration_id == inst.statuses[0].frame_id
                 for v, _ in [decoder.decode(m.data)] if v is not None]
    assert max(pressures) > 2.0e5  # the replayed step applied the valve


def test_demo_can_log_needs_the_can_bus(tmp_path):
    from valve_emulators import demo

    with pytest.raises(ValueError, match="--can-log records the CAN bus"):
        demo.run(["brake_valve"], tmp_path, in_process=True, can_log=tmp_path / "bus.log")
    assert not (tmp_path / "bus.log").exists()


@pytest.mark.parametrize("doc", ["README.md", "docs/can.md"])
def test_the_docs_cansend_line_is_a_valid_brake_valve_command(doc):
    """The 'try it' line of the README and its original in docs/can.md: pedal 4 mm, supply 928 700 Pa."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / doc).read_text()
    frame_id, data = re.search(r"`cansend vcan0 ([0-9A-F]{3})#([0-9A-F]{16})`", text).groups()
    inst = load().instance("/brake_valve")
    assert int(frame_id, 16) == inst.command.frame_id
    values, reason = FrameDecoder(inst.command).decode(bytes.fromhex(data))
    assert reason is None and values == {"pedal_travel": 0.004, "supply_pressure": 928700.0}
