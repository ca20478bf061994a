"""Two-stage nozzle-flapper servo valve without feedback spring (Sadooghi et al. 2010).

Source: ``shared/seeds/001_857e802b57b3e780.txt``. The paper models the
steady flow-current curve; this module keeps each of its stages and adds the
dynamics an emulator needs (the paper's eq. 18 terms it drops, the pilot
chamber compressibility and the spool's mass and damping).

Chain (signs: positive current turns the flapper towards nozzle 2, raises the
control pressure ``p2``, moves the spool to ``+x``, opens P->A and B->T):

* Torque motor, eqs. 1-20 (:mod:`valve_emulators.physics.torque_motor`):
  ``T_t(i, x)`` of eq. 20 with the armature end at ``x = L_a theta``; the
  magnets' MMF ``E`` from the measured 0.3 T (eq. 11 at null).
* Armature-flapper, eq. 18: ``J theta'' = T_t - K_s theta - r (F_2 - F_1) - c theta'``
  with ``K_s`` = 12.86 N m/rad (Fig. 9) and the nozzle forces of eqs. 21-25
  (:mod:`valve_emulators.physics.nozzle_flapper`) at the gaps
  ``L + x_f`` (nozzle 1) and ``L - x_f`` (nozzle 2), ``x_f = r theta``. Eq. 18
  prints ``-(F_1 - F_2) r`` with ``F_2`` the force of the *near* nozzle; the
  text says the fluid force opposes the deflection ("a hydraulic force is
  exerted to the flapper in the opposite direction, so its equilibrium angle
  is reduced"), which is the sign used here. A nozzle face is a one-sided
  stop for the flapper (``|x_f| = L``).
* Pilot circuit, eqs. 26-29 as orifice laws ``dp = C Q^2``: fixed inlet
  orifice and nozzle-flapper restriction per side between the pilot supply
  (45 bar) and drain (7 bar), ``L`` = 0.06 mm. The paper's CFD curves (Figs.
  12-13) are not in the text; the orifice is sized so that at null each
  restriction takes half of the 38 bar of eq. 28. The control chamber at each
  spool end integrates its net flow (compressibility, volume ``V_0 -/+ A_s x_s``).
* Spool (sec. "Spool Displacement"): ``m x_s'' = A_s (p2 - p1) - k_s x_s - c_s x_s' - stops``;
  in steady state ``x_s = A_s dp / k_s``, the paper's relation.
* Main stage: port opening ``P_o = |x_s| - l_p`` (eq. 30); a rectangular
  metering slot of width ``w`` uncovered over ``min(P_o, l_slot)``, in series
  with the fixed passage of the (unmetered) service port (Figs. 15-16, "these
  ports are not controlled proportionally"). Four metering edges of a
  symmetric 4-way valve; the load pressure difference is
  ``p_L = load_pressure - return_pressure`` and the port pressures follow
  Merritt's symmetric-valve relation ``p_A + p_B = p_S + p_T``, so the load
  flow is ``Q_L = C_d A(P_o) sqrt((p_S - p_T - p_L)/rho)`` for ``x_s > 0``:
  ``load_pressure = return_pressure`` is the paper's unloaded test.

Unmodelled in the paper, neutral as shipped (the gap diagnosis' catalogue):
``line_loss_coefficient`` (0: a loss ``k Q_L |Q_L|`` per service line,
:func:`metering_area`) and ``oil_viscosity`` (equal to
``discharge_reference_viscosity``: the pilot orifice and nozzle discharge
coefficients change with the Reynolds number, Lichtarowicz's law, when the
viscosity differs; the metering edges stay turbulent, their C_d calibrated to
Table 1). The static procedure (:func:`steady_state`, the paper's) uses the
discharge coefficients as given; :meth:`ServoValve.rest_state` integrates
from it, so it is exact at any viscosity.

Departures, all documented in ``config/servo_valve.yaml``: no flow forces on
the spool (the paper has none); no coil inductance or eddy currents (the
input is the coil current); the CFD characteristics of Figs. 12-13 and 16-17
replaced by orifice laws; slot width, service-port passage and spool spring
(not given in the text) calibrated to Table 1.
"""

from __future__ import annotations

import math

import numpy as np

from ...jit import njit
from ...models.base import ParameterError, Signal, StateVar, UncertainParameter, ValveModel
from ...physics.contact import one_sided_spring_damper
from ...physics.nozzle_flapper import bernoulli_factor, flapper_force, nozzle_area
from ...physics.orifice import series_area, turbulent_orifice, viscous_discharge_factor
from ...physics.torque_motor import magnet_mmf, magnetic_stiffness, torque_constant, torque_motor_torque

BAR = 1.0e5
ATM = 101325.0

PARAMETERS = (
    # torque motor (eqs. 1-20)
    "magnet_flux_density", "coil_turns", "relative_permeability", "air_gap", "pole_face_area", "armature_arm",
    # armature-flapper (eq. 18)
    "flexure_stiffness", "flapper_radius", "armature_inertia", "armature_damping",
    # nozzles and pilot circuit (eqs. 21-29)
    "nozzle_diameter", "nozzle_face_diameter", "null_gap", "nozzle_discharge_coefficient",
    "orifice_diameter", "orifice_discharge_coefficient", "pilot_supply_pressure", "pilot_drain_pressure",
    "oil_density", "bulk_modulus", "control_chamber_volume",
    # spool and main stage (eq. 30)
    "spool_diameter", "spool_mass", "spool_damping", "spool_spring_stiffness", "spool_stroke",
    "lap", "slot_width", "slot_length", "port_passage_area", "metering_discharge_coefficient",
    # stops and regularisation
    "flapper_stop_stiffness", "flapper_stop_damping", "spool_stop_stiffness", "spool_stop_damping",
    "orifice_dp_transition", "contact_width",
    # unmodelled in the paper, neutral as shipped (the gap diagnosis' catalogue)
    "line_loss_coefficient", "oil_viscosity", "discharge_reference_viscosity",
    "orifice_reynolds_constant", "nozzle_reynolds_constant",
)
(
    P_B0, P_N, P_MUR, P_K, P_A, P_LA,
    P_KS, P_R, P_J, P_C,
    P_DN, P_DE, P_L, P_CDN,
    P_DO, P_CDO, P_PPS, P_PD,
    P_RHO, P_BETA, P_V0,
    P_DS, P_MS, P_CS, P_KSP, P_STROKE,
    P_LAP, P_W, P_LSLOT, P_AF, P_CDM,
    P_KF, P_CF, P_KSS, P_CSS,
    P_DPT, P_WC,
    P_KLINE, P_MU, P_MU_REF, P_KRE_O, P_KRE_N,
) = range(len(PARAMETERS))

X_THETA, X_OMEGA, X_P1, X_P2, X_XS, X_VS = range(6)
U_CURRENT, U_SUPPLY, U_RETURN, U_LOAD = range(4)
(
    Y_FLOW, Y_SPOOL, Y_FLAPPER, Y_DP,
    Y_TORQUE, Y_FLUID_FORCE, Y_P1, Y_P2, Y_PILOT_FLOW, Y_OPENING, Y_ANGLE,
) = range(11)


@njit
def derived(p):
    """``(E, A_s, A_o, bern)``: magnet MMF (eq. 11), spool end area, orifice area, eq. 23 factor."""
    mmf = magnet_mmf(p[P_B0], p[P_K], p[P_MUR])
    a_s = 0.25 * math.pi * p[P_DS] ** 2
    a_o = 0.25 * math.pi * p[P_DO] ** 2
    bern = bernoulli_factor(p[P_DN], p[P_DE])
    return mmf, a_s, a_o, bern


@njit
def motor_torque(i, theta, p):
    """``T_t`` of eq. 20 at flapper angle ``theta`` (armature end ``x = L_a theta``)."""
    mmf = magnet_mmf(p[P_B0], p[P_K], p[P_MUR])
    return torque_motor_torque(i, p[P_LA] * theta, mmf, p[P_N], p[P_K], p[P_A], p[P_MUR], p[P_LA])


@njit
def fluid_force(xf, p1, p2, p):
    """Net nozzle force on the flapper in ``+x_f`` (N): ``F_1 - F_2`` (eqs. 21-25).

    Nozzle 1 (gap ``L + x_f``, pressure ``p1``) pushes ``+x``; nozzle 2 (gap
    ``L - x_f``, ``p2``) pushes ``-x``. Nozzle pressures are above the drain.
    """
    bern = bernoulli_factor(p[P_DN], p[P_DE])
    f1 = flapper_force(p[P_L] + xf, p1 - p[P_PD], p[P_DN], bern, p[P_CDN])
    f2 = flapper_force(p[P_L] - xf, p2 - p[P_PD], p[P_DN], bern, p[P_CDN])
    return f1 - f2


@njit
def pilot_flows(xf, p1, p2, p):
    """``(q_o1, q_n1, q_o2, q_n2)``: orifice and nozzle flows of both sides (m^3/s), eqs. 26-27."""
    rho = p[P_RHO]
    dpt = p[P_DPT]
    a_o = p[P_CDO] * 0.25 * math.pi * p[P_DO] ** 2
    qo1 = turbulent_orifice(a_o, p[P_PPS] - p1, rho, dpt)
    qo2 = turbulent_orifice(a_o, p[P_PPS] - p2, rho, dpt)
    qn1 = turbulent_orifice(p[P_CDN] * nozzle_area(p[P_L] + xf, p[P_DN]), p1 - p[P_PD], rho, dpt)
    qn2 = turbulent_orifice(p[P_CDN] * nozzle_area(p[P_L] - xf, p[P_DN]), p2 - p[P_PD], rho, dpt)
    if p[P_MU] != p[P_MU_REF]:
        # oil viscosity away from the one the discharge coefficients hold for (Lichtarowicz):
        # the inlet orifice (length scale its bore) and the curtains (hydraulic diameter 2 x gap)
        mu, mu0 = p[P_MU], p[P_MU_REF]
        qo1 *= viscous_discharge_factor(p[P_PPS] - p1, rho, p[P_DO], p[P_CDO], p[P_KRE_O], mu, mu0)
        qo2 *= viscous_discharge_factor(p[P_PPS] - p2, rho, p[P_DO], p[P_CDO], p[P_KRE_O], mu, mu0)
        qn1 *= viscous_discharge_factor(p1 - p[P_PD], rho, 2.0 * max(p[P_L] + xf, 0.0), p[P_CDN], p[P_KRE_N], mu, mu0)
        qn2 *= viscous_discharge_factor(p2 - p[P_PD], rho, 2.0 * max(p[P_L] - xf, 0.0), p[P_CDN], p[P_KRE_N], mu, mu0)
    return qo1, qn1, qo2, qn2


@njit
def flapper_stop_force(xf, vf, p):
    """Net nozzle-contact force on the flapper in ``+x_f`` (N): faces at ``x_f = +-L``."""
    L = p[P_L]
    f2 = one_sided_spring_damper(xf - L, vf, p[P_KF], p[P_CF], p[P_WC])
    f1 = one_sided_spring_damper(-L - xf, -vf, p[P_KF], p[P_CF], p[P_WC])
    return f1 - f2


@njit
def spool_stop_force(xs, vs, p):
    """Net end-stop force on the spool in ``+x_s`` (N): end caps at ``x_s = +-stroke``."""
    s = p[P_STROKE]
    fp = one_sided_spring_damper(xs - s, vs, p[P_KSS], p[P_CSS], p[P_WC])
    fm = one_sided_spring_damper(-s - xs, -vs, p[P_KSS], p[P_CSS], p[P_WC])
    return fm - fp


@njit
def metering_area(opening, p):
    """Effective area of one metering path (m^2, with C_d): eq. 30 opening, slot, service port in series.

    With ``line_loss_coefficient`` k > 0 (0 as shipped) the service line of
    the path is in series too: a loss ``k Q_L |Q_L|`` in each of the lines A
    and B, taken off the metering edge's pressure drop (per edge ``(p_S - p_T
    - p_L)/2 = dp_edge + k Q_L^2`` in Merritt's symmetric valve), i.e. an orifice
    of area ``sqrt(rho / (2 k))`` in series with the edge.
    """
    if opening <= 0.0:
        return 0.0
    o = opening if opening < p[P_LSLOT] else p[P_LSLOT]
    a = p[P_CDM] * series_area(p[P_W] * o, p[P_AF])
    if p[P_KLINE] > 0.0:
        # service line loss dp = k Q |Q| in series (eqs. 27-29: drops in series add):
        # an orifice of area sqrt(rho / (2 k))
        a = series_area(a, math.sqrt(p[P_RHO] / (2.0 * p[P_KLINE])))
    return a


@njit
def load_flow(xs, u, p):
    """Load flow into port A (m^3/s) of the symmetric 4-way main stage.

    ``p_L = load - return``; ``p_A = (p_S + p_T + p_L)/2``, ``p_B = p_S + p_T - p_A``
    (Merritt). Edges P->A and B->T open for ``x_s > l_p``, P->B and A->T for
    ``x_s < -l_p`` (eq. 30, ``P_o = |S_d| - l_p``).
    """
    ps = u[U_SUPPLY]
    pt = u[U_RETURN]
    pa = 0.5 * (ps + pt + (u[U_LOAD] - pt))
    lap = p[P_LAP]
    rho = p[P_RHO]
    dpt = p[P_DPT]
    a_plus = metering_area(xs - lap, p)
    a_minus = metering_area(-xs - lap, p)
    q_pa = turbulent_orifice(a_plus, ps - pa, rho, dpt)
    q_at = turbulent_orifice(a_minus, pa - pt, rho, dpt)
    return q_pa - q_at


@njit
def servo_valve_rhs(t, x, u, p, dxdt) -> None:
    """State derivatives: eq. 18 with J and c, pilot chamber continuity, spool motion."""
    mmf, a_s, a_o, bern = derived(p)
    th = x[X_THETA]
    om = x[X_OMEGA]
    p1 = x[X_P1]
    p2 = x[X_P2]
    xs = x[X_XS]
    vs = x[X_VS]
    r = p[P_R]
    xf = r * th
    torque = torque_motor_torque(u[U_CURRENT], p[P_LA] * th, mmf, p[P_N], p[P_K], p[P_A], p[P_MUR], p[P_LA])
    f_fluid = fluid_force(xf, p1, p2, p)
    f_stop = flapper_stop_force(xf, r * om, p)
    qo1, qn1, qo2, qn2 = pilot_flows(xf, p1, p2, p)
    v1 = p[P_V0] - a_s * xs
    v2 = p[P_V0] + a_s * xs
    dxdt[X_THETA] = om
    dxdt[X_OMEGA] = (torque - p[P_KS] * th + r * (f_fluid + f_stop) - p[P_C] * om) / p[P_J]
    dxdt[X_P1] = p[P_BETA] / v1 * (qo1 - qn1 + a_s * vs)
    dxdt[X_P2] = p[P_BETA] / v2 * (qo2 - qn2 - a_s * vs)
    dxdt[X_XS] = vs
    dxdt[X_VS] = (a_s * (p2 - p1) - p[P_KSP] * xs - p[P_CS] * vs + spool_stop_force(xs, vs, p)) / p[P_MS]


@njit
def servo_valve_output(t, x, u, p, y) -> None:
    """Output signals (SI, absolute pressures)."""
    th = x[X_THETA]
    xf = p[P_R] * th
    xs = x[X_XS]
    qo1, qn1, qo2, qn2 = pilot_flows(xf, x[X_P1], x[X_P2], p)
    y[Y_FLOW] = load_flow(xs, u, p)
    y[Y_SPOOL] = xs
    y[Y_FLAPPER] = xf
    y[Y_DP] = x[X_P2] - x[X_P1]
    y[Y_TORQUE] = motor_torque(u[U_CURRENT], th, p)
    y[Y_FLUID_FORCE] = fluid_force(xf, x[X_P1], x[X_P2], p)
    y[Y_P1] = x[X_P1]
    y[Y_P2] = x[X_P2]
    y[Y_PILOT_FLOW] = qo1 + qo2
    y[Y_OPENING] = abs(xs) - p[P_LAP]
    y[Y_ANGLE] = th


# -- steady state (the paper's own solution procedure, sec. "Simulation") ------------


@njit
def static_pilot_pressures(xf, p):
    """Control pressures with the spool at rest: orifice and nozzle flows equal (eqs. 26-29).

    ``dp_orifice + dp_nozzle = p_ps - p_d`` and ``Q_o = Q_n`` give
    ``p = p_d + (p_ps - p_d) / (1 + (A_n/A_o)^2)`` per side (eq. 29), exact above
    the laminar-blend pressure.
    """
    a_o = p[P_CDO] * 0.25 * math.pi * p[P_DO] ** 2
    span = p[P_PPS] - p[P_PD]
    a1 = p[P_CDN] * nozzle_area(p[P_L] + xf, p[P_DN])
    a2 = p[P_CDN] * nozzle_area(p[P_L] - xf, p[P_DN])
    p1 = p[P_PD] + span / (1.0 + (a1 / a_o) ** 2)
    p2 = p[P_PD] + span / (1.0 + (a2 / a_o) ** 2)
    return p1, p2


@njit
def torque_residual(theta, i, p):
    """``G(theta) = T_t - T_s - r (F_2 - F_1)`` of eq. 19 (the paper's ``G``), stops included."""
    xf = p[P_R] * theta
    p1, p2 = static_pilot_pressures(xf, p)
    return (motor_torque(i, theta, p) - p[P_KS] * theta
            + p[P_R] * (fluid_force(xf, p1, p2, p) + flapper_stop_force(xf, 0.0, p)))


@njit
def spool_residual(xs, dp, p):
    """Spool force balance at rest (N): ``A_s dp - k_s x_s + stops``."""
    a_s = 0.25 * math.pi * p[P_DS] ** 2
    return a_s * dp - p[P_KSP] * xs + spool_stop_force(xs, 0.0, p)


@njit
def _bisect_theta(i, p):
    lim = 2.0 * p[P_L] / p[P_R]
    lo = -lim
    hi = lim
    glo = torque_residual(lo, i, p)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        gm = torque_residual(mid, i, p)
        if (gm > 0.0) == (glo > 0.0):
            lo = mid
            glo = gm
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return 0.5 * (lo + hi)


@njit
def _bisect_spool(dp, p):
    lim = 2.0 * p[P_STROKE]
    lo = -lim
    hi = lim
    glo = spool_residual(lo, dp, p)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        gm = spool_residual(mid, dp, p)
        if (gm > 0.0) == (glo > 0.0):
            lo = mid
            glo = gm
        else:
            hi = mid
        if hi - lo < 1e-16:
            break
    return 0.5 * (lo + hi)


@njit
def steady_state(u, p, x):
    """Rest state for constant inputs, written into ``x``: eq. 19 solved for theta
    (bisection: the paper's "trial and error"), pilot pressures from eq. 29, spool
    from its force balance. Both residuals decrease monotonically in their unknown
    for the shipped parameters (net stiffness ``K_s - K_m`` > 0)."""
    th = _bisect_theta(u[U_CURRENT], p)
    p1, p2 = static_pilot_pressures(p[P_R] * th, p)
    x[X_THETA] = th
    x[X_OMEGA] = 0.0
    x[X_P1] = p1
    x[X_P2] = p2
    x[X_XS] = _bisect_spool(p2 - p1, p)
    x[X_VS] = 0.0


@njit
def steady_flow_curve(currents, u, p, flows, spool):
    """Steady load flow and spool position for each current (other inputs ``u``)."""
    x = np.zeros(6)
    uu = u.copy()
    for k in range(currents.shape[0]):
        uu[U_CURRENT] = currents[k]
        steady_state(uu, p, x)
        spool[k] = x[X_XS]
        flows[k] = load_flow(x[X_XS], uu, p)


class ServoValve(ValveModel):
    """Nozzle-flapper servo valve: coil current in, load flow out (Sadooghi et al. 2010)."""

    name = "servo_valve"
    title = "Two-stage nozzle-flapper servo valve without feedback spring (Sadooghi et al. 2010)"
    source = "shared/seeds/001_857e802b57b3e780.txt"
    inputs = (
        Signal("current", "A", "torque-motor coil current (+ = flow into port A)", 0.0, -0.05, 0.05),
        Signal("supply_pressure", "Pa", "main-stage supply P, absolute (default 100 bar gauge, nominal)",
               100.0 * BAR + ATM, 0.0, 350.0 * BAR),
        Signal("return_pressure", "Pa", "main-stage return T, absolute", ATM, 0.0, 50.0 * BAR),
        Signal("load_pressure", "Pa",
               "load port A pressure with port B referred to return: load pressure difference "
               "p_L = load_pressure - return_pressure (default: tank, p_L = 0, the unloaded test)",
               ATM, 0.0, 350.0 * BAR),
    )
    primary_outputs = 4
    outputs = (
        Signal("load_flow", "m^3/s", "flow into load port A (out of B), + for + current"),
        Signal("spool_position", "m", "spool displacement S_d from centre"),
        Signal("flapper_position", "m", "flapper displacement x_f at the nozzles (+ = towards nozzle 2)"),
        Signal("control_pressure_difference", "Pa", "spool end pressure difference p2 - p1 (signed)",
               difference=True),
        Signal("motor_torque", "N m", "torque-motor torque T_t (eq. 20)"),
        Signal("flapper_fluid_force", "N", "net nozzle force on the flapper in +x_f (eqs. 21-25)"),
        Signal("control_pressure_1", "Pa", "spool end chamber 1 (nozzle 1 side), absolute"),
        Signal("control_pressure_2", "Pa", "spool end chamber 2 (nozzle 2 side), absolute"),
        Signal("pilot_flow", "m^3/s", "pilot supply flow through both inlet orifices"),
        Signal("port_opening", "m", "P_o = |S_d| - l_p (eq. 30), < 0 = closed"),
        Signal("flapper_angle", "rad", "armature-flapper rotation theta_f"),
    )
    states = (
        StateVar("theta", "rad", "armature-flapper angle", 4.0e-3),
        StateVar("omega", "rad/s", "armature-flapper angular velocity", 20.0),
        StateVar("p1", "Pa", "control chamber 1 pressure, absolute", 38.0e5),
        StateVar("p2", "Pa", "control chamber 2 pressure, absolute", 38.0e5),
        StateVar("x_s", "m", "spool position", 3.0e-4),
        StateVar("v_s", "m/s", "spool velocity", 0.2),
    )
    parameter_names = PARAMETERS
    rhs = servo_valve_rhs
    output = servo_valve_output
    regimes = ("dead_zone", "linear", "saturation")
    fail_safe = {"current": 0.0}
    rtol = 1e-3
    atol_fraction = 1e-3
    default_rate_hz = 2000.0
    settle_time = 0.05
    #: not given by Sadooghi et al. (config/servo_valve.yaml: "calibrated to Table 1" / "chosen")
    uncertain = (
        UncertainParameter("spool_spring_stiffness", "N/m", 3.5e4, 5.5e4,
                           "eq. 30: the spool spring stiffness 'is known' but not given; calibrated to Table 1's "
                           "flow gain"),
        UncertainParameter("nozzle_discharge_coefficient", "1", 0.5, 0.75,
                           "eqs. 22-23, 27: no value in the paper (chosen: sharp-edged 0.61)"),
        UncertainParameter("orifice_discharge_coefficient", "1", 0.5, 0.75,
                           "eq. 26: no value in the paper (chosen: sharp-edged 0.61)"),
    )
    #: the gap diagnosis calibrates every physical parameter with a prior (docs/gap.md, "Which calibration"):
    #: on the perturbed benchmark (seed 2026, cases 0-7) the three declared ones alone left parameter error that
    #: effects then took (both parameter-error-only truths got `line_losses` and another; with the prior both
    #: are `parameter_error`, and single effects top-1 went from 0 of 3 to 1 of 3)
    calibration_set = "prior"

    def validate(self, values) -> None:
        non_negative = ("spool_damping", "armature_damping", "flapper_stop_damping", "spool_stop_damping",
                        "pilot_drain_pressure", "line_loss_coefficient", "orifice_reynolds_constant",
                        "nozzle_reynolds_constant")
        positive = [n for n in PARAMETERS if n != "lap" and n not in non_negative]
        for name in positive:
            if not values[name] > 0.0:
                raise ParameterError(f"servo_valve parameter {name} must be > 0, got {values[name]}")
        for name in non_negative:
            if values[name] < 0.0:
                raise ParameterError(f"servo_valve parameter {name} must be >= 0, got {values[name]}")
        if not values["pilot_supply_pressure"] > values["pilot_drain_pressure"]:
            raise ParameterError("servo_valve: pilot supply pressure must exceed the drain pressure")
        if not values["nozzle_face_diameter"] > values["nozzle_diameter"]:
            raise ParameterError("servo_valve: nozzle face diameter d_e must exceed the bore d_n (eq. 23)")
        a_s = 0.25 * math.pi * values["spool_diameter"] ** 2
        if not values["control_chamber_volume"] > 2.0 * a_s * values["spool_stroke"]:
            raise ParameterError("servo_valve: control chamber volume must exceed twice the spool's swept volume")
        xmax = values["armature_arm"] * values["null_gap"] / values["flapper_radius"]
        if not xmax < 0.5 * values["air_gap"]:
            raise ParameterError("servo_valve: the armature would close half its air gap before the flapper "
                                 "reaches a nozzle (armature_arm * null_gap / flapper_radius >= air_gap / 2)")
        k_m = magnetic_stiffness(values["magnet_flux_density"], values["air_gap"], values["pole_face_area"],
                                 values["armature_arm"])
        if not k_m < values["flexure_stiffness"]:
            raise ParameterError(f"servo_valve: magnetic stiffness {k_m:.3g} N m/rad >= flexure stiffness: "
                                 "the armature has no stable centre")
        if not values["lap"] < values["slot_length"]:
            raise ParameterError("servo_valve: lap must be smaller than the slot length")

    # -- derived figures used by the docs and tests ---------------------------
    def torque_constant(self) -> float:
        """``dT_t/di`` at x = 0 (N m/A), eq. 20."""
        v = self.value
        return float(torque_constant(v("magnet_flux_density"), v("coil_turns"), v("air_gap"),
                                     v("pole_face_area"), v("relative_permeability"), v("armature_arm")))

    def magnetic_stiffness(self) -> float:
        """Negative stiffness of the torque motor at null (N m/rad)."""
        v = self.value
        return float(magnetic_stiffness(v("magnet_flux_density"), v("air_gap"), v("pole_face_area"),
                                        v("armature_arm")))

    def steady_state(self, u: np.ndarray) -> np.ndarray:
        """Rest state at constant inputs by the paper's static procedure (eqs. 19, 26-29)."""
        x = np.zeros(len(self.states))
        steady_state(np.asarray(u, dtype=np.float64), self._vector, x)
        return x

    def steady_flow_curve(self, currents: np.ndarray, u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Steady (load flow, spool position) for each current; ``u`` supplies the pressures."""
        currents = np.ascontiguousarray(currents, dtype=np.float64)
        uu = self.default_inputs() if u is None else np.asarray(u, dtype=np.float64)
        flows = np.zeros(currents.shape[0])
        spool = np.zeros(currents.shape[0])
        steady_flow_curve(currents, uu, self._vector, flows, spool)
        return flows, spool

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        return self.steady_state(u)

    def regime_of(self, outputs, inputs) -> np.ndarray:
        """From the port opening of eq. 30: dead zone ``P_o <= 0`` (lap not yet passed),
        saturation ``P_o >= slot_length`` (slot fully uncovered, flow no longer
        depends on the current), linear in between."""
        opening = np.asarray(outputs["port_opening"])
        out = np.full(opening.shape, 1, dtype=np.int64)
        out[opening <= 0.0] = 0
        out[opening >= self.value("slot_length")] = 2
        return out
