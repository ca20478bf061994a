"""A valve node process stopped for 2 s (SIGSTOP) recovers with one reported time jump."""

from __future__ import annotations

import os
import signal
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # starts ROS node processes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from valve_emulators.testing import NodeProcess, Probe  # noqa: E402

NS = f"/rt_node_{os.getpid()}"


def _reports(probe: Probe, after: float) -> list[dict[str, str]]:
    out = []
    for msg in probe.since("/diagnostics", after):
        for st in msg.status:
            if st.name.startswith(f"{NS}/brake_valve:") and st.name.endswith("emulator"):
                out.append({kv.key: kv.value for kv in st.values})
    return out


def test_sigstop_for_two_seconds_is_one_time_jump_and_the_offset_is_back_within_a_tick(tmp_path):
    node = NodeProcess("brake_valve_node", "--ros-args", "-r", f"__ns:={NS}", log=tmp_path / "node.log")
    probe = Probe("rt_node_probe")
    probe.subscribe(DiagnosticArray, "/diagnostics")
    try:
        t0 = time.monotonic()
        # a bound for a start on a loaded machine (discovery, kernels from the cache), not a timing goal
        assert probe.wait_for(lambda: len(_reports(probe, t0)) >= 2, 300.0), node.output()
        assert _reports(probe, t0)[-1]["time_jumps"] == "0"
        stopped_at = time.monotonic()
        node.proc.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        node.proc.send_signal(signal.SIGCONT)
        resumed = time.monotonic()
        stopped = resumed - stopped_at  # 2 s, more if this process overslept
        # the first report after the stop says it; a later one shows model time back on the wall clock
        assert probe.wait_for(lambda: any(r["time_jumps"] == "1" for r in _reports(probe, resumed)), 30.0), \
            _reports(probe, resumed)
        tick = 1.0 / float(_reports(probe, resumed)[-1]["rate_hz"])

        def back() -> bool:
            rs = _reports(probe, resumed)
            return any(abs(float(r["model_minus_wall_s"])) <= tick and r["time_jumps"] == "1" for r in rs)

        assert probe.wait_for(back, 30.0), _reports(probe, resumed)
        first = next(r for r in _reports(probe, resumed) if r["time_jumps"] == "1")
        assert stopped - 0.2 <= float(first["jumped_s"]) <= stopped + 0.3, (first["jumped_s"], stopped)
        assert all(r["time_jumps"] == "1" for r in _reports(probe, resumed) if r["time_jumps"] != "0")
    finally:
        probe.close()
        node.stop()
