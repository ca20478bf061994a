"""The PI pressure controller against the emulated foot brake valve: a user's integration test.

Needs nothing but ``pip install valve_emulators`` (its pytest plugin brings the
``valve`` fixture; from a source checkout: ``pytest -p valve_emulators.testing``).
The valve runs as its own node process in an isolated ROS domain; the
controller runs here, in its own ROS context, and talks to the valve over
topics only.
"""

from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip("rclpy")

from pi_controller import PressureController  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import FluidPressure  # noqa: E402

ATMOSPHERE = 101325.0
BAR = 1e5

pytestmark = pytest.mark.valve("brake_valve", namespace="/fbv")


@pytest.fixture
def controller(valve):
    """The controller under test in the valve's namespace, spinning in a thread (after the valve's reset)."""
    context = rclpy.Context()
    rclpy.init(context=context)  # the domain the plugin isolated (ROS_DOMAIN_ID)
    node = PressureController(context=context, namespace=valve.namespace)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    setpoint = node.create_publisher(FluidPressure, "pressure_setpoint", 10)
    # connected both ways: it hears the valve's pressure, the valve hears its pedal
    valve.wait_for_peer("delivery_pressure", subscribers=1)
    valve.wait_for_peer("pedal_travel", publishers=1)

    def command(pressure_pa: float) -> None:
        setpoint.publish(FluidPressure(fluid_pressure=pressure_pa))

    yield node, command
    # stop the spin loop before the executor goes: shutting it down under a spinning thread races with
    # its wait set (rclpy raises in that thread: 'NoneType' object has no attribute 'handle')
    spinning.clear()
    thread.join(timeout=5.0)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_the_controller_holds_a_setpoint_and_follows_a_step(valve, controller):
    node, command = controller
    target = ATMOSPHERE + 2.0 * BAR
    command(target)
    # the last 0.05 bar are a crawl through the valve's friction dead band (the integrator's pace): the
    # timeouts bound a hang, not the settling time
    valve.wait_until("delivery_pressure", "near", target, tol=0.05 * BAR, timeout=15.0, hold=0.3)
    t_step = valve.recording.time[-1]
    command(target + 1.0 * BAR)
    valve.wait_until("delivery_pressure", "near", target + 1.0 * BAR, tol=0.05 * BAR, timeout=15.0, hold=0.3)
    t, y = valve.recording.snapshot()
    after = y[t > t_step, valve.output_names.index("delivery_pressure")]
    # never back below the old setpoint: no oscillation (the overshoot itself depends on how promptly this
    # process runs the loop: on a loaded machine the pressure reaches the controller late)
    assert after.min() > target - 0.05 * BAR
    assert 0.0 < node.travel < node.travel_max  # in control, not against a stop
    # (no compare_with_simulation here: in closed loop the valve sits in its lap, where the pressure it holds
    # depends on the exact instants the seals closed; the pedal as seen here is a few ms off from when the
    # valve got it, and an open-loop replay drifts. Compare open-loop drive sequences instead.)


def test_a_released_setpoint_releases_the_brake(valve, controller):
    node, command = controller
    command(ATMOSPHERE + 2.5 * BAR)
    valve.wait_until("delivery_pressure", ">", ATMOSPHERE + 2.0 * BAR, timeout=5.0)
    applied = node.travel
    command(ATMOSPHERE)
    valve.wait_until("delivery_pressure", "<", ATMOSPHERE + 0.05 * BAR, timeout=5.0, hold=0.2)
    assert node.travel < applied  # (it may rest inside the valve's dead band: the brake is off there too)
