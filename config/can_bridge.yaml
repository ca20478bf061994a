# CAN bridge mapping: which valve instance (ROS namespace of a valve node)
# uses which frames of the DBC, at which CAN ID offset. Read by
# can_bridge_node (parameter mapping_file), `valve-emulators ecu` and
# `valve-emulators bench can`. Format: valve_emulators/can/mapping.py.
#
# A rig is only configuration. Two brake valves and four EHPVs:
#   instances:
#     - {namespace: /front_axle, valve: brake_valve}                 # 0x180 / 0x181
#     - {namespace: /rear_axle, valve: brake_valve, id_offset: 2}    # 0x182 / 0x183
#     - {namespace: /boom/pa, valve: ehpv}                           # 0x140 / 0x141
#     - {namespace: /boom/pb, valve: ehpv, id_offset: 2}             # 0x142 / 0x143
#     - {namespace: /boom/at, valve: ehpv, id_offset: 4}
#     - {namespace: /boom/bt, valve: ehpv, id_offset: 6}
# and start each valve node in its namespace:
#   brake_valve_node --ros-args -r __ns:=/front_axle
# J1939-style (29-bit) frames: a second actuator at destination/source
# address 0x91 offsets the command's destination byte and the status's
# source byte:
#     - {namespace: /cylinder_2/intake, valve: epva, id_offset: {command: 0x100, status: 0x1}}
#
# Bus load of the default rig below (8-byte frames, ~130 bit each with
# stuffing): servo 2 x 1 kHz, EPVA 2 x 500 Hz, EHPV and brake 4 x 100 Hz =
# 3400 frames/s, ~44 % of a 1 Mbit/s bus (too much for 500 kbit/s: lower the
# servo's rate there, e.g. status_cycle_s/command_cycle_s 0.002).

dbc: valve_emulators.dbc

defaults:
  command_timeout_s: 0.1   # no valid command this long: fail-safe command, status Fault = 1
  output_timeout_s: 0.5    # no valve output this long: status Stale = 1
  e2e: {profile: j1850}    # Counter (4 bit, mod 16) + Crc (CRC-8/SAE-J1850) in every frame

valves:
  brake_valve:
    command: BrakeValveCommand
    status: BrakeValveStatus
    fail_safe: {pedal_travel: 0.0}   # SIGNALS.md: pedal released
    bench: {input: pedal_travel, low: 0.0, high: 0.003, settle_s: 0.5}   # bench can: the step it times
  ehpv:
    command: EhpvCommand
    status: EhpvStatus
    fail_safe: {solenoid_current: 0.0}   # current 0, the valve closes
    bench: {input: port_a_pressure, low: 1.0e+6, high: 1.1e+6, settle_s: 0.3}
  servo_valve:
    command: ServoValveCommand
    status: ServoValveStatus
    fail_safe: {current: 0.0}   # current 0, spool centred
    bench: {input: current, low: 0.0, high: 0.002, settle_s: 0.1}
  epva:
    command: EpvaCommand
    status: EpvaStatus
    fail_safe: {solenoid_1: 0.0, solenoid_2: 0.0}   # both solenoids off
    bench: {input: solenoid_1, low: 0.0, high: 1.0, settle_s: 0.3}

# One of each valve, each in a namespace of its own (two valves at the root
# namespace would share topic names such as supply_pressure):
#   brake_valve_node --ros-args -r __ns:=/brake_valve
instances:
  - {namespace: /servo_valve, valve: servo_valve}
  - {namespace: /epva, valve: epva}
  - {namespace: /ehpv, valve: ehpv}
  - {namespace: /brake_valve, valve: brake_valve}
