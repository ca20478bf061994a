"""The toy valve's part of the gap diagnosis (optional: without it the benchmark derives a
generic excitation from the first input's range and only the generic effects apply)."""

from __future__ import annotations

from valve_emulators.gap.excitation import Excitation

#: the valve's own candidate effects (beyond the generic delays, lags and sensors): none
EFFECTS = ()
#: the gap benchmark drives the solenoid through its working range, the outlet pressure measured
EXCITATION = Excitation("solenoid_current", 0.0, (0.1, 1.5), 8.0, (0.3, 0.8), rate_limit=10.0,
                        measured=("outlet_pressure",))
#: regularisation constants a perturbed truth changes (factor range on the shipped value)
REGULARISATION: dict[str, tuple[float, float]] = {
    "contact_width": (1.0 / 3.0, 3.0),
    "orifice_dp_transition": (1.0 / 3.0, 3.0),
}
