"""Where a CAN status frame's CPU goes: the same sink hot (back to back) and cold (one every 10 ms).

Usage: .venv/bin/python tools/status_frame_cost.py

One brake-valve endpoint on python-can's virtual bus in this process
(`LocalRig`), its status-frame sink called directly (no real-time thread):
back to back, then once per 10 ms as the output thread calls it, beside two
floors measured the same way: a trivial Python function after a 10 ms sleep,
and the sleep itself. Prints CPU time per call (thread_time_ns).
"""

from __future__ import annotations

import time

import numpy as np

from valve_emulators.can.local import LocalRig


def _cold(fn, n: int = 300) -> float:
    samples = []
    for _ in range(n):
        time.sleep(0.01)
        a = time.thread_time_ns()
        fn()
        samples.append(time.thread_time_ns() - a)
    return float(np.median(samples)) / 1e3


def main() -> None:
    rig = LocalRig(namespaces=["/brake_valve"], channel=f"cost{time.monotonic_ns()}")
    rig.bridge.supervise()  # opens the bus; no threads run
    rt = rig.runtimes["/brake_valve"]
    sink = next(s for s in rt._sinks if s.name.startswith("CAN")).callback
    y = np.ones(len(rt.model.output_names()))
    n = 20000
    a = time.thread_time_ns()
    for i in range(n):
        sink(0.001 * i, y)
    hot = (time.thread_time_ns() - a) / n / 1e3
    cold = _cold(lambda: sink(0.0, y))
    trivial = _cold(lambda: sum(range(10)))
    s = []
    for _ in range(300):
        a = time.thread_time_ns()
        time.sleep(0.01)
        s.append(time.thread_time_ns() - a)
    sleep = float(np.median(s)) / 1e3
    print("CPU per call (median, us), this machine now:")
    print(f"  status frame sink, back to back:       {hot:8.1f}")
    print(f"  status frame sink, one per 10 ms:      {cold:8.1f}")
    print(f"  trivial Python function, one per 10 ms: {trivial:7.1f}")
    print(f"  time.sleep(0.01) itself:               {sleep:8.1f}")
    rig.bridge.stop()


if __name__ == "__main__":
    main()
