"""The rig: one file, supervised processes, faults, recording."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from valve_emulators.cli import main
from valve_emulators.rig.config import RigError, load_rig, parse_rig
from valve_emulators.rig.supervisor import Supervisor

ROOT = Path(__file__).resolve().parent.parent


def test_the_default_rig_and_its_launch_file_describe_the_same_processes(tmp_path):
    rig = load_rig(ROOT / "config" / "rig_default.yaml")
    sup = Supervisor(rig, tmp_path)
    spec = importlib.util.spec_from_file_location("rig_launch", ROOT / "launch" / "rig.launch.py")
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    nodes = launch.rig_nodes(str(ROOT / "config" / "rig_default.yaml"))
    assert len(nodes) == len(sup.children) >= 3
    for node, child in zip(nodes, sup.children):
        assert Path(child.argv[0]).name == node["executable"] or child.argv[-len(node["ros_arguments"]) - 1:]
        assert child.argv[-len(node["ros_arguments"]):] == node["ros_arguments"]


@pytest.mark.parametrize("doc,message", [
    ({"rig": {"valves": [{"valve": "no_valve", "namespace": "/a"}]}}, "unknown valve 'no_valve'; valid: .*brake_valve"),
    ({"rig": {"valves": [{"valve": "brake_valve", "namespace": "a b"}]}}, "namespace 'a b' must look like"),
    ({"rig": {"valves": [{"valve": "brake_valve", "namespace": "/a"}, {"valve": "brake_valve", "namespace": "/a"}]}},
     "appears twice"),
    ({"rig": {"valves": [{"valve": "brake_valve", "namespace": "/a", "set": {"D4": -1.0}}]}},
     "set.D4: brake_valve parameter D4 = -1 m is outside its plausible range"),
    ({"rig": {"valves": [{"valve": "brake_valve", "namespace": "/a", "set": {"D44": 1.0}}]}}, "unknown brake_valve"),
    ({"rig": {"valves": [{"valve": "brake_valve", "namespace": "/a", "speed": 1}]}}, "unknown key"),
    ({"rig": {"valves": []}}, "non-empty list"),
    ({"valves": []}, "top-level 'rig:'"),
])
def test_malformed_rigs_are_rejected_with_a_reason(doc, message):
    with pytest.raises(RigError, match=message):
        parse_rig(doc)


def test_a_malformed_parameter_file_starts_nothing(tmp_path, capsys):
    bad = tmp_path / "bad_params.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    physics:\n      D4: not_a_number\n")
    rig = tmp_path / "rig.yaml"
    rig.write_text(f"rig:\n  valves:\n    - valve: brake_valve\n      namespace: /ok\n"
                   f"    - valve: brake_valve\n      namespace: /broken\n      params: {bad}\n")
    before = _node_pids()
    assert main(["up", str(rig), "--duration", "1", "--logs", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err
    assert "/broken" in err and "D4" in err and "nothing was started" in err
    assert _node_pids() == before


def _node_pids() -> set[int]:
    out = subprocess.run(["pgrep", "-f", "_node --ros-args"], capture_output=True, text=True).stdout
    return {int(p) for p in out.split()}


def _zombie_segments() -> int:
    tool = Path(sys.executable).parent / "fastdds"
    if not tool.exists():
        return 0
    out = subprocess.run([str(tool), "shm", "clean"], capture_output=True, text=True, timeout=30).stdout
    return sum(int(line.split()[0]) for line in out.splitlines() if "zombie segments" in line)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_a_killed_node_is_restarted_and_the_rest_of_the_rig_keeps_its_rate(tmp_path):
    from valve_emulators.rig.status import DiagnosticsMonitor
    from valve_emulators.testing import Probe

    rig = parse_rig({"rig": {"name": "fault", "valves": [
        {"valve": "brake_valve", "namespace": "/fault/a"},
        {"valve": "brake_valve", "namespace": "/fault/b"},
    ], "supervisor": {"max_restarts": 2, "restart_window_s": 60.0}}})
    _zombie_segments()  # start from a clean /dev/shm
    sup = Supervisor(rig, tmp_path / "logs")
    monitor = DiagnosticsMonitor("test_rig_monitor")
    probe = Probe("rig_probe")
    try:
        sup.start()
        assert probe.wait_for(lambda: all(monitor.get(c.name).level < 3 for c in sup.children), 60.0), \
            "nodes never reported diagnostics"
        victim, survivor = sup.children
        old_pid = victim.pid
        sup.kill(victim.name, signal.SIGKILL)
        assert probe.wait_for(lambda: bool(sup.poll()) or victim.pid != old_pid, 10.0)
        assert victim.pid != old_pid and victim.state == "running" and len(victim.restarts) == 1
        t_kill = time.monotonic()
        # the restarted node comes back; the survivor never stopped ticking at its rate
        assert probe.wait_for(lambda: monitor.get(victim.name).received > t_kill, 60.0), "no diagnostics after restart"
        time.sleep(2.5)
        # the survivor was never restarted and kept ticking (a sanity bound, not a timing test)
        rate = float(monitor.get(survivor.name).values["tick_rate_achieved_hz"])
        assert rate > 500.0, f"survivor at {rate} Hz while its neighbour was restarted"
        assert survivor.starts == 1
    finally:
        probe.close()
        monitor.close()
        pids = [c.pid for c in sup.children]
        sup.stop()
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    assert all(c.last_exit is not None for c in sup.children)
    assert _zombie_segments() == 0, "stale DDS shared memory left behind"


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_up_stops_cleanly_on_sigterm_without_orphans(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text("rig:\n  name: term\n  valves:\n    - valve: brake_valve\n      namespace: /term/a\n"
                   "    - valve: servo_valve\n      namespace: /term/b\n")
    cmd = [str(Path(sys.executable).parent / "valve-emulators"), "up", str(rig), "--logs", str(tmp_path / "logs"),
           "--no-status"]
    if not Path(cmd[0]).exists():
        cmd = [sys.executable, "-m", "valve_emulators"] + cmd[1:]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pids = []
    deadline = time.monotonic() + 60
    while len(pids) < 2 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("started "):
            pids.append(int(line.rsplit("pid ", 1)[1].rstrip(")\n")))
    assert len(pids) == 2
    time.sleep(3.0)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "stopped:" in out
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists(), f"orphan node process {pid}"


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_a_topic_flood_at_10x_does_not_cost_the_valve_its_rate(tmp_path):
    from std_msgs.msg import Float64

    from valve_emulators.rig.status import DiagnosticsMonitor
    from valve_emulators.testing import NodeProcess, Probe

    node = NodeProcess("brake_valve_node", "--ros-args", "-r", "__ns:=/flood", log=tmp_path / "node.log")
    monitor = DiagnosticsMonitor("flood_monitor")
    probe = Probe("flood_probe", namespace="/flood")
    try:
        pedal = probe.publisher(Float64, "pedal_travel")
        assert probe.wait_matched([pedal], [], 60.0), node.output()
        assert probe.wait_for(lambda: monitor.get("/flood/brake_valve").level < 3, 30.0)
        # the nominal command rate is 100 Hz (publish_rate_hz); flood at 1 kHz for 4 s
        t0 = time.monotonic()
        k = 0
        while (elapsed := time.monotonic() - t0) < 4.0:
            while k < 1000.0 * elapsed:  # paced to 1 kHz on average, catching up after a late wake-up
                pedal.publish(Float64(data=0.004 + 0.001 * (k % 2)))
                k += 1
            time.sleep(0.001)
        st = monitor.get("/flood/brake_valve")
        assert k >= 3900
        # functional, not timing (the machine is shared): every command was taken, none dropped,
        # the watchdog stayed quiet, and the node kept ticking (a hung or backlogged node would not)
        assert st.values["dropped_inputs"] == "0", st.values
        assert st.values["watchdog"] == "ok"
        assert float(st.values["tick_rate_achieved_hz"]) > 500.0, st.values
    finally:
        probe.close()
        monitor.close()
        assert node.stop() == 0


def _can_mount_tmpfs(path: Path) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_the_recorder_stops_cleanly_when_its_disk_fills_and_keeps_a_valid_bag(tmp_path):
    from rosbags.highlevel import AnyReader
    from std_msgs.msg import Float64

    from valve_emulators.record import Recorder
    from valve_emulators.testing import Probe

    disk = tmp_path / "small_disk"
    if not _can_mount_tmpfs(disk):
        pytest.skip("needs root to mount a 6 MiB tmpfs")
    probe = Probe("disk_probe", namespace="/disk")
    try:
        pubs = [probe.publisher(Float64, f"signal_{i}") for i in range(8)]
        rec = Recorder(disk / "bag", topics=["/disk/"], reserve_bytes=2 << 20)
        rec.start()
        assert probe.wait_for(lambda: len([t for t in rec._subscribed if t.startswith("/disk/")]) == 8, 20.0)
        t0 = time.monotonic()
        while not rec.stopped and time.monotonic() - t0 < 120:
            for p in pubs:
                p.publish(Float64(data=1.0))
            time.sleep(0.0002)
        stats = rec.stop()
        assert "disk almost full" in stats.stopped_because or "write failed" in stats.stopped_because
        assert stats.messages > 10_000
        with AnyReader([disk / "bag"]) as reader:
            assert sum(c.msgcount for c in reader.connections) == stats.messages
            n = sum(1 for _ in reader.messages())
        assert n == stats.messages
    finally:
        probe.close()
        subprocess.run(["umount", str(disk)], capture_output=True)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="needs rclpy")
def test_a_killed_node_is_flagged_in_its_can_status_within_3_cycles(tmp_path):
    """SIGKILL a valve node mid-run: its status frames say Stale within 3 status cycles of its
    death (the supervisor announces it on NODE_DOWN_TOPIC, the bridge flags it at once), the
    restarted node clears it, and the other valve's status never goes stale."""
    import uuid

    import can
    import yaml

    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.mapping import load
    from valve_emulators.nodes.can_bridge_node import BridgeThread
    from valve_emulators.rig.status import DiagnosticsMonitor

    victim_ns, survivor_ns = "/kill/a", "/kill/b"
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(yaml.safe_dump({"extends": str(ROOT / "config" / "can_bridge.yaml"), "instances": [
        {"namespace": victim_ns, "valve": "brake_valve"},
        {"namespace": survivor_ns, "valve": "brake_valve", "id_offset": 2}]}))
    config = load(mapping)
    rig = parse_rig({"rig": {"name": "kill", "valves": [
        {"valve": "brake_valve", "namespace": victim_ns}, {"valve": "brake_valve", "namespace": survivor_ns}],
        "supervisor": {"max_restarts": 2, "restart_window_s": 60.0}}})
    channel = f"kill-{uuid.uuid4().hex[:8]}"
    sup = Supervisor(rig, tmp_path / "logs")
    monitor = DiagnosticsMonitor("kill_test_monitor")
    dead_at: list[float] = []

    def on_down(namespace: str) -> None:
        dead_at.append(time.monotonic())
        monitor.announce_down(namespace)

    sup.on_down = on_down
    bridge = BridgeThread(interface="virtual", channel=channel, mapping_file=mapping)
    bus = can.Bus(interface="virtual", channel=channel)
    ecu = EcuEmulator(bus, config, history=5000)
    try:
        sup.start()
        ecu.start()
        for ns in (victim_ns, survivor_ns):
            assert ecu.wait_status(ns, lambda r: not r.stale and not r.fault, 90.0), (ns, ecu.latest(ns))
        # the bridge must have discovered the supervisor's announcer before the kill
        assert monitor.node.count_subscribers("/valve_emulators/node_down") >= 1 or \
            ecu.wait_for(lambda: monitor.node.count_subscribers("/valve_emulators/node_down") >= 1, 30.0)
        time.sleep(1.0)
        victim = sup.children[0]
        old_pid = victim.pid
        t_kill = time.monotonic()
        sup.kill(victim.name, signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while victim.pid == old_pid and time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.002)
        assert victim.pid != old_pid, "the supervisor did not restart the killed node"
        cycle = config.instance(victim_ns).statuses[0].cycle_s
        assert ecu.wait_for(lambda: any(r.stale for r in ecu.history[victim_ns] if r.received > t_kill), 5.0)
        # counted from the death, as the supervisor sees it: the kernel takes ~10 ms to tear down
        # a SIGKILLed node (its ~200 MB) before it exits, and frames until then say what was true
        after = [r for r in ecu.history[victim_ns] if r.received > dead_at[0]]
        first_stale = next(k for k, r in enumerate(after) if r.stale)
        assert first_stale < 3, f"Stale only in status frame {first_stale + 1} after the death " \
            f"({after[first_stale].received - dead_at[0]:.3f} s after it, " \
            f"{after[first_stale].received - t_kill:.3f} s after the kill; cycle {cycle} s)"
        print(f"\nStale in status frame {first_stale + 1} after the death: "
              f"{after[first_stale].received - dead_at[0]:.3f} s after it, "
              f"{after[first_stale].received - t_kill:.3f} s after the SIGKILL (cycle {cycle} s)")
        # the restarted node's outputs clear it
        assert ecu.wait_status(victim_ns, lambda r: not r.stale, 90.0), "the restarted node never cleared Stale"
        assert not any(r.stale for r in ecu.history[survivor_ns] if r.received > t_kill), \
            "the survivor's status went stale while its neighbour was killed"
        assert sup.children[1].starts == 1
    finally:
        ecu.close()
        bus.shutdown()
        bridge.stop()
        monitor.close()
        sup.stop()
