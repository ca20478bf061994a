"""The servo_valve in ``valve-emulators demo`` and ``bench soak``: its command script."""

from __future__ import annotations

import math

from ...demo import Display, Script


def _servo_current(t: float) -> float:
    """+10 mA step, -10 mA step, then a slow full-range sweep past saturation and a 5 Hz sine."""
    if t < 1.0:
        return 0.0
    if t < 4.0:
        return 10.0e-3
    if t < 7.0:
        return -10.0e-3
    if t < 17.0:
        return -30.0e-3 + 60.0e-3 * (t - 7.0) / 10.0
    return 12.0e-3 * math.sin(2 * math.pi * 5.0 * (t - 17.0))


SCRIPT = Script(
    "servo_valve", 30.0, lambda t: {"current": _servo_current(t)},
    [Display("current", "current", "mA", 1e-3), Display("load_flow", "load flow", "L/min", 1.0 / 60000.0)],
    "+/-10 mA steps, a -30..+30 mA sweep through saturation, then a 12 mA sine at 5 Hz (100 bar, unloaded)",
)
