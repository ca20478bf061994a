"""Pneumatic foot brake valve (Brubaker 2015, bond-graph model).

Source: ``shared/seeds/003_7244a0011cea5a5c.txt``, chapters 2-3 and the
Appendix B listing ``A7_2_state_der``. The state equations are eq. 2.6 with
the modes of eqs. 3.4-3.10 as the listing implements them (A3 fixed at its lap
value, sec. 3.5), o-ring friction eqs. 3.11/3.13, orifice flows eqs. 3.20 and
3.26 (the listing's form: the exhaust flow is driven by the delivery chamber
pressure e37, eq. 3.26's ``e38`` is a typo), the seal-rubber polynomials
eqs. 3.29-3.30 with the listing's digits, and the compound-linear graduation
spring of sec. 4.1.

Two deliberate departures, both measured not to move the published numbers
(``test/test_brake_valve_thesis.py``):

* Position input. Eq. 2.6 is driven by the plunger *velocity* u1 through
  ``dq2/dt = u1 - p9/I9`` and, with ``dq5/dt = p9/I9`` and
  ``dq10/dt = p9/I9 - p16/I16``, ``dq15/dt = p16/I16``, two states are exact
  integrals of the others: ``q2 = travel + q2_0 + q5_0 - q5`` and
  ``q10 = q5 - q15 + q10_0 - q5_0 + q15_0``. We take the pedal travel as a
  position and use those identities, so nothing is differentiated and the
  integrated state has eight components; all ten of eq. 2.6 are outputs.
* Regularisation. ``sqrt(|dp|)`` gets a C1 laminar blend below
  ``orifice_dp_transition`` and every seat-contact switch (e10, e15b, A1, A2)
  is faded in over ``contact_width`` (see :mod:`valve_emulators.physics`).

Three effects the thesis names as left out (sec. 2.1 items 1-2, sec. 4.1,
sec. 5.2) are here as extra parameters whose shipped values switch them off,
so the thesis numbers are unchanged (bit for bit); the gap diagnosis
(:mod:`valve_emulators.gap`) fits them to measured traces:

* stick-slip friction of the o-rings: ``piston_stiction`` /
  ``poppet_stiction`` make the o-rings stick below a breakaway force and
  slide with a lower Coulomb level (``stiction_coulomb_ratio`` of it) and a
  viscous part (equal to the breakaway force at
  ``stiction_viscous_velocity``) on top of eq. 3.11/3.13's law
  (:func:`~valve_emulators.physics.friction.karnopp_stiction`), 0 = off.
  Without the viscous part the lightly damped piston sticks wherever its
  oscillation slows down: a 1 % change of the breakaway force moved the
  delivery pressure by 20-70 % of the stiction's own effect on step traces
  (tighter solver tolerances do not help; below rtol 1e-4 they expose the
  chatter of eq. 2.6 after fast partial releases); with it, by 2-10 %;
* seal leakage before the seat lifts: ``seal_leak_depth``
  (:func:`~valve_emulators.physics.orifice.leaky_seat_opening`), 0 = off;
* a finite supply reservoir (supply pressure droops with the delivered air):
  the ``finite_reservoir`` model variant, :class:`BrakeValveReservoir`, one
  extra state. The thesis's own supply capacitance C33 cannot carry it: eq.
  2.6 puts C33 in series on the supply-line flow and eq. 3.20 drives the inlet
  from the ideal source u2, so the inlet never sees C33's pressure; and an
  extra state in the thesis model itself would change the stepper's RMS
  error norm (it divides by the state count) and so move its numbers.

Pressures inside are gauge (the thesis works in psig); signals are absolute.
"""

from __future__ import annotations

import math

import numpy as np

from ...jit import njit
from ...models.base import ParameterError, Signal, StateVar, UncertainParameter, ValveModel
from ...physics.contact import engagement, one_sided_spring_damper
from ...physics.friction import coulomb_atan, karnopp_stiction
from ...physics.orifice import leaky_seat_opening, turbulent_orifice

PSI = 6894.75729  # Pa per psi, as in the Appendix B listing
INCH = 0.0254

PARAMETERS = (
    "D1", "D2", "D3", "D4", "D5", "L4", "L5",
    "poppet_spring_preload_length", "inlet_rubber_height",
    "piston_mass", "poppet_mass", "poppet_spring_rate", "piston_return_spring_rate",
    "graduation_knee_compression", "graduation_knee_force",
    "graduation_upper_compression", "graduation_upper_force",
    "seal_rubber_c2", "seal_rubber_c1", "seal_rubber_c0",
    "piston_friction", "poppet_friction", "friction_sharpness",
    "atmospheric_pressure", "gas_temperature", "gas_constant", "speed_of_sound",
    "air_viscosity", "delivery_volume", "supply_volume", "line_length", "line_diameter",
    "q10_initial", "q15_initial", "q2_initial", "q5_initial", "q38_initial",
    "orifice_dp_transition", "contact_width",
    "piston_stiction", "poppet_stiction", "stiction_coulomb_ratio", "stiction_viscous_velocity", "stick_velocity",
    "seal_leak_depth",
    "exhaust_flow_coefficient",
    "poppet_open_stop", "poppet_stop_stiffness", "poppet_stop_damping",
    "graduation_spring_damping",
)
(
    P_D1, P_D2, P_D3, P_D4, P_D5, P_L4, P_L5,
    P_L15C0, P_H15B0,
    P_M_PISTON, P_M_POPPET, P_KC, P_KE,
    P_Q2_KNEE, P_F2_KNEE, P_Q2_UP, P_F2_UP,
    P_SEAL_C2, P_SEAL_C1, P_SEAL_C0,
    P_B3, P_B2, P_SHARP,
    P_P0, P_T, P_RGAS, P_C_AIR,
    P_MU, P_V21, P_V11, P_L_LINE, P_ID_LINE,
    P_Q10_0, P_Q15_0, P_Q2_0, P_Q5_0, P_Q38_0,
    P_DP_T, P_W_CONTACT,
    P_STICTION_PISTON, P_STICTION_POPPET, P_STICTION_RATIO, P_V_VISCOUS, P_V_STICK, P_SEAL_LEAK,
    P_CD_EXHAUST,
    P_POPPET_STOP, P_STOP_K, P_STOP_C,
    P_C_GRAD,
) = range(len(PARAMETERS))
#: the finite_reservoir variant's parameters (after the thesis ones)
RESERVOIR_PARAMETERS = PARAMETERS + ("reservoir_volume", "reservoir_recharge_time")
P_V_RES, P_TAU_RES = len(PARAMETERS), len(PARAMETERS) + 1

# State vector (eq. 2.6 less the two kinematic identities, see module doc).
X_Q5, X_Q15, X_P9, X_P16, X_Q33, X_Q38, X_Q37, X_Q36 = range(8)
X_RES = 8  # finite_reservoir variant only: reservoir gauge pressure
U_TRAVEL, U_SUPPLY = range(2)
(
    Y_DELIVERY_P, Y_DELIVERY_FLOW, Y_CHAMBER_P, Y_SUPPLY_CHAMBER_P, Y_INLET_FLOW, Y_EXHAUST_FLOW,
    Y_PISTON_POS, Y_POPPET_POS, Y_EXHAUST_COMPRESSION, Y_GRAD_COMPRESSION, Y_GRAD_FORCE,
) = range(11)
Y_RESERVOIR_P = 11  # finite_reservoir variant only


@njit
def derived(p):
    """Linear bond-graph elements of Table 3.1, as the Appendix B listing derives them.

    Returns ``(C33, C36, C37, C38, R32, R35, A1, A2, A3, rho0)``. The listing
    uses ``rho0`` without defining it; ``P0 / (R T)`` = 1.195 kg/m^3 is the
    density the listing's own ``rho21`` gives at zero gauge pressure. Fluid
    resistance is Table 3.1's ``128 mu L / D^4`` (no pi, as printed and as
    the listing computes it).
    """
    rho0 = p[P_P0] / (p[P_RGAS] * p[P_T])
    stiff = rho0 * p[P_C_AIR] ** 2
    v37 = p[P_D4] ** 2 * math.pi * p[P_L4] / 4.0
    v38 = (p[P_D5] ** 2 - p[P_D3] ** 2) * math.pi * p[P_L5] / 4.0
    c33 = p[P_V11] / stiff
    c36 = p[P_V21] / stiff
    c37 = v37 / stiff
    c38 = v38 / stiff
    r_line = 128.0 * p[P_MU] * p[P_L_LINE] / p[P_ID_LINE] ** 4
    a1 = math.pi / 4.0 * (p[P_D1] ** 2 - p[P_D3] ** 2)
    a2 = math.pi / 4.0 * (p[P_D1] ** 2 - p[P_D2] ** 2)
    a3 = math.pi / 4.0 * (p[P_D4] ** 2 - p[P_D2] ** 2)
    return c33, c36, c37, c38, r_line, r_line, a1, a2, a3, rho0


@njit
def graduation_spring(q2, p):
    """Compound-linear rubber graduation spring e2(q2) (sec. 4.1, Appendix B).

    Two lines through the origin, the knee (0.003759 m, 1076 N) and
    (0.004806 m, 6278 N). A rubber block between plunger and piston cannot
    pull: no force for ``q2 <= 0`` (faded in over ``contact_width``).
    """
    qk = p[P_Q2_KNEE]
    fk = p[P_F2_KNEE]
    if q2 < qk:
        f = fk / qk * q2
    else:
        f = fk + (p[P_F2_UP] - fk) / (p[P_Q2_UP] - qk) * (q2 - qk)
    return f * engagement(q2, p[P_W_CONTACT])


@njit
def seal_rubber(q, p):
    """Seal rubber spring effect (eqs. 3.29/3.30, listing coefficients)."""
    return p[P_SEAL_C2] * q * q + p[P_SEAL_C1] * q + p[P_SEAL_C0]


@njit
def kinematics(x, u, p):
    """(q2, q10, q15) from the state and the travel input (module docstring)."""
    q2 = u[U_TRAVEL] + p[P_Q2_0] + p[P_Q5_0] - x[X_Q5]
    q10 = x[X_Q5] - x[X_Q15] + p[P_Q10_0] - p[P_Q5_0] + p[P_Q15_0]
    q15 = max(x[X_Q15], -p[P_H15B0])  # listing: "Limit q15 to physically possible values"
    return q2, q10, q15


@njit
def flows_from(x, u, p, u2):
    """Inlet and exhaust orifice flows f23 (eq. 3.20) and f29 (eq. 3.26), m^3/s.

    ``u2`` is the gauge supply pressure the inlet sees (the input u2, or the
    reservoir state of the finite_reservoir variant). With ``seal_leak_depth``
    > 0 both seats pass air while their rubber is pressed by less than that
    depth (:func:`leaky_seat_opening`); at 0 the areas are eq. 3.20/3.26's.
    ``exhaust_flow_coefficient`` multiplies the exhaust area (eq. 3.26 has no
    discharge coefficient: 1.0, as shipped).
    """
    c33, c36, c37, c38, r32, r35, a1, a2, a3, rho0 = derived(p)
    q2, q10, q15 = kinematics(x, u, p)
    p0 = p[P_P0]
    e37 = x[X_Q37] / c37
    rho21 = abs(e37 + p0) / (p[P_RGAS] * p[P_T])
    rho21 = max(rho21, 1e-3)
    dp_t = p[P_DP_T]
    leak = p[P_SEAL_LEAK]
    if leak > 0.0:
        h_in = leaky_seat_opening(q15, leak)
        h_ex = leaky_seat_opening(-q10, leak)
        f23 = turbulent_orifice(math.pi * p[P_D1] * h_in, u2 - e37, rho21, dp_t) if h_in > 0.0 else 0.0
        f29 = turbulent_orifice(p[P_CD_EXHAUST] * math.pi * p[P_D2] * h_ex, 0.0 - e37, rho21, dp_t) \
            if h_ex > 0.0 else 0.0
        return f23, f29
    f23 = turbulent_orifice(math.pi * p[P_D1] * q15, u2 - e37, rho21, dp_t) if q15 > 0.0 else 0.0
    f29 = turbulent_orifice(-(p[P_CD_EXHAUST] * math.pi) * p[P_D2] * q10, 0.0 - e37, rho21, dp_t) if q10 < 0.0 else 0.0
    return f23, f29


@njit
def flows(x, u, p):
    """Inlet and exhaust orifice flows f23 (eq. 3.20) and f29 (eq. 3.26), m^3/s."""
    return flows_from(x, u, p, u[U_SUPPLY] - p[P_P0])


@njit
def rhs_from(x, u, p, dxdt, u2):
    """Eq. 2.6 with the gauge supply pressure ``u2`` seen by the valve."""
    c33, c36, c37, c38, r32, r35, a1_open, a2_open, a3, rho0 = derived(p)
    q2, q10, q15 = kinematics(x, u, p)
    w = p[P_W_CONTACT]
    e33 = x[X_Q33] / c33
    e36 = x[X_Q36] / c36
    e37 = x[X_Q37] / c37
    e38 = x[X_Q38] / c38
    v9 = x[X_P9] / p[P_M_PISTON]
    v16 = x[X_P16] / p[P_M_POPPET]

    # Inlet side: rubber contact (q15 <= 0) carries e15b and the A1 modulus (eqs. 3.8-3.9).
    w_in = engagement(-q15, w)
    e15 = p[P_KC] * (p[P_L15C0] + q15) - w_in * seal_rubber(q15, p)
    a1 = a1_open * w_in
    # Exhaust side: contact (q10 >= 0) carries e10 and the A2 modulus (eqs. 3.5-3.6).
    w_ex = engagement(q10, w)
    e10 = w_ex * seal_rubber(q10, p)
    a2 = a2_open * w_ex
    e2 = graduation_spring(q2, p)
    if p[P_C_GRAD] > 0.0:
        # Rubber loss (not in the thesis): the block's compression rate is -v9 while the
        # input travel is held between ticks; like the spring it can push, never pull.
        e2 = max(e2 - p[P_C_GRAD] * v9 * engagement(q2, w), 0.0)
    # o-ring friction, eqs. 3.11/3.13; with a breakaway force the o-rings stick
    # (sec. 4.1: "static friction holds the balance piston in place as the
    # direction of motion is changed"), Karnopp's stick band, off at 0.
    e4 = coulomb_atan(p[P_B3], v9, p[P_SHARP])
    e14 = coulomb_atan(p[P_B2], v16, p[P_SHARP])
    if p[P_STICTION_PISTON] > 0.0:
        f_s = p[P_STICTION_PISTON]
        e4 = karnopp_stiction(v9, -e10 + e2 - p[P_KE] * x[X_Q5] - a3 * e37, e4, f_s, p[P_STICTION_RATIO] * f_s,
                              f_s / p[P_V_VISCOUS], p[P_V_STICK])
    if p[P_STICTION_POPPET] > 0.0:
        f_s = p[P_STICTION_POPPET]
        e14 = karnopp_stiction(v16, e10 - e15 + a2 * e37 - a1 * e38, e14, f_s, p[P_STICTION_RATIO] * f_s,
                               f_s / p[P_V_VISCOUS], p[P_V_STICK])
    f23, f29 = flows_from(x, u, p, u2)
    q_sup = (u2 - e33 - e38) / r32
    q_out = (e37 - e36) / r35

    # Poppet travel stops (not in the thesis, whose poppet could fly 177 mm open on a pedal
    # step): the body above the inlet opening and metal contact below the rubber height.
    q15_state = x[X_Q15]
    k_stop, c_stop = p[P_STOP_K], p[P_STOP_C]
    f_stop = -one_sided_spring_damper(q15_state - p[P_POPPET_STOP], v16, k_stop, c_stop, w) \
        + one_sided_spring_damper(-p[P_H15B0] - q15_state, -v16, k_stop, c_stop, w)

    dxdt[X_Q5] = v9
    dxdt[X_Q15] = v16
    dxdt[X_P9] = e4 - e10 + e2 - p[P_KE] * x[X_Q5] - a3 * e37
    dxdt[X_P16] = e14 + e10 - e15 + a2 * e37 - a1 * e38 + f_stop
    dxdt[X_Q33] = q_sup
    dxdt[X_Q38] = q_sup - f23 + a1 * v16
    dxdt[X_Q37] = f23 + f29 - q_out - a2 * v16 + a3 * v9
    dxdt[X_Q36] = q_out


@njit
def brake_valve_rhs(t, x, u, p, dxdt) -> None:
    """State derivatives of eq. 2.6 (listing form), see the module docstring."""
    rhs_from(x, u, p, dxdt, u[U_SUPPLY] - p[P_P0])


@njit
def brake_valve_output(t, x, u, p, y) -> None:
    """Output signals (eq. 2.7 and the internal variables), absolute pressures."""
    output_from(x, u, p, y, u[U_SUPPLY] - p[P_P0])


@njit
def output_from(x, u, p, y, u2):
    """The outputs with the gauge supply pressure ``u2`` seen by the valve."""
    c33, c36, c37, c38, r32, r35, a1, a2, a3, rho0 = derived(p)
    q2, q10, q15 = kinematics(x, u, p)
    p0 = p[P_P0]
    e36 = x[X_Q36] / c36
    e37 = x[X_Q37] / c37
    f23, f29 = flows_from(x, u, p, u2)
    y[Y_DELIVERY_P] = e36 + p0
    y[Y_DELIVERY_FLOW] = (e37 - e36) / r35
    y[Y_CHAMBER_P] = e37 + p0
    y[Y_SUPPLY_CHAMBER_P] = x[X_Q38] / c38 + p0
    y[Y_INLET_FLOW] = f23
    y[Y_EXHAUST_FLOW] = f29
    y[Y_PISTON_POS] = x[X_Q5] - p[P_Q5_0]
    y[Y_POPPET_POS] = x[X_Q15]
    y[Y_EXHAUST_COMPRESSION] = q10
    y[Y_GRAD_COMPRESSION] = q2
    y[Y_GRAD_FORCE] = graduation_spring(q2, p)


class BrakeValve(ValveModel):
    """Foot brake valve: pedal travel and supply pressure in, delivery pressure out."""

    name = "brake_valve"
    title = "Pneumatic foot brake valve (Brubaker 2015)"
    source = "shared/seeds/003_7244a0011cea5a5c.txt"
    inputs = (
        Signal("pedal_travel", "m", "plunger displacement from rest", 0.0, 0.0, 0.015),
        Signal("supply_pressure", "Pa", "reservoir pressure, absolute (default 120 psig)",
               120.0 * PSI + 101325.35313383999, 101325.0, 101325.0 + 200.0 * PSI),
    )
    primary_outputs = 2
    outputs = (
        Signal("delivery_pressure", "Pa", "delivery line pressure e36, absolute (eq. 2.7)"),
        Signal("delivery_flow", "m^3/s", "flow out of the delivery port into the line"),
        Signal("delivery_chamber_pressure", "Pa", "valve delivery chamber e37, absolute"),
        Signal("supply_chamber_pressure", "Pa", "valve supply chamber e38, absolute"),
        Signal("inlet_flow", "m^3/s", "f23, supply to delivery chamber (eq. 3.20)"),
        Signal("exhaust_flow", "m^3/s", "f29, negative out of the exhaust (eq. 3.26)"),
        Signal("piston_position", "m", "balance piston displacement q5 - q5_0, + = apply"),
        Signal("poppet_position", "m", "poppet q15 from the inlet seat plane, + = inlet open"),
        Signal("exhaust_seal_compression", "m", "q10, < 0 = exhaust open"),
        Signal("graduation_spring_compression", "m", "q2"),
        Signal("graduation_spring_force", "N", "e2"),
    )
    states = (
        StateVar("q5", "m", "piston return spring compression", 1e-3),
        StateVar("q15", "m", "poppet displacement", 1e-4),
        StateVar("p9", "kg m/s", "piston momentum", 1e-3),
        StateVar("p16", "kg m/s", "poppet momentum", 1e-4),
        StateVar("q33", "m^3", "supply line standard volume", 1e-2),
        StateVar("q38", "m^3", "supply chamber standard volume", 1e-6),
        StateVar("q37", "m^3", "delivery chamber standard volume", 1e-4),
        StateVar("q36", "m^3", "delivery line standard volume", 1e-3),
    )
    parameter_names = PARAMETERS
    rhs = brake_valve_rhs
    output = brake_valve_output
    regimes = ("release", "lap", "apply")
    #: ``thesis``: eq. 2.6 with the ideal supply source; ``finite_reservoir``:
    #: the supply drawn from a reservoir that droops with the delivered air
    variants = {
        "thesis": "valve_emulators.valves.brake_valve.model:BrakeValve",
        "finite_reservoir": "valve_emulators.valves.brake_valve.model:BrakeValveReservoir",
    }
    fail_safe = {"pedal_travel": 0.0}
    literal = {"contact_width": 0.0, "orifice_dp_transition": 0.0}
    # Measured against a Radau rtol=1e-8 reference on the 4 rad/s experiment
    # (test_brake_valve_stepper.py): 0.03 psi max error at ~1.2 sub-steps/tick.
    rtol = 1e-3
    atol_fraction = 0.1
    default_rate_hz = 1000.0
    settle_time = 0.5
    #: Appendix B's own words on these values ("random guess", "educated guess")
    uncertain = (
        UncertainParameter("piston_friction", "N", 5.0, 60.0,
                           "Appendix B: b3 = 5 lbf balance-piston o-ring friction, 'based on random guess' (eq. 3.11)"),
        UncertainParameter("poppet_friction", "N", 5.0, 60.0,
                           "Appendix B: b2 = 5 lbf poppet o-ring friction, 'based on random guess' (eq. 3.13)"),
        UncertainParameter("delivery_volume", "m^3", 2.5e-4, 1.0e-3,
                           "Appendix B: V21 = 30 in^3 delivery system volume, 'educated guess'", log=True),
    )
    #: the gap diagnosis calibrates every physical parameter with a prior (docs/gap.md, "Which calibration"):
    #: on the perturbed benchmark (seed 2026, cases 0-7) the three declared ones alone left the parameter error
    #: `unexplained` (both parameter-error-only truths; with the prior: `parameter_error`) and a quantised
    #: sensor named beside two effects that were not there (with the prior: alone); single effects top-1 from
    #: 1 of 3 to 2 of 3
    calibration_set = "prior"

    def validate(self, values) -> None:
        for name in ("D1", "D2", "D3", "D4", "D5", "L4", "L5", "piston_mass", "poppet_mass",
                     "atmospheric_pressure", "gas_temperature", "gas_constant", "speed_of_sound",
                     "air_viscosity", "delivery_volume", "supply_volume", "line_length",
                     "line_diameter", "graduation_knee_compression"):
            if values[name] <= 0.0:
                raise ParameterError(f"brake_valve parameter {name} must be > 0, got {values[name]}")
        for name in ("contact_width", "orifice_dp_transition"):
            if values[name] < 0.0:
                raise ParameterError(f"brake_valve parameter {name} must be >= 0 (0 = literal), got {values[name]}")
        for name in ("piston_stiction", "poppet_stiction", "seal_leak_depth"):
            if values[name] < 0.0:
                raise ParameterError(f"brake_valve parameter {name} must be >= 0 (0 = off), got {values[name]}")
        if not 0.0 < values["exhaust_flow_coefficient"] <= 1.0:
            raise ParameterError("brake_valve: exhaust_flow_coefficient must be in (0, 1]")
        for name in ("stick_velocity", "stiction_viscous_velocity"):
            if values[name] <= 0.0:
                raise ParameterError(f"brake_valve parameter {name} must be > 0, got {values[name]}")
        if not 0.0 <= values["stiction_coulomb_ratio"] <= 1.0:
            raise ParameterError("brake_valve: stiction_coulomb_ratio must be in [0, 1] (Coulomb <= breakaway)")
        if not values["D1"] > values["D3"]:
            raise ParameterError("brake_valve: inlet seat D1 must exceed the poppet body D3")
        if not values["D5"] > values["D3"]:
            raise ParameterError("brake_valve: supply chamber D5 must exceed the poppet body D3")
        if not values["graduation_upper_compression"] > values["graduation_knee_compression"]:
            raise ParameterError("brake_valve: graduation spring points must increase in compression")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """Appendix B initial conditions, with the supply line charged to ``u``.

        The listing's q33_0 = 0.0321 m^3 is "based on e33 = 135 psi": the
        supply line capacitance carries the supply pressure less the supply
        chamber's e38_0. We charge it the same way for the actual supply
        pressure. Eq. 2.6 puts C33 and C38 in series on one flow, so this
        split is kept through the settling (see docs/validation.md, "Where the models are wrong").
        """
        p = self.parameter_vector()
        c33, c36, c37, c38, *_ = derived(p)
        u2 = float(u[U_SUPPLY]) - p[P_P0]
        x = np.zeros(len(self.states))
        x[X_Q5] = p[P_Q5_0]
        x[X_Q15] = p[P_Q15_0]
        x[X_Q38] = p[P_Q38_0]
        x[X_Q33] = c33 * (u2 - p[P_Q38_0] / c38)
        return x

    def regime_of(self, outputs, inputs) -> np.ndarray:
        """apply: inlet open; release: exhaust open; lap: both seats closed."""
        poppet = np.asarray(outputs["poppet_position"])
        exhaust = np.asarray(outputs["exhaust_seal_compression"])
        out = np.full(poppet.shape, 1, dtype=np.int64)
        out[poppet > 0.0] = 2
        out[exhaust < 0.0] = 0
        return out


@njit
def brake_valve_reservoir_rhs(t, x, u, p, dxdt) -> None:
    """Eq. 2.6 fed from a finite reservoir instead of the ideal source u2.

    The reservoir (volume ``V_r``, capacitance ``C_r = V_r / (rho0 c^2)`` as
    Table 3.1 forms C33) supplies the inlet flow f23 (eq. 3.20) and is
    recharged from the supply input through a conductance with time constant
    ``tau_r`` (the compressor/governor or the rig's regulator)::

        de_r/dt = (u2 - e_r) / tau_r - f23 / C_r

    The valve sees ``e_r`` wherever eq. 2.6 has u2 (the inlet orifice and the
    supply line branch R32).
    """
    e_res = x[X_RES]
    rhs_from(x, u, p, dxdt, e_res)
    c33, c36, c37, c38, r32, r35, a1, a2, a3, rho0 = derived(p)
    c_res = p[P_V_RES] / (rho0 * p[P_C_AIR] ** 2)
    f23, f29 = flows_from(x, u, p, e_res)
    dxdt[X_RES] = (u[U_SUPPLY] - p[P_P0] - e_res) / p[P_TAU_RES] - f23 / c_res


@njit
def brake_valve_reservoir_output(t, x, u, p, y) -> None:
    """The thesis outputs (fed from the reservoir) plus the reservoir pressure."""
    output_from(x, u, p, y, x[X_RES])
    y[Y_RESERVOIR_P] = x[X_RES] + p[P_P0]


class BrakeValveReservoir(BrakeValve):
    """The brake valve fed from a finite reservoir (variant ``finite_reservoir``).

    Brubaker sec. 2.1 item 2 assumes the supply "is not depleted or consumed
    by the action of the valve" and sec. 5.2 proposes replacing the constant
    input pressure "with a model for an actual reservoir": this is that
    reservoir, one extra state. Same signals as the thesis model plus the
    ``reservoir_pressure`` output.
    """

    outputs = BrakeValve.outputs + (
        Signal("reservoir_pressure", "Pa", "finite supply reservoir pressure, absolute"),
    )
    states = BrakeValve.states + (
        StateVar("reservoir_pressure", "Pa", "reservoir gauge pressure e_r", 5.0e3),
    )
    parameter_names = RESERVOIR_PARAMETERS
    rhs = brake_valve_reservoir_rhs
    output = brake_valve_reservoir_output

    def validate(self, values) -> None:
        super().validate(values)
        for name in ("reservoir_volume", "reservoir_recharge_time"):
            if values[name] <= 0.0:
                raise ParameterError(f"brake_valve parameter {name} must be > 0, got {values[name]}")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """The thesis initial state with the reservoir charged to the supply input."""
        x = super().initial_guess(u)  # sized by self.states: the thesis state plus e_r = 0
        x[X_RES] = float(u[U_SUPPLY]) - self.value("atmospheric_pressure")
        return x
