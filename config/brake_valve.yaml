# Pneumatic foot brake valve (pressure modulating valve), Brubaker 2015,
# "Dynamic Model of a Non-Linear Pneumatic Pressure Modulating Valve Using Bond
# Graphs" (shared/seeds/003_7244a0011cea5a5c.txt). A ROS 2 parameters file:
#   brake_valve_node --ros-args --params-file config/brake_valve.yaml
# Every value is SI. Every leaf ends with "# [unit] source". Appendix B values
# are the listing's US customary numbers converted with the listing's own
# factors (0.0254 m/in, 4.48 N/lbf, 6894.75729 Pa/psi).
/**:
  ros__parameters:
    rate_hz: 1000.0              # [Hz] chosen: the thesis dynamics lie below 20 rad/s; 1 kHz resolves the 900 Hz piston mode's effect on the output and is a HIL-typical loop rate
    publish_rate_hz: 100.0       # [Hz] chosen: 10x the fastest published excitation (20 rad/s = 3.2 Hz) times 3
    input_timeout_s: 0.5         # [s] chosen: a pedal sensor message lost for 0.5 s is a fault on any brake ECU bus
    model: thesis                # [-] chosen: the thesis model (eq. 2.6, ideal supply source); finite_reservoir = supply drawn from a drooping reservoir (sec. 5.2)
    physics:
      # -- geometry (Appendix B, "Parameters in USCS Units") ------------------
      D1: 0.0261874              # [m] Appendix B: D1 = 1.031 in, inlet seat effective diameter (upper body drawing)
      D2: 0.0246126              # [m] Appendix B: D2 = 0.969 in, exhaust seat effective diameter (primary piston drawing)
      D3: 0.0238252              # [m] Appendix B: D3 = 0.938 in, I/E valve body diameter (I/E valve drawing)
      D4: 0.0762                 # [m] Appendix B / sec. 4.1: D4 tuned to 3.0 in (drawing: 2.375 in)
      D5: 0.037084               # [m] Appendix B: D5 = 1.46 in, supply chamber diameter (upper body casting drawing)
      L4: 0.00635                # [m] Appendix B: L4 = 0.25 in, delivery chamber height (educated guess)
      L5: 0.0182372              # [m] Appendix B: L5 = 1.568 - 0.850 in, supply chamber height (upper body drawing)
      poppet_spring_preload_length: 0.02885186  # [m] Appendix B: l15c_0 = 1.1359 in (tolerance stack #8, P/N 5001516)
      inlet_rubber_height: 0.00520446           # [m] Appendix B: h15b_0 = 0.19 + 0.0149 in, lower limit of q15 (tolerance stack #8)
      # -- masses and springs --------------------------------------------------
      piston_mass: 0.1570        # [kg] Appendix B: Impp, single lab measurement
      poppet_mass: 0.0174        # [kg] Appendix B: Imie, single lab measurement
      poppet_spring_rate: 1411.0236220472443   # [N/m] Appendix B: kc = 8 lbf/in (spring drawing)
      piston_return_spring_rate: 1252.283464566929  # [N/m] Appendix B: ke = 7.1 lbf/in (spring drawing)
      graduation_knee_compression: 0.003759     # [m] sec. 4.1 / Appendix B: compound linear e2, knee at q2 = 0.003759 m
      graduation_knee_force: 1076.0             # [N] sec. 4.1 / Appendix B: e2 = 1076 N at the knee
      graduation_upper_compression: 0.004806    # [m] Appendix B: second segment through (0.004806 m, 6278 N)
      graduation_upper_force: 6278.0            # [N] Appendix B: second segment through (0.004806 m, 6278 N)
      seal_rubber_c2: 1.2367e+9  # [N/m^2] Appendix B: e10, e15b = 1.2367e9 q^2 - 3.8431e5 q + 10.9299 (eqs. 3.29-3.30)
      seal_rubber_c1: -3.8431e+5 # [N/m] Appendix B: linear coefficient of eqs. 3.29-3.30
      seal_rubber_c0: 10.9299    # [N] Appendix B: constant of eqs. 3.29-3.30 (the 10.9 N contact offset)
      # -- friction (eqs. 3.11, 3.13) -----------------------------------------
      piston_friction: 22.4      # [N] Appendix B: b3 = 5 lbf ("based on random guess")
      poppet_friction: 22.4      # [N] Appendix B: b2 = 5 lbf ("based on random guess")
      friction_sharpness: 10.0   # [s/m] Appendix B listing: atan(10 f); the text of eqs. 3.11/3.13 says 100 (see docs/validation.md, both reproduce the thesis)
      # -- gas and lines -------------------------------------------------------
      atmospheric_pressure: 101325.35313383999  # [Pa] Appendix B: P0 = 14.696 psia
      gas_temperature: 295.37222222222226       # [K] Appendix B: T = 531.67 degR (72 degF lab)
      gas_constant: 286.98653779772184          # [J/(kg K)] Appendix B: Ru / Mair = 8.314 / 28.97 kJ/(kg K)
      speed_of_sound: 343.0      # [m/s] Appendix B: c_air at 20 degC, 1 atm
      air_viscosity: 1.8e-5      # [Pa s] Appendix B: mu (KMR appendix)
      delivery_volume: 0.00049161192  # [m^3] Appendix B: V21 = 30 in^3 delivery system volume (educated guess)
      supply_volume: 0.0049161192     # [m^3] Appendix B: V11 = 300 in^3 reservoir tank and line (educated guess)
      line_length: 5.0           # [m] Appendix B: l11 = l21 = 5 m (educated engineering assumption)
      line_diameter: 0.0112      # [m] Appendix B: ID11 = 0.0112 m, SAE J844 5/8 in tubing (used for both lines, as in the listing)
      # -- initial conditions (Appendix B, "Initial Conditions") --------------
      q10_initial: -0.002032     # [m] Appendix B: q10_0 = -0.08 in exhaust clearance at zero travel
      q15_initial: -9.13e-5      # [m] Appendix B: q15_0 = -9.13e-5 m inlet rubber compression
      q2_initial: 0.0            # [m | -0.01 .. 0.01] Appendix B: q2_0 = 0, graduation spring not compressed
      q5_initial: 0.0742442      # [m] Appendix B: q5_0 = (3.66 - 0.7370) in piston return spring compression
      q38_initial: 1.0381e-7     # [m^3] Appendix B: q38_0 = 1.0381e-7 m^3
      # -- regularisation (ours; tests show they move no published number) ----
      orifice_dp_transition: 50.0   # [Pa | 0 .. 5.0e+3] chosen: sqrt(|dp|) blended to laminar below 50 Pa (issue: 10-100 Pa changes < 0.01 psi)
      contact_width: 1.0e-6          # [m | 0 .. 1.0e-4] chosen: seat-contact forces and areas faded in over 1 um (C1 smoothstep)
      # -- unmodelled effects named by the thesis (ours; shipped values = off,
      #    the thesis numbers are unchanged; the gap diagnosis fits them) -----
      piston_stiction: 0.0           # [N | 0 .. 2.0e+3] chosen: 0 = off (thesis eq. 3.11 only); breakaway force of the balance-piston o-ring (Karnopp stick band, slides at stiction_coulomb_ratio of it), sec. 4.1 "static friction holds the balance piston in place"
      poppet_stiction: 0.0           # [N | 0 .. 2.0e+3] chosen: 0 = off (thesis eq. 3.13 Coulomb only); breakaway force of the poppet o-ring above it (sec. 5.2 stick/slip)
      stiction_coulomb_ratio: 0.5    # [- | 0 .. 1] chosen: sliding (Coulomb) level of the extra o-ring friction as a share of the breakaway force; rubber o-rings slide at about half their breakaway force (used only if a stiction > 0)
      stiction_viscous_velocity: 3.0e-3  # [m/s] chosen: the o-ring's viscous friction equals its breakaway force at 3 mm/s sliding (rubber seal friction grows with speed; damps the stick approach so where it sticks varies smoothly; used only if a stiction > 0)
      stick_velocity: 1.0e-3         # [m/s] chosen: Karnopp band, below 1 mm/s an o-ring is stuck; above the stepper's 0.6 mm/s piston velocity tolerance so sticking is resolved (used only if a stiction > 0)
      seal_leak_depth: 0.0           # [m | 0 .. 5.0e-3] chosen: 0 = off (perfect seal, eqs. 3.20/3.26); rubber compression below which a seat passes air, sec. 2.1 item 1 "fluid will begin to flow while the rubber sealing material is still in contact"
      exhaust_flow_coefficient: 1.0  # [-] chosen: 1 = eq. 3.26 as printed (no discharge coefficient); < 1 = a restricted exhaust (muffler), the gap benchmark's out-of-catalogue truth
      poppet_open_stop: 4.0e-3       # [m] chosen: the listing has no travel limit (on a pedal step its poppet flies 177 mm open); 4 mm lies above the 3.8 mm of a 0.4 in apply in 0.1 s and far above the 0.53 mm of the thesis experiments
      poppet_stop_stiffness: 1.0e+7  # [N/m] chosen: metal stop (and the floor at -inlet_rubber_height) holding the ~20 kN an instant 0.3 in pedal step puts through the graduation spring to 2 mm; a 3.8 kHz contact mode the L-stable stepper damps
      poppet_stop_damping: 5.8e+2    # [N s/m] chosen: 0.7 of critical damping of the 17.4 g poppet on the stop
      graduation_spring_damping: 4.0e+1  # [N s/m | 0 .. 4.0e+3] chosen: rubber loss of the graduation block (not in the thesis, whose undamped block lets a step release ring as a limit cycle, piston +-5.7 mm, for seconds): loss factor ~0.19 of NBR/neoprene, i.e. 0.094 of the 424 N s/m critical damping of the 157 g piston on the 286 kN/m block below its knee
      # -- finite reservoir (model variant finite_reservoir only; sec. 2.1 item 2, sec. 5.2) --
      reservoir_volume: 2.0e-2       # [m^3 | 1.0e-4 .. 1.0e+4] chosen: a 20 L truck service reservoir (FMVSS 121 S5.1.2 asks for at least 12x the combined service brake chamber volume)
      reservoir_recharge_time: 3.0e+1  # [s] chosen: a truck compressor refills a service reservoir in tens of seconds (governor cut-in to cut-out)
