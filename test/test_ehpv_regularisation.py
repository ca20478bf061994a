"""The smoothing of switches (check valves, contacts, laminar blends, |v|) moves no validation number."""

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.ehpv import validation as ev

CURRENTS = [0.7, 1.0, 1.3]


def _numbers(model):
    kv = [ev.steady_state_kv(model, CURRENTS, 1.5e6, s)["kv"] for s in (1, -1)]
    res = ev.step_response(model, 0.994, 2.5e6, 1.5e6)
    fit = ev.fit_second_order(res["time"], res["kv"])
    return np.concatenate(kv), np.array([fit["zeta"], fit["omega_n"]])


@pytest.fixture(scope="module")
def baseline():
    return _numbers(create("ehpv"))


@pytest.mark.parametrize(
    "name,factor",
    [("check_valve_open_dp", 0.2), ("check_valve_open_dp", 4.0),
     ("laminar_dp_pilot", 0.25), ("laminar_dp_pilot", 4.0),
     ("laminar_dp_main", 0.25), ("laminar_dp_main", 4.0),
     ("contact_width", 0.25), ("contact_width", 4.0),
     ("friction_velocity_smoothing", 0.1), ("friction_velocity_smoothing", 10.0)],
)
def test_regularisation_width_does_not_move_the_validation_numbers(baseline, name, factor):
    m = create("ehpv")
    m = m.with_parameters({name: m.value(name) * factor})
    kv, fit = _numbers(m)
    np.testing.assert_allclose(kv, baseline[0], rtol=0.01, err_msg=name)    # Table 4 numbers within 1 %
    np.testing.assert_allclose(fit, baseline[1], rtol=0.02, err_msg=name)   # Table 3 fit within 2 %
