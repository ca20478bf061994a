"""The electropneumatic engine-valve actuator, EPVA (Ma, Zhu, Schock 2010).

One room: ``model.py`` (the model, its equations cited), ``validation.py`` (the
paper's numbers), ``gap.py`` (its candidate effects and gap-benchmark
excitation), ``demo.py`` (its demo script); parameters in ``config/epva.yaml``.

The node, ``epva_node`` (``ros2 run valve_emulators epva_node``),
subscribes ``solenoid_1``, ``solenoid_2`` (std_msgs/Float64, 0 or 1: the
low-side switch commands) and ``supply_pressure`` (sensor_msgs/FluidPressure,
Pa absolute); publishes ``valve_lift`` (Float64, m), ``cylinder_pressure`` and
``latch_pressure`` (FluidPressure) and ``valve_velocity`` (Float64, m/s), then
the internal signals of :class:`valve_emulators.valves.epva.model.EPVA`. A solenoid
edge takes effect at the message's receive time inside the tick, so the 2 kHz
default rate does not quantise the pulse timing.
"""

from __future__ import annotations

from .. import Valve

VALVE = Valve(name="epva", model="valve_emulators.valves.epva.model:EPVA", package=__name__,
              summary="electropneumatic engine-valve actuator, EPVA (Ma, Zhu, Schock 2010)")


def main(argv: list[str] | None = None) -> int:
    """``epva_node``: the valve as a ROS 2 node."""
    return VALVE.node_main(argv)
