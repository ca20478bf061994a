"""Reduced model, sec. 6 (eq. 18-19 with Tables 3 and 4)."""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.ehpv import validation as ev


@pytest.fixture(scope="module")
def model():
    return create("ehpv", "reduced")


@pytest.mark.parametrize("sigma", [1, -1])
def test_steady_state_equals_table4_at_its_points(model, sigma):
    i_tab, g_tab = ev.table4(sigma)
    res = ev.steady_state_kv(model, i_tab, 1.5e6, sigma)
    np.testing.assert_allclose(res["kv"], g_tab, rtol=1e-4, atol=1e-3 * ev.LPH_PER_SQRT_MPA)


def test_gain_does_not_depend_on_dp_above_04_mpa(model):
    kv = [ev.steady_state_kv(model, [1.2], dp, -1)["kv"][0] for dp in (0.4e6, 1.0e6, 6.5e6)]
    np.testing.assert_allclose(kv, kv[-1], rtol=1e-4)


def test_step_is_overshoot_free_with_the_table3_shape(model):
    res = ev.step_response(model, 0.994, 2.5e6, 1.5e6)
    kv, t = res["kv"], res["time"]
    g = float(ev.table4_gain(0.994, 1))
    assert kv.max() <= g * (1 + 1e-3)  # zeta = 1.25: no overshoot
    assert np.all(np.diff(kv[t > 0]) >= -1e-3 * g)
    ref = ev.reduced_step(model, t, 0.994)
    # sampled at the tick ends; the step is at a tick edge
    assert np.sqrt(np.mean((kv - ref) ** 2)) < 0.01 * g
    fit = ev.fit_second_order(t, kv, final=g)
    assert fit["zeta"] == pytest.approx(1.25, rel=0.02)
    assert fit["omega_n"] == pytest.approx(72.1, rel=0.02)


def test_fail_safe_closes(model):
    u = model.fail_safe_inputs([1.2, 2.6e6, 1.0e5])
    res = ev.steady_state_kv(model, [u[0]], 2.5e6, 1)
    assert res["kv"][0] == pytest.approx(0.0, abs=1e-12)
