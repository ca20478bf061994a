"""A PI controller of a foot brake valve's delivery pressure, over the valve node's topics.

What a user's brake ECU software might be: it hears ``delivery_pressure``
(``sensor_msgs/FluidPressure``, absolute Pa) and a ``pressure_setpoint`` (same
type), and commands ``pedal_travel`` (``std_msgs/Float64``, m) at a fixed rate.
Nothing in it knows it talks to an emulator. Run it next to a valve::

    brake_valve_node --ros-args -r __ns:=/fbv &
    python3 pi_controller.py --ros-args -r __ns:=/fbv
    # and publish /fbv/pressure_setpoint (FluidPressure, Pa absolute)

Its test, ``test_pi_controller.py``, checks it against the emulated valve with
the ``valve_emulators.testing`` pytest plugin.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64

#: the brake valve's pedal travel range (m), config/brake_valve.yaml
TRAVEL_MAX = 0.015


class PressureController(Node):
    """PI on the delivery pressure error, output clamped to [0, travel_max], integrator held at the clamp.

    Parameters: ``kp`` (m/Pa), ``ki`` (m/(Pa s)), ``rate_hz``, ``travel_max`` (m).
    Until a setpoint arrives the pedal stays released.
    """

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("pressure_controller", **node_kwargs)
        self.kp = float(self.declare_parameter("kp", 1.0e-9).value)
        self.ki = float(self.declare_parameter("ki", 3.0e-8).value)
        self.rate_hz = float(self.declare_parameter("rate_hz", 100.0).value)
        self.travel_max = float(self.declare_parameter("travel_max", TRAVEL_MAX).value)
        self.setpoint: float | None = None
        self.pressure: float | None = None
        self.integral = 0.0  # m
        self.travel = 0.0
        self._last: float | None = None  # time.monotonic() of the previous step
        self.create_subscription(FluidPressure, "delivery_pressure", self._on_pressure, 10)
        self.create_subscription(FluidPressure, "pressure_setpoint", self._on_setpoint, 10)
        self.pedal = self.create_publisher(Float64, "pedal_travel", 10)
        self.create_timer(1.0 / self.rate_hz, self._step)

    def _on_pressure(self, msg: FluidPressure) -> None:
        if math.isfinite(msg.fluid_pressure):
            self.pressure = msg.fluid_pressure

    def _on_setpoint(self, msg: FluidPressure) -> None:
        if math.isfinite(msg.fluid_pressure):
            self.setpoint = msg.fluid_pressure

    def _step(self) -> None:
        now = time.monotonic()
        # the integrator advances by the time that passed (a timer on a loaded host runs late), at most
        # five periods after a stall
        dt = 1.0 / self.rate_hz if self._last is None else min(max(now - self._last, 0.0), 5.0 / self.rate_hz)
        self._last = now
        if self.setpoint is not None and self.pressure is not None:
            error = self.setpoint - self.pressure
            candidate = self.integral + self.ki * error * dt
            unclamped = self.kp * error + candidate
            if 0.0 <= unclamped <= self.travel_max:  # anti-windup: integrate only inside the range
                self.integral = candidate
            self.travel = min(max(self.kp * error + self.integral, 0.0), self.travel_max)
        self.pedal.publish(Float64(data=self.travel))


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=sys.argv if argv is None else argv)
    node = PressureController()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
