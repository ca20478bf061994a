"""brake_valve_node at topic level: a separate process, the test a second participant."""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # starts ROS node processes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import FluidPressure  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from valve_emulators.models import create  # noqa: E402
from valve_emulators.simulate import simulate  # noqa: E402
from valve_emulators.testing import NodeProcess, Probe, diagnostics_values  # noqa: E402
from valve_emulators.valves.brake_valve.model import INCH, PSI  # noqa: E402

P0 = 101325.35313383999
STEP_TRAVEL = 0.2 * INCH


def offline_step_pressure(travel: float, overrides: dict | None = None, hold: float = 3.0) -> float:
    """Delivery pressure after a step from rest to ``travel`` (offline, same model)."""
    model = create("brake_valve", overrides=overrides or {})
    supply = model.default_inputs()[1]
    t = np.array([0.0, 0.01, hold])
    u = np.array([[0.0, supply], [travel, supply], [travel, supply]])
    return float(simulate(model, t, u).column("delivery_pressure")[-1])


def wait_pressure(probe: Probe, target: float, tol: float, timeout: float) -> float:
    def close() -> bool:
        msg = probe.latest("delivery_pressure")
        return msg is not None and abs(msg.fluid_pressure - target) < tol

    probe.wait_for(close, timeout)
    return probe.latest("delivery_pressure").fluid_pressure


def latest_diagnostics(probe: Probe, after: float, node: str = "/brake_valve") -> DiagnosticArray | None:
    msgs = [m for m in probe.since("/diagnostics", after) if m.status and m.status[0].name.startswith(node + ":")]
    return msgs[-1] if msgs else None


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    log = tmp_path_factory.mktemp("node") / "brake_valve_node.log"
    node = NodeProcess("brake_valve_node", log=log)
    probe = Probe("brake_probe")
    probe.subscribe(FluidPressure, "delivery_pressure")
    probe.subscribe(Float64, "delivery_flow")
    probe.subscribe(DiagnosticArray, "/diagnostics")
    pedal = probe.publisher(Float64, "pedal_travel")
    assert probe.wait_matched([pedal], ["delivery_pressure", "/diagnostics"], timeout=60), node.output()
    assert probe.wait_for(lambda: probe.latest("delivery_pressure") is not None, 60), node.output()
    yield node, probe, pedal
    probe.close()
    rc = node.stop(signal.SIGTERM)
    assert rc == 0, f"node exited with {rc}:\n{node.output()}"


def hold_pedal(pedal, value: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pedal.publish(Float64(data=value))
        time.sleep(0.02)


def test_pedal_step_settles_to_the_semi_static_pressure(running):
    node, probe, pedal = running
    hold_pedal(pedal, 0.0, 1.0)
    at_rest = probe.latest("delivery_pressure").fluid_pressure
    assert abs(at_rest - P0) < 0.05 * PSI, "not at rest with the pedal released"
    expected = offline_step_pressure(STEP_TRAVEL)
    assert expected - P0 > 10 * PSI  # the step really applies the brake
    t0 = time.monotonic()
    hold_pedal(pedal, STEP_TRAVEL, 3.0)
    settled = wait_pressure(probe, expected, 0.3 * PSI, timeout=5.0)
    assert abs(settled - expected) < 0.3 * PSI, f"settled at {(settled - P0) / PSI:.2f} psig, " \
        f"offline model {(expected - P0) / PSI:.2f} psig"
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in probe.since("delivery_pressure", t0)]
    assert len(stamps) > 100 and np.all(np.diff(stamps) > 0), "FluidPressure stamps must increase tick by tick"
    flows = probe.since("delivery_flow", t0)
    assert flows and all(math.isfinite(m.data) for m in flows)


def test_nan_and_out_of_range_pedal_are_rejected_and_reported(running):
    node, probe, pedal = running
    hold_pedal(pedal, STEP_TRAVEL, 1.0)
    before = probe.latest("delivery_pressure").fluid_pressure
    t0 = time.monotonic()
    for bad in (math.nan, math.inf, -0.01, 1.0):
        pedal.publish(Float64(data=bad))
        time.sleep(0.05)
    hold_pedal(pedal, STEP_TRAVEL, 0.3)
    after = probe.latest("delivery_pressure").fluid_pressure
    assert abs(after - before) < 0.2 * PSI, "a rejected input changed the valve"
    def reported() -> bool:  # (the pedal stays commanded: this is about the rejections, not the watchdog)
        pedal.publish(Float64(data=STEP_TRAVEL))
        diag = latest_diagnostics(probe, t0)
        return (diag is not None and diag.status[0].level == DiagnosticStatus.WARN
                and int(diagnostics_values(diag)["rejected_inputs"]) >= 4)

    assert probe.wait_for(reported, 5.0)
    diag = latest_diagnostics(probe, t0)
    values = diagnostics_values(diag)
    assert int(values["rejected_inputs"]) >= 4
    assert "pedal_travel" in diag.status[0].message
    for key in ("tick_rate_achieved_hz", "late_ticks", "time_jumps", "model_minus_wall_s", "model_minus_wall_worst_s",
                "worst_step_time_us", "real_time_factor", "watchdog"):
        assert key in values


def test_watchdog_falls_back_to_released_pedal_and_recovers(running):
    node, probe, pedal = running
    hold_pedal(pedal, STEP_TRAVEL, 1.0)
    assert probe.latest("delivery_pressure").fluid_pressure - P0 > 10 * PSI
    t_silent = time.monotonic()  # input_timeout_s is 0.5 s in config/brake_valve.yaml

    def tripped() -> bool:
        diag = latest_diagnostics(probe, t_silent + 0.6)
        return diag is not None and diag.status[0].level == DiagnosticStatus.ERROR \
            and diagnostics_values(diag)["watchdog"] == "tripped"

    assert probe.wait_for(tripped, 5.0), "no watchdog ERROR after the command stopped"
    assert probe.wait_for(lambda: probe.latest("delivery_pressure").fluid_pressure - P0 < 0.5 * PSI, 5.0), \
        "the valve did not release on the watchdog"
    t_back = time.monotonic()
    hold_pedal(pedal, STEP_TRAVEL, 2.0)
    assert probe.latest("delivery_pressure").fluid_pressure - P0 > 10 * PSI

    def recovered() -> bool:
        diag = latest_diagnostics(probe, t_back + 0.2)
        return diag is not None and diagnostics_values(diag)["watchdog"] == "ok"

    assert probe.wait_for(recovered, 5.0), "watchdog still tripped after commands resumed"


def test_params_file_sets_rate_and_physics(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n    rate_hz: 500.0\n    publish_rate_hz: 50.0\n    input_timeout_s: 5.0\n"
        "    physics:\n      D4: 0.0700\n")
    # its own namespace: the module's other node may still run, and a rig namespaces valves this way
    node = NodeProcess("brake_valve_node", "--ros-args", "--params-file", str(params), "-r", "__ns:=/params_test",
                       log=tmp_path / "node.log")
    probe = Probe("params_probe", namespace="/params_test")
    try:
        probe.subscribe(FluidPressure, "delivery_pressure")
        probe.subscribe(DiagnosticArray, "/diagnostics")
        pedal = probe.publisher(Float64, "pedal_travel")
        assert probe.wait_matched([pedal], ["delivery_pressure"], timeout=60), node.output()
        t0 = time.monotonic()
        hold_pedal(pedal, STEP_TRAVEL, 3.0)
        expected = offline_step_pressure(STEP_TRAVEL, {"D4": 0.07})
        default = offline_step_pressure(STEP_TRAVEL)
        assert abs(expected - default) > 1.0 * PSI  # the parameter matters at this travel
        settled = wait_pressure(probe, expected, 0.3 * PSI, timeout=5.0)
        assert abs(settled - expected) < 0.3 * PSI
        ns_node = "/params_test/brake_valve"
        assert probe.wait_for(lambda: latest_diagnostics(probe, t0 + 1.5, ns_node) is not None, 3.0)
        values = diagnostics_values(latest_diagnostics(probe, t0 + 1.5, ns_node))
        assert float(values["rate_hz"]) == 500.0
        assert 250.0 < float(values["tick_rate_achieved_hz"]) < 510.0  # ticking at the file's rate, not 1 kHz
        n = len(probe.since("delivery_pressure", t0 + 1.0))
        assert 50 <= n <= 160, f"{n} messages in ~2 s at publish_rate_hz 50"
        # a bad runtime update is rejected with a reason, a good one accepted
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(probe.node, ns_node)
        assert client.wait_for_services(timeout_sec=10.0)
        fut = client.set_parameters([Parameter("physics.D1", value=-1.0), Parameter("rate_hz", value=-5.0)])
        assert probe.wait_for(fut.done, 10.0)
        results = fut.result().results
        assert not results[0].successful and "D1" in results[0].reason
        assert not results[1].successful
        fut = client.set_parameters([Parameter("input_timeout_s", value=1.0)])
        assert probe.wait_for(fut.done, 10.0) and fut.result().results[0].successful
    finally:
        probe.close()
        assert node.stop() == 0, node.output()


@pytest.mark.ros
def test_an_integer_for_a_double_parameter_is_a_message_and_exit_2_not_a_traceback(tmp_path):
    """``-p rate_hz:=500`` (ROS types it INTEGER) used to end the node in rclpy's InvalidParameterTypeException."""
    import subprocess

    from valve_emulators.rig.supervisor import executable

    for arg, hint in (("rate_hz:=500", "-p rate_hz:=500.0"), ("physics.D4:=abc", "-p physics.D4:=1.0")):
        done = subprocess.run([*executable("brake_valve_node"), "--ros-args", "-r", "__ns:=/int_param_test", "-p", arg],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, done.stderr
        assert "Traceback" not in done.stderr and hint in done.stderr, done.stderr
