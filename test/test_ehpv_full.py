"""Full nonlinear model (sec. 3) against the paper's published numbers."""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.ehpv import validation as ev


@pytest.fixture(scope="module")
def model():
    return create("ehpv")


@pytest.mark.parametrize("sigma", [1, -1], ids=["forward", "reverse"])
def test_steady_state_kv_within_10_percent_of_table4_600_to_1500_mA(model, sigma):
    i_tab, g_tab = ev.table4(sigma)
    sel = (i_tab >= 0.6) & (i_tab <= 1.5)
    res = ev.steady_state_kv(model, i_tab[sel], 1.5e6, sigma)
    err = res["kv"] / g_tab[sel] - 1.0
    assert np.all(np.abs(err) <= 0.10), dict(zip(i_tab[sel], np.round(err, 3), strict=True))


@pytest.mark.parametrize("sigma", [1, -1], ids=["forward", "reverse"])
def test_kv_independent_of_dp_above_04_mpa(model, sigma):
    """Fig. 9 / sec. 6: above 0.4 MPa K_v is a function of the current only."""
    currents = [0.8, 1.0, 1.2, 1.5]
    ref = ev.steady_state_kv(model, currents, 1.5e6, sigma)["kv"]
    for dp in (0.5e6, 0.6e6, 2.5e6, 6.5e6):
        kv = ev.steady_state_kv(model, currents, dp, sigma)["kv"]
        np.testing.assert_allclose(kv, ref, rtol=0.10, err_msg=f"dP = {dp / 1e6} MPa")


def test_kv_falls_below_04_mpa(model):
    """Fig. 9: below 0.4 MPa the conductance depends on dP (the main stage cannot follow)."""
    low = ev.steady_state_kv(model, [1.0], 0.1e6, 1)["kv"][0]
    ref = ev.steady_state_kv(model, [1.0], 1.5e6, 1)["kv"][0]
    assert low < 0.5 * ref


@pytest.mark.parametrize("step", ev.PUBLISHED["forward_steps"], ids=["994mA", "1092mA"])
def test_second_order_fit_of_forward_steps_within_20_percent_of_table3(model, step):
    current, dp0, dp1 = step
    res = ev.step_response(model, current, dp0, dp1)
    assert res["dp"][-1] == pytest.approx(dp1, rel=0.05)  # the rig reproduces sec. 6's final dP
    fit = ev.fit_second_order(res["time"], res["kv"])
    assert fit["zeta"] == pytest.approx(ev.PUBLISHED["zeta"], rel=0.20)
    assert fit["omega_n"] == pytest.approx(ev.PUBLISHED["omega_n"], rel=0.20)


def test_full_and_reduced_agree_on_the_forward_steps(model):
    reduced = create("ehpv", "reduced")
    for current, dp0, dp1 in ev.PUBLISHED["forward_steps"]:
        full = ev.step_response(model, current, dp0, dp1, rate_hz=1000.0)
        red = ev.step_response(reduced, current, dp0, dp1, rate_hz=1000.0)
        g = float(ev.table4_gain(current, 1))
        rms = np.sqrt(np.mean((full["kv"] - red["kv"]) ** 2))
        assert rms < 0.05 * g, f"{current} A: RMS {rms / g:.3f} of Gamma"  # measured 1.3 % and 1.5 %


def test_leakage_below_half_cc_per_minute(model):
    """Sec. 1: virtually zero leakage, less than 0.5 cc/min (closed, 6.5 MPa both ways)."""
    for sigma in (1, -1):
        assert ev.leakage(model, 6.5e6, sigma) < ev.PUBLISHED["leakage"]


def test_hysteresis_below_5_percent(model):
    assert ev.hysteresis(model) < ev.PUBLISHED["hysteresis"]


def test_fail_safe_closes_the_valve(model):
    u = model.fail_safe_inputs([1.5, 2.6e6, 1.0e5])
    res = ev.steady_state_kv(model, [1.5, u[0]], 2.5e6, 1)
    assert res["kv"][0] > 1e-6
    assert res["kv"][1] < 1e-3 * res["kv"][0]
    assert res["poppet_position"][1] < 1e-6


def test_rated_flow_follows_table4(model):
    """Footnote 1: designed for 151 L/min at 1.5 MPa; Table 4 itself gives 167.7 L/min at 1500 mA."""
    q = ev.steady_state_kv(model, [1.5], 1.5e6, 1)["flow"][0]
    assert q / ev.LPM == pytest.approx(8216 * np.sqrt(1.5) / 60.0, rel=0.02)
    assert q / ev.LPM == pytest.approx(151.0, rel=0.15)
