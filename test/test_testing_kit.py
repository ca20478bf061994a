"""valve_emulators.testing, the users' integration-test kit, used as a user would (one brake valve node process
for the module, reset between tests; one small rig in this process)."""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from valve_emulators.models import create  # noqa: E402
from valve_emulators.rig.config import BridgeSpec, RigSpec, SupervisorSpec  # noqa: E402
from valve_emulators.simulate import check_inputs, read_csv, simulate  # noqa: E402
from valve_emulators.testing import choose_domain, valve_instance  # noqa: E402

INCH = 0.0254
P0 = 101325.35313383999
#: what two runs of the brake model may differ by in the delivery pressure when only the sub-tick instant of
#: an input differs (its lap chatters: ~1 psi, docs/gap.md "Known limits"); an input that reaches a loaded node
#: after its tick is applied at arrival, so the kit's comparisons allow this beside the 2 % (seen in CI:
#: 7.1 kPa = 2.9 % of a 247 kPa step at t = 1.03 s, with 15 inputs late by up to 4 ms)
LAP_REPRODUCIBILITY_PA = 7.0e3
BRAKE = pytest.mark.valve("brake_valve", namespace="/kit")


def offline_settled(travel: float, **overrides: float) -> float:
    model = create("brake_valve", overrides=overrides)
    supply = model.default_inputs()[1]
    t = np.array([0.0, 0.01, 2.0])
    u = np.array([[0.0, supply], [travel, supply], [travel, supply]])
    return float(simulate(model, t, u).column("delivery_pressure")[-1])


@BRAKE
def test_a_step_and_a_ramp_are_awaited_recorded_and_match_the_offline_replay(valve, tmp_path):
    assert valve.node_name == "/kit/brake_valve" and valve.output_names == ["delivery_pressure", "delivery_flow"]
    target = offline_settled(0.1 * INCH)
    valve.set(pedal_travel=0.1 * INCH)
    settled = valve.wait_until("delivery_pressure", "near", target, tol=0.005 * (target - P0), timeout=5.0,
                               hold=0.2)
    assert abs(settled - target) <= 0.005 * (target - P0)
    # (applying: a partial release is path-dependent, the seals catch where a slightly later input leaves them)
    valve.ramp("pedal_travel", 0.2 * INCH, duration=0.3)
    valve.hold(0.6)  # with input_timeout_s 0.5 s: only the keep-alive stops the watchdog releasing the pedal
    # (the pressure: the flow, a rate, shows every input that reached the node late as a spike; on a loaded
    # machine the node's executor hands several ramp steps over at once, and the flow then rightly differs)
    comparison = valve.compare_with_simulation(signals=["delivery_pressure"])
    comparison.assert_close(rtol=0.02, atol=LAP_REPRODUCIBILITY_PA)
    assert comparison.excursion("delivery_pressure") > 1.5e5 and valve.latest("delivery_pressure") - P0 > 1.5e5
    assert "delivery_pressure: max |error|" in comparison.report() and "the node: " in comparison.report()
    # the comparison can fail: the same inputs through a valve with another piston diameter
    with pytest.raises(AssertionError, match="delivery_pressure"):
        valve.compare_with_simulation(create("brake_valve", overrides={"D4": 0.07}), signals=[
            "delivery_pressure"]).assert_close(rtol=0.02, atol=LAP_REPRODUCIBILITY_PA)
    # what was seen, in simulate's formats
    t, y = valve.recording.snapshot()
    assert len(t) > 80 and np.all(np.diff(t) > 0) and t[0] == 0.0
    events = valve.recording.input_events()
    pedal = [value for _, name, value in events if name == "pedal_travel"]
    assert pedal[0] == 0.0 and math.isclose(max(pedal), 0.2 * INCH) and math.isclose(pedal[-1], 0.2 * INCH)
    csv_in = valve.recording.inputs_to_csv(tmp_path / "in.csv")
    u = check_inputs(valve.model, read_csv(csv_in))
    assert u[0, 0] == 0.0 and math.isclose(u[-1, 0], 0.2 * INCH)
    assert read_csv(valve.recording.to_csv(tmp_path / "out.csv")).columns.keys() == {"delivery_pressure",
                                                                                       "delivery_flow"}


@BRAKE
def test_the_next_test_gets_the_same_node_reset_to_rest_and_a_fresh_recording(valve, tmp_path):
    # the previous test left the pedal at 0.2 in; the fixture reset it through ~/reset
    assert abs(valve.latest("delivery_pressure") - P0) < 50.0
    assert valve.recording.input_events() == []
    assert int(valve.diagnostics()["rest_resets"]) >= 1
    # a recorded input trace, played in real time
    trace = tmp_path / "pedal.csv"
    trace.write_text("time,pedal_travel\n0.0,0.0\n0.1,0.004\n0.2,0.006\n0.5,0.006\n")
    valve.play(trace)
    valve.hold(0.3)
    valve.compare_with_simulation(signals=["delivery_pressure"]).assert_close(rtol=0.02, atol=LAP_REPRODUCIBILITY_PA)
    assert valve.latest("delivery_pressure") - P0 > 1e5
    valve.reset()
    assert abs(valve.latest("delivery_pressure") - P0) < 50.0
    assert valve.commanded("pedal_travel") == 0.0


@BRAKE
def test_a_timeout_says_what_was_awaited_and_what_was_seen(valve):
    valve.set(pedal_travel=0.05 * INCH)
    with pytest.raises(AssertionError) as err:
        valve.wait_until("delivery_pressure", ">", 2.0e6, timeout=0.3)
    message = str(err.value)
    assert "/kit/brake_valve: delivery_pressure > 2e+06 Pa not seen within 0.3 s" in message
    assert "delivery_pressure = " in message and "commanded here: pedal_travel=0.00127 m" in message
    assert "node process running; log " in message
    with pytest.raises(ValueError, match="pedal_travel=0.1 m outside"):
        valve.set(pedal_travel=0.1)  # the node would reject it: refused before sending


def test_a_small_rig_in_this_process_one_probe_two_valves(valve_factory):
    rig = valve_factory.rig(RigSpec("kit_rig", None, [valve_instance("brake_valve", "/rig/a"),
                                                      valve_instance("brake_valve", "/rig/b",
                                                                     {"physics.D4": 0.07})],
                                    BridgeSpec(), SupervisorSpec()))
    a, b = rig["/rig/a"], rig["/rig/b"]
    assert a.probe is b.probe and a.process is None
    for v in (a, b):
        v.set(pedal_travel=0.2 * INCH)
    a.wait_until("delivery_pressure", "near", offline_settled(0.2 * INCH), tol=500.0, timeout=5.0)
    b.wait_until("delivery_pressure", "near", offline_settled(0.2 * INCH, D4=0.07), tol=500.0, timeout=5.0)
    b.compare_with_simulation(signals=["delivery_pressure"]).assert_close(rtol=0.02, atol=LAP_REPRODUCIBILITY_PA)
    rig.reset()
    assert abs(a.latest("delivery_pressure") - P0) < 50.0 and abs(b.latest("delivery_pressure") - P0) < 50.0


def test_the_domain_choice():
    assert choose_domain("42") == 42
    assert choose_domain("env", {"ROS_DOMAIN_ID": "17"}) == 17
    assert choose_domain("auto", {}, pid=299) == 100 and choose_domain("env", {}, pid=300) == 1
    for bad in ("233", "-1", "ten"):
        with pytest.raises(ValueError):
            choose_domain(bad)
