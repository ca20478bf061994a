"""Table 1 of Sadooghi et al. (2010) against the emulator's 0-35 mA sweep.

The sweep is the paper's experiment (50 steps, 45 bar pilot, 100 bar supply,
unloaded) run on the fixed-rate stepper at the node rate; the four numbers
are extracted with the definitions in ``valve_emulators.valves.servo_valve.validation``.
"""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.servo_valve import validation as v


@pytest.fixture(scope="module")
def model():
    return create("servo_valve")


@pytest.fixture(scope="module")
def positive(model):
    currents, flows = v.sweep(model)
    return currents, flows, v.characteristics(currents, flows)


@pytest.fixture(scope="module")
def negative(model):
    currents, flows = v.sweep(model, -v.SWEEP_CURRENTS)
    return currents, flows


def test_flow_gain_in_linear_zone_within_5_percent_of_table1(positive):
    gain = positive[2]["flow_gain"]
    assert gain == pytest.approx(v.PUBLISHED["flow_gain"], rel=0.05)
    assert positive[2]["linear_points"] >= 8  # the linear zone spans several of the 50 steps


def test_saturation_flow_within_10_percent_of_table1(positive):
    assert positive[2]["saturation_flow"] == pytest.approx(v.PUBLISHED["saturation_flow"], rel=0.10)


def test_saturation_reached_at_20_mA_within_2_mA(positive):
    assert abs(positive[2]["saturation_current"] - v.PUBLISHED["saturation_current"]) <= 2.0


def test_flow_is_flat_beyond_saturation(positive):
    currents, flows, c = positive
    beyond = currents * 1e3 >= c["saturation_current"] + 1.0
    q = flows[beyond] / v.LPM
    assert np.all(np.abs(q - c["saturation_flow"]) <= 0.02 * c["saturation_flow"])


def test_dead_zone_at_most_1_mA(positive):
    # Experiment 0 mA, the paper's simulation (lap ~0.01 mm) 1 mA.
    assert 0.0 < positive[2]["dead_zone"] <= 1.0


def test_negative_current_mirrors_positive(positive, negative):
    """The valve is symmetric: Q(-i) = -Q(i) along the whole sweep."""
    q_pos = positive[1]
    q_neg = negative[1]
    assert np.max(np.abs(q_pos + q_neg)) <= 1e-3 * positive[2]["saturation_flow"] * v.LPM


def test_emulator_sweep_matches_the_papers_steady_procedure(model, positive):
    """Each 20 ms hold settles to the static solution of eq. 19 / eqs. 26-29 / spool balance."""
    _, q_static = v.static_sweep(model)
    assert np.max(np.abs(positive[1] - q_static)) <= 2e-3 * v.PUBLISHED["saturation_flow"] * v.LPM


def test_shipped_calibration_is_reproducible(model):
    """The three values calibrated to Table 1 (config: 'calibrated') are what calibrate() finds."""
    cal = v.calibrate(model)
    for name, value in cal.items():
        assert model.value(name) == pytest.approx(value, rel=2e-3), name


def test_report_rows_all_pass(model):
    rows = v.report(model)
    assert rows and all(r["ok"] for r in rows), rows
