"""The fixed-rate stepper on the EPVA: accuracy at the node rate, sub-tick edges, hard cases.

Reference: ``SolveIvpStepper`` (Radau, rtol 1e-8, atol 1e-6 x scale) on test 5
of Table 1 (30 psig, 24 ms period, 30 % duty, 3 ms delay: the fastest cycle),
one cycle from rest. Measured (2 kHz, the node's rtol/atol): lift error
< 5 um over the cycle, max lift within 2 um, rise time within 0.08 ms (that is
the 0.5 ms tick sampling of the rise, not the integration).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.stepper.reference import SolveIvpStepper
from valve_emulators.valves.epva import validation as val


@pytest.fixture(scope="module")
def model():
    return create("epva")


@pytest.fixture(scope="module")
def reference(model):
    ex = val.Experiment.of(5)
    u0 = np.array([0.0, 0.0, ex.supply_pressure])
    rate = 20000.0
    st = SolveIvpStepper(model, rate, method="Radau", rtol=1e-8, atol_fraction=1e-6,
                         state=model.rest_state(u0), inputs=u0)
    t, y = val.simulate_ticks(st, ex, rate, n_cycles=1)
    assert st.failures == 0
    return t, y


def _metrics(t, y):
    return val.cycle_metrics(t, y[:, 0], y[:, 3], val.LEAD_IN, val.Experiment.of(5).period)


def test_node_rate_matches_a_tight_radau_reference(model, reference):
    tr, yr = reference
    rate = model.default_rate_hz
    ex = val.Experiment.of(5)
    u0 = np.array([0.0, 0.0, ex.supply_pressure])
    st = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0)
    t, y = val.simulate_ticks(st, ex, rate, n_cycles=1)
    assert st.stats().failed == 0 and st.stats().forced == 0
    lift_ref = np.interp(t, tr, yr[:, 0])
    assert np.max(np.abs(y[:, 0] - lift_ref)) < 2.0e-5  # 20 um (measured 4 um)
    m, mr = _metrics(t, y), _metrics(tr, yr)
    assert abs(m["max_lift"] - mr["max_lift"]) < 1.0e-5
    assert abs(m["rise_time"] - mr["rise_time"]) < 0.2e-3
    assert abs(m["seating_velocity"] - mr["seating_velocity"]) < 0.01
    p_ref = np.interp(t, tr, yr[:, 1])
    assert np.max(np.abs(y[:, 1] - p_ref)) < 5.0e3  # cylinder pressure within 5 kPa


@pytest.mark.parametrize("rate", [1000.0, 2000.0, 5000.0, 10000.0])
def test_lift_metrics_converge_with_the_tick_rate(model, reference, rate):
    """Rate study (the node default is 2 kHz): lift and rise agree with the reference
    at every rate; only the sampling of the rise limits it (0.1 ms at 2 kHz)."""
    mr = _metrics(*reference)
    t, y = val.simulate(model, 5, rate_hz=rate, n_cycles=1)
    m = _metrics(t, y)
    assert abs(m["max_lift"] - mr["max_lift"]) < 3.0e-5
    assert abs(m["rise_time"] - mr["rise_time"]) < (0.3e-3 if rate < 2000.0 else 0.12e-3)


def test_tick_by_tick_and_compiled_run_agree_bit_for_bit(model):
    ex = val.Experiment.of(6)
    rate = model.default_rate_hz
    u0 = np.array([0.0, 0.0, ex.supply_pressure])
    st = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0)
    t, y_tick = val.simulate_ticks(st, ex, rate, n_cycles=2)
    t2, y_run = val.simulate(model, ex, rate_hz=rate, n_cycles=2)
    assert np.array_equal(y_tick, y_run)


def test_solenoid_edges_inside_a_tick_land_at_their_exact_time(model):
    """Edges 0.23 ms into a 0.5 ms tick: the 2 kHz run splits the tick and opens the valve
    within 30 us of a 20 kHz run (edges on its own tick grid); rounding the edges to the 2 kHz grid
    instead shifts the whole lift profile by the rounding."""
    ex = val.Experiment.of(1)
    ps = ex.supply_pressure
    u0 = np.array([0.0, 0.0, ps])
    ev_t = np.array([0.01023, 0.01323, 0.04023, 0.04323])
    ev_u = np.array([[1.0, 0.0, ps], [1.0, 1.0, ps], [0.0, 1.0, ps], [0.0, 0.0, ps]])
    out = {}
    for rate, times in ((2000.0, ev_t), (20000.0, ev_t), (2000.0, np.round(ev_t * 2000.0) / 2000.0)):
        st = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0)
        y, _ = st.run(int(0.08 * rate), times, ev_u)
        t = (np.arange(len(y)) + 1.0) / rate
        out[(rate, times[0])] = val._first_crossing(t, y[:, 0], 1.0e-3)
    exact = out[(2000.0, ev_t[0])]
    fine = out[(20000.0, ev_t[0])]
    rounded = out[(2000.0, round(ev_t[0] * 2000.0) / 2000.0)]
    assert abs(exact - fine) < 30e-6  # measured 14 us (integration tolerance, not edge placement)
    assert abs(rounded - fine) > 0.15e-3


@pytest.mark.parametrize("case", ["chatter", "max_supply", "no_supply", "supply_steps", "half_command"])
def test_no_nan_and_no_failed_tick_on_hard_cases(model, case):
    rate = model.default_rate_hz
    rng = np.random.default_rng(7)
    p_lo, p_hi = model.inputs[2].minimum, model.inputs[2].maximum
    ps = {"max_supply": p_hi, "no_supply": p_lo}.get(case, val.P_ATM + 40.0 * val.PSI)
    u0 = np.array([0.0, 0.0, ps])
    st = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0)
    n = int(0.3 * rate)
    if case == "chatter":  # random edges, down to 0.1 ms apart
        times = np.sort(rng.uniform(0.0, 0.3, 400))
        inputs = np.column_stack([rng.integers(0, 2, 400), rng.integers(0, 2, 400), np.full(400, ps)])
    elif case == "supply_steps":  # supply jumping between its limits while cycling
        times = np.arange(0.0, 0.3, 0.0071)
        k = np.arange(len(times))
        inputs = np.column_stack([(k % 4) < 2, (k % 4) == 1, np.where(k % 3 == 0, p_hi, p_lo)]).astype(float)
    elif case == "half_command":  # PWM-average commands in between
        times = np.arange(0.0, 0.3, 0.013)
        inputs = np.column_stack([rng.uniform(0, 1, len(times)), rng.uniform(0, 1, len(times)),
                                  np.full(len(times), ps)])
    else:  # Table 1 timing at the supply limits
        ex = val.Experiment(0, ps, 0.024, 0.3, 0.005)
        times, inputs = val.solenoid_events(ex, 12)
    y, status = st.run(n, times, inputs.astype(float))
    assert np.all(np.isfinite(y))
    assert st.stats().failed == 0 and st.resets == 0
    # 100 psig drives the piston into its stroke stop at ~8 m/s: the stop holds within 0.5 mm
    assert np.all(y[:, 0] < model.value("actuator_stroke") + 5e-4)
    assert np.all(y[:, 1] > 0.0) and np.all(y[:, 2] >= 0.0)
    assert math.isfinite(float(np.max(np.abs(st.state))))
