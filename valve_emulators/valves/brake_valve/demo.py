"""The brake_valve in ``valve-emulators demo`` and ``bench soak``: its command script."""

from __future__ import annotations

import math

from ...demo import Display, Script
from .model import INCH, PSI


def _brake_pedal(t: float) -> float:
    """Apply over 3 s, hold, release over 3 s, dwell, then the thesis' 4 rad/s sine."""
    full = 0.30 * INCH
    if t < 1.0:
        return 0.0
    if t < 4.0:
        return full * (t - 1.0) / 3.0
    if t < 9.0:
        return full
    if t < 12.0:
        return full * (12.0 - t) / 3.0
    if t < 14.0:
        return 0.0
    s = t - 14.0
    return 0.2 * INCH * min(s, 1.0) + 0.07 * INCH * math.sin(4.0 * s)


SCRIPT = Script(
    "brake_valve", 30.0, lambda t: {"pedal_travel": _brake_pedal(t)},
    [Display("pedal_travel", "pedal", "in", INCH), Display("delivery_pressure", "delivery", "psig", PSI, 101325.0)],
    "pedal apply 0.3 in over 3 s, hold 5 s, release, then 0.2 in + 0.07 in sine at 4 rad/s",
)
