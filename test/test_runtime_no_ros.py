"""ValveRuntime drives the brake valve in a process that never imports rclpy (or any other ROS package).

The runtime is the core a ROS node wraps; this runs it alone in a fresh interpreter, steps the pedal
and releases it, and checks the delivery pressure follows (apply: it rises, release: it falls) and
that no ROS module was ever looked for. Waits are on the outputs with generous bounds (a cold numba
cache compiles first), so a slow machine makes the test slower, not failed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent('''
    import json, sys, time

    ROS = {"rclpy", "rcl_interfaces", "rosidl_runtime_py", "std_msgs", "diagnostic_msgs", "rosbag2_py"}
    looked_for = []

    class Watch:  # records every import of a ROS package, whether or not it would succeed
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ROS:
                looked_for.append(name)
            return None

    sys.meta_path.insert(0, Watch())

    from valve_emulators.models import create
    from valve_emulators.runtime import ValveRuntime

    INCH = 0.0254
    model = create("brake_valve")
    runtime = ValveRuntime(model, rate_hz=model.default_rate_hz, publish_rate_hz=10.0, input_timeout_s=1.0)
    result = {"stage": "start"}

    def wait(travel, done, bound):
        """Command `travel` every 20 ms (the watchdog stays fed) until done(pressure) or `bound` s."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < bound:
            rejected = runtime.submit("pedal_travel", travel)
            if rejected:
                raise SystemExit(f"pedal_travel {travel} rejected: {rejected}")
            p = runtime.outputs()["delivery_pressure"]
            if done(p):
                return p, time.monotonic() - t0
            time.sleep(0.02)
        return runtime.outputs()["delivery_pressure"], None

    runtime.start()
    try:
        t0 = time.monotonic()
        while runtime.ticks == 0 and time.monotonic() - t0 < 600.0:
            time.sleep(0.05)
        result["ticking"] = runtime.ticks > 0
        rest = runtime.outputs()["delivery_pressure"]
        result["rest"] = rest
        result["applied"], result["apply_s"] = wait(0.2 * INCH, lambda p: p > rest + 5e4, 120.0)
        applied = result["applied"]
        result["released"], result["release_s"] = wait(0.0, lambda p: p < applied - 5e4, 120.0)
        result["ticks"] = runtime.ticks
    finally:
        runtime.stop()
    result["looked_for"] = sorted(set(looked_for))
    result["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in ROS)
    print(json.dumps(result))
''')


def test_the_runtime_steps_the_brake_valve_without_ros():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, f"the runtime script failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["ticking"], "the runtime's real-time thread never ticked (in 600 s)"
    assert r["apply_s"] is not None, \
        f"a 0.2 in pedal step did not raise the delivery pressure by 0.5 bar in 120 s: {r['rest']:.0f} Pa at rest, " \
        f"{r['applied']:.0f} Pa after"
    assert r["release_s"] is not None, \
        f"releasing the pedal did not lower the delivery pressure by 0.5 bar in 120 s: {r['applied']:.0f} Pa " \
        f"applied, {r['released']:.0f} Pa after"
    assert not r["looked_for"], f"the runtime (or what it imports) looked for ROS packages: {r['looked_for']}"
    assert not r["loaded"], f"ROS modules were loaded: {r['loaded']}"
