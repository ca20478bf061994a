"""The fixed-rate stepper on the servo valve: accuracy at the node rate, robustness, fail-safe."""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.params import ParameterFile, config_dir
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.stepper.reference import SolveIvpStepper
from valve_emulators.valves.servo_valve import validation as v


@pytest.fixture(scope="module")
def model():
    return create("servo_valve")


def test_node_rate_matches_the_parameter_file(model):
    pf = ParameterFile.load(config_dir() / "servo_valve.yaml")
    assert pf.node["rate_hz"].value == model.default_rate_hz


def test_node_rate_matches_tight_radau_reference(model):
    """Steps 0 -> 10 -> -30 -> 5 mA, 60 ms at the node rate, against Radau rtol 1e-8 tick by tick.

    Measured: load flow within 0.16 %, spool 0.10 %, flapper 0.54 %, pilot dp 0.04 %
    of their scales (5 L/min, 0.3 mm, L = 0.06 mm, 38 bar).
    """
    rate = model.default_rate_hz
    n = int(0.06 * rate)
    t = np.arange(n) / rate
    cur = np.where(t < 0.005, 0.0, np.where(t < 0.025, 10e-3, np.where(t < 0.045, -30e-3, 5e-3)))
    u = model.default_inputs()
    x0 = model.steady_state(u)
    fast = FixedRateStepper(model, rate, state=x0, inputs=u)
    ref = SolveIvpStepper(model, rate, method="Radau", rtol=1e-8, atol_fraction=1e-6, state=x0, inputs=u)
    ya, yb = [], []
    for k in range(n):
        u[0] = cur[k]
        assert fast.tick(u) == 0
        ref.tick(u)
        ya.append(fast.outputs())
        yb.append(ref.outputs())
    ya, yb = np.array(ya), np.array(yb)
    names = model.output_names()
    scales = {"load_flow": 5.0 * v.LPM, "spool_position": 3e-4, "flapper_position": 6e-5,
              "control_pressure_difference": 38e5}
    for name, scale in scales.items():
        j = names.index(name)
        assert np.max(np.abs(ya[:, j] - yb[:, j])) <= 0.01 * scale, name
    assert fast.stats().accepted <= 1.5 * n  # few sub-steps per tick


def test_first_stage_is_much_faster_than_the_spool(model):
    """Current step 0 -> 10 mA: flapper 63 % time ~0.23 ms, spool ~2.2 ms (no paper numbers: steady-state paper)."""
    r = v.step_response(model, 10e-3)
    assert r["flapper_time_constant"] < 0.2 * r["spool_time_constant"]
    assert r["spool_overshoot"] < 0.01


def test_no_nan_on_hard_input_sequences(model):
    """Random inputs over their whole ranges every 10 ms, +-50 mA jumps: no NaN, no failed tick."""
    rate = model.default_rate_hz
    st = FixedRateStepper(model, rate)
    rng = np.random.default_rng(7)
    lo = np.array([s.minimum for s in model.inputs])
    hi = np.array([s.maximum for s in model.inputs])
    u = model.default_inputs()
    worst = 0
    for k in range(4000):
        if k % 50 == 0:
            u = lo + (hi - lo) * rng.random(len(lo))
            if rng.random() < 0.3:
                u[0] = rng.choice([-0.05, 0.05])
        worst = max(worst, st.tick(u))
        y = st.outputs()
        assert np.all(np.isfinite(y))
    assert worst == 0
    assert st.stats().failed == 0
    # the flapper never passes through a nozzle, the spool never through an end cap
    assert abs(y[2]) <= 1.01 * model.value("null_gap")
    assert abs(y[1]) <= 1.01 * model.value("spool_stroke")


def test_fail_safe_centres_the_spool(model):
    """Watchdog fallback current 0: from full flow, the spool re-enters the lap and the flow stops."""
    assert model.fail_safe == {"current": 0.0}
    rate = model.default_rate_hz
    u = v.nominal_inputs(model, 30e-3)
    st = FixedRateStepper(model, rate, state=model.steady_state(u), inputs=u)
    u_safe = model.fail_safe_inputs(u)
    for _ in range(int(0.05 * rate)):
        st.tick(u_safe)
    y = st.outputs()
    names = model.output_names()
    assert abs(y[names.index("spool_position")]) < model.value("lap")
    assert y[names.index("load_flow")] == 0.0
