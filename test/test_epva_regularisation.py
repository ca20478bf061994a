"""The EPVA's discrete logic is regularised (smooth functions of state and inputs); the
regularisation does not move the validation numbers.

Each fade width is halved (towards the literal switch of the paper) and doubled;
measured: max lift moves <= 25 um, rise time <= 19 us, seating velocity <= 3 mm/s,
opening duration <= 0.18 ms (the damper blend; <= 35 us for the others).
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.epva import model as mod
from valve_emulators.valves.epva import validation as val

REGULARISATIONS = (
    "contact_width",        # end stops (seat, stroke, port valves, spools)
    "gas_dp_transition",    # compressible orifice near zero pressure difference
    "oil_dp_transition",    # oil orifice near zero pressure difference
    "check_valve_dp",       # check valve open/closed
    "inlet_area_width",     # eq. 10's step of the inlet area
    "damper_blend_width",   # eq. 31's switch at p1
    "clamp_current",        # the coil clamp at zero current
    "spool_switch_width",   # spool ports switching (on/off valve, cup pressures)
)
TESTS = (1, 2, 6)


@pytest.fixture(scope="module")
def model():
    return create("epva")


@pytest.fixture(scope="module")
def baseline(model):
    return {n: val.experiment_metrics(model, n) for n in TESTS}


@pytest.mark.parametrize("factor", [0.5, 2.0])
@pytest.mark.parametrize("name", REGULARISATIONS)
def test_fade_width_does_not_move_the_validation_numbers(model, baseline, name, factor):
    m = model.with_parameters({name: model.value(name) * factor})
    for n in TESTS:
        a, b = val.experiment_metrics(m, n), baseline[n]
        assert abs(a["max_lift"] - b["max_lift"]) < 30e-6, (name, n)
        assert abs(a["rise_time"] - b["rise_time"]) < 50e-6, (name, n)
        assert abs(a["seating_velocity"] - b["seating_velocity"]) < 5e-3, (name, n)
        assert abs(a["opening_duration"] - b["opening_duration"]) < 0.25e-3, (name, n)


def test_latch_logic_is_continuous_in_pressure_and_spool_position(model):
    """Check valve and on/off valve: the oil flow is a continuous function of the latch
    pressure across the supply pressure and of the spool position across its switch."""
    p = model.parameter_vector()
    ps = val.P_ATM + 30.0 * val.PSI
    y = 3.0e-3
    # closed on/off valve (spool shifted): only the check valve, which shuts as P_oil -> P_s
    p_oil = ps + np.linspace(-5e4, 5e4, 20001)
    q = np.array([mod.oil_flow(y, po, ps, 1.0, 1.0, p) for po in p_oil])
    assert np.max(np.abs(np.diff(q))) < 1e-3 * np.max(np.abs(q))
    assert np.all(q[p_oil >= ps] == 0.0)  # no return flow through the check valve
    # on/off valve across the spool's switch: flow changes continuously
    xs = np.linspace(0.0, model.value("spool_stroke"), 20001)
    s = np.array([mod.spool_switch(x, p) for x in xs])
    q2 = np.array([mod.oil_flow(y, ps + 1e6, ps, si, si, p) for si in s])
    assert np.all(np.diff(s) >= 0.0) and s[0] == 0.0 and s[-1] == 1.0
    assert np.max(np.abs(np.diff(q2))) < 1e-3 * np.max(np.abs(q2))


def test_damper_area_follows_eq_31_away_from_the_blend(model):
    p = model.parameter_vector()
    p1 = model.value("damper_engage_lift")
    w = model.value("damper_blend_width")
    a_leak = np.pi * (model.value("oil_bore_radius") ** 2 - model.value("cap_radius") ** 2)
    small = 2.0 * np.pi * model.value("damper_passage_radius") ** 2 + a_leak
    assert mod.damper_area(0.5 * p1, p) == pytest.approx(small, rel=1e-12)
    y = p1 + w
    assert mod.damper_area(y, p) == pytest.approx(2.0 * np.pi * (y / 2.0) ** 2 + a_leak, rel=1e-12)
    ys = np.linspace(0.0, 2.0 * p1, 4001)
    a = np.array([mod.damper_area(v, p) for v in ys])
    assert np.max(np.abs(np.diff(a))) < 0.01 * a.max()  # continuous through p1


@pytest.mark.parametrize("name", [n for n in REGULARISATIONS if n != "gas_dp_transition"])
def test_removing_a_regularisation_entirely_gives_the_same_numbers(model, baseline, name):
    """Each fade set to zero (the literal switch of the paper, ``EPVA.literal``) on its own:
    the stepper still integrates it and the validation numbers stay (measured: lift within
    68 um and rise within 49 us for the hard coil clamp, within 35 um / 23 us for the others).
    The gas law's sqrt at zero pressure difference is the one regularisation the stepper
    cannot do without (measured: failed ticks reset the valve to rest, no lift at all)."""
    assert name in model.literal
    m = model.with_parameters({name: 0.0})
    for n in TESTS:
        a, b = val.experiment_metrics(m, n), baseline[n]
        assert abs(a["max_lift"] - b["max_lift"]) < 0.1e-3, (name, n)
        assert abs(a["rise_time"] - b["rise_time"]) < 0.1e-3, (name, n)
