# Electropneumatic valve actuator (EPVA) with hydraulic latch and damper: Ma, Zhu, Schock,
# "A Dynamic Model of an Electropneumatic Valve Actuator for Internal Combustion Engines",
# J. Dyn. Sys. Meas. Control 132 (2010) 021007 (shared/seeds/002_171fe15b6b451681.txt).
# A ROS 2 parameters file:  epva_node --ros-args --params-file config/epva.yaml
# Every value is SI. Every leaf ends with "# [unit] source".
#
# The paper gives the equations (1-52) and the test matrix (Table 1) but no dimension,
# mass or coefficient. Everything below is chosen for an intake valve of the Ford 4.6 l
# four-valve V8 head of sec. 4.1 and says why. Calibration (after the plausible first
# choice missed sec. 4.2's numbers, see valve_emulators/valves/epva/model.py "Calibration"):
#   valve_spring_rate 20 -> 10 N/mm, valve_spring_preload 7.5 -> 17 mm (150 -> 170 N),
#   cd_inlet 0.8 -> 0.5, cylinder_dead_length 1 -> 2 mm, piston_damping 20 -> 30 N s/m,
#   and the solenoid/spool set (b = 10 N/A^2, K_s = 1 N/mm, 24 V clamp) for a 2.9 ms
#   activation and 1.2 ms release delay.
/**:
  ros__parameters:
    rate_hz: 2.0e+3              # [Hz] chosen: 10 ticks per 5 ms rise; lift within 27 um over a cycle and rise time within 0.08 ms of a Radau rtol 1e-8 reference (tests 2, 5; test_epva_stepper)
    publish_rate_hz: 1.0e+3      # [Hz] chosen: 5 samples per 5 ms rise on the topics
    input_timeout_s: 1.0e-1      # [s] chosen: one 1200 rpm cycle (100 ms, Table 1); then both solenoids off and the valve seats through the damper
    physics:
      # -- actuator piston and valve train (eqs. 21-24) -------------------------------
      piston_radius: 2.0e-2          # [m] chosen: 40 mm bore, 254 N at 30 psig: 1.5x the seated spring load
      oil_bore_radius: 4.002e-3      # [m] chosen: cap radius + 2 um radial clearance (A_oil of eq. 31; A_p = pi (r_p^2 - r_oil^2), eq. 21)
      cap_radius: 4.0e-3             # [m] chosen: 8 mm latch plunger (A_cap of eqs. 21, 25-30)
      cylinder_dead_length: 2.0e-3   # [m] chosen/calibrated: clearance + port volume as 2 mm of bore (eq. 18 is singular at y = 0)
      piston_mass: 2.5e-2            # [kg] chosen: aluminium piston, 40 mm x ~8 mm
      valve_mass: 4.5e-2             # [kg] chosen: steel intake valve, ~37 mm head, 6-7 mm stem, of a 4-valve V8
      valve_spring_mass: 4.0e-2      # [kg] chosen: valve spring; one third of it moves with the valve (eq. 21)
      cap_mass: 1.0e-2               # [kg] chosen: retainer, keepers and latch cap
      piston_damping: 3.0e+1         # [N s/m] chosen/calibrated: C_f of eq. 21, viscous equivalent of seal and guide friction
      valve_spring_rate: 1.0e+4      # [N/m] calibrated: K_p of eq. 21, 10 N/mm; a cam-engine rate (20 N/mm, 150 N) saturates the lift (5.2/6.5 mm at 3/5 ms delay; sec. 4.2: 3.8/6.0)
      valve_spring_preload: 1.7e-2   # [m] calibrated: delta_p of eq. 21, 170 N seated (67 % of the 30 psig piston force)
      seat_stiffness: 2.0e+7         # [N/m] chosen: valve on its seat insert, 8 um under the preload
      seat_damping: 2.0e+3           # [N s/m] chosen: ~0.7 of critical for the seat contact
      actuator_stroke: 1.2e-2        # [m] chosen: end stop beyond the largest lift of the test matrix (9.8 mm, 40 psig, 5 ms)
      # -- air (eqs. 1-20, 34-48) --------------------------------------------------------
      atmospheric_pressure: 1.01325e+5  # [Pa] chosen: standard atmosphere; the manifold is near atmospheric (sec. 4.1)
      supply_temperature: 2.95e+2    # [K] sec. 3.1: T_in = T_atm = 295 K
      gas_constant: 2.87e+2          # [J/(kg K)] air, R = 8.314 / 0.02897 (eq. 5)
      heat_capacity_ratio: 1.4e+0    # [1] air, k = C_p / C_v (eqs. 8, 17)
      critical_pressure_ratio: 5.3e-1   # [1] eqs. 8-9, 12-13, 39-40, 44-45: choked below 0.53
      choked_flow_coefficient: 5.8e-1   # [1] eqs. 9, 13, 40, 45: gamma = 0.58 when choked
      alpha_p: 9.0e-1                # [1] eq. 18: heat-loss factor on the piston work, "between 0 and 1" (chosen: 10 % loss)
      alpha_L: 1.0e+0                # [1] eq. 46: heat-loss factor of the outlet chamber (chosen: adiabatic, its gas lives for ms)
      cd_inlet: 5.0e-1               # [1] eq. 18 C_din; calibrated (0.8 first): the charge must be flow-limited for lift to follow the delay
      cd_outlet: 8.0e-1              # [1] eq. 18 C_dout, cylinder to outlet chamber (chosen)
      cd_outlet_port: 7.0e-1         # [1] eq. 46 C_doutL, outlet curtain to atmosphere (chosen)
      gas_dp_transition: 1.0e+2      # [Pa | 0 .. 1.0e+4] chosen: regularisation, gas law blended to laminar below 100 Pa (physics/gas.py)
      # -- port valves (eqs. 32-50) -----------------------------------------------------
      port_inner_radius: 2.5e-3      # [m] chosen: r1 of eqs. 10, 33, 43, 50: 5 mm port
      port_outer_radius: 3.5e-3      # [m] chosen: r2 of eqs. 14, 32, 34, 49: 7 mm cup (closing force 4 N at 30 psig)
      inlet_valve_mass: 3.0e-3       # [kg] chosen: m_cR of eq. 32, small steel poppet
      inlet_valve_damping: 2.0e+0    # [N s/m] chosen: C_cR of eq. 32
      inlet_valve_spring_rate: 2.0e+3   # [N/m] chosen: K_cR of eq. 32, fully open on 30 psig
      inlet_valve_travel: 1.0e-3     # [m] chosen: w_max of eq. 32
      outlet_valve_mass: 3.0e-3      # [kg] chosen: m_cL of eq. 49
      outlet_valve_damping: 2.0e+0   # [N s/m] chosen: C_cL of eq. 49
      outlet_valve_spring_rate: 2.0e+3  # [N/m] chosen: K_cL of eq. 49
      outlet_valve_travel: 1.0e-3    # [m] chosen: z_max of eq. 49
      outlet_chamber_dead_length: 2.0e-3  # [m] chosen: outlet chamber passage volume as 2 mm of the r2 bore (eq. 46 is singular at z = 0)
      port_stop_stiffness: 2.0e+5    # [N/m] chosen: port valve travel stops, 20 um under the 4 N closing force
      port_stop_damping: 7.0e+1      # [N s/m] chosen: 1.4 of critical: the poppets do not bounce (a bounce re-opens the inlet and moves the lift 0.3 mm)
      inlet_area_width: 1.0e-5       # [m | 0 .. 1.0e-3] chosen: regularisation, eq. 10's step of A_in faded in over 10 um of w
      # -- hydraulic latch and damper (eqs. 25-31) ------------------------------------------
      oil_density: 8.7e+2            # [kg/m^3] engine oil at ~40 C (rho_oil of eqs. 25-30)
      oil_exponent: 2.0e+2           # [1] c of eq. 27 (P V^c = const, "c large enough"): bulk modulus c P, 200 MPa at 1 MPa (aerated oil)
      oil_dead_length: 5.0e-3        # [m] chosen: oil passage volume as 5 mm of the cap bore (eq. 28 is singular at y = 0)
      cap_clearance: 2.0e-6          # [m] chosen: radial clearance cap/bore, A_oil - A_cap of eq. 31 (0.05 mm^2)
      damper_engage_lift: 1.0e-3     # [m] sec. 4.2: p1 of eq. 31, the damper engages "roughly 1 mm away from its seat"
      damper_passage_radius: 1.4e-4  # [m] chosen: r_pass of eq. 31, for a ~0.14 m/s final approach
      damper_blend_width: 1.0e-4     # [m | 0 .. 1.0e-2] chosen: regularisation, eq. 31's switch at p1 blended over 0.1 mm
      cd_oil_in: 7.0e-1              # [1] eq. 25 C_doilin (chosen)
      cd_oil_out: 7.0e-1             # [1] eq. 29 C_doilout (chosen)
      check_valve_area: 1.5e-5       # [m^2] chosen: 4.4 mm check valve parallel to the on/off valve (Fig. 1)
      check_valve_dp: 2.0e+4         # [Pa | 0 .. 2.0e+6] chosen: regularisation, check valve opens over 0.2 bar of reverse pressure difference
      latch_valve_area: 1.5e-5       # [m^2] chosen: on/off valve open area
      latch_valve_solenoid: 1.0e+0   # [1] secs. 2.1, 3.2: the on/off valve that traps the oil follows solenoid 1 (2.0: sec. 2.2's "S2")
      oil_dp_transition: 1.0e+3      # [Pa | 0 .. 1.0e+5] chosen: regularisation, oil orifice blended to laminar below 1 kPa (physics/orifice.py)
      # -- spool valves (eq. 51) and solenoids (eq. 52) ------------------------------------
      spool_mass: 5.0e-3             # [kg] chosen: m_spool of eq. 51, spool plus armature of a small push-pull solenoid
      spool_damping: 1.0e+0          # [N s/m] chosen: C_s of eq. 51
      spool_spring_rate: 1.0e+3      # [N/m] chosen: K_s of eq. 51
      spool_spring_preload: 4.0e-3   # [m] chosen: delta_s of eq. 51, 4 N return force
      spool_stroke: 1.0e-3           # [m] chosen: x0 of eq. 51
      spool_switch_position: 5.0e-4  # [m] chosen: the spool lands switch the ports at mid stroke
      spool_switch_width: 3.0e-4     # [m | 0 .. 3.0e-2] chosen: the ports change over across 0.3 mm of spool travel
      spool_stop_stiffness: 1.0e+5   # [N/m] chosen: spool end stops
      spool_stop_damping: 2.0e+1     # [N s/m] chosen: ~0.5 of critical for the spool stops
      coil_resistance: 1.2e+1        # [ohm] chosen: 12 V / 1 A small push-pull solenoid (STP2416-015, sec. 4.1)
      coil_inductance: 1.44e-2       # [H] chosen: L/R = 1.2 ms; with b, K_s, delta_s: 2.9 ms from the edge to the ports switching (sec. 3.2: "about 2-3 ms")
      drive_voltage: 1.2e+1          # [V] chosen: 12 V supply of the low-side switch (sec. 4.1)
      clamp_voltage: 2.4e+1          # [V] chosen: active (zener) clamp of the low-side IGBT at turn-off; the spool returns 1.2 ms after the edge
      clamp_current: 1.0e-2          # [A | 0 .. 1.0] chosen: regularisation, the clamp fades out below 10 mA
      solenoid_force_b: 1.0e+1       # [N/A^2] chosen: b of eq. 52, 10 N at 1 A
      solenoid_force_a: 5.0e-3       # [m] chosen: a of eq. 52, force falls 17 % over the stroke
      contact_width: 1.0e-6          # [m | 0 .. 1.0e-4] chosen: regularisation, every end stop faded in over 1 um (physics/contact.py)
