"""Electropneumatic valve actuator (EPVA) for camless engines (Ma, Zhu, Schock 2010).

Source: ``shared/seeds/002_171fe15b6b451681.txt`` (J. Dyn. Sys., Meas.,
Control 132, 021007), sections 2-4. Two solenoids drive two spool valves that
switch supply air (30-40 psig) to an actuator piston pushing an intake poppet
valve open; a hydraulic latch holds it open and a hydraulic damper slows its
seating. The paper gives the equations but no dimensions; every number is in
``config/epva.yaml`` with the reason it was chosen.

Equations as implemented (the text is a scrambled two-column extraction; the
reconstruction and every departure is stated here and in the function that
implements it):

* Actuator piston control volume (eqs. 1-20). First law with stagnation
  enthalpy in (supply, ``T_in``) and out (cylinder, ``T_p``), ideal gas,
  choked/unchoked isentropic flow (eqs. 7-9, 11-13, critical ratio 0.53,
  choked value 0.58, :mod:`valve_emulators.physics.gas`) and the heat-loss
  factor ``alpha_p`` on the expansion work: eq. 18
  ``dP_p/dt = k R (T_in mdot_i - T_p mdot_e) / V - alpha_p k P_p dV/dt / V``
  and eq. 20 ``drho_p/dt = (mdot_i - mdot_e) / V - rho_p dV/dt / V`` with
  ``V = A_p (y + y_dead)``: eq. 18 has ``V = A_p y``, singular at the seat;
  ``y_dead`` is the clearance and port volume of any real cylinder.
* Piston + valve + spring/3 + cap (eqs. 21-24, intake valve so ``F_p = 0``):
  ``M y'' = A_p (P_p - P_atm) + A_cap (P_oil - P_atm) - C_f y' - K_p (y + d_p)``
  plus the valve-seat and stroke end stops. Eqs. 21 and 22 disagree (``A_cap``
  vs ``A_oil``, ``-(A_p - A_cap) P_atm`` vs ``-(A_p + A_oil) P_atm``); we take
  the form in which a uniform atmosphere exerts no net force and the oil
  force area is the area that displaces the oil in eq. 25 (``A_cap``).
* Hydraulic latch and damper (eqs. 25-31). One oil state for all stages,
  the oil volume in the chamber in excess of the chamber volume, with eq. 27
  (``P V^c`` = const, "c large enough") in integrated form,
  ``P_oil = P_atm ((V_c + e_oil) / V_c)^c``, ``V_c = A_cap (y + y_oil_dead)``,
  ``de_oil/dt = q - A_cap y'``. With the latch closed (no flow) this is eqs.
  27-28 exactly (lock/dwell); with flow it relaxes in microseconds to the
  incompressible eqs. 26 and 30 (charge, discharge); a negative excess is a
  void (the oil cavitates when the cap retreats faster than eq. 25 can refill
  it, where eq. 26 would give a negative pressure). ``q`` is eq. 25/29 (no
  factor 2 under the root, as printed) through the passage area ``A(y)`` of
  eq. 31 in series with the supply-side valves: the check valve (open while
  the supply exceeds the latch pressure) in parallel with the on/off valve
  (open while its solenoid is off). Oil supply pressure = air supply pressure
  (sec. 2.1). The on/off valve that traps the oil follows solenoid 1 (secs.
  2.1 and 3.2; sec. 2.2 calls it S2 once): ``latch_valve_solenoid`` selects.
* Inlet port valve (eqs. 32-33), gauge form of eq. 33:
  ``m_cR w'' = A_1 (P_s - P_atm) - A_2 (P_cupR - P_atm) - C_cR w' - K_cR w``
  with ``A_1 = pi r1^2``, ``A_2 = pi r2^2`` and travel stops ``0 <= w <= w_max``.
  Inlet flow area eq. 10 (``pi r1^2`` for ``w > 0``), its step faded in over
  ``inlet_area_width``.
* Outlet port valve and its control volume (eqs. 34-50): the chamber between
  cylinder and outlet seat, ``V_out = A_2 (z + z_dead)``, fed from the
  cylinder through ``pi r2^2`` (eq. 38) and vented to atmosphere through the
  curtain ``A_L = 2 pi r1 z`` (eq. 43), with eqs. 46 and 48 for its pressure
  and density and eq. 50 (gauge) for the valve. Eq. 38 closes the feed for
  ``z = 0``; then the closed chamber could never sense the cylinder pressure
  that must push the valve open (sec. 2.3), so the feed stays open and the
  curtain alone closes the path. The leaving enthalpy is the chamber's own
  (eq. 41 writes ``h_atm``, which would not conserve energy).
* Spool valves (eq. 51) with stops ``0 <= x <= x0``; solenoids as RL
  circuits driven by a low-side switch (coil voltage ``u V_drive`` when on,
  the switch's clamp ``-V_clamp`` while current still flows when off), force
  eq. 52 (the extraction prints "bi2 / Fs = L ... x / 1+ a"; we read)
  ``F_s = b i^2 / (1 + x / a)``. The electromagnetic delay (2-3 ms, sec. 3.2)
  emerges from the L/R rise, the spring preload and the spool travel.
* Spool logic (secs. 2.1-2.3), as smooth functions of the spool positions
  ``s1, s2`` in [0, 1] (C1 fade over ``spool_switch_width``): outlet cup
  ``P_cupL = P_atm + (P_s - P_atm) s1``; inlet cup ``P_cupR = P_s - (P_s - P_atm)
  s1 (1 - s2)`` (vented only while spool 1 is shifted and spool 2 is not).

Every discrete switch (check valve, on/off valve, spool ports, inlet area,
damper area, coil clamp, contacts) is a continuous function of the state and
inputs, because the stepper is a pure ODE integrator;
``test/test_epva_regularisation.py`` shows the fade widths do not move the
validation numbers.

Calibration. The paper gives no number for any part. The first plausible
set (cam-engine valve spring 20 N/mm with 150 N seated, C_din 0.8, 1 mm dead
length, C_f 20 N s/m) gives 5.2/6.5 mm for tests 1/2 (paper 3.8/6.0) and
6.4 mm for test 6 (paper 5.0):
with a stiff spring the lift saturates at the force balance and hardly
depends on how long the inlet is open. The published sensitivity of the lift
to the solenoid delay needs a flow-limited charge and a valve train whose
half period (``pi sqrt(M/K)`` = 9.6 ms) is longer than the charge, so
the spring rate (10 N/mm), preload (170 N), C_din (0.5), dead length (2 mm)
and C_f (30 N s/m) were adjusted within plausible ranges to the text's
lifts and rise times (``config/epva.yaml`` says which). Even so the model's
lift grows 1.8 mm from 3 to 5 ms delay where the paper's grows 2.2 mm, and
the 5000 rpm truncation of test 6 is 0.35 mm where the paper's is 1 mm.

Known simplifications: the cup pressures follow the spool positions
algebraically (no pneumatic line dynamics between spool and port valves), the
solenoid inductance does not depend on the armature position, the cylinder
exchanges no heat with its walls beyond ``alpha_p`` (after a discharge the
trapped air stays cold), and the valve sees no gas force (intake, ``F_p = 0``).
"""

from __future__ import annotations

import math

import numpy as np

from ...jit import njit
from ...models.base import ParameterError, Signal, StateVar, UncertainParameter, ValveModel
from ...physics.contact import engagement, one_sided_spring_damper
from ...physics.gas import compressible_mass_flow
from ...physics.orifice import turbulent_orifice

PSI = 6894.757293168361  # Pa per psi
P_ATM_DEFAULT = 101325.0

PARAMETERS = (
    # actuator piston and valve train (eqs. 21-24)
    "piston_radius", "oil_bore_radius", "cap_radius", "cylinder_dead_length",
    "piston_mass", "valve_mass", "valve_spring_mass", "cap_mass",
    "piston_damping", "valve_spring_rate", "valve_spring_preload",
    "seat_stiffness", "seat_damping", "actuator_stroke",
    # gas (eqs. 1-20)
    "atmospheric_pressure", "supply_temperature", "gas_constant", "heat_capacity_ratio",
    "critical_pressure_ratio", "choked_flow_coefficient", "alpha_p", "alpha_L",
    "cd_inlet", "cd_outlet", "cd_outlet_port", "gas_dp_transition",
    # port valves (eqs. 32-50)
    "port_inner_radius", "port_outer_radius",
    "inlet_valve_mass", "inlet_valve_damping", "inlet_valve_spring_rate", "inlet_valve_travel",
    "outlet_valve_mass", "outlet_valve_damping", "outlet_valve_spring_rate", "outlet_valve_travel",
    "outlet_chamber_dead_length", "port_stop_stiffness", "port_stop_damping", "inlet_area_width",
    # hydraulic latch and damper (eqs. 25-31)
    "oil_density", "oil_exponent", "oil_dead_length", "cap_clearance",
    "damper_engage_lift", "damper_passage_radius", "damper_blend_width",
    "cd_oil_in", "cd_oil_out", "check_valve_area", "check_valve_dp", "latch_valve_area",
    "latch_valve_solenoid", "oil_dp_transition",
    # spool valves (eq. 51) and solenoids (eq. 52)
    "spool_mass", "spool_damping", "spool_spring_rate", "spool_spring_preload", "spool_stroke",
    "spool_switch_position", "spool_switch_width", "spool_stop_stiffness", "spool_stop_damping",
    "coil_resistance", "coil_inductance", "drive_voltage", "clamp_voltage", "clamp_current",
    "solenoid_force_b", "solenoid_force_a",
    "contact_width",
)
(
    P_RP, P_ROIL, P_RCAP, P_YDEAD,
    P_MPIST, P_MVALVE, P_MSPRING, P_MCAP,
    P_CF, P_KP, P_DP,
    P_KSEAT, P_CSEAT, P_YMAX,
    P_PATM, P_TIN, P_RGAS, P_K,
    P_RCRIT, P_PSICH, P_ALPHA_P, P_ALPHA_L,
    P_CD_IN, P_CD_OUT, P_CD_OUTL, P_GAS_DPT,
    P_R1, P_R2,
    P_MCR, P_CCR, P_KCR, P_WMAX,
    P_MCL, P_CCL, P_KCL, P_ZMAX,
    P_ZDEAD, P_KSTOP, P_CSTOP, P_WFADE,
    P_RHO_OIL, P_COIL, P_YOIL0, P_CLR,
    P_P1, P_RPASS, P_DAMP_W,
    P_CD_OIL_IN, P_CD_OIL_OUT, P_A_CHECK, P_DP_CHECK, P_A_LATCH,
    P_LATCH_SOL, P_OIL_DPT,
    P_MSPOOL, P_CSPOOL, P_KSPOOL, P_DSPOOL, P_X0,
    P_XSW, P_XSW_W, P_KSPOOL_STOP, P_CSPOOL_STOP,
    P_RCOIL, P_LCOIL, P_VDRIVE, P_VCLAMP, P_ICLAMP,
    P_FB, P_FA,
    P_W_CONTACT,
) = range(len(PARAMETERS))

STATE_NAMES = (
    "y", "v", "P_p", "rho_p", "e_oil", "w", "w_dot", "z", "z_dot", "P_out", "rho_out",
    "x1", "x1_dot", "x2", "x2_dot", "i1", "i2",
)
(
    X_Y, X_V, X_PP, X_RHOP, X_EOIL, X_W, X_WD, X_Z, X_ZD, X_POUT, X_RHOOUT,
    X_X1, X_X1D, X_X2, X_X2D, X_I1, X_I2,
) = range(len(STATE_NAMES))
U_SOL1, U_SOL2, U_SUPPLY = range(3)
(
    Y_LIFT, Y_PCYL, Y_POIL, Y_VEL,
    Y_POUT, Y_W, Y_Z, Y_X1, Y_X2, Y_I1, Y_I2,
    Y_MDOT_IN, Y_MDOT_OUT, Y_TCYL, Y_QOIL, Y_PCUPR, Y_PCUPL, Y_DAMPER_AREA,
) = range(18)


@njit
def derived(p):
    """Areas and the moving mass (eqs. 10, 14, 21, 31-38, 43).

    Returns ``(A_p, A_cap, A_leak, A_1, A_2, M)``: piston annulus
    ``pi (r_p^2 - r_oil^2)`` (eq. 21), cap ``pi r_cap^2``, the clearance
    ``A_oil - A_cap`` of eq. 31 with ``A_oil = pi r_oil^2``, the port areas
    ``pi r1^2`` and ``pi r2^2``, and ``M = M_piston + M_valve + M_spring/3 + M_cap``.
    """
    a_p = math.pi * (p[P_RP] ** 2 - p[P_ROIL] ** 2)
    a_cap = math.pi * p[P_RCAP] ** 2
    a_leak = math.pi * (p[P_ROIL] ** 2 - p[P_RCAP] ** 2)
    a1 = math.pi * p[P_R1] ** 2
    a2 = math.pi * p[P_R2] ** 2
    m = p[P_MPIST] + p[P_MVALVE] + p[P_MSPRING] / 3.0 + p[P_MCAP]
    return a_p, a_cap, a_leak, a1, a2, m


@njit
def oil_pressure(x, p):
    """Latch oil pressure (Pa) from eq. 27, ``P V^c = const``, in integrated form.

    The state ``e_oil`` is the volume of oil in the chamber (measured at
    atmospheric pressure) minus the chamber volume ``V_c = A_cap (y + y_oil_dead)``:
    ``P_oil = P_atm ((V_c + e_oil) / V_c)^c``. With no flow, ``V_c + e_oil`` is
    constant and this is eq. 27/28 exactly. A negative excess is a void
    (cavitation): the pressure falls towards zero and recovers as soon as the
    inflow has refilled the void, which a pressure state ``dP = c P dV / V``
    cannot do (zero is absorbing for it).
    """
    a_cap = math.pi * p[P_RCAP] ** 2
    v_c = a_cap * max(x[X_Y] + p[P_YOIL0], 0.1 * p[P_YOIL0])
    ratio = max(1.0 + x[X_EOIL] / v_c, 1e-6)
    # capped at 1e4 atmospheres (~1 GPa), far above any latch pressure, so that a stray
    # Newton iterate cannot overflow
    return p[P_PATM] * math.exp(min(p[P_COIL] * math.log(ratio), 9.2))


@njit
def spool_switch(x, p):
    """Port connection weight of a spool at ``x`` in [0, 1] (C1 fade around the switch point)."""
    w = p[P_XSW_W]
    return engagement(x - (p[P_XSW] - 0.5 * w), w)


@njit
def cup_pressures(s1, s2, ps, p):
    """Cup pressures of the port valves from the spool logic of secs. 2.1-2.3.

    ``P_cupL`` (outlet port valve): supply while spool 1 is shifted (charge,
    dwell), atmosphere otherwise. ``P_cupR`` (inlet port valve): vented only
    while spool 1 is shifted and spool 2 is not (charge); supply through
    spool 2 (dwell) or through the unshifted spool 1 (discharge).
    """
    patm = p[P_PATM]
    p_cup_l = patm + (ps - patm) * s1
    p_cup_r = ps - (ps - patm) * s1 * (1.0 - s2)
    return p_cup_r, p_cup_l


@njit
def damper_area(y, p):
    """Oil passage area ``A(y)`` of eq. 31 (m^2), the two branches blended at ``p1``.

    ``A = 2 pi r_pass^2 + (A_oil - A_cap)`` for ``y <= p1`` (cap over the
    passage: damper engaged) and ``2 pi (y/2)^2 + (A_oil - A_cap)`` above,
    as the extraction prints the two branches, faded from one to the other
    over ``damper_blend_width`` centred on ``p1``. The upper branch grows
    with the lift, so the return is throttled progressively from ~2 mm and
    then abruptly at ``p1``.
    """
    a_p, a_cap, a_leak, a1, a2, m = derived(p)
    small = 2.0 * math.pi * p[P_RPASS] ** 2
    yy = max(y, 0.0)
    big = 2.0 * math.pi * (0.5 * yy) ** 2
    wd = p[P_DAMP_W]
    s = engagement(y - (p[P_P1] - 0.5 * wd), wd)
    return a_leak + (1.0 - s) * small + s * big


@njit
def oil_flow(y, p_oil, ps, s1, s2, p):
    """Oil volume flow into the latch (m^3/s), eqs. 25 and 29 through eq. 31's area.

    The passage ``A(y)`` is in series with the check valve (open while the
    supply exceeds the latch pressure, faded over ``check_valve_dp``) in
    parallel with the on/off valve (closed while its solenoid's spool is
    shifted). Orifices in series: ``1/A^2 = 1/A_pass^2 + 1/A_valve^2``.
    ``q = Cd A sqrt(|dp| / rho)`` as printed in eqs. 25/29.
    """
    dp = ps - p_oil
    a_pass = damper_area(y, p)
    s_latch = s1 if p[P_LATCH_SOL] < 1.5 else s2
    a_valve = p[P_A_CHECK] * engagement(dp, p[P_DP_CHECK]) + p[P_A_LATCH] * (1.0 - s_latch)
    if a_valve <= 0.0 or a_pass <= 0.0:
        return 0.0
    a_ser = a_pass * a_valve / math.sqrt(a_pass * a_pass + a_valve * a_valve)
    cd = p[P_CD_OIL_IN] if dp >= 0.0 else p[P_CD_OIL_OUT]
    # turbulent_orifice is A sqrt(2 |dp| / rho): fold the printed 1/sqrt(2) into the area
    return turbulent_orifice(cd * a_ser / math.sqrt(2.0), dp, p[P_RHO_OIL], p[P_OIL_DPT])


@njit
def gas_flows(x, u, p):
    """Mass flows (kg/s): supply -> cylinder, cylinder -> outlet chamber, chamber -> atmosphere.

    Eqs. 7-13 and 37-45 via :func:`compressible_mass_flow`. Returns
    ``(m_in, m_po, m_oa, T_p, T_out)``.
    """
    a_p, a_cap, a_leak, a1, a2, m = derived(p)
    ps = u[U_SUPPLY]
    rg = p[P_RGAS]
    k = p[P_K]
    rc = p[P_RCRIT]
    psi = p[P_PSICH]
    dpt = p[P_GAS_DPT]
    t_in = p[P_TIN]
    pp = x[X_PP]
    t_p = max(pp, 1.0) / (rg * max(x[X_RHOP], 1e-6))
    pout = x[X_POUT]
    t_out = max(pout, 1.0) / (rg * max(x[X_RHOOUT], 1e-6))
    a_in = a1 * engagement(x[X_W], p[P_WFADE])  # eq. 10
    m_in = compressible_mass_flow(a_in, p[P_CD_IN], ps, t_in, pp, t_p, k, rg, rc, psi, dpt)
    m_po = compressible_mass_flow(a2, p[P_CD_OUT], pp, t_p, pout, t_out, k, rg, rc, psi, dpt)  # eq. 14/38
    a_l = 2.0 * math.pi * p[P_R1] * max(x[X_Z], 0.0)  # eq. 43
    m_oa = compressible_mass_flow(a_l, p[P_CD_OUTL], pout, t_out, p[P_PATM], t_in, k, rg, rc, psi, dpt)
    return m_in, m_po, m_oa, t_p, t_out


@njit
def epva_rhs(t, x, u, p, dxdt) -> None:
    """State derivatives: eqs. 18, 20, 22, 25-31 (oil excess volume), 33, 46, 48, 50, 51, RL coils."""
    a_p, a_cap, a_leak, a1, a2, m = derived(p)
    patm = p[P_PATM]
    ps = u[U_SUPPLY]
    k = p[P_K]
    cp = k * p[P_RGAS] / (k - 1.0)
    wc = p[P_W_CONTACT]
    y = x[X_Y]
    v = x[X_V]
    pp = x[X_PP]
    p_oil = oil_pressure(x, p)
    z = x[X_Z]
    zd = x[X_ZD]
    pout = x[X_POUT]

    s1 = spool_switch(x[X_X1], p)
    s2 = spool_switch(x[X_X2], p)
    p_cup_r, p_cup_l = cup_pressures(s1, s2, ps, p)

    # -- actuator cylinder (eqs. 18, 20) ----------------------------------
    m_in, m_po, m_oa, t_p, t_out = gas_flows(x, u, p)
    vol_p = a_p * max(y + p[P_YDEAD], 0.1 * p[P_YDEAD])  # guard: only reached far inside the seat
    h_in = cp * (p[P_TIN] if m_in >= 0.0 else t_p) * m_in
    h_po = cp * (t_p if m_po >= 0.0 else t_out) * m_po
    dvol_p = a_p * v
    dxdt[X_PP] = ((k - 1.0) * (h_in - h_po) - p[P_ALPHA_P] * k * pp * dvol_p) / vol_p
    dxdt[X_RHOP] = (m_in - m_po - x[X_RHOP] * dvol_p) / vol_p

    # -- outlet port chamber (eqs. 46, 48) ---------------------------------
    vol_o = a2 * max(z + p[P_ZDEAD], 0.1 * p[P_ZDEAD])
    h_oa = cp * (t_out if m_oa >= 0.0 else p[P_TIN]) * m_oa
    dvol_o = a2 * zd
    dxdt[X_POUT] = ((k - 1.0) * (h_po - h_oa) - p[P_ALPHA_L] * k * pout * dvol_o) / vol_o
    dxdt[X_RHOOUT] = (m_po - m_oa - x[X_RHOOUT] * dvol_o) / vol_o

    # -- hydraulic latch and damper (eqs. 25-31) ----------------------------
    # state: oil volume (at P_atm) in excess of the chamber volume; P_oil from eq. 27
    q = oil_flow(y, p_oil, ps, s1, s2, p)
    dxdt[X_EOIL] = q - a_cap * v

    # -- piston, valve, spring, cap (eq. 22, F_p = 0) -----------------------
    f = (a_p * (pp - patm) + a_cap * (p_oil - patm) - p[P_CF] * v
         - p[P_KP] * (y + p[P_DP]))
    f += one_sided_spring_damper(-y, -v, p[P_KSEAT], p[P_CSEAT], wc)
    f -= one_sided_spring_damper(y - p[P_YMAX], v, p[P_KSEAT], p[P_CSEAT], wc)
    dxdt[X_Y] = v
    dxdt[X_V] = f / m

    # -- inlet port valve (eq. 33, gauge) ----------------------------------
    w = x[X_W]
    wd = x[X_WD]
    fw = a1 * (ps - patm) - a2 * (p_cup_r - patm) - p[P_CCR] * wd - p[P_KCR] * w
    fw += one_sided_spring_damper(-w, -wd, p[P_KSTOP], p[P_CSTOP], wc)
    fw -= one_sided_spring_damper(w - p[P_WMAX], wd, p[P_KSTOP], p[P_CSTOP], wc)
    dxdt[X_W] = wd
    dxdt[X_WD] = fw / p[P_MCR]

    # -- outlet port valve (eq. 50, gauge) ---------------------------------
    fz = a1 * (pout - patm) - a2 * (p_cup_l - patm) - p[P_CCL] * zd - p[P_KCL] * z
    fz += one_sided_spring_damper(-z, -zd, p[P_KSTOP], p[P_CSTOP], wc)
    fz -= one_sided_spring_damper(z - p[P_ZMAX], zd, p[P_KSTOP], p[P_CSTOP], wc)
    dxdt[X_Z] = zd
    dxdt[X_ZD] = fz / p[P_MCL]

    # -- spool valves (eq. 51) and solenoids (eq. 52, RL circuit) ------------
    for xs, ic, us in ((X_X1, X_I1, U_SOL1), (X_X2, X_I2, U_SOL2)):
        xsp = x[xs]
        vsp = x[xs + 1]
        cur = x[ic]
        fs = p[P_FB] * cur * cur / (1.0 + max(xsp, 0.0) / p[P_FA])
        fsp = fs - p[P_CSPOOL] * vsp - p[P_KSPOOL] * (xsp + p[P_DSPOOL])
        fsp += one_sided_spring_damper(-xsp, -vsp, p[P_KSPOOL_STOP], p[P_CSPOOL_STOP], wc)
        fsp -= one_sided_spring_damper(xsp - p[P_X0], vsp, p[P_KSPOOL_STOP], p[P_CSPOOL_STOP], wc)
        dxdt[xs] = vsp
        dxdt[xs + 1] = fsp / p[P_MSPOOL]
        on = min(max(u[us], 0.0), 1.0)
        # switch off: the clamp holds -V_clamp while current flows, faded out below
        # clamp_current with a zero-slope fade so that the Jacobian at i = 0 does not
        # depend on the switch state (a stale Jacobian across an edge stays valid)
        v_coil = on * p[P_VDRIVE] - (1.0 - on) * p[P_VCLAMP] * engagement(cur, p[P_ICLAMP])
        dxdt[ic] = (v_coil - p[P_RCOIL] * cur) / p[P_LCOIL]


@njit
def epva_output(t, x, u, p, y) -> None:
    """Output signals (absolute pressures)."""
    ps = u[U_SUPPLY]
    s1 = spool_switch(x[X_X1], p)
    s2 = spool_switch(x[X_X2], p)
    p_cup_r, p_cup_l = cup_pressures(s1, s2, ps, p)
    m_in, m_po, m_oa, t_p, t_out = gas_flows(x, u, p)
    y[Y_LIFT] = x[X_Y]
    y[Y_PCYL] = x[X_PP]
    y[Y_POIL] = oil_pressure(x, p)
    y[Y_VEL] = x[X_V]
    y[Y_POUT] = x[X_POUT]
    y[Y_W] = x[X_W]
    y[Y_Z] = x[X_Z]
    y[Y_X1] = x[X_X1]
    y[Y_X2] = x[X_X2]
    y[Y_I1] = x[X_I1]
    y[Y_I2] = x[X_I2]
    y[Y_MDOT_IN] = m_in
    y[Y_MDOT_OUT] = m_oa
    y[Y_TCYL] = t_p
    y[Y_QOIL] = oil_flow(x[X_Y], y[Y_POIL], ps, s1, s2, p)
    y[Y_PCUPR] = p_cup_r
    y[Y_PCUPL] = p_cup_l
    y[Y_DAMPER_AREA] = damper_area(x[X_Y], p)


class EPVA(ValveModel):
    """Camless intake-valve actuator: two solenoid commands and the supply pressure in."""

    name = "epva"
    title = "Electropneumatic valve actuator with hydraulic latch and damper (Ma, Zhu, Schock 2010)"
    source = "shared/seeds/002_171fe15b6b451681.txt"
    inputs = (
        Signal("solenoid_1", "1", "low-side switch command of solenoid 1 (0 off, 1 on; fraction = PWM average)",
               0.0, 0.0, 1.0),
        Signal("solenoid_2", "1", "low-side switch command of solenoid 2 (0 off, 1 on)", 0.0, 0.0, 1.0),
        Signal("supply_pressure", "Pa", "air (and oil) supply pressure, absolute (default 30 psig, Table 1)",
               P_ATM_DEFAULT + 30.0 * PSI, P_ATM_DEFAULT, P_ATM_DEFAULT + 100.0 * PSI),
    )
    primary_outputs = 4
    outputs = (
        Signal("valve_lift", "m", "poppet valve lift y (negative microns = seat compression)"),
        Signal("cylinder_pressure", "Pa", "actuator cylinder pressure P_p, absolute (eq. 18)"),
        Signal("latch_pressure", "Pa", "hydraulic latch oil pressure P_oil, absolute (eqs. 26-30)"),
        Signal("valve_velocity", "m/s", "valve velocity dy/dt, + = opening"),
        Signal("outlet_chamber_pressure", "Pa", "outlet port chamber P_out, absolute (eq. 46)"),
        Signal("inlet_port_valve_position", "m", "inlet port valve w (eq. 33)"),
        Signal("outlet_port_valve_position", "m", "outlet port valve z (eq. 50)"),
        Signal("spool_1_position", "m", "spool valve 1 x (eq. 51)"),
        Signal("spool_2_position", "m", "spool valve 2 x (eq. 51)"),
        Signal("coil_1_current", "A", "solenoid 1 current (RL circuit)"),
        Signal("coil_2_current", "A", "solenoid 2 current (RL circuit)"),
        Signal("inlet_mass_flow", "kg/s", "supply air into the cylinder (eq. 7)"),
        Signal("exhaust_mass_flow", "kg/s", "air from the outlet port to atmosphere (eq. 42)"),
        Signal("cylinder_temperature", "K", "cylinder air temperature P_p / (rho_p R) (eq. 5)"),
        Signal("latch_oil_flow", "m^3/s", "oil flow into the latch (eqs. 25/29), - = returning"),
        Signal("inlet_cup_pressure", "Pa", "P_cupR behind the inlet port valve, absolute"),
        Signal("outlet_cup_pressure", "Pa", "P_cupL behind the outlet port valve, absolute"),
        Signal("damper_area", "m^2", "oil passage area A(y) (eq. 31)"),
    )
    states = (
        StateVar("y", "m", "valve lift", 1e-2),
        StateVar("v", "m/s", "valve velocity", 1.0),
        StateVar("P_p", "Pa", "cylinder pressure", 3e5),
        StateVar("rho_p", "kg/m^3", "cylinder air density", 3.0),
        StateVar("e_oil", "m^3", "latch oil volume (at P_atm) minus chamber volume (eq. 27)", 2e-8),
        StateVar("w", "m", "inlet port valve position", 1e-3),
        StateVar("w_dot", "m/s", "inlet port valve velocity", 1.0),
        StateVar("z", "m", "outlet port valve position", 1e-3),
        StateVar("z_dot", "m/s", "outlet port valve velocity", 1.0),
        StateVar("P_out", "Pa", "outlet chamber pressure", 3e5),
        StateVar("rho_out", "kg/m^3", "outlet chamber density", 3.0),
        StateVar("x1", "m", "spool 1 position", 1e-3),
        StateVar("x1_dot", "m/s", "spool 1 velocity", 1.0),
        StateVar("x2", "m", "spool 2 position", 1e-3),
        StateVar("x2_dot", "m/s", "spool 2 velocity", 1.0),
        StateVar("i1", "A", "coil 1 current", 1.0),
        StateVar("i2", "A", "coil 2 current", 1.0),
    )
    parameter_names = PARAMETERS
    rhs = epva_rhs
    output = epva_output
    regimes = ("charging", "dwell", "discharge", "seating")
    command_inputs = ("solenoid_1", "solenoid_2")
    fail_safe = {"solenoid_1": 0.0, "solenoid_2": 0.0}
    #: overrides that remove the regularisations (the paper's switches as printed)
    literal = {
        "contact_width": 0.0, "gas_dp_transition": 0.0, "oil_dp_transition": 0.0, "check_valve_dp": 0.0,
        "inlet_area_width": 0.0, "damper_blend_width": 0.0, "clamp_current": 0.0, "spool_switch_width": 0.0,
    }
    # State scales are magnitudes; atol = 3e-4 x scale is the error that matters
    # (3 um of lift, 0.3 mm/s, 90 Pa, 0.3 mA, 6e-12 m^3 of oil = ~1 % of the
    # latch pressure). Against a 20 kHz Radau rtol 1e-8 reference on test 5
    # (test_epva_stepper.py): lift within 5 um at ~5 sub-steps per tick.
    rtol = 1e-3
    atol_fraction = 3e-4
    #: 10 ticks per 5 ms rise; ticks are split at the solenoid edges
    default_rate_hz = 2000.0
    settle_time = 0.2
    #: the paper gives no number for any part; these were calibrated to its lift text (config/epva.yaml)
    uncertain = (
        UncertainParameter("valve_spring_rate", "N/m", 7.0e3, 1.4e4,
                           "eq. 21 K_p: no value in the paper, calibrated to sec. 4.2's lifts (10 N/mm)"),
        UncertainParameter("valve_spring_preload", "m", 1.3e-2, 2.1e-2,
                           "eq. 21 delta_p: no value in the paper, calibrated (170 N seated)"),
        UncertainParameter("piston_damping", "N s/m", 10.0, 90.0,
                           "eq. 21 C_f: no value in the paper, the viscous equivalent of seal and guide friction "
                           "(chosen / calibrated 30 N s/m)", log=True),
    )

    def validate(self, values) -> None:
        positive = (
            "piston_radius", "oil_bore_radius", "cap_radius", "cylinder_dead_length", "piston_mass",
            "valve_mass", "valve_spring_rate", "seat_stiffness", "actuator_stroke", "atmospheric_pressure",
            "supply_temperature", "gas_constant", "port_inner_radius", "port_outer_radius",
            "inlet_valve_mass", "outlet_valve_mass", "inlet_valve_travel", "outlet_valve_travel",
            "outlet_chamber_dead_length", "oil_density", "oil_exponent", "oil_dead_length",
            "damper_engage_lift", "spool_mass", "spool_stroke", "coil_resistance", "coil_inductance",
            "solenoid_force_a",
        )
        for name in positive:
            if not values[name] > 0.0:
                raise ParameterError(f"epva parameter {name} must be > 0, got {values[name]}")
        for name in self.literal:
            if not values[name] >= 0.0:
                raise ParameterError(f"epva parameter {name} must be >= 0 (0 = literal), got {values[name]}")
        if not values["heat_capacity_ratio"] > 1.0:
            raise ParameterError("epva: heat_capacity_ratio must exceed 1")
        if not values["piston_radius"] > values["oil_bore_radius"] >= values["cap_radius"]:
            raise ParameterError("epva: need piston_radius > oil_bore_radius >= cap_radius")
        if not values["port_outer_radius"] > values["port_inner_radius"]:
            raise ParameterError("epva: port_outer_radius must exceed port_inner_radius (the port valves close)")
        if not 0.0 < values["critical_pressure_ratio"] < 1.0:
            raise ParameterError("epva: critical_pressure_ratio must lie in (0, 1)")
        if values["latch_valve_solenoid"] not in (1.0, 2.0):
            raise ParameterError("epva: latch_valve_solenoid must be 1.0 or 2.0")
        if not 0.0 < values["spool_switch_position"] < values["spool_stroke"]:
            raise ParameterError("epva: spool_switch_position must lie inside the spool stroke")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """Valve seated, cylinder and outlet chamber at atmosphere, latch at supply, coils off.

        ``rest_state`` then settles it (commands other than 0 open the valve
        during the settling).
        """
        p = self.parameter_vector()
        a_p, a_cap, a_leak, a1, a2, m = derived(p)
        ps = float(u[U_SUPPLY])
        patm = p[P_PATM]
        rho_atm = patm / (p[P_RGAS] * p[P_TIN])
        x = np.zeros(len(self.states))
        f_seat = p[P_KP] * p[P_DP] - a_cap * (ps - patm)
        x[X_Y] = -max(f_seat, 0.0) / p[P_KSEAT]
        x[X_PP] = patm
        x[X_RHOP] = rho_atm
        v_c = a_cap * (x[X_Y] + p[P_YOIL0])
        x[X_EOIL] = v_c * ((ps / patm) ** (1.0 / p[P_COIL]) - 1.0)
        x[X_W] = -(a2 - a1) * (ps - patm) / p[P_KSTOP]
        x[X_POUT] = patm
        x[X_RHOOUT] = rho_atm
        return x

    def regime_of(self, outputs, inputs) -> np.ndarray:
        """charging: inlet port open; discharge: outlet port open or the valve returning
        above ``p1``; seating: lift below ``p1`` (damper engaged) or seated;
        dwell: the rest (valve held open by the latch, both ports closed)."""
        lift = np.asarray(outputs["valve_lift"])
        w = np.asarray(outputs["inlet_port_valve_position"])
        z = np.asarray(outputs["outlet_port_valve_position"])
        vel = np.asarray(outputs["valve_velocity"])
        p1 = self.value("damper_engage_lift")
        w_open = 0.1 * self.value("inlet_valve_travel")
        z_open = 0.1 * self.value("outlet_valve_travel")
        out = np.full(lift.shape, 1, dtype=np.int64)
        out[(z > z_open) | ((vel < -0.05) & (lift > p1))] = 2
        out[lift <= p1] = 3
        out[w > w_open] = 0
        return out
