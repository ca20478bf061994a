"""The electro-hydraulic poppet valve, EHPV (Opdenbosch et al.).

One room: ``model.py`` (the model, its equations cited), ``validation.py`` (the
paper's numbers), ``gap.py`` (its candidate effects and gap-benchmark
excitation), ``demo.py`` (its demo script); parameters in ``config/ehpv.yaml``.

The node, ``ehpv_node`` (``ros2 run valve_emulators ehpv_node``),
subscribes ``solenoid_current`` (std_msgs/Float64, A), ``port_a_pressure`` and
``port_b_pressure`` (sensor_msgs/FluidPressure, Pa absolute); publishes
``flow`` (Float64, m^3/s, + from A to B), ``conductance`` (K_v,
m^3/s/sqrt(Pa)), ``control_pressure`` (FluidPressure) and ``poppet_position``
(m), then the internal signals of :class:`valve_emulators.valves.ehpv.model.EHPV`.
Parameter ``model`` selects ``full`` (eqs. 1-17) or ``reduced`` (eqs. 18-19).
"""

from __future__ import annotations

from .. import Valve

VALVE = Valve(name="ehpv", model="valve_emulators.valves.ehpv.model:EHPV", package=__name__,
              summary="electro-hydraulic poppet valve, EHPV (Opdenbosch et al.)")


def main(argv: list[str] | None = None) -> int:
    """``ehpv_node``: the valve as a ROS 2 node."""
    return VALVE.node_main(argv)
