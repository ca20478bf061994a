"""A direct-acting proportional pressure-reducing valve: the example of a valve package.

Not from a seed paper: a textbook valve (a solenoid pushes a spool open
against a spring and the outlet pressure on its end; the outlet chamber
feeds a laminar load), small enough to read in one sitting. It shows what a
valve of your own needs (docs/adding-a-valve.md): this ``VALVE``, a model
(``model.py``), its parameter file (``toy_valve.yaml``, beside this file) and
one entry point in the group ``valve_emulators.valves`` (``pyproject.toml``).
Optional parts: ``gap.py`` (here: the gap benchmark's excitation), ``validation.py``
(a paper's numbers; none for a textbook valve), ``demo.py``.
"""

from __future__ import annotations

from pathlib import Path

from valve_emulators.valves import Valve

VALVE = Valve(name="toy_valve", model="toy_valve.model:ToyValve", package=__name__,
              params_file=str(Path(__file__).with_name("toy_valve.yaml")),
              summary="direct-acting proportional pressure-reducing valve (example)")


def main(argv: list[str] | None = None) -> int:
    """``toy_valve_node``: the valve as a ROS 2 node."""
    return VALVE.node_main(argv)
