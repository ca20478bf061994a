"""ValveRuntime.reset_to_rest: back to the state a fresh runtime starts in, applied by the real-time thread."""

from __future__ import annotations

import time

import numpy as np

from valve_emulators.models import create
from valve_emulators.runtime import ValveRuntime

INCH = 0.0254


def hold(runtime: ValveRuntime, travel: float, seconds: float) -> float:
    """Command ``travel`` every 20 ms (the watchdog stays fed); the delivery pressure at the end."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        assert runtime.submit("pedal_travel", travel) is None
        time.sleep(0.02)
    return runtime.outputs()["delivery_pressure"]


def test_reset_to_rest_restores_inputs_state_and_watchdog_and_drops_queued_inputs():
    model = create("brake_valve")
    runtime = ValveRuntime(model, rate_hz=1000.0, publish_rate_hz=100.0, input_timeout_s=0.2)
    fresh_state = runtime.stepper.state.copy()
    fresh_outputs = runtime.stepper.outputs()
    i_p = model.output_names().index("delivery_pressure")
    runtime.start()
    try:
        applied = hold(runtime, 0.2 * INCH, 1.0)
        assert applied - fresh_outputs[i_p] > 5e4, "the pedal step did not apply the brake"
        # an input received "later" stays queued in the ring until its tick: the reset must drop it
        assert runtime.submit("pedal_travel", 0.3 * INCH, time.monotonic() + 30.0) is None
        assert runtime.inbox.pending() == 1
        time.sleep(0.3)  # no command for longer than input_timeout_s
        assert runtime.watchdog_tripped
        t_before = runtime.model_time()
        t_reset = runtime.reset_to_rest()
        assert t_reset >= t_before
        assert runtime.inbox.pending() == 0
        assert not runtime.watchdog_tripped
        assert np.array_equal(runtime.u_commanded, model.default_inputs())
        time.sleep(0.05)
        y = runtime.outputs()
        assert abs(y["delivery_pressure"] - fresh_outputs[i_p]) < 50.0, \
            f"delivery pressure {y['delivery_pressure']:.1f} Pa after the reset, {fresh_outputs[i_p]:.1f} Pa at rest"
        assert runtime.model_time() > t_reset  # model time goes on
        assert runtime.rest_resets == 1 and runtime.diagnostics().values["rest_resets"] == "1"
        # a command sent before the reset that reaches the runtime after it (a loaded node's executor takes
        # the reset service before a queued command): stale, dropped and counted, the valve stays at rest
        t_sent = time.monotonic() - 0.5
        assert runtime.submit("pedal_travel", 0.2 * INCH, t_sent) is None
        assert runtime.inbox.pending() == 0 and runtime.stale_inputs == 1
        assert runtime.diagnostics().values["stale_inputs"] == "1"
        time.sleep(0.05)
        assert np.array_equal(runtime.u_commanded, model.default_inputs())
        assert abs(runtime.outputs()["delivery_pressure"] - fresh_outputs[i_p]) < 50.0
        # inputs after the reset are applied as usual, and from rest they settle where they did before
        again = hold(runtime, 0.2 * INCH, 1.0)
        assert abs(again - applied) < 0.01 * (applied - fresh_outputs[i_p]), (again, applied)
    finally:
        runtime.stop()
    # stopped: applied in the calling thread
    runtime.reset_to_rest()
    assert np.allclose(runtime.stepper.state, fresh_state, rtol=0, atol=1e-12)
