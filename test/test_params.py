"""Every shipped parameter file: a valid ROS 2 params file, every value documented."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from valve_emulators.models import VALVES, create, model_class
from valve_emulators.params import PHYSICS, ParameterError, ParameterFile, parse_assignments

CONFIG = Path(__file__).resolve().parent.parent / "config"
VALVE_FILES = sorted(CONFIG / f"{name}.yaml" for name in VALVES)


@pytest.mark.parametrize("path", VALVE_FILES, ids=lambda p: p.name)
def test_every_parameter_has_a_unit_and_a_source(path):
    pf = ParameterFile.load(path)
    assert pf.model, f"{path.name} has no {PHYSICS} section"
    for group in (pf.node, pf.model):
        for p in group.values():
            assert p.unit, f"{path.name}: {p.name} has no [unit]"
            assert len(p.source) > 8, f"{path.name}: {p.name} has no source"


@pytest.mark.parametrize("path", VALVE_FILES, ids=lambda p: p.name)
def test_values_are_floats_ros_accepts_for_double_parameters(path):
    pf = ParameterFile.load(path)
    for p in pf.model.values():
        values = p.value if isinstance(p.value, list) else [p.value]
        for v in values:
            assert isinstance(v, float) and math.isfinite(v), f"{path.name}: {p.name} = {v!r} (write 1.0e+9, not 1e9)"
    for name in ("rate_hz", "publish_rate_hz", "input_timeout_s"):
        assert isinstance(pf.node[name].value, float), f"{path.name}: {name}"


@pytest.mark.parametrize("path", VALVE_FILES, ids=lambda p: p.name)
def test_rclpy_parses_the_file_as_a_params_file(path):
    rclpy_parameter = pytest.importorskip("rclpy.parameter")
    params = rclpy_parameter.parameter_dict_from_yaml_file(str(path), use_wildcard=True)
    assert "rate_hz" in params
    assert any(name.startswith(PHYSICS + ".") for name in params)


@pytest.mark.parametrize("name", sorted(VALVES))
def test_model_parameters_match_the_file(name):
    cls = model_class(name)
    pf = ParameterFile.load(CONFIG / f"{name}.yaml")
    assert set(cls.parameter_names) <= set(pf.model), "model reads a parameter the file lacks"


def test_overrides_and_errors_name_the_valid_parameters(tmp_path):
    model = create("brake_valve", overrides={"D4": 0.07})
    assert model.value("D4") == 0.07
    with pytest.raises(ParameterError, match="valid: .*D1"):
        create("brake_valve", overrides={"D44": 1.0})
    with pytest.raises(ParameterError, match="D4 = -1 m is outside its plausible range"):
        create("brake_valve", overrides={"D4": -1.0})
    with pytest.raises(ParameterError, match="D1 must exceed the poppet body D3"):
        create("brake_valve", overrides={"D1": 0.02})
    with pytest.raises(ParameterError, match="finite"):
        create("brake_valve", overrides={"D4": float("nan")})
    assert {k: p.value for k, p in parse_assignments(["physics.D4=0.07", "D1=2.5e-2"]).items()} == {"D4": 0.07,
                                                                                                    "D1": 0.025}
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    physics:\n      D4: 0.065\n")
    assert create("brake_valve", params_file=f).value("D4") == 0.065
    f.write_text("/**:\n  ros__parameters:\n    physics:\n      D4: [unclosed\n")
    with pytest.raises(ParameterError, match="not valid YAML"):
        create("brake_valve", params_file=f)
