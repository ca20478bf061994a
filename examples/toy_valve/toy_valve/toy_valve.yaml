# Direct-acting proportional pressure-reducing valve (examples/toy_valve: the example valve
# package of docs/adding-a-valve.md). A ROS 2 parameters file, every leaf "# [unit] source".
/**:
  ros__parameters:
    rate_hz: 1000.0              # [Hz] chosen: the spool mode (~160 Hz) resolved
    publish_rate_hz: 100.0       # [Hz] chosen
    input_timeout_s: 0.5         # [s] chosen
    physics:
      force_gain: 40.0           # [N/A] chosen: a small proportional solenoid (40 N at 1 A)
      spring_preload: 2.0        # [N] chosen: the spool cracks open at 50 mA
      spring_rate: 2.0e+4        # [N/m] chosen
      feedback_area: 2.0e-5      # [m^2] chosen: a 5 mm spool end (20 bar per amp)
      spool_mass: 0.02           # [kg] chosen
      spool_damping: 20.0        # [N s/m] chosen: damping ratio ~0.5 of the spool mode
      stroke: 1.0e-3             # [m] chosen
      port_width: 5.0e-3         # [m] chosen: metering edge width (area = width x travel)
      discharge_coefficient: 0.65  # [-] textbook sharp-edged orifice
      oil_density: 870.0         # [kg/m^3] mineral oil
      bulk_modulus: 1.4e+9       # [Pa] mineral oil, no air
      outlet_volume: 1.0e-3      # [m^3] chosen: outlet line with a 1 L accumulator (at 50 cm^3 the spool and the outlet pressure hum at ~3 kHz)
      load_conductance: 1.0e-11  # [m^3/(s Pa)] chosen: the load passes 0.6 L/min at 10 bar
      stop_stiffness: 1.0e+7     # [N/m] chosen: metal end stops
      stop_damping: 50.0         # [N s/m] chosen
      contact_width: 1.0e-6      # [m] chosen: regularisation, stop forces faded in over 1 um
      orifice_dp_transition: 1.0e+4  # [Pa] chosen: regularisation, laminar blend below 0.1 bar
      atmospheric_pressure: 101325.0  # [Pa] standard atmosphere
