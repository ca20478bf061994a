"""The pneumatic foot brake valve (Brubaker 2015).

One room: ``model.py`` (the model, its equations cited), ``validation.py`` (the
paper's numbers), ``gap.py`` (its candidate effects and gap-benchmark
excitation), ``demo.py`` (its demo script); parameters in ``config/brake_valve.yaml``.

The node, ``brake_valve_node`` (``ros2 run valve_emulators brake_valve_node``),
subscribes ``pedal_travel`` (std_msgs/Float64, m) and ``supply_pressure``
(sensor_msgs/FluidPressure, Pa absolute); publishes ``delivery_pressure``
(FluidPressure) and ``delivery_flow`` (Float64, m^3/s) and the internal signals
of :class:`valve_emulators.valves.brake_valve.model.BrakeValve`.
"""

from __future__ import annotations

from .. import Valve

VALVE = Valve(name="brake_valve", model="valve_emulators.valves.brake_valve.model:BrakeValve", package=__name__,
              summary="pneumatic foot brake valve (Brubaker 2015)")


def main(argv: list[str] | None = None) -> int:
    """``brake_valve_node``: the valve as a ROS 2 node."""
    return VALVE.node_main(argv)
