"""The brake valve's unmodelled effects (Brubaker sec. 2.1, 4.1, 5.2) as model physics, off as shipped."""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap.replay import replay
from valve_emulators.models import create
from valve_emulators.valves.brake_valve import validation as thesis
from valve_emulators.valves.brake_valve.model import PSI

NEUTRAL = {"piston_stiction": 0.0, "poppet_stiction": 0.0, "seal_leak_depth": 0.0, "exhaust_flow_coefficient": 1.0}


def _hysteresis_mm(model, level_psig=50.0):
    """Sec. 4.1 semi-static cycle: travel at which apply and release cross ``level_psig``."""
    s = thesis.semi_static(model)
    up = np.argmax((s.delivery_psig >= level_psig) & s.applying)
    down = np.flatnonzero((s.delivery_psig >= level_psig) & ~s.applying)[-1]
    return (s.travel[up] - s.travel[down]) * 1000.0


@pytest.fixture(scope="module")
def model():
    return create("brake_valve")


@pytest.fixture(scope="module")
def sine_inputs(model):
    return thesis.sine_input(4.0, 10.0, model.default_rate_hz, model.default_inputs()[1])


def test_shipped_values_switch_every_effect_off_bit_for_bit(model, sine_inputs):
    _, u = sine_inputs
    for name, value in NEUTRAL.items():
        assert model.value(name) == value
    explicit = model.with_parameters(NEUTRAL)
    np.testing.assert_array_equal(replay(model, 1000.0, u).outputs, replay(explicit, 1000.0, u).outputs)


def test_seal_leakage_narrows_the_semi_static_hysteresis_as_sec_4_1_explains(model):
    """'In a real valve compressed air will begin to flow while the exhaust seat is still mostly in contact'."""
    assert _hysteresis_mm(model.with_parameters({"seal_leak_depth": 1.0e-4})) < _hysteresis_mm(model) - 0.01


def test_stiction_widens_the_hysteresis_as_sec_4_1_explains(model):
    """'static friction holds the balance piston in place as the direction of motion is changed'."""
    assert _hysteresis_mm(model.with_parameters({"piston_stiction": 120.0})) > _hysteresis_mm(model) + 0.02


def test_a_finite_reservoir_droops_with_the_delivered_air_and_a_huge_one_is_the_thesis(model, sine_inputs):
    _, u = sine_inputs
    small = create("brake_valve", variant="finite_reservoir",
                   overrides={"reservoir_volume": 3.0e-3, "reservoir_recharge_time": 10.0})
    y = replay(small, 1000.0, u).outputs
    col = small.output_names().index("reservoir_pressure")
    reservoir_psig = (y[:, col] - small.value("atmospheric_pressure")) / PSI
    assert reservoir_psig[0] == pytest.approx(120.0, abs=0.01)
    assert reservoir_psig.min() < 80.0  # 3 L feeding a 0.5 L delivery volume at 4 rad/s
    thesis_y = replay(model, 1000.0, u).outputs
    assert y[:, 0].max() < thesis_y[:, 0].max() - 5.0 * PSI
    huge = create("brake_valve", variant="finite_reservoir",
                  overrides={"reservoir_volume": 1.0e3, "reservoir_recharge_time": 1.0})
    # one more state changes the stepper's RMS error norm: solver noise, not physics
    assert np.abs(replay(huge, 1000.0, u).outputs[:, 0] - thesis_y[:, 0]).max() < 0.2 * PSI


def test_an_effect_that_needs_a_variant_switches_to_it_and_keeps_the_other_parameters():
    from valve_emulators.valves.brake_valve.gap import SupplyDroop

    base = create("brake_valve", overrides={"D4": 0.07})
    aug = SupplyDroop().augment_model(base, {"reservoir_volume": 5.0e-3, "recharge_time": 20.0})
    assert type(aug).__name__ == "BrakeValveReservoir"
    assert aug.value("D4") == 0.07 and aug.value("reservoir_volume") == 5.0e-3
