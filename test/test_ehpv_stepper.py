"""The shared stepper holds the stiff EHPV (689 MPa on small volumes) at the node rate."""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.stepper.reference import SolveIvpStepper
from valve_emulators.valves.ehpv import validation as ev
from valve_emulators.valves.ehpv.model import RATED_KV

U_MAX = 1.6


@pytest.fixture(scope="module")
def model():
    return create("ehpv")


def _drive(stepper, profile):
    ys = []
    for u in profile:
        stepper.tick(u)
        ys.append(stepper.outputs())
    return np.array(ys)


def test_node_rate_matches_a_tight_radau_reference_on_a_step(model):
    """Step 0 -> 994 mA at 2 MPa: K_v within 0.2 % of the rated K_v of a Radau rtol=1e-8 run."""
    u0 = model.default_inputs()
    u0[1], u0[2] = ev.port_pressures(2.0e6, 1)
    u1 = u0.copy()
    u1[0] = 0.994
    profile = [u0] * 10 + [u1] * 150
    rest = model.rest_state(u0)
    fast = FixedRateStepper(model, model.default_rate_hz, state=rest, inputs=u0)
    ref = SolveIvpStepper(model, model.default_rate_hz, method="Radau", rtol=1e-8, atol_fraction=1e-3,
                          state=rest, inputs=u0)
    yf = _drive(fast, profile)
    yr = _drive(ref, profile)
    assert ref.failures == 0
    assert np.max(np.abs(yf[:, 1] - yr[:, 1])) < 0.002 * RATED_KV  # measured 0.02 %
    assert np.max(np.abs(yf[:, 2] - yr[:, 2])) < 0.02e6   # P_p within 0.02 MPa (sensors: 0.05 MPa, sec. 6)
    assert np.max(np.abs(yf[:, 3] - yr[:, 3])) < 10e-6    # poppet within 10 um
    assert fast.stats().failed == 0


def test_no_nan_and_no_failed_tick_on_hard_cases(model):
    """Current slams, 30 MPa both ways, vacuum, dP swept through zero tick by tick."""
    st = FixedRateStepper(model, model.default_rate_hz)
    rng = np.random.default_rng(1)
    profile = []
    u = model.default_inputs()
    for k in range(1500):
        mode = (k // 50) % 5
        if k % 50 == 0:
            u = u.copy()
            u[0] = rng.choice([0.0, U_MAX, rng.uniform(0.0, U_MAX)])
            u[1], u[2] = ((3.0e7, 1.0e5), (1.0e5, 3.0e7), (2.0e6, 2.0e6), (0.0, 0.0), (2.0e6, 2.0e6))[mode]
        if mode == 4:
            s = (k % 50 - 25) / 25.0
            u = u.copy()
            u[1], u[2] = 2.0e6 + 1.0e6 * s, 2.0e6 - 1.0e6 * s
        profile.append(u)
    ys = _drive(st, profile)
    assert np.all(np.isfinite(ys))
    assert np.all(np.isfinite(st.state))
    s = st.stats()
    assert s.failed == 0 and s.resets == 0, s


def test_flow_reversal_does_not_chatter(model):
    """Slow reversal at 1.2 A, dP from +0.6 to -0.6 MPa: the flow changes sign once."""
    st = FixedRateStepper(model, model.default_rate_hz)
    profile = []
    for k in range(1200):
        s = float(np.clip((k - 300) / 600.0, 0.0, 1.0))
        uk = model.default_inputs()
        uk[0] = 1.2
        uk[1], uk[2] = 1.1e6 + 0.3e6 * (1.0 - 2.0 * s), 1.1e6 - 0.3e6 * (1.0 - 2.0 * s)
        profile.append(uk)
    ys = _drive(st, profile)
    q = ys[:, 0]
    assert np.all(np.isfinite(ys))
    signs = np.sign(q[np.abs(q) > 1e-7])
    assert np.count_nonzero(np.diff(signs)) == 1
    assert st.stats().failed == 0
