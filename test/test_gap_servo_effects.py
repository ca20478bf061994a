"""The servo valve's unmodelled effects (Sadooghi et al.) as model physics, neutral as shipped.

Line losses ("the pressure drop due to these elements as well as the friction
in pipes") and the oil's viscosity in the pilot restrictions are parameters
whose shipped values switch them off; the gap catalogue's ``line_losses`` and
``temperature`` effects act through them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.gap.effects import catalogue
from valve_emulators.gap.replay import replay
from valve_emulators.models import create
from valve_emulators.physics.orifice import viscous_discharge_factor
from valve_emulators.valves.servo_valve import validation as paper
from valve_emulators.valves.servo_valve.model import metering_area


@pytest.fixture(scope="module")
def model():
    return create("servo_valve")


def test_shipped_values_switch_the_effects_off_bit_for_bit(model):
    assert model.value("line_loss_coefficient") == 0.0
    assert model.value("oil_viscosity") == model.value("discharge_reference_viscosity")
    _, u = paper.bench_scenario(model)
    explicit = model.with_parameters({"line_loss_coefficient": 0.0, "oil_viscosity": model.value("oil_viscosity")})
    np.testing.assert_array_equal(replay(model, 2000.0, u).outputs, replay(explicit, 2000.0, u).outputs)


def test_line_losses_are_taken_off_the_metering_edge_drop(model):
    """Per edge: (p_S - p_T)/2 = rho Q^2 / (2 A_edge^2) + k Q^2 (eqs. 27-29, drops in series)."""
    k = 3.0e13  # 2 bar per line at 5 L/min
    lossy = model.with_parameters({"line_loss_coefficient": k})
    currents = np.array([0.01, 0.02, 0.03])
    q0, xs0 = model.steady_flow_curve(currents)
    q1, xs1 = lossy.steady_flow_curve(currents)
    np.testing.assert_array_equal(xs0, xs1)  # the pilot stage does not see the lines
    u = model.default_inputs()
    half = 0.5 * (u[1] - u[2])
    rho = model.value("oil_density")
    p = model.parameter_vector()
    for q, xs in zip(q1, xs1):
        a = metering_area(abs(xs) - model.value("lap"), p)
        assert rho * q * q / (2.0 * a * a) + k * q * q == pytest.approx(half, rel=1e-9)
    assert np.all(q1 < q0)
    # the loss grows with the flow: the saturated flow loses more than the linear zone
    assert 1.0 - q1[2] / q0[2] > 1.0 - q1[0] / q0[0]


def test_the_viscous_discharge_factor_follows_lichtarowicz():
    d, rho, cd, kre, mu0 = 3.3e-4, 850.0, 0.61, 42.5, 0.02
    assert viscous_discharge_factor(19.0e5, rho, d, cd, kre, mu0, mu0) == 1.0
    assert viscous_discharge_factor(0.0, rho, d, cd, kre, 2.0 * mu0, mu0) == pytest.approx(0.5)  # laminar: 1/mu
    assert viscous_discharge_factor(1.0e12, rho, d, cd, kre, 2.0 * mu0, mu0) == pytest.approx(1.0, abs=1e-3)
    # the pilot orifice at the null drop (19 bar): Re ~ 940, C_d ~4 % lower with twice the viscosity
    re = rho * d * math.sqrt(2.0 * 19.0e5 / rho) / mu0
    f = viscous_discharge_factor(19.0e5, rho, d, cd, kre, 2.0 * mu0, mu0)
    assert f == pytest.approx((re / cd + kre) / (re / cd + 2.0 * kre))
    assert 0.94 < f < 0.98


def test_colder_oil_slows_the_spool(model):
    """Thicker oil passes less pilot flow: the spool follows a current step more slowly."""
    cold = catalogue(["temperature"])[0].augment_model(model, {"delta_temperature": -25.0})
    assert cold.value("oil_viscosity") > 2.0 * model.value("oil_viscosity")
    rate = 20000.0  # the spool's 2.2 ms time constant in 44 ticks
    u = np.tile(model.default_inputs(), (int(0.02 * rate), 1))
    u[int(0.002 * rate):, 0] = 0.01
    col = model.output_names().index("spool_position")

    def t63(m):
        xs = replay(m, rate, u).outputs[:, col]
        return np.argmax(xs >= 0.63 * xs[-1])

    assert t63(cold) > t63(model)
