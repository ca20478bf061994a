"""EPVA parameter file, registry entry, signals, regimes and the Table 1 input files."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from valve_emulators.models import VALVES, create, model_class
from valve_emulators.models.base import ParameterError
from valve_emulators.params import ParameterFile, config_dir
from valve_emulators.valves.epva import validation as val


@pytest.fixture(scope="module")
def model():
    return create("epva")


def test_registered_under_its_name():
    assert "epva" in VALVES
    assert model_class("epva").name == "epva"


def test_every_model_parameter_has_a_unit_and_a_source(model):
    pf = ParameterFile.load(config_dir() / "epva.yaml")
    assert set(pf.model) == set(model.parameter_names)
    for name, par in pf.model.items():
        assert par.unit, f"{name} has no [unit]"
        assert len(par.source) > 3, f"{name} has no source"
    for name in ("rate_hz", "publish_rate_hz", "input_timeout_s"):
        assert pf.node[name].unit and pf.node[name].source
    assert pf.node["rate_hz"].value == model.default_rate_hz


def test_every_float_is_written_with_a_point_and_a_signed_exponent():
    """PyYAML reads 1e9 as a string and ROS rejects an int for a double."""
    text = (config_dir() / "epva.yaml").read_text()
    for line in text.splitlines():
        m = re.match(r"^\s+(\w+):\s*([^#\s]+)\s*#", line)
        if m:
            assert re.fullmatch(r"-?\d\.\d+e[+-]\d+", m.group(2)), line


def test_paper_values_are_the_papers():
    pf = ParameterFile.load(config_dir() / "epva.yaml")
    assert pf.model["critical_pressure_ratio"].value == 0.53  # eqs. 8-9
    assert pf.model["choked_flow_coefficient"].value == 0.58  # eqs. 9, 13
    assert pf.model["supply_temperature"].value == 295.0  # sec. 3.1
    assert pf.model["damper_engage_lift"].value == 1.0e-3  # sec. 4.2


@pytest.mark.parametrize("name,value", [
    ("piston_radius", -0.01), ("oil_bore_radius", 0.05), ("port_outer_radius", 1.0e-3),
    ("heat_capacity_ratio", 1.0), ("critical_pressure_ratio", 1.2), ("latch_valve_solenoid", 3.0),
    ("spool_switch_position", 2.0e-3), ("coil_inductance", 0.0),
])
def test_impossible_parameters_are_rejected(model, name, value):
    with pytest.raises(ParameterError):
        model.with_parameters({name: value})


def test_signals_in_the_order_of_the_interface(model):
    assert model.input_names() == ["solenoid_1", "solenoid_2", "supply_pressure"]
    assert model.output_names()[:4] == ["valve_lift", "cylinder_pressure", "latch_pressure", "valve_velocity"]
    assert len(model.outputs) == 18
    sup = model.inputs[2]
    assert sup.minimum == 101325.0 and sup.default == pytest.approx(val.P_ATM + 30.0 * val.PSI)
    assert model.check_input("solenoid_1", 1.5) is not None
    assert model.check_input("supply_pressure", 50000.0) is not None


def test_rest_state_is_seated_at_supply_pressure_in_the_latch(model):
    ps = val.P_ATM + 40.0 * val.PSI
    x = model.rest_state(np.array([0.0, 0.0, ps]))
    y = np.zeros(len(model.outputs))
    type(model).output(0.0, x, np.array([0.0, 0.0, ps]), model.parameter_vector(), y)
    assert -2e-5 < y[0] <= 0.0  # seated (seat compression of microns)
    assert y[1] == pytest.approx(val.P_ATM, rel=1e-3)
    assert y[2] == pytest.approx(ps, rel=1e-3)  # oil supply pressure = air supply pressure
    assert abs(y[3]) < 1e-6


def test_regimes_cover_a_cycle_in_order(model):
    assert model.regimes == ("charging", "dwell", "discharge", "seating")
    t, y = val.simulate(model, 1, n_cycles=1)
    outs = {n: y[:, i] for i, n in enumerate(model.output_names())}
    r = model.regime_of(outs, {})
    assert set(r.tolist()) == {0, 1, 2, 3}
    first = [int(np.argmax(r == k)) for k in range(4)]
    # at rest seated (seating), then charging, dwell, discharge, seating again
    assert r[0] == 3 and first[0] < first[1] < first[2]
    assert r[-1] == 3


def test_input_csv_holds_the_edges_of_table_1(tmp_path):
    path = val.write_input_csv(2, tmp_path / "t2.csv", n_cycles=2)
    rows = list(csv.reader(path.open()))
    assert rows[0] == ["time", "solenoid_1", "solenoid_2", "supply_pressure"]
    assert rows[1] == ["# units: time=s", "solenoid_1=1", "solenoid_2=1", "supply_pressure=Pa"]  # the units line
    data = np.array(rows[2:], dtype=float)
    assert data[0].tolist() == [0.0, 0.0, 0.0, val.P_ATM + 30.0 * val.PSI]
    # cycle 1: S1 on at 5 ms, S2 at 10 ms, S1 off at 35 ms, S2 off at 40 ms; period 100 ms
    np.testing.assert_allclose(data[1:5, 0], [0.005, 0.010, 0.035, 0.040])
    np.testing.assert_array_equal(data[1:5, 1:3], [[1, 0], [1, 1], [0, 1], [0, 0]])
    np.testing.assert_allclose(data[5, 0], 0.105)
    assert data[-1, 0] == pytest.approx(0.205)
    sampled = val.input_rows(2, n_cycles=1, rate_hz=10000.0)
    assert len(sampled) == 1051 and sampled[50][1] == 1.0 and sampled[49][1] == 0.0
    assert len(val.write_all_input_csvs(tmp_path / "all")) == 18


def test_bench_scenario_is_table_1_back_to_back_at_the_node_rate(model):
    t, u = val.bench_scenario(model)
    assert len(t) == len(u) and t[1] - t[0] == pytest.approx(1.0 / model.default_rate_hz)
    assert u.shape[1] == 3
    for name, col in zip(model.input_names(), u.T, strict=True):
        assert all(model.check_input(name, float(v)) is None for v in np.unique(col))
    assert set(np.unique(u[:, 2])) == {val.P_ATM + 30.0 * val.PSI, val.P_ATM + 40.0 * val.PSI}
    lo, hi = val.BENCH_WINDOW
    assert 0.0 <= lo < hi <= t[-1]
