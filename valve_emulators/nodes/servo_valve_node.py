"""``servo_valve_node``: the nozzle-flapper servo valve as a ROS 2 node.

Subscribes ``current`` (std_msgs/Float64, A) and ``supply_pressure``,
``return_pressure``, ``load_pressure`` (sensor_msgs/FluidPressure, Pa
absolute); publishes ``load_flow`` (Float64, m^3/s), ``spool_position``,
``flapper_position`` (m), ``control_pressure_difference`` (Float64, Pa, signed:
a difference, not an absolute pressure) and the internal signals of
:class:`valve_emulators.models.servo_valve.ServoValve`.
"""

from __future__ import annotations

from .valve_node import main as _main


def main(argv: list[str] | None = None) -> int:
    return _main("servo_valve", argv)


if __name__ == "__main__":
    raise SystemExit(main())
