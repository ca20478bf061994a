"""The EPVA's catalogue effects and the benchmark's Table 1 pulse trains (Ma, Zhu, Schock)."""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import benchmark
from valve_emulators.gap.effects import InputDelay, catalogue, command_inputs
from valve_emulators.models import create
from valve_emulators.valves.epva import validation as paper


@pytest.fixture(scope="module")
def model():
    return create("epva")


def test_the_command_is_both_solenoids(model):
    assert command_inputs(model) == ("solenoid_1", "solenoid_2")
    assert InputDelay()._delayed(model) == [0, 1]


def test_the_physical_effects_apply_and_temperature_does_not(model):
    applies = {e.id for e in catalogue() if e.applies_to(model) is None}
    assert {"solenoid_delay", "heat_loss", "latch_compliance"} <= applies
    assert "temperature" not in applies  # a pneumatic actuator: no bulk_modulus / oil_viscosity to act on


@pytest.mark.parametrize("kind", ["train", "heldout"])
def test_benchmark_pulse_trains_are_table_1_like(model, kind):
    rate = model.default_rate_hz
    u = benchmark.excitation_inputs(model, kind, np.random.default_rng(5))
    s1, s2, ps = u[:, 0], u[:, 1], u[:, 2]
    assert set(np.unique(s1)) == {0.0, 1.0} and set(np.unique(s2)) == {0.0, 1.0}
    psig = (ps - paper.P_ATM) / paper.PSI
    assert psig.min() >= 30.0 - 1e-9 and psig.max() <= 40.0 + 1e-9
    on1 = np.flatnonzero(np.diff(s1) > 0) + 1
    on2 = np.flatnonzero(np.diff(s2) > 0) + 1
    assert len(on1) == len(on2) >= 8
    delay_ms = (on2 - on1) / rate * 1e3
    assert np.all((delay_ms >= 2.5) & (delay_ms <= 5.5))  # sec. 3.2 / Table 1: 3-5 ms, on the 0.5 ms grid
    period_ms = np.diff(on1) / rate * 1e3
    assert period_ms.min() >= 23.5 and period_ms.max() <= 130.0  # 24-100 ms (+ the gaps between tests)
    assert len(u) / rate < 1.0  # short traces: the EPVA is the expensive valve


def test_train_and_heldout_are_different_excitations(model):
    tr = benchmark.excitation_inputs(model, "train", np.random.default_rng(5))
    ho = benchmark.excitation_inputs(model, "heldout", np.random.default_rng(5))
    assert tr.shape != ho.shape or not np.array_equal(tr, ho)
    # training uses Table 1's supply levels exactly; held-out draws in between
    tr_psig = np.unique(np.round((tr[:, 2] - paper.P_ATM) / paper.PSI, 6))
    assert set(tr_psig) <= {30.0, 40.0}
