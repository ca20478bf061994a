"""Supervision thread wakes/s and CPU of one in-process brake-valve CAN endpoint, with and without an ECU.

Usage: .venv/bin/python tools/supervision_wakes.py [SECONDS]

A `LocalRig` (the brake valve runtime and its CAN endpoint) on python-can's
virtual bus in this process, first driven by the `EcuEmulator` at the DBC
command cycle, then with no ECU (the endpoint in fail-safe); the endpoint's
supervision thread is read from /proc/self/task/<tid> (CPU, voluntary
context switches = wakes) over SECONDS (default 8).
"""

from __future__ import annotations

import os
import sys
import threading
import time

import can

from valve_emulators.can.ecu import EcuEmulator
from valve_emulators.can.local import LocalRig


def _snap(tid: int) -> tuple[float, int]:
    stat = open(f"/proc/self/task/{tid}/stat").read().rsplit(")", 1)[1].split()
    status = open(f"/proc/self/task/{tid}/status").read()
    cpu = (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")
    return cpu, int(status.split("voluntary_ctxt_switches:")[1].split()[0])


def main() -> None:
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
    channel = f"wakes{os.getpid()}"
    for ecu_on in (True, False):
        with LocalRig(namespaces=["/brake_valve"], channel=channel) as rig:
            bus = can.Bus(interface="virtual", channel=channel)
            ecu = EcuEmulator(bus, rig.config)
            if ecu_on:
                ecu.set("/brake_valve", pedal_travel=0.004)
                ecu.start()
            time.sleep(2.0)
            thread = next(t for t in threading.enumerate() if t.name == "can-bridge-supervision")
            a, t0 = _snap(thread.native_id), time.monotonic()
            time.sleep(secs)
            b, dt = _snap(thread.native_id), time.monotonic() - t0
            label = "ECU at its cycle" if ecu_on else "no ECU (fail-safe)"
            print(f"{label}: supervision thread {100 * (b[0] - a[0]) / dt:.2f} % CPU, {(b[1] - a[1]) / dt:.0f} "
                  f"wakes/s, command timeouts {rig.bridge.counters()['timeouts']}")
            if ecu_on:
                ecu.stop()
            ecu.close()
            bus.shutdown()


if __name__ == "__main__":
    main()
