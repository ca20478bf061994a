"""Parameter file and interface of the EHPV models (Opdenbosch et al.)."""

import numpy as np
import pytest

from valve_emulators.models import VALVES, create, model_class
from valve_emulators.params import ParameterError, ParameterFile, config_dir
from valve_emulators.valves.ehpv.model import EHPV, EHPVReduced


def test_every_parameter_has_a_unit_and_a_source():
    pf = ParameterFile.load(config_dir() / "ehpv.yaml")
    for group in (pf.node, pf.model):
        for name, par in group.items():
            assert par.unit, f"{name} has no [unit]"
            assert par.source, f"{name} has no source"
            assert par.source.split(":")[0].split()[0] in {
                "chosen", "calibrated", "Table", "sec.", "eq.", "Fig."}, f"{name}: source {par.source!r}"


def test_every_float_is_written_with_a_decimal_point():
    pf = ParameterFile.load(config_dir() / "ehpv.yaml")
    for name, par in pf.model.items():
        vals = par.value if isinstance(par.value, list) else [par.value]
        assert all(isinstance(v, float) for v in vals), name


def test_both_variants_read_the_same_file_and_have_the_same_signals():
    assert VALVES["ehpv"] == "valve_emulators.valves.ehpv.model:EHPV"
    assert model_class("ehpv") is EHPV
    assert model_class("ehpv", "full") is EHPV
    assert model_class("ehpv", "reduced") is EHPVReduced
    full, red = create("ehpv"), create("ehpv", "reduced")
    assert full.input_names() == red.input_names() == ["solenoid_current", "port_a_pressure", "port_b_pressure"]
    assert full.output_names() == red.output_names()
    assert full.output_names()[:4] == ["flow", "conductance", "control_pressure", "poppet_position"]
    assert EHPV.fail_safe == EHPVReduced.fail_safe == {"solenoid_current": 0.0}
    in_file = set(ParameterFile.load(config_dir() / "ehpv.yaml").model)
    assert in_file == set(full.parameter_names) | set(red.parameter_names)  # nothing unused


def test_table_parameters_are_packed_and_overridable():
    m = create("ehpv")
    assert m.table("friction_force")[0] == pytest.approx(10.76)  # Table 1, lambda = 0
    assert m.value("bulk_modulus") == pytest.approx(689e6)        # sec. 5
    m2 = m.with_parameters({"friction_force": [5.0, 5.0], "friction_pressure": [0.0, 1.0e6]})
    assert list(m2.table("friction_force")) == [5.0, 5.0]
    with pytest.raises(ParameterError):
        m.with_parameters({"kvab_forward": [1.0, 2.0]})  # wrong length for its axis
    with pytest.raises(ParameterError):
        m.with_parameters({"bulk_modulus": -1.0})


def test_regimes_combine_direction_and_motion():
    m = create("ehpv")
    rate = np.array([1e-5, 0.0, -1e-5, 1e-5, 0.0, -1e-5])
    pa = np.array([2e6, 2e6, 2e6, 1e5, 1e5, 1e5])
    idx = m.regime_of({"conductance_rate": rate}, {"port_a_pressure": pa, "port_b_pressure": np.full(6, 1e5 + 1)})
    assert [m.regimes[i] for i in idx] == list(EHPV.regimes)
