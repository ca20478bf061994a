"""The EPVA against Ma, Zhu, Schock (2010), section 4 (Table 1 and the text of sec. 4.2).

Measured at the node's default rate with the fixed-rate stepper, solenoid
edges passed as sub-tick events, last of three cycles (see
valve_emulators/valves/epva/validation.py for the metric definitions).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.valves.epva import validation as val


@pytest.fixture(scope="module")
def model():
    return create("epva")


@pytest.fixture(scope="module")
def matrix(model):
    return {row["test"]: row for row in val.run_matrix(model)}


def test_table1_has_the_18_tests_of_the_paper():
    assert len(val.TABLE1) == 18
    assert {v[0] for v in val.TABLE1.values()} == {30.0, 40.0}
    assert {v[1] for v in val.TABLE1.values()} == {100.0, 40.0, 24.0}
    assert {v[2] for v in val.TABLE1.values()} == {30.0, 25.0}
    assert {v[3] for v in val.TABLE1.values()} == {3.0, 5.0}
    assert val.TABLE1[13] == (40.0, 40.0, 25.0, 3.0)


@pytest.mark.parametrize("test", sorted(val.PUBLISHED))
def test_max_lift_within_half_a_millimetre_of_sec_4_2(matrix, test):
    """Sec. 4.2: 3.8/6 mm (tests 1/2), 4/6 mm (3/4), 4/5 mm (5/6)."""
    row = matrix[test]
    assert abs(row["max_lift"] - val.PUBLISHED[test]["max_lift"]) <= val.TOLERANCE["max_lift"]


@pytest.mark.parametrize("test", sorted(val.PUBLISHED))
def test_rise_time_within_a_millisecond_of_sec_4_2(matrix, test):
    """Sec. 4.2: about 5 ms with 3 ms solenoid delay, about 6 ms with 5 ms."""
    row = matrix[test]
    assert abs(row["rise_time"] - val.PUBLISHED[test]["rise_time"]) <= val.TOLERANCE["rise_time"]


def test_longer_solenoid_delay_gives_more_lift_and_5000rpm_truncates_it(matrix):
    """5 ms delay lifts more than 3 ms at every speed; at 24 ms period the 5 ms lift
    is cut (test 6 below test 2), as the paper's 5 mm vs 6 mm."""
    for short, long_ in ((1, 2), (3, 4), (5, 6), (7, 8), (15, 16)):
        assert matrix[long_]["max_lift"] > matrix[short]["max_lift"] + 1.0e-3
    assert matrix[6]["max_lift"] < matrix[2]["max_lift"] - 0.2e-3


def test_whole_matrix_runs_and_every_valve_seats(matrix):
    assert sorted(matrix) == list(range(1, 19))
    for row in matrix.values():
        assert 2.0e-3 < row["max_lift"] < 11.0e-3
        assert math.isfinite(row["rise_time"]) and math.isfinite(row["opening_duration"])
        assert -0.3 < row["seating_velocity"] < 0.0  # seats, slowly, in every cycle
    # 40 psig lifts more than 30 psig at the same timing
    assert matrix[7]["max_lift"] > matrix[1]["max_lift"]


def test_dwell_has_small_oscillations_from_the_oil_compressibility(model):
    """Sec. 4.2: "the slight compressibility of the oil in the hydraulic latch causes a few
    oscillations" on top of the profile (tests 1, 2): a swing of tens of microns, visible but
    small against the lift, that decays during the dwell."""
    for n in (1, 2):
        ex = val.Experiment.of(n)
        t, y = val.simulate(model, ex, rate_hz=10000.0)
        osc = val.dwell_oscillation(t, y[:, 0], ex, val.LEAD_IN + 2 * ex.period)
        assert osc["n_peaks"] >= 2
        assert 20e-6 < osc["swing"] < 0.05 * osc["lift"]
        # the latch holds: lift at the end of the dwell within 0.2 mm of the first maximum
        t_off = val.LEAD_IN + 2 * ex.period + ex.duty * ex.period
        assert abs(np.interp(t_off, t, y[:, 0]) - osc["lift"]) < 0.2e-3


def test_damper_engages_about_1mm_from_the_seat_and_seats_slowly(model):
    """Sec. 4.2: "The hydraulic damper is engaged when the valve is roughly 1 mm away from its
    seat ..., where the slope of the response is largely decreased. The valve approaches the
    original position gradually afterwards." """
    for n in (1, 2, 5):
        ex = val.Experiment.of(n)
        t, y = val.simulate(model, ex, rate_hz=10000.0)
        d = val.damper_seating(t, y[:, 0], y[:, 3], val.LEAD_IN + 2 * ex.period, ex.period)
        assert abs(d["engage_lift"] - val.DAMPER_ENGAGE_LIFT) < 0.5e-3
        assert d["approach_speed"] < 0.15 * d["return_speed"]  # slope largely decreased
        assert d["final_mm_time"] > 4.0e-3  # gradual: the last millimetre takes several ms


def test_solenoid_electromagnetic_delay_is_2_to_3_ms(model):
    """Sec. 3.2: "The solenoid itself has about 2-3 ms electromagnetic delay upon activation":
    from the switch-on edge to the spool switching its ports."""
    ps = val.P_ATM + 30.0 * val.PSI
    rate = 20000.0
    st = FixedRateStepper(model, rate, state=model.rest_state(np.array([0.0, 0.0, ps])),
                          inputs=np.array([0.0, 0.0, ps]))
    x_sw = model.value("spool_switch_position")
    names = model.output_names()
    t_switch = None
    for k in range(int(0.006 * rate)):
        st.tick(np.array([1.0, 0.0, ps]))
        if st.outputs()[names.index("spool_1_position")] >= x_sw:
            t_switch = (k + 1) / rate
            break
    assert t_switch is not None and 2.0e-3 <= t_switch <= 3.0e-3


def test_fail_safe_both_solenoids_off_returns_the_valve_through_the_damper(model):
    """The watchdog's fallback (both coils off) from a latched-open valve: the valve seats,
    slowly, through the damper."""
    assert model.fail_safe == {"solenoid_1": 0.0, "solenoid_2": 0.0}
    ex = val.Experiment.of(2)
    rate = 10000.0
    u0 = np.array([0.0, 0.0, ex.supply_pressure])
    st = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0)
    # open and latch: solenoid 1, then 2 after 5 ms, hold 20 ms
    st.run(int(0.025 * rate), np.array([0.0, 0.005]), np.array([[1.0, 0.0, ex.supply_pressure],
                                                                [1.0, 1.0, ex.supply_pressure]]))
    assert st.outputs()[0] > 4.0e-3
    safe = model.fail_safe_inputs(st.u)
    y, status = st.run(int(0.04 * rate), np.array([st.time]), safe[None, :])
    assert np.all(status == 0)
    assert y[-1, 0] < 1.0e-5  # seated
    below = (y[:, 0] > 1.0e-4) & (y[:, 0] < 5.0e-4)
    assert np.any(below) and np.max(-y[below, 3]) < 0.3  # final approach through the damper
