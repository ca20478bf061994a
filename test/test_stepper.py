"""The shared fixed-rate stiff stepper: accuracy, determinism, bounded work, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from valve_emulators.jit import njit
from valve_emulators.models import create
from valve_emulators.models.base import Signal, StateVar, ValveModel
from valve_emulators.stepper import FAILED, FixedRateStepper
from valve_emulators.stepper.reference import SolveIvpStepper
from valve_emulators.valves.brake_valve.model import INCH, PSI
from valve_emulators.valves.brake_valve.validation import sine_input


@njit
def _vdp_rhs(t, x, u, p, dxdt):
    dxdt[0] = x[1]
    dxdt[1] = p[0] * (1.0 - x[0] * x[0]) * x[1] - x[0] + u[0]


@njit
def _vdp_out(t, x, u, p, y):
    y[0] = x[0]


@njit
def _lag_rhs(t, x, u, p, dxdt):
    dxdt[0] = (u[0] - x[0]) / p[0]


@njit
def _lag_out(t, x, u, p, y):
    y[0] = x[0]


class _Toy(ValveModel):
    """A model defined in code (no config file) for stepper tests."""

    def __init__(self, vector):  # noqa: D107
        self._vector = np.asarray(vector, dtype=np.float64)
        self.parameters = {}
        self._rest_cache = {}

    def initial_guess(self, u):
        return np.zeros(len(self.states))


class VanDerPol(_Toy):
    name = "vdp"
    inputs = (Signal("force", "-", "forcing", 0.0),)
    outputs = (Signal("x", "-", "position"),)
    states = (StateVar("x", "-", "", 1.0), StateVar("v", "-", "", 1.0))
    parameter_names = ("mu",)
    rhs = _vdp_rhs
    output = _vdp_out
    rtol = 1e-6
    atol_fraction = 1e-6


class FirstOrderLag(_Toy):
    name = "lag"
    inputs = (Signal("command", "-", "", 0.0),)
    outputs = (Signal("x", "-", ""),)
    states = (StateVar("x", "-", "", 1.0),)
    parameter_names = ("tau",)
    rhs = _lag_rhs
    output = _lag_out
    rtol = 1e-8
    atol_fraction = 1e-10


@pytest.mark.slow
def test_stiff_van_der_pol_matches_radau():
    """mu = 1000 relaxation oscillator: eigenvalues to -2000 1/s against a 10 ms tick."""
    model = VanDerPol([1000.0])
    st = FixedRateStepper(model, 100.0, state=np.array([2.0, 0.0]), rest_state=np.array([2.0, 0.0]))
    y, status = st.run(300)
    assert np.all(status == 0)
    ref = solve_ivp(lambda t, x: [x[1], 1000.0 * (1 - x[0] ** 2) * x[1] - x[0]], (0, 3.0), [2.0, 0.0],
                    method="Radau", rtol=1e-10, atol=1e-10, t_eval=np.arange(1, 301) * 0.01)
    assert np.abs(y[:, 0] - ref.y[0]).max() < 1e-4


@pytest.mark.slow
def test_an_input_edge_inside_a_tick_is_applied_at_its_time():
    """x' = (u - x)/tau, u steps 0 -> 1 at t = 0.3 ms inside a 1 ms tick: exact solution known."""
    tau = 2e-3
    model = FirstOrderLag([tau])
    st = FixedRateStepper(model, 1000.0, state=np.zeros(1), rest_state=np.zeros(1), inputs=np.zeros(1))
    st.tick(events=[(0.3e-3, np.array([1.0]))])
    exact = 1.0 - math.exp(-(1e-3 - 0.3e-3) / tau)
    assert abs(st.state[0] - exact) < 1e-7
    # the compiled loop splits ticks at the same place
    st2 = FixedRateStepper(model, 1000.0, state=np.zeros(1), rest_state=np.zeros(1), inputs=np.zeros(1))
    st2.run(1, np.array([0.3e-3]), np.array([[1.0]]))
    assert st2.state[0] == st.state[0]


@pytest.fixture(scope="module")
def brake():
    return create("brake_valve")


@pytest.mark.slow
def test_brake_valve_matches_a_tight_radau_reference_on_the_4_rad_s_experiment(brake):
    """Max delivery-pressure error < 0.1 psi over the ramp and the first full cycle (0-3 s).

    The reference is solve_ivp Radau, rtol 1e-8, restarted every tick with the
    same held inputs. Measured: 0.03 psi.
    """
    rate = brake.default_rate_hz
    t, u = sine_input(4.0, 3.0, rate, brake.default_inputs()[1])
    ours = FixedRateStepper(brake, rate, inputs=u[0])
    y, status = ours.run(len(t), t, u)
    assert np.all(status == 0)
    ref = SolveIvpStepper(brake, rate, method="Radau", rtol=1e-8, atol_fraction=brake.atol_fraction * 1e-4,
                          inputs=u[0])
    y_ref = np.empty(len(t))
    for k in range(len(t)):
        ref.tick(u[k])
        y_ref[k] = ref.outputs()[0]
    assert ref.failures == 0
    err_psi = np.abs(y[:, 0] - y_ref).max() / PSI
    assert (y_ref.max() - brake.value("atmospheric_pressure")) / PSI > 100.0  # the 110.7 psig peak is inside
    assert err_psi < 0.1, f"max error {err_psi:.4f} psi"


def test_same_inputs_same_outputs_bit_for_bit_in_node_and_batch_paths(brake):
    rate = brake.default_rate_hz
    t, u = sine_input(20.0, 1.5, rate, brake.default_inputs()[1])
    a = FixedRateStepper(brake, rate, inputs=u[0])
    ya, _ = a.run(len(t), t, u)
    b = FixedRateStepper(brake, rate, inputs=u[0])
    yb, _ = b.run(len(t), t, u)
    c = FixedRateStepper(brake, rate, inputs=u[0])
    yc = np.empty_like(ya)
    for k in range(len(t)):
        c.tick(u[k])
        yc[k] = c.outputs()
    assert np.array_equal(ya, yb)
    assert np.array_equal(ya, yc), "the node's tick-by-tick path must equal the compiled loop"


def test_work_per_tick_is_bounded_and_no_nan_escapes_under_abuse(brake):
    """Random full-range pedal slams and supply jumps every few ticks for 5 s."""
    rng = np.random.default_rng(7)
    rate = brake.default_rate_hz
    n = 5000
    st = FixedRateStepper(brake, rate, max_attempts=40)
    before = st.stats()
    worst = 0
    for k in range(n):
        if k % 7 == 0:
            u = np.array([rng.uniform(0.0, 0.015), rng.uniform(101325.0, 101325.0 + 200 * PSI)])
        s0 = st.stats()
        st.tick(u)
        s1 = st.stats()
        attempts = (s1.accepted - s0.accepted) + (s1.rejected - s0.rejected) + (s1.newton_failures - s0.newton_failures)
        worst = max(worst, attempts)
        assert np.all(np.isfinite(st.state))
        assert np.all(np.isfinite(st.outputs()))
    assert worst <= 40 + 2 * 4 + 1, "attempt cap exceeded"
    after = st.stats()
    assert after.accepted > before.accepted


def test_a_failed_tick_resets_to_the_rest_state_instead_of_returning_nan(brake):
    st = FixedRateStepper(brake, brake.default_rate_hz)
    rest = st.state.copy()
    st.x[:] = np.nan  # a state no solver can step from
    rc = st.tick(np.array([0.2 * INCH, brake.default_inputs()[1]]))
    assert rc == FAILED
    assert np.array_equal(st.state, rest)
    assert st.resets == 1


def test_a_split_just_before_a_tick_end_does_not_slow_the_next_tick(brake):
    """A sub-tick event 1e-6 ticks before the tick end leaves a tiny last piece; the next tick
    must start from the step size the error control had, not from that piece (it took 17
    sub-steps instead of 9 when the piece was carried over)."""
    rate = brake.default_rate_hz
    dt = 1.0 / rate
    u = brake.default_inputs()
    u[0] = 0.2 * 0.0254  # pedal applied: the valve moves, several sub-steps per tick

    def substeps_of_the_tick_after(split: bool) -> int:
        st = FixedRateStepper(brake, rate, inputs=u, state=brake.rest_state(brake.default_inputs()))
        for _ in range(6):  # the valve still moving: several sub-steps per tick
            st.tick(u)
        if split:  # the same inputs: a split, not an edge
            st.tick(events=[(st.time + dt * (1.0 - 1e-6), u.copy())])
        else:
            st.tick(u)
        before = st.stats().accepted
        st.tick(u)
        return st.stats().accepted - before

    plain, after_split = substeps_of_the_tick_after(False), substeps_of_the_tick_after(True)
    assert plain >= 2, "the scenario must need several sub-steps per tick"
    assert after_split <= plain + 1, (plain, after_split)
