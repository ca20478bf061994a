"""The ehpv in ``valve-emulators demo`` and ``bench soak``: its command script."""

from __future__ import annotations

from ...demo import Display, Script


def _ehpv_commands(t: float) -> dict[str, float]:
    """Forward flow (A at 2.5 MPa) through the section-6 steps, then reverse flow (B at 1.8 MPa)."""
    atm = 101325.0
    steps = [(1.0, 0.0), (4.0, 0.994), (7.0, 1.092), (10.0, 0.6), (13.0, 1.5), (15.0, 0.0)]
    reverse = t >= 15.0
    s = t - 15.0 if reverse else t
    current = 0.0
    for start, level in steps:
        if s >= start - 1.0:
            current = level
    return {"solenoid_current": current,
            "port_a_pressure": atm + (0.0 if reverse else 2.5e6),
            "port_b_pressure": atm + (1.8e6 if reverse else 0.0)}


SCRIPT = Script(
    "ehpv", 30.0, _ehpv_commands,
    [Display("solenoid_current", "current", "mA", 1e-3), Display("flow", "flow", "L/min", 1.0 / 60000.0)],
    "solenoid current steps 0.994 / 1.092 / 0.6 / 1.5 A, forward (A 2.5 MPa) then reverse (B 1.8 MPa)",
)
