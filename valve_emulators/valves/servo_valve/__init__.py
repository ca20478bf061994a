"""The two-stage nozzle-flapper servo valve (Sadooghi et al. 2010).

One room: ``model.py`` (the model, its equations cited), ``validation.py`` (the
paper's numbers), ``gap.py`` (its candidate effects and gap-benchmark
excitation), ``demo.py`` (its demo script); parameters in ``config/servo_valve.yaml``.

The node, ``servo_valve_node`` (``ros2 run valve_emulators servo_valve_node``),
subscribes ``current`` (std_msgs/Float64, A) and ``supply_pressure``,
``return_pressure``, ``load_pressure`` (sensor_msgs/FluidPressure, Pa
absolute); publishes ``load_flow`` (Float64, m^3/s), ``spool_position``,
``flapper_position`` (m), ``control_pressure_difference`` (Float64, Pa, signed:
a difference, not an absolute pressure) and the internal signals of
:class:`valve_emulators.valves.servo_valve.model.ServoValve`.
"""

from __future__ import annotations

from .. import Valve

VALVE = Valve(name="servo_valve", model="valve_emulators.valves.servo_valve.model:ServoValve", package=__name__,
              summary="two-stage nozzle-flapper servo valve (Sadooghi et al. 2010)")


def main(argv: list[str] | None = None) -> int:
    """``servo_valve_node``: the valve as a ROS 2 node."""
    return VALVE.node_main(argv)
