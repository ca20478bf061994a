"""The stage equations of Sadooghi et al. (2010) as implemented (eqs. 11, 19-30, Figs. 6-9)."""

import math

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.physics.torque_motor import MU0
from valve_emulators.valves.servo_valve import model as sv
from valve_emulators.valves.servo_valve import validation as v

BAR = 1e5


@pytest.fixture(scope="module")
def model():
    return create("servo_valve")


def test_magnet_mmf_gives_the_measured_0p3_T_at_null(model):
    """Eq. 11 at i = x = 0 with E from the measured flux density."""
    p = model.parameter_vector()
    mmf = sv.derived(p)[0]
    mur = model.value("relative_permeability")
    b1 = mmf * MU0 * mur / (2.0 * (mur * model.value("air_gap") + model.value("air_gap")))
    assert b1 == pytest.approx(0.3, rel=1e-12)


def test_torque_at_zero_displacement_is_linear_in_current(model):
    """Fig. 6: eq. 20 with x = x_f = 0 over the paper's 0-35 mA range."""
    p = model.parameter_vector()
    i = np.linspace(0.0, 35e-3, 36)
    t = np.array([sv.motor_torque(c, 0.0, p) for c in i])
    slope, icpt = np.polyfit(i, t, 1)
    assert np.max(np.abs(t - (slope * i + icpt))) <= 1e-12 * t.max()
    assert slope == pytest.approx(model.torque_constant(), rel=1e-12)


def test_torque_motor_is_odd(model):
    p = model.parameter_vector()
    for i, th in ((0.02, 1e-3), (0.035, -2e-3), (0.0, 3e-3)):
        assert sv.motor_torque(-i, -th, p) == pytest.approx(-sv.motor_torque(i, th, p), rel=1e-12)


def test_dry_flapper_shows_the_flexure_stiffness(model):
    """Figs. 7-9: without pilot fluid, T_t versus theta_f has the slope K_s = 12.86 N m/rad."""
    dry = model.with_parameters({"pilot_supply_pressure": model.value("pilot_drain_pressure") + 1.0})
    p = dry.parameter_vector()
    u = dry.default_inputs()
    th, tt = [], []
    for i in np.linspace(2e-3, 20e-3, 10):
        u[0] = i
        x = dry.steady_state(u)
        th.append(x[0])
        tt.append(sv.motor_torque(i, x[0], p))
    assert np.polyfit(th, tt, 1)[0] == pytest.approx(12.86, rel=1e-4)


def test_fluid_force_reduces_the_equilibrium_angle(model):
    """Sec. 'Equilibrium angle of flapper': the nozzle force opposes the deflection."""
    dry = model.with_parameters({"pilot_supply_pressure": model.value("pilot_drain_pressure") + 1.0})
    u = v.nominal_inputs(model, 15e-3)
    wet = model.steady_state(u)
    assert 0.0 < wet[0] < dry.steady_state(u)[0]
    y = np.zeros(len(model.outputs))
    sv.servo_valve_output(0.0, wet, u, model.parameter_vector(), y)
    assert y[model.output_names().index("flapper_fluid_force")] < 0.0


def test_pilot_circuit_equilibrium_splits_38_bar(model):
    """Eqs. 26-29 at null: 45 bar supply, 7 bar drain, gap L = 0.06 mm, half the drop per restriction."""
    x = model.steady_state(v.nominal_inputs(model, 0.0))
    pps, pd = model.value("pilot_supply_pressure"), model.value("pilot_drain_pressure")
    assert pps - pd == pytest.approx(38.0 * BAR)
    for pc in (x[2], x[3]):
        assert pps - pc == pytest.approx(19.0 * BAR, rel=1e-3)
        assert pc - pd == pytest.approx(19.0 * BAR, rel=1e-3)


def test_rest_state_is_the_papers_spool_balance(model):
    """Settled emulator: x_s = A_s dp / k_s (sec. 'Spool displacement'), pilot flows balanced."""
    u = v.nominal_inputs(model, 12e-3)
    x = model.rest_state(u)
    a_s = math.pi / 4 * model.value("spool_diameter") ** 2
    assert x[4] == pytest.approx(a_s * (x[3] - x[2]) / model.value("spool_spring_stiffness"), rel=1e-6)
    assert np.allclose(x, model.steady_state(u), rtol=1e-6, atol=1e-12)


def test_no_flow_inside_the_lap(model):
    """Eq. 30: P_o = S_d - l_p < 0, the port has not opened."""
    p = model.parameter_vector()
    u = model.default_inputs()
    lap = model.value("lap")
    for xs in (0.0, 0.5 * lap, 0.999 * lap, -0.999 * lap):
        assert sv.load_flow(xs, u, p) == 0.0
    assert sv.load_flow(1.5 * lap, u, p) > 0.0
    assert sv.load_flow(-1.5 * lap, u, p) < 0.0


def test_load_pressure_throttles_the_flow(model):
    """4-way main stage: Q ~ sqrt(p_S - p_T - p_L) for x_s > 0; p_L = p_S - p_T stops it."""
    p = model.parameter_vector()
    u = model.default_inputs()
    q0 = sv.load_flow(1e-4, u, p)
    u2 = u.copy()
    u2[3] = u[2] + 0.75 * (u[1] - u[2])
    assert sv.load_flow(1e-4, u2, p) == pytest.approx(0.5 * q0, rel=1e-9)
    u2[3] = u[1]  # load port at supply: p_L = p_S - p_T (stall)
    assert sv.load_flow(1e-4, u2, p) == pytest.approx(0.0, abs=1e-3 * q0)


def test_regimes_along_the_sweep(model):
    """dead zone below the lap, saturation at full slot (~20 mA), linear between."""
    currents, _ = v.static_sweep(model)
    names = model.output_names()
    outs = {n: [] for n in names}
    y = np.zeros(len(names))
    p = model.parameter_vector()
    for i in currents:
        u = v.nominal_inputs(model, i)
        sv.servo_valve_output(0.0, model.steady_state(u), u, p, y)
        for n, val in zip(names, y, strict=True):
            outs[n].append(val)
    reg = model.regime_of({k: np.array(a) for k, a in outs.items()}, {})
    ma = currents * 1e3
    assert reg[0] == 0
    assert np.all(reg[(ma > 2) & (ma < 18)] == 1)
    assert np.all(reg[ma > 22] == 2)
    assert model.regimes[reg[-1]] == "saturation"
