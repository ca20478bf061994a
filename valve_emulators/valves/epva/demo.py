"""The epva in ``valve-emulators demo`` and ``bench soak``: its command script."""

from __future__ import annotations

from ...demo import Display, Script


def _epva_commands(t: float) -> dict[str, float]:
    """Table 1 tests 1, 2 (1200 rpm), 3 (3000 rpm), 5 and 6 (5000 rpm) at 30 psig, 6 s each."""
    from .validation import Experiment

    tests = (1, 2, 3, 5, 6)
    index = min(max(0, int(t // 6.0)), len(tests) - 1)
    exp = Experiment.of(tests[index])
    s = t - 6.0 * index - 0.5
    if s < 0.0:
        return {"solenoid_1": 0.0, "solenoid_2": 0.0, "supply_pressure": exp.supply_pressure}
    on = exp.duty * exp.period
    phase = s % exp.period
    return {"solenoid_1": 1.0 if phase < on else 0.0,
            "solenoid_2": 1.0 if exp.delay <= phase < exp.delay + on else 0.0,
            "supply_pressure": exp.supply_pressure}


SCRIPT = Script(
    "epva", 30.0, _epva_commands,
    [Display("solenoid_1", "solenoid 1", "-"), Display("valve_lift", "lift", "mm", 1e-3)],
    "Table 1 tests 1, 2, 3, 5, 6 (30 psig; 1200, 3000, 5000 rpm; solenoid delay 3 / 5 ms), 6 s each",
    command_rate_hz=2000.0, keepalive_s=0.02, plot_window=(5.5, 6.9),
)
