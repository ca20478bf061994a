"""The brake valve's part of the gap diagnosis: its candidate effects, benchmark excitation and truths.

The effects Brubaker (2015) names as left out (sec. 2.1 items 1-2, 4.1, 5.2), as catalogue
candidates (:data:`EFFECTS`); the gap benchmark's excitation (:data:`EXCITATION`), its truth
outside the catalogue (:data:`OUTSIDE`) and the regularisation constants a perturbed truth
changes (:data:`REGULARISATION`). The generic effects (delays, lags, sensors) live in
:mod:`valve_emulators.gap.effects`.
"""

from __future__ import annotations

import math

from ...gap.effects import EffectParameter, ParameterEffect
from ...gap.excitation import Excitation


class StickSlipFriction(ParameterEffect):
    """Static friction of the o-rings above the Coulomb level (stick-slip).

    Brubaker sec. 4.1: "In a real valve static friction holds the balance
    piston in place as the direction of motion is changed from apply to
    release. Once the critical force is overcome the balance piston moves up
    and the exhaust orifice is opened a relatively large amount"; sec. 5.2:
    "The simple sliding friction model can be improved to include stick/slip".
    The breakaway force of the balance piston and the share of it that
    remains while it slides (:func:`valve_emulators.physics.friction.karnopp_stiction`).
    """

    id = "stick_slip_friction"
    title = "o-ring stick-slip (static friction above Coulomb)"
    family = "friction"
    source = "Brubaker 2015 sec. 4.1, 5.2"
    parameters = (
        EffectParameter("stiction", "N", "balance-piston breakaway force (1 psi of delivery pressure ~ 28 N)",
                        2.0, 500.0, log=True, truth=(20.0, 100.0)),
        EffectParameter("coulomb_ratio", "-", "sliding (Coulomb) level as a share of the breakaway force",
                        0.0, 1.0, truth=(0.2, 0.8), neutral=0.5),
    )
    targets = {"stiction": ("piston_stiction", "set"), "coulomb_ratio": ("stiction_coulomb_ratio", "set")}
    #: where a stuck piston stops depends on the exact trajectory: the
    #: objective is rough at the percent level, so a grid and a pattern search
    smooth = False


class SealLeakage(ParameterEffect):
    """Air passing a rubber seal before its seat lifts.

    Brubaker sec. 2.1 item 1: "It is known that in practice fluid will begin
    to flow while the rubber sealing material is still in contact with the
    seat ... particularly noticeable as a hysteresis in the model which is
    higher than the physical sample"; sec. 4.1 (the exhaust seat). Both seats
    pass air while their rubber is pressed by less than the leak depth
    (:func:`valve_emulators.physics.orifice.leaky_seat_opening`).
    """

    id = "seal_leakage"
    title = "seal leakage before the seat lifts"
    family = "leakage"
    source = "Brubaker 2015 sec. 2.1 item 1, 4.1"
    parameters = (EffectParameter("leak_depth", "m", "seal compression below which a seat passes air",
                                  2.0e-6, 3.0e-4, log=True, truth=(2.0e-5, 1.0e-4)),)
    targets = {"leak_depth": ("seal_leak_depth", "set")}


class SupplyDroop(ParameterEffect):
    """A finite supply reservoir: the supply pressure droops with the delivered air.

    Brubaker sec. 2.1 item 2: "the input compressed gas source remains at a
    constant and known pressure and is not depleted or consumed by the action
    of the valve"; sec. 5.2: "The constant input pressure can be replaced with
    a model for an actual reservoir". Reservoir volume and recharge time
    constant (the brake valve's ``finite_reservoir`` variant). The reservoir
    remembers every application for the recharge time, so it is fitted from
    the trace start, never on warmed-up windows.
    """

    id = "supply_droop"
    title = "finite supply reservoir (supply pressure droops)"
    family = "supply"
    source = "Brubaker 2015 sec. 2.1 item 2, 5.2"
    parameters = (
        EffectParameter("reservoir_volume", "m^3", "volume of the reservoir feeding the valve", 5.0e-4, 0.1,
                        log=True, truth=(1.5e-3, 8.0e-3)),
        EffectParameter("recharge_time", "s", "time constant of the reservoir's recharge from the supply",
                        0.5, 300.0, log=True, truth=(3.0, 30.0)),
    )
    targets = {"reservoir_volume": ("reservoir_volume", "set"),
               "recharge_time": ("reservoir_recharge_time", "set")}
    memory_s = math.inf


# effects outside the catalogue: the gap benchmark's honesty check (``--outside``)
class ExhaustRestriction(ParameterEffect):
    """A restricted exhaust port (muffler, dirt): an exhaust discharge coefficient below 1.

    Deliberately *not* in the catalogue: the benchmark's out-of-catalogue
    truth for the brake valve. It slows only the release, so the diagnosis
    should locate the gap in the ``release`` regime and attribute nothing.
    """

    id = "exhaust_restriction"
    title = "restricted exhaust port (not in the catalogue)"
    family = "flow"
    source = "benchmark (eq. 3.26 has no discharge coefficient)"
    parameters = (EffectParameter("coefficient", "-", "exhaust discharge coefficient", 0.05, 1.0,
                                  truth=(0.15, 0.35), neutral=1.0),)
    targets = {"coefficient": ("exhaust_flow_coefficient", "set")}
    #: where the localisation should put the gap
    regimes = ("release",)


#: the valve's catalogue candidates (after the generic ones), in the order the report lists them
EFFECTS = (StickSlipFriction(), SealLeakage(), SupplyDroop())
#: the gap benchmark's truths outside the catalogue
OUTSIDE = (ExhaustRestriction(),)
#: regularisation constants a perturbed truth changes: ``{name: (low factor, high factor)}`` on the
#: shipped value (log-uniform); sources: the ``# chosen: regularisation`` comments of the config
REGULARISATION: dict[str, tuple[float, float]] = {
    # Appendix B listing atan(10 f); the text of eqs. 3.11/3.13 says 100: 0.5x .. 10x covers both
    "friction_sharpness": (0.5, 10.0),
    "orifice_dp_transition": (1.0 / 3.0, 3.0),  # laminar blend below 50 Pa
    "contact_width": (1.0 / 3.0, 3.0),  # seat contacts faded in over 1 um
    "poppet_stop_stiffness": (1.0 / 3.0, 3.0),  # a chosen metal-stop stiffness
}

# pressure rises from 3.4 mm travel (5 psig) to 7.1 mm (119 psig), sec. 4.1 curve
EXCITATION = Excitation("pedal_travel", 0.0, (3.3e-3, 7.1e-3), 12.0, (0.6, 1.5), rate_limit=0.08,
                        measured=("delivery_pressure",))
