"""``valve-emulators bench node``: what an idle valve node costs, beside its model's own compute.

Each valve node runs as its own process, exactly as ``ros2 run valve_emulators
<valve>_node`` starts it, idle (no command arrives, nothing subscribes to its
outputs; its watchdog holds the fail-safe inputs and the model still ticks at
its rate). Over ``--seconds`` the report gives, side by side from one run:

* the node process's CPU (``/proc/<pid>/stat``, user + system, % of one core);
* the floor: its model's own compute (the compiled ticks' time, from the
  node's ``/diagnostics`` ``model_cpu_percent``);
* the anchor: an empty rclpy node process (one 1 Hz timer, spinning), i.e. what
  ROS itself costs a process on this machine;
* the wake floor: a process running only the real-time loop's deadline sleep
  at the node's rate (:mod:`.stepper.floor`, no model, no ROS), i.e. what
  waking at every tick costs on this machine (a VM's timer wake-ups are not
  free: ~13 us of CPU each at 1 kHz on the development machine);
* what is left beside all three (process - model - wake floor - anchor);
* the same valve node as its own CAN endpoint (``can_interface:=virtual``:
  status frames every cycle, to nobody), its threads and resident memory.

Machines are shared: read the columns of one run together, not one number.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from .cli.common import non_negative_float, positive_float
from .models import create
from .rig.supervisor import executable

_WAKE_LOOP = """
import sys, time
from valve_emulators.stepper.floor import Floor
Floor(float(sys.argv[1])).start()
time.sleep(1e9)
"""

_EMPTY_NODE = """
import rclpy
rclpy.init()
node = rclpy.create_node("empty_anchor")
node.create_timer(1.0, lambda: None)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""

GOALS = {"brake_valve": 3.0, "epva": 12.0}


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _status(pid: int) -> tuple[int, float]:
    threads, rss = 0, 0.0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Threads:"):
            threads = int(line.split()[1])
        elif line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024.0
    return threads, rss


def measure(argv: list[str], seconds: float, warmup: float, node_name: str | None, monitor: object) -> dict:
    """CPU of one process over ``seconds`` after ``warmup``; with ``node_name``, its model's compute too."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120.0
        if node_name is not None:  # up: it reports
            while time.monotonic() < deadline and monitor.get(node_name).level >= 3:
                time.sleep(0.2)
        time.sleep(warmup)
        t0, c0 = time.monotonic(), _cpu_s(proc.pid)
        model: list[float] = []
        last = 0.0
        while time.monotonic() - t0 < seconds:
            time.sleep(0.5)
            if node_name is not None:
                st = monitor.get(node_name)
                if st.level < 3 and st.received > last and st.received > t0 + 0.5:
                    last = st.received
                    model.append(float(st.values.get("model_cpu_percent", "nan")))
        t1, c1 = time.monotonic(), _cpu_s(proc.pid)
        threads, rss = _status(proc.pid)
        return {"cpu": 100.0 * (c1 - c0) / (t1 - t0), "model": sum(model) / len(model) if model else float("nan"),
                "threads": threads, "rss_mb": rss}
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="valve-emulators bench node", description=__doc__.split("\n\n")[0])
    p.add_argument("--valves", default="brake_valve,epva", help="comma-separated valves")
    p.add_argument("--seconds", type=positive_float, default=20.0)
    p.add_argument("--warmup", type=non_negative_float, default=3.0)
    args = p.parse_args(argv)
    from .rig.status import DiagnosticsMonitor

    monitor = DiagnosticsMonitor(f"node_cost_{os.getpid()}")
    rows = []
    try:
        anchor = measure([sys.executable, "-c", _EMPTY_NODE], args.seconds, args.warmup, None, monitor)
        for valve in [v for v in args.valves.split(",") if v]:
            ns = f"/cost_{os.getpid()}"
            base = executable(f"{valve}_node") + ["--ros-args", "-r", f"__ns:={ns}"]
            name = f"{ns}/{valve}"
            rate = repr(create(valve).node_rate_hz)
            wake = measure([sys.executable, "-c", _WAKE_LOOP, rate], args.seconds, args.warmup, None, monitor)
            idle = measure(base, args.seconds, args.warmup, name, monitor)
            can = measure(base + ["-p", "can_interface:=virtual", "-p", "can_channel:=cost",
                                  "-p", f"can_instance:=/{valve}"], args.seconds, args.warmup, name, monitor)
            rows.append((valve, wake, idle, can))
    finally:
        monitor.close()
    print(f"idle node cost, {args.seconds:g} s each, one process per node ({os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f}); % of one core\n")
    print("| node | process CPU % | model compute % (floor) | deadline loop at its rate % (wake floor) "
          "| empty rclpy node % (anchor) | left beside them % | threads | RSS MB | goal |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| empty rclpy node | {anchor['cpu']:.2f} | - | - | {anchor['cpu']:.2f} | - | {anchor['threads']} | "
          f"{anchor['rss_mb']:.0f} | - |")
    missed = False
    for valve, wake, idle, can in rows:
        goal = GOALS.get(valve)
        ok = "-" if goal is None else f"<= {goal:g} %: {'met' if idle['cpu'] <= goal else 'missed'}"
        missed |= goal is not None and idle["cpu"] > goal
        for label, row, note in ((f"{valve}_node, topics only", idle, ok),
                                 (f"{valve}_node, own CAN endpoint (virtual, no ECU)", can, "-")):
            left = row["cpu"] - row["model"] - wake["cpu"] - anchor["cpu"]
            print(f"| {label} | {row['cpu']:.2f} | {row['model']:.2f} | {wake['cpu']:.2f} | {anchor['cpu']:.2f} | "
                  f"{left:.2f} | {row['threads']} | {row['rss_mb']:.0f} | {note} |")
    return 1 if missed else 0
