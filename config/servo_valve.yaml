# Two-stage nozzle-flapper electro-hydraulic servo valve without feedback spring,
# Sadooghi, Seifi & Saadat Foumani, "Simulation and Experimental Validation of
# Flow-Current Characteristic of a Sample Hydraulic Servo Valve" (Scientia Iranica
# 2010; shared/seeds/001_857e802b57b3e780.txt). A ROS 2 parameters file:
#   servo_valve_node --ros-args --params-file config/servo_valve.yaml
# Every value is SI, pressures absolute. Every leaf ends with "# [unit] source".
# The paper gives B0, N, K_s, L, the pilot pressures, the nominal supply and the lap
# range; the rest of the geometry is not in the text and is chosen (plausible for a
# 5 L/min two-stage valve) or, for three main-stage values, calibrated to Table 1
# (valve_emulators.valves.servo_valve.validation.calibrate reproduces them).
/**:
  ros__parameters:
    rate_hz: 2000.0              # [Hz] chosen: 2 ticks per period of the ~1 kHz armature-flapper mode and 4 per spool time constant (2.2 ms); load flow equals the 5 kHz result (the L-stable stepper damps what the tick does not resolve). Measured in-process on this 2-core machine under load: 5 kHz held 97 % of its deadlines, 2 kHz 99 % (valve-emulators bench servo_valve; 5 kHz resolves the flapper ringing if a bench needs it)
    publish_rate_hz: 200.0       # [Hz] chosen: every 10th tick, ~3x the valve's ~70 Hz flow bandwidth (spool time constant 2.2 ms); 11 topics at 500 Hz cost the node ~10 % of a core
    input_timeout_s: 0.1         # [s] chosen: a servo valve drives a closed loop; 100 ms without a current command is a fault, fall back to 0 A (spool centred)
    physics:
      # -- torque motor, eqs. 1-20 ---------------------------------------------
      magnet_flux_density: 3.0e-1      # [T] paper: "magnetic flux density of the permanent magnets was measured to be 0.3 T" (air-gap flux at null, eq. 11 with i = x = 0)
      coil_turns: 2.5e+3               # [1] paper: "two parallel coils with 2500 turns" (N of eqs. 1-2; the coil current i is the input)
      relative_permeability: 1.0e+3    # [1] chosen: soft-iron pole pieces and armature (mu_r of eqs. 7-8); any mu_r >> 1 gives the same torque within 0.1 %
      air_gap: 3.5e-4                  # [m] chosen: equilibrium gap k (eqs. 7-8), typical torque-motor gap 0.25-0.5 mm; keeps the control MMF N i below 0.6 E at 35 mA
      pole_face_area: 2.3356666666666666e-5  # [m^2] chosen: A (eqs. 7-20) such that eq. 20 at x = 0 is T_t = 1.0 N m/A * i (Fig. 6 linear): 2 B0 A L_a N mu_r / ((mu_r + 1) k) = 1.0; a 4.8 mm square pole face
      armature_arm: 1.0e-2             # [m] chosen: L_a (eq. 20), pivot to pole-face centre; magnetic stiffness 4 A L_a^2 B0^2 / (mu0 k) = 1.91 N m/rad = 0.15 K_s
      # -- armature-flapper, eq. 18 --------------------------------------------
      flexure_stiffness: 1.286e+1      # [N m/rad] paper, Fig. 9: flexure-tube stiffness K_s = 12.86 N m/rad (measured)
      flapper_radius: 1.5e-2           # [m] chosen: r, pivot to nozzle axis (x_f = r theta_f); with K_t = 1 N m/A the flapper reaches 0.8 L at 35 mA
      armature_inertia: 3.0e-7         # [kg m^2] chosen: J of eq. 18 (the paper drops it, eq. 19): a 3 g, 25 mm armature (m l^2/12 = 1.6e-7) plus a 15 mm flapper and the flexure tube; with the net static stiffness 12.05 N m/rad (K_s - K_m + nozzle-force stiffness) the first stage resonates at 0.95 kHz (linearised), our assumption of a typical two-stage servo-valve torque-motor mode (order 1 kHz; the paper gives none): first-stage 63 % time 0.23 ms, spool 2.2 ms
      armature_damping: 1.5e-3         # [N m s/rad] chosen: c of eq. 18, damping ratio 0.42 of the linearised first-stage mode (armature in oil, squeeze film at the nozzles); no paper value; a current step overshoots the flapper by 37 % while the spool draws pilot flow
      # -- nozzles and pilot circuit, eqs. 21-29 --------------------------------
      nozzle_diameter: 5.0e-4          # [m] chosen: d_n (eqs. 21-24), typical 0.3-0.6 mm; the curtain pi d_n L is 0.48 of the bore area at null
      nozzle_face_diameter: 1.0e-3     # [m] chosen: d_e (eq. 23), nozzle tip face twice the bore
      null_gap: 6.0e-5                 # [m] paper: "the equilibrium distance is 0.06 mm" (L, nomenclature)
      nozzle_discharge_coefficient: 6.1e-1   # [1] chosen: C_d of the curtain and bore (eqs. 22-23, 27), sharp-edged value 0.61
      orifice_diameter: 3.289114879358774e-4 # [m] chosen: inlet orifice (eq. 26) with the same C_d as the nozzle area at null, so that at null each restriction takes half of the 38 bar of eq. 28 (control pressures 26 bar gauge); Figs. 12-13 (CFD) are not in the text
      orifice_discharge_coefficient: 6.1e-1  # [1] chosen: sharp-edged orifice
      pilot_supply_pressure: 4.601325e+6     # [Pa] paper: pilot supply 45 bar (4500 kPa), read as gauge: + 101325 Pa
      pilot_drain_pressure: 8.01325e+5       # [Pa] paper: drain 7 bar (700 kPa), read as gauge: 38 bar across the pilot circuit (eq. 28)
      oil_density: 8.5e+2              # [kg/m^3] chosen: mineral hydraulic oil (MIL-H-5606 / ISO VG 32: 850-870)
      bulk_modulus: 1.2e+9             # [Pa] chosen: effective bulk modulus of mineral oil with little entrained air (1.0-1.5 GPa)
      control_chamber_volume: 5.0e-8   # [m^3] chosen: V_0 per spool end (end chamber 3.5 mm x 2 mm plus drillings), 0.05 cm^3; sets the stiff pilot-pressure pole (-4.4e4 1/s) and the spool-on-oil mode (10.7 kHz), neither resolved by the tick
      # -- spool and main stage, eq. 30 ------------------------------------------
      spool_diameter: 3.5e-3           # [m] chosen: spool and end-chamber diameter (A_s = 9.6 mm^2); small-valve size
      spool_mass: 1.0e-3               # [kg] chosen: 3.5 mm x 15 mm steel spool with grooves (~1.1 g) plus a third of the centring springs
      spool_damping: 1.0e+0            # [N s/m] chosen: viscous shear in the spool clearance, mu pi d l / delta = 0.02 Pa s * pi * 3.5 mm * 15 mm / 4 um = 0.8; the pilot restrictions damp the spool far more (~100 N s/m)
      spool_spring_stiffness: 4.4654e+4 # [N/m] calibrated to Table 1 (flow gain): the paper's spool spring stiffness "is known" but not given
      spool_stroke: 6.0e-4             # [m] chosen: end caps at +-0.6 mm, beyond the fully uncovered slot (lap + slot length)
      lap: 7.5e-6                      # [m | -3.0e-4 .. 3.0e-4] paper eq. 30: 0.005 mm < l_p < 0.01 mm; the middle (overlapped; measured "about +0.01 mm")
      slot_width: 7.4788e-3            # [m] calibrated to Table 1 (saturation current): metering slot width w (area w P_o, "opening proportional to the spool movement")
      slot_length: 3.0e-4              # [m] chosen: axial slot length; port fully uncovered at P_o = 0.3 mm; lap = 2.5 % of it, a servo valve by the paper's 3 % rule
      port_passage_area: 1.5219e-6      # [m^2] calibrated to Table 1 (saturation flow): fixed passage of the unmetered service ports in series with each metering edge (Figs. 15-16)
      metering_discharge_coefficient: 6.1e-1  # [1] chosen: sharp-edged metering orifice (also on the passage)
      # -- stops (contact) --------------------------------------------------------
      flapper_stop_stiffness: 5.0e+6   # [N/m] chosen: flapper on a nozzle face (local steel contact); 0.5 N gives 0.1 um
      flapper_stop_damping: 1.0e+2     # [N s/m] chosen: ~0.6 of critical with the flapper's equivalent mass J/r^2
      spool_stop_stiffness: 1.0e+7     # [N/m] chosen: spool on an end cap
      spool_stop_damping: 1.0e+2       # [N s/m] chosen: ~0.5 of critical with the spool mass
      # -- regularisation (ours) --------------------------------------------------
      orifice_dp_transition: 1.0e+4    # [Pa] chosen: sqrt(|dp|) blended to laminar below 0.1 bar (0.26 % of the 38 bar pilot span)
      contact_width: 1.0e-7            # [m] chosen: stop forces faded in over 0.1 um
      # -- unmodelled in the paper, neutral as shipped (the gap diagnosis' catalogue, docs/gap.md) --
      line_loss_coefficient: 0.0e+0    # [Pa s^2/m^6 | 0 .. 1.0e+16] paper: "pressure drop due to these elements as well as the friction in pipes" (not modelled): 0 (off); > 0 = a loss k Q_L |Q_L| in each service line A and B, taken off the metering edges' drops (eqs. 27-29: drops in series add)
      oil_viscosity: 2.0e-2            # [Pa s] chosen: mineral oil at the test temperature (the 0.02 Pa s of spool_damping), the viscosity the discharge coefficients hold for; the gap diagnosis' temperature effect changes it
      discharge_reference_viscosity: 2.0e-2  # [Pa s] chosen: = oil_viscosity, the viscosity at which orifice/nozzle_discharge_coefficient hold; away from it the pilot restrictions' C_d follow Lichtarowicz 1/C_d = 1/C_du + K/Re (physics/orifice.py viscous_discharge_factor); equal as shipped: no effect
      orifice_reynolds_constant: 4.25e+1     # [1] chosen: Lichtarowicz et al. 1965, K = 20 (1 + 2.25 l/d) with l/d = 0.5 for the inlet orifice (chosen length); Re ~ 900 at null: C_d changes by ~4 % per doubling of the viscosity
      nozzle_reynolds_constant: 1.14e+2      # [1] chosen: the same form for the nozzle curtain, l = rim width (d_e - d_n)/2 = 0.25 mm over the hydraulic diameter 2 L = 0.12 mm (l/d = 2.1), an extrapolation of the long-orifice law to the curtain
