# ruff: noqa: E501, E702, E731  (a YAML template with one long documented line per parameter)
"""Regenerate ``config/ehpv.yaml``: the design choices and the calibrations of the EHPV model.

Figures 4-7 of Opdenbosch et al. are not in the text, so the tables are built
here from a few physical design choices (seat 15 mm, guide 19 mm, piston bore
5 mm, pilot aperture 1.0 mm, k_b = 4000 N/m from sec. 4, b_p, b_mp, b_b from
Table 2, ...) and then calibrated with the full model itself:

1. render the file with placeholder K_vAB tables;
2. ``validation.ehpv.calibrate_kvab`` -> K_vAB(y_mp, sigma) reproducing Table 4;
3. ``validation.ehpv.calibrate_reduced_dp_factor`` -> the eq. 18 dP factor below 0.4 MPa.

The dynamic choices (``k_p`` and the pilot seat gain ``kvpc_slope``) were
picked by scanning them against the Table 3 fits of the sec. 6 steps.

    PYTHONPATH=. python tools/ehpv_config.py [--output config/ehpv.yaml]
"""

import argparse
import math
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

LPH = 1e-3 / 3600 / 1e3

#: the design choices behind the shipped file
DESIGN = {
    "k_p": 39000.0,
    "kvpc_slope": 2.5 * 0.65 * math.pi * 1.2e-3 * math.sqrt(2 / 870.0),
    "d_o": 1.0e-3,
    "kvab_source": "calibrated: K_vAB(y_ss(i)) = Table 4 Gamma~(i) - pilot flow share, ascending sweep at 1.5 MPa "
                   "(validation.ehpv.calibrate_kvab); Fig. 6 not in the text",
    "reduced_dp_source": "calibrated: mean over 800-1500 mA of the full model's K_v(i, dP) / K_v(i, 1.5 MPa) "
                         "(validation.ehpv.calibrate_reduced_dp_factor); 1 from 0.4 MPa on (sec. 6, eq. 19); "
                         "Fig. 9 not in the text",
}


def f(v):
    return f"{float(v):.6e}"


def lst(vs):
    return "[" + ", ".join(f(v) for v in vs) + "]"


def render(cal):
    """The YAML text for the design/calibration values in ``cal``."""
    g = lambda k, d: cal.get(k, d)
    d_s, D, d_c, d_pin = 15e-3, 19e-3, 5e-3, 3e-3
    d_o = g("d_o", 1.2e-3)
    A = lambda d: math.pi/4*d*d
    A_B = A(d_s); A_tot = A(D); A_A = A_tot - A_B; A_c = A(d_c); A_o = A(d_o)
    A_mpup = A_tot - A_c; A_cup = A_c - A_o; A_pin = A(d_pin); A_plow = A_pin - A_o
    k_b = 4000.0
    k_p = g("k_p", 39000.0)
    k_c = (k_p + k_b) * A_cup / A_o
    c_sol = g("c_sol", 58.0)
    gap_mm = [0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    gfac = [1.50, 1.22, 1.08, 1.02, 1.00, 0.99, 0.98, 0.96, 0.90, 0.78]
    cur = [round(0.05*k, 2) for k in range(33)]
    # current characteristic: quadratic up to the pilot lift-off, then the lift profile
    i_lift = g("i_lift", 0.45)
    F_0 = g("F_0", 15.0)          # F_m,pl - F_b,pl, solenoid force at lift-off (closed gap)
    y1500 = 1.63e-3               # main lift at 1500 mA: K_vAB = 8216 LPH/sqrt(MPa) with Cd 0.62 on the 15 mm seat
    g_nom = g("g_nom", 0.07e-3)   # steady pilot gap once the main stage follows
    low = g("low", [0.08, 0.16])
    t4i = np.array([0.83, 0.916, 1.0, 1.1, 1.25, 1.318, 1.398, 1.483, 1.5])
    t4g = np.array([500, 1000, 1833, 3070, 5100, 6080, 7006, 8002, 8216.0])
    ai = [i_lift, 0.55, 0.66, 0.75] + list(t4i) + [1.6]
    ay = [0.0, 0.0, low[0]*1833/8216, low[1]*1833/8216] + list(t4g/8216) + [1.07*t4g[-1]/8216]
    Y = PchipInterpolator(ai, np.array(ay)*y1500)
    def Fi(i):
        if i <= i_lift:
            return F_0*(i/i_lift)**2
        ramp = min((i - i_lift)/(0.55 - i_lift), 1.0)
        return F_0 + k_p*float(Y(i)) + (k_p + k_b)*g_nom*ramp
    y_pmax = 2.8e-3
    F_bpl = 10.0
    gap0 = y_pmax  # closed at zero pressure
    gclosed = float(np.interp(gap0*1e3, gap_mm, gfac))
    sol = [Fi(i)*gf/gclosed for gf in gfac for i in cur]
    F_mpl = F_0 + F_bpl
    c_sol = Fi(1.5)
    kvpc_slope = g("kvpc_slope", 2.0*0.65*math.pi*d_o*math.sqrt(2/870.0))
    kvpc_sat = 0.65*A_o*math.sqrt(2/870.0)
    kvpc_g = [-1e-4, 0.0, 0.05e-3, 0.1e-3, 0.2e-3, 0.3e-3, 0.4e-3, 1.0e-3]
    kvpc = [1e-12, 1e-12] + [max(1e-12, min(kvpc_slope*x, kvpc_sat) if x < 0.3e-3 else kvpc_sat) for x in kvpc_g[2:]]
    kvab_y = g("kvab_y", [k*0.1e-3 for k in range(26)])
    kvab_f = g("kvab_f", [1.47e-3*y for y in kvab_y])
    kvab_r = g("kvab_r", [1.47e-3*y for y in kvab_y])
    ff_y = [0, 0.5e-3, 1.0e-3, 1.5e-3, 2.0e-3, 2.5e-3]
    ff = [0.01*y for y in ff_y]
    fp_g = [0, 0.1e-3, 0.2e-3, 0.3e-3, 0.5e-3]
    kp_ff = 2*0.62*math.pi*d_o*math.cos(math.pi/4)
    fp = [kp_ff*min(x, 0.3e-3) for x in fp_g]
    fr_dp = [0, 0.7e6, 2.5e6, 5.0e6, 10.0e6, 15.0e6, 22.5e6, 30.5e6]
    fr_f = [10.76, 12.66, 20.33, 28.34, 32.45, 39.23, 45.91, 55.91]
    t4f = [(0,0),(500,10),(583,16),(660,310),(750,330),(830,500),(916,1000),(1000,1833),(1100,3070),(1250,5100),(1318,6080),(1398,7006),(1483,8002),(1500,8216)]
    t4r = [(0,0),(575,176),(568,151),(626,255),(850,1051),(900,1500),(984,2265),(1058,3205),(1133,4244),(1207,5099),(1282,5980),(1357,6602),(1431,7120),(1500,7731)]
    t4r = sorted(t4r)
    rdp = g("reduced_dp", [0.0, 0.4e6, 3.5e7])
    rdf = g("reduced_dp_factor_forward", [1.0]*len(rdp))
    rdr = g("reduced_dp_factor_reverse", [1.0]*len(rdp))
    kvab_src = g("kvab_source", "placeholder: linear Cd pi d_s y sqrt(2/rho), Cd = 0.65 (to be calibrated)")
    rdp_src = g("reduced_dp_source", "chosen: 1 everywhere (eq. 19 form); Fig. 9 not in the text")

    out = f"""# Electro-hydraulic poppet valve (EHPV), Opdenbosch, Sadegh, Book, Murray & Yang,
# "Modelling an electro-hydraulic poppet valve" (shared/seeds/000_e01824e5404b1ba8.txt).
# A ROS 2 parameters file:   ehpv_node --ros-args --params-file config/ehpv.yaml
# Every value is SI (pressures absolute Pa, conductances m^3/s/sqrt(Pa); the paper's
# LPH/sqrt(MPa) = 2.777778e-10 m^3/s/sqrt(Pa)). Every leaf ends with "# [unit] source".
# The paper's Figs. 4-7 (solenoid force, springs, internal conductances, flow forces) are
# not in the text: those tables are our choices, physically sized for a 151 L/min @ 1.5 MPa
# cartridge (footnote 1), and K_vAB(y_mp, sigma) is calibrated so that the full model
# reproduces Table 4 (valve_emulators.valves.ehpv.validation.calibrate_kvab). Design notes:
#  * geometry: seat d_s = 15 mm, poppet guide D = 19 mm, compensating piston bore 5 mm,
#    pilot aperture {d_o*1e3:.1f} mm, pilot pin 3 mm (chosen). Every body is pressure-balanced at
#    uniform pressure: A_A + A_B = A_mpup + A_mplow, A_c,low = A_c,up, A_p,up = A_p,low + A_o.
#  * pressure compensation (sec. 2): the tubular spring rate is k_c = (k_p + k_b) A_c,up / A_o,
#    for which the pilot load (P_p - P_c) A_o is cancelled exactly by the relaxation of the
#    modulating and bias springs, so y_mp = (F_sol - F_m,pl + F_b,pl - (k_p + k_b) gap) / k_p
#    does not depend on the pressures (Fig. 9: K_v independent of dP above 0.4 MPa).
#  * dynamics (Table 3): the slow pole is the pilot's k_p / b_p (b_p from Table 2), the fast one
#    the hydraulic follow-up of the main poppet, set by the pilot orifice gain dK_vPC/d(gap).
/**:
  ros__parameters:
    rate_hz: 1000.0              # [Hz] chosen: suite default; the valve's poles are at 36 and 144 rad/s (Table 3), the stiff internal modes are damped by the L-stable stepper
    publish_rate_hz: 200.0       # [Hz] chosen: > 10x the 23 Hz fast pole of Table 3
    input_timeout_s: 0.2         # [s] chosen: a current command lost for 0.2 s (> 5 ms loop periods) is a fault; the fail-safe closes the valve
    model: full                  # [-] chosen: model variant, "full" (sec. 3, eqs. 1-17) or "reduced" (sec. 6, eqs. 18-19); model_class("ehpv", variant)
    physics:
      # -- effective areas (eqs. 4, 6, 8, 14) ------------------------------------------------
      area_port_a: {f(A_A)}             # [m^2] chosen: A_A = pi/4 (D^2 - d_s^2), D = 19 mm guide, d_s = 15 mm seat
      area_port_b: {f(A_B)}             # [m^2] chosen: A_B = pi/4 d_s^2, seat 15 mm (area 76.8 mm^2 at 1.63 mm lift passes 151 L/min @ 1.5 MPa with Cd 0.62)
      area_poppet_top: {f(A_mpup)}         # [m^2] chosen: A_mpup = pi/4 (D^2 - d_c^2), d_c = 5 mm piston bore
      area_poppet_cavity: {f(A_c)}      # [m^2] chosen: A_mplow = pi/4 d_c^2 (bottom of the tubular spring cavity)
      area_piston_top: {f(A_cup)}         # [m^2] chosen: A_c,up = pi/4 (d_c^2 - d_o^2), aperture d_o = {d_o*1e3:.1f} mm
      area_piston_bottom: {f(A_cup)}      # [m^2] chosen: A_c,low = A_c,up (through aperture)
      area_pilot_low: {f(A_plow)}          # [m^2] chosen: A_p,low = pi/4 (d_pin^2 - d_o^2), pin 3 mm
      area_pilot_up: {f(A_pin)}           # [m^2] chosen: A_p,up = pi/4 d_pin^2 (pressure-balanced pin)
      area_pilot_seat: {f(A_o)}         # [m^2] chosen: A_o = pi/4 d_o^2, pilot aperture {d_o*1e3:.1f} mm
      # -- masses (eqs. 3, 5, 7) --------------------------------------------------------------
      mass_poppet: 3.000000e-02          # [kg] chosen: steel poppet, 19 mm x ~20 mm, hollow
      mass_piston: 4.000000e-03          # [kg] chosen: piston and tubular spring, 5 mm
      mass_pilot: 6.000000e-02           # [kg] chosen: m_A + m_p, armature of a proportional solenoid and pin
      # -- springs (eqs. 3, 5, 7; Fig. 5) -----------------------------------------------------
      bias_spring_rate: {f(k_b)}     # [N/m] sec. 4: "the stiffness of the bias spring, k_b, is around 4000 N/m"
      bias_spring_preload: {f(F_bpl)}   # [N] chosen: F_b,pl, holds the poppet on its seat at dP = 0
      modulating_spring_rate: {f(k_p)}   # [N/m] calibrated: k_p / b_p (b_p = 1004 Ns/m, Table 2) is the slow pole; chosen with dK_vPC/dgap so the second-order fits of the sec. 6 steps match Table 3 (validation.ehpv.fit_second_order)
      modulating_spring_preload: {f(F_mpl)}  # [N] calibrated: F_m,pl ("manually adjustable", sec. 3) so the pilot lifts at {i_lift*1e3:.0f} mA (Table 4: pilot flow only at 500-583 mA forward); F_m,pl - F_b,pl = {F_0:.1f} N
      # -- viscous damping -------------------------------------------------------------------
      damping_bias: 1.200000e+00         # [N s/m] Table 2: b_b
      damping_pilot: 1.004000e+03        # [N s/m] Table 2: b_p
      damping_poppet: 5.020000e+02       # [N s/m] Table 2: b_mp
      damping_tubular: 5.000000e+01      # [N s/m] chosen: b_c (not in Table 2), zeta ~ 0.5 of the 4 g piston on k_c
      # -- displacement constraints F_R: one-sided spring-dampers, only in contact (sec. 3) ---
      poppet_stroke: 2.500000e-03        # [m] chosen: main poppet travel to its stop (1.63 mm at 1500 mA)
      pilot_stroke: {f(y_pmax)}         # [m] chosen: y_p,max of eq. 2, armature gap 2.8 mm when seated
      piston_compression_max: 1.200000e-03  # [m] chosen: tubular spring solid compression
      seat_stiffness: 1.000000e+09       # [N/m] chosen: steel seat, 4.7 um at the 30 MPa closing force
      seat_damping: 1.000000e+04         # [N s/m] chosen: ~critical for the 30 g poppet on the seat
      stop_stiffness: 1.000000e+08       # [N/m] chosen: travel stops and piston shoulders
      stop_damping: 3.000000e+03         # [N s/m] chosen: ~critical for the 60 g armature on its stop
      pilot_contact_stiffness: 5.000000e+07  # [N/m] chosen: pin on the piston aperture, < 1 um at 30 N
      pilot_contact_damping: 1.000000e+03    # [N s/m] chosen: ~critical for the 4 g piston on that contact
      contact_width: 1.000000e-06        # [m] chosen: contacts and the alpha switch of eq. 15 faded in over 1 um (C1 smoothstep)
      # -- hydraulics (eqs. 9-17) ------------------------------------------------------------
      bulk_modulus: 6.890000e+08         # [Pa] sec. 5: effective bulk modulus 6.89e2 MPa
      volume_control: 1.500000e-06       # [m^3] chosen: V_p(0) + V_h(0), chambers P and H merged (P_h = P_p, sec. 4)
      volume_compensation: 3.000000e-07  # [m^3] chosen: V_c(0), tubular spring cavity 5 mm x 10 mm and drillings
      kv_ap: {f(g("kv_ap", 20*LPH))}                # [m^3/s/sqrt(Pa)] chosen: K_vAP (Fig. 6) = 20 LPH/sqrt(MPa), 0.5 mm orifice; Table 4 fwd 583 mA = 16 (pilot flow only)
      kv_bp: {f(g("kv_bp", 20*LPH))}                # [m^3/s/sqrt(Pa)] chosen: K_vBP = K_vAP (symmetric pilot supply)
      kv_ca: {f(300*LPH)}                # [m^3/s/sqrt(Pa)] chosen: K_vCA (Fig. 6) = 300 LPH/sqrt(MPa), 15x K_vAP so P_c stays near the low port
      kv_cb: {f(300*LPH)}                # [m^3/s/sqrt(Pa)] chosen: K_vCB = K_vCA
      laminar_dp_pilot: 1.000000e+04     # [Pa] chosen: laminar below 10 kPa (Re ~ 50 in a 0.5 mm orifice, 32 cSt at 42 C); K_v ~ sqrt(dP) there (sec. 3)
      laminar_dp_main: 1.000000e+04      # [Pa] chosen: main flow laminar below 10 kPa
      check_valve_open_dp: 5.000000e+03  # [Pa] chosen: Lambda of eq. 10 faded in over 5 kPa (check-valve cracking band)
      conductance_dp_floor: 1.000000e+03 # [Pa] chosen: eq. 17 divides by sqrt(max(|dP|, 1 kPa)) (dP = 0 is singular)
      # -- main-poppet seal friction (Table 1), LuGre law ------------------------------------
      friction_coulomb_ratio: 1.000000e+00     # [-] chosen: sliding level = Table 1 breakaway level (the paper treats it as Coulomb friction, sec. 4)
      friction_stribeck_velocity: 1.000000e-03 # [m/s] chosen: Stribeck velocity (inactive at ratio 1)
      friction_bristle_stiffness: 1.000000e+06 # [N/m] chosen: sigma_0, ~20 um presliding displacement at 20 N
      friction_bristle_damping: 3.000000e+02   # [N s/m] chosen: sigma_1 ~ 2 sqrt(sigma_0 m_mp)
      friction_viscous: 0.000000e+00           # [N s/m | 0 .. 1.0e+5] chosen: sigma_2 = 0 (viscous friction is b_mp of Table 2)
      friction_velocity_smoothing: 1.000000e-06  # [m/s] chosen: |v| smoothed below 1 um/s
      # -- tables ---------------------------------------------------------------------------
      solenoid_gap: {lst([x*1e-3 for x in gap_mm])}  # [m] chosen: Fig. 4 gap axis x = y_p,max - y_p (eq. 2)
      solenoid_current: {lst(cur)}  # [A] chosen: Fig. 4 current axis
      solenoid_force: {lst(sol)}  # [N] chosen (Fig. 4 shape, row per gap x, column per current): F = F_i(i) g(x) / g(2.8 mm). Gap shape g = {gfac} of a proportional solenoid: flat over the 0.5-3 mm working stroke, rising near the pole, falling at large gap. Current characteristic F_i calibrated: quadratic (unsaturated iron) up to the pilot lift-off, F_i = F_m,pl - F_b,pl at {i_lift*1e3:.0f} mA, then F_m,pl - F_b,pl + k_p y(i) + (k_p + k_b) gap with the main lift y(i) proportional to Table 4's forward K_v (PCHIP through Table 4 above 830 mA, 1.63 mm at 1500 mA): the static nonlinearity sits before the dynamics as sec. 6 finds (Hammerstein); {c_sol:.1f} N at 1.5 A
      tubular_spring_compression: {lst([0.0, 2e-3])}  # [m] chosen: Fig. 5 axis, y_mp - y_c
      tubular_spring_force: {lst([0.0, k_c*2e-3])}  # [N] chosen: linear, k_c = (k_p + k_b) A_c,up / A_o = {k_c:.4g} N/m, the exact pressure compensation (see header)
      kvpc_gap: {lst(kvpc_g)}  # [m] chosen: Fig. 6 axis, y_p - y_c
      kvpc: {lst(kvpc)}  # [m^3/s/sqrt(Pa)] calibrated (Fig. 6, CFD in the paper): seat gain dK/dgap = {kvpc_slope:.4g} m^2/s/sqrt(Pa) ({kvpc_slope/(0.65*math.pi*d_o*math.sqrt(2/870.0)):.1f}x the sharp-edge estimate 0.65 pi d_o sqrt(2/rho) of the {d_o*1e3:.1f} mm aperture, rho = 870 kg/m^3) sets the fast pole of Table 3, saturating at the aperture (Cd 0.65); 1e-12 closed (leakage < 0.5 cc/min at 20 MPa)
      kvab_position: {lst(kvab_y)}  # [m] chosen: Fig. 6 axis, y_mp
      kvab_forward: {lst(kvab_f)}  # [m^3/s/sqrt(Pa)] {kvab_src}
      kvab_reverse: {lst(kvab_r)}  # [m^3/s/sqrt(Pa)] {kvab_src}
      flow_force_position: {lst(ff_y)}  # [m] chosen: Fig. 7 axis, y_mp
      flow_force_main: {lst(ff)}  # [N/Pa] chosen: f_flow,mp = table(y_mp) |P_A - P_B|, closing; half the momentum estimate 2 Cd Cv pi d_s y cos(69 deg) = 0.0205 y (poppet head profile, footnote 4)
      flow_force_pilot_gap: {lst(fp_g)}  # [m] chosen: Fig. 7 axis, y_p - y_c
      flow_force_pilot: {lst(fp)}  # [N/Pa] chosen: f_flow,p = table(gap) (P_p - P_c), momentum estimate 2 Cd pi d_o gap cos(45 deg), saturating with the aperture
      friction_pressure: {lst(fr_dp)}  # [Pa] Table 1: lambda = |P_A - P_p|
      friction_force: {lst(fr_f)}  # [N] Table 1: main-poppet seal friction (breakaway) force
      # -- reduced model (sec. 6) -------------------------------------------------------------
      reduced_damping_ratio: 1.250000e+00      # [-] Table 3: zeta
      reduced_natural_frequency: 7.210000e+01  # [rad/s] Table 3: omega_n
      gain_current_forward: {lst([a*1e-3 for a,_ in t4f])}  # [A] Table 4: forward (sigma = 1) currents
      gain_forward: {lst([b*LPH for _,b in t4f])}  # [m^3/s/sqrt(Pa)] Table 4: forward Gamma~ (LPH/sqrt(MPa) converted)
      gain_current_reverse: {lst([a*1e-3 for a,_ in t4r])}  # [A] Table 4: reverse (sigma = -1) currents, sorted (the table lists 575 before 568 mA)
      gain_reverse: {lst([b*LPH for _,b in t4r])}  # [m^3/s/sqrt(Pa)] Table 4: reverse Gamma~ (LPH/sqrt(MPa) converted)
      reduced_dp: {lst(rdp)}  # [Pa] chosen: |P_A - P_B| axis of the eq. 18 factor Gamma / Gamma~
      reduced_dp_factor_forward: {lst(rdf)}  # [-] {rdp_src}
      reduced_dp_factor_reverse: {lst(rdr)}  # [-] {rdp_src}
"""
    return out


def main():
    from valve_emulators.valves.ehpv import validation as ev
    from valve_emulators.valves.ehpv.model import EHPV

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", default=str(Path(__file__).resolve().parent.parent / "config" / "ehpv.yaml"))
    args = ap.parse_args()
    out = Path(args.output)
    cal = dict(DESIGN)
    out.write_text(render(cal))
    kv = ev.calibrate_kvab(EHPV(config=out))
    cal.update({"kvab_y": kv["kvab_position"], "kvab_f": kv["kvab_forward"], "kvab_r": kv["kvab_reverse"]})
    out.write_text(render(cal))
    cal.update(ev.calibrate_reduced_dp_factor(EHPV(config=out)))
    out.write_text(render(cal))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
