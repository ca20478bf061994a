# The embedded default rig (`valve-emulators up`, `valve-emulators demo`,
# `valve-emulators bench soak`): a dual-circuit truck brake (two foot brake
# valves), an excavator boom and arm (two EHPVs), a press axis (servo valve)
# and an engine intake valve (EPVA), each valve node in its own process and
# namespace and each its own CAN endpoint (path: in_node: frames go straight
# into the model, status frames come from its real-time thread) on the frames
# of config/can_rig_default.yaml. Every valve's real-time thread asks for
# SCHED_FIFO priority 50 (its diagnostics say whether it got it: without
# CAP_SYS_NICE it runs SCHED_OTHER): it sleeps between ticks and computes a
# few microseconds per tick, and with it no other thread on the machine
# delays a tick. Format: valve_emulators/rig/config.py.
rig:
  name: default
  valves:
    - valve: brake_valve
      namespace: /truck/primary
      realtime_priority: 50
    - valve: brake_valve
      namespace: /truck/secondary
      realtime_priority: 50
    - valve: ehpv
      namespace: /excavator/boom
      realtime_priority: 50
    - valve: ehpv
      namespace: /excavator/arm
      realtime_priority: 50
    - valve: servo_valve
      namespace: /press/axis_1
      realtime_priority: 50
    - valve: epva
      namespace: /engine/intake_1
      realtime_priority: 50
  can:
    mapping: can_rig_default.yaml
    interface: auto      # SocketCAN vcan0 if it exists, else udp_loopback vcan0 (between processes, no kernel
                         # CAN), else the python-can virtual bus (in-process only: demo and bench then host
                         # the valve nodes and the ECU in one process)
    channel: vcan0
    path: in_node
  supervisor:
    max_restarts: 3
    restart_window_s: 60.0
    stop_timeout_s: 10.0
