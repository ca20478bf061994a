"""Issue 14: every bad input is one clear error (exit 2 on the command line), nothing silently ignored.

One regression test per defect found by trying main at 7e69e7a as a hostile
new user would; each failed there (a traceback, a silent default, a misread
number or an accepted broken value).
"""

from __future__ import annotations

import csv
import re
import time
from pathlib import Path

import pytest

from valve_emulators.cli import main
from valve_emulators.models import create
from valve_emulators.params import ParameterError, ParameterFile, parse_assignments
from valve_emulators.rig.config import RigError, load_rig, parse_rig

SUPPLY = 928696.2279338399
HEADER = ["time", "pedal_travel", "supply_pressure"]


def write_csv(path: Path, rows, header=HEADER) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def run_cli(capsys, *argv: str) -> tuple[int, str]:
    rc = main(list(argv))
    err = capsys.readouterr().err.strip()
    return rc, err


def one_error_line(err: str) -> str:
    assert err.count("\n") == 0 and err.startswith("valve-emulators: error: "), err
    return err


def simulate_args(tmp_path: Path, inputs: Path, *extra: str) -> list[str]:
    return ["simulate", "brake_valve", "--inputs", str(inputs), "--out", str(tmp_path / "out.csv"), *extra]


# -- simulate: tracebacks -------------------------------------------------------------------
def test_a_csv_with_a_non_utf8_byte_exits_2_naming_its_line(tmp_path, capsys):
    inp = tmp_path / "in.csv"
    inp.write_bytes(b"time,pedal_travel,supply_pressure\n0,0,928696\n0.1,0\xff,928696\n")
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp))
    assert rc == 2
    assert f"{inp}:3: not UTF-8 text (byte 0xff" in one_error_line(err)


def test_a_bom_before_time_is_read_as_the_time_column(tmp_path, capsys):
    inp = tmp_path / "in.csv"
    inp.write_bytes(b"\xef\xbb\xbftime,pedal_travel,supply_pressure\n0,0,928696\n0.01,0.001,928696\n")
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp))
    assert rc == 0, err


def test_a_trace_spanning_1e6_s_is_refused_before_anything_is_allocated(tmp_path, capsys):
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [1e6, 0.0, SUPPLY]])
    t0 = time.monotonic()
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp))
    assert rc == 2 and time.monotonic() - t0 < 10.0
    assert "1000000000 ticks" in one_error_line(err) and "at most 256 MiB" in err


def test_time_1e300_is_refused_with_the_largest_usable_time(tmp_path, capsys):
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [1e300, 0.0, SUPPLY]])
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp))
    assert rc == 2
    assert "time 1e+300 s is too large" in one_error_line(err)


@pytest.mark.parametrize("rate", ["inf", "1e9", "nan", "-5", "0", "1_000"])
def test_rate_inf_1e9_and_other_unusable_rates_exit_2_at_once(tmp_path, capsys, rate):
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.01, 0.0, SUPPLY]])
    t0 = time.monotonic()
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp, "--rate", rate))
    assert rc == 2 and time.monotonic() - t0 < 10.0
    assert f"--rate {rate}" in one_error_line(err)


def test_validate_for_a_valve_without_a_validation_module_exits_2(capsys, monkeypatch, tmp_path):
    from valve_emulators import models
    from valve_emulators.params import config_dir
    from valve_emulators.valves.brake_valve.model import BrakeValve

    class UnvalidatedValve(BrakeValve):
        name = "unvalidated_valve"

        def __init__(self, overrides=None, **kwargs):
            super().__init__(overrides, config=config_dir() / "brake_valve.yaml", **kwargs)

    real_load = models.load_class
    monkeypatch.setattr(models, "load_class", lambda target: UnvalidatedValve if target == "test:Unvalidated"
                        else real_load(target))
    from valve_emulators import valves

    valves.register(valves.Valve("unvalidated_valve", "test:Unvalidated", package=__name__))
    try:
        rc, err = run_cli(capsys, "validate", "unvalidated_valve")
    finally:
        valves.unregister("unvalidated_valve")
    assert rc == 2
    assert "unvalidated_valve has no validation module" in one_error_line(err) and "brake_valve" in err


# -- params files: silently ignored -----------------------------------------------------------
def test_a_flat_params_file_naming_a_physical_parameter_is_refused_not_ignored(tmp_path, capsys):
    params = tmp_path / "flat.yaml"
    params.write_text("D4: 0.08\n")
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.01, 0.0, SUPPLY]])
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp, "--params", str(params)))
    assert rc == 2
    assert f"{params}:1: unknown node setting 'D4' (a physical parameter goes under 'physics:')" in one_error_line(err)


@pytest.mark.parametrize("line,message", [
    ("rate_hz: -5", "rate_hz = -5 is outside [1, 100000]"),
    ("input_timeout_s: nonsense", "parameter 'input_timeout_s' must be a number, got 'nonsense'"),
])
def test_bad_node_settings_in_a_params_file_are_refused_with_file_and_line(tmp_path, capsys, line, message):
    params = tmp_path / "p.yaml"
    params.write_text(f"/**:\n  ros__parameters:\n    {line}\n    physics:\n      D4: 0.07\n")
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.01, 0.0, SUPPLY]])
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp, "--params", str(params)))
    assert rc == 2
    assert f"{params}:3: {message}" in one_error_line(err)


def test_the_rate_of_a_params_file_is_the_rate_simulate_runs_at(tmp_path, capsys):
    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters:\n    rate_hz: 500.0\n")
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.1, 0.0, SUPPLY]])
    assert main(simulate_args(tmp_path, inp, "--params", str(params))) == 0
    assert "50 ticks at 500 Hz" in capsys.readouterr().out


# -- numbers: misread -------------------------------------------------------------------------
def test_set_1e30_is_read_as_a_number_and_refused_as_implausible(tmp_path, capsys):
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.01, 0.0, SUPPLY]])
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp, "--set", "D4=1e30"))
    assert rc == 2
    assert ("--set D4=1e30: brake_valve parameter D4 = 1e+30 m is outside its plausible range [0.000762, 7.62] m"
            in one_error_line(err))
    assert create("brake_valve", overrides=parse_assignments(["D4=7.5e-2"])).value("D4") == 0.075


def test_set_delivery_volume_minus_1e_6_is_refused_as_implausible_not_as_text(tmp_path, capsys):
    inp = write_csv(tmp_path / "in.csv", [[0.0, 0.0, SUPPLY], [0.01, 0.0, SUPPLY]])
    rc, err = run_cli(capsys, *simulate_args(tmp_path, inp, "--set", "delivery_volume=-1e-6"))
    assert rc == 2
    assert "delivery_volume = -1e-06 m^3 is outside its plausible range" in one_error_line(err)
    assert "must be a number" not in err


def test_digit_separators_are_refused_in_set_and_in_params_files(tmp_path):
    """``0.00_5`` is YAML 1.1's 0.005 but ROS's text: refused everywhere, never read as 0.005."""
    with pytest.raises(ParameterError, match=r"--set contact_width=0.00_5: parameter 'contact_width' must be a "
                       r"number, got '0.00_5' \(digit separators"):
        create("brake_valve", overrides=parse_assignments(["contact_width=0.00_5"]))
    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters:\n    physics:\n      L4: 0.00_5\n")
    with pytest.raises(ParameterError, match=rf"{params}:4: parameter 'L4' must be a number, got '0.00_5'"):
        create("brake_valve", params_file=params)
    params.write_text("/**:\n  ros__parameters:\n    physics:\n      supply_volume: 1e-3\n")
    assert create("brake_valve", params_file=params).value("supply_volume") == 1e-3
    assert ParameterFile.load(params).model["supply_volume"].origin == f"{params}:4"


# -- run-time parameter updates: accepted and broken ---------------------------------------------
@pytest.mark.parametrize("name,value", [("physics.D4", 1e30), ("physics.supply_volume", 1e-30)])
def test_an_implausible_physics_update_on_a_running_brake_node_is_refused(name, value):
    from valve_emulators.nodes.updates import ParameterUpdater

    model = create("brake_valve")
    updater = ParameterUpdater("brake_valve", "thesis", {k: p.value for k, p in model.parameters.items()},
                               ["thesis", "finite_reservoir"])
    with pytest.raises(ParameterError, match=rf"parameter update {name}: brake_valve parameter "
                       rf"{name.split('.')[1]} = {re.escape(f'{value:g}')} m\S* is outside its plausible range"):
        updater.plan([(name, value)])
    plan = updater.plan([("physics.D4", 0.07), ("rate_hz", 500.0)])
    assert plan.model.value("D4") == 0.07 and plan.settings == {"rate_hz": 500.0}


@pytest.mark.ros
def test_the_node_answers_a_refused_update_with_successful_false_and_the_reason():
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from valve_emulators.nodes.valve_node import ValveNode

    context = rclpy.Context()
    rclpy.init(context=context)
    node = ValveNode("brake_valve", context=context)
    try:
        result = node.set_parameters([Parameter("physics.D4", Parameter.Type.DOUBLE, 1e30)])[0]
        assert not result.successful
        assert "D4 = 1e+30 m is outside its plausible range" in result.reason
        assert node.model.value("D4") == 0.0762
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


# -- rig check: too weak --------------------------------------------------------------------------
def _rig(valve_extra: dict | None = None, supervisor: dict | None = None, valves: list | None = None) -> dict:
    entry = {"valve": "brake_valve", "namespace": "/a", **(valve_extra or {})}
    rig = {"valves": valves or [entry]}
    if supervisor is not None:
        rig["supervisor"] = supervisor
    return {"rig": rig}


@pytest.mark.parametrize("doc,message", [
    (_rig({"rate_hz": -10}), r"valves\[0\]: rate_hz = -10 is outside \[1, 100000\]"),
    (_rig(supervisor={"max_restarts": -1}), r"max_restarts = -1 must be a whole number in \[0, 1000\]"),
    (_rig(supervisor={"max_restarts": 2.7}), r"max_restarts = 2.7 must be a whole number"),
    (_rig(supervisor={"restart_window_s": -5.0}), r"restart_window_s = -5.0 must be a number in"),
    (_rig(supervisor={"stop_timeout_s": -1.0}), r"stop_timeout_s = -1.0 must be a number in"),
    (_rig(supervisor={"max_restart": 3}), r"supervisor: unknown key\(s\) \['max_restart'\]"),
    (_rig(valves=[{"valve": "brake_valve", "namespace": "/a"}, {"valve": "ehpv", "namespace": "/a"}]),
     r"valves\[1\]: namespace /a appears twice \(valves\[0\] is there"),
    (_rig({"set": {"D4": 1e30}}), r"valves\[0\] \(/a\): set.D4: brake_valve parameter D4 = 1e\+30 m is outside"),
])
def test_up_check_refuses_what_would_crash_loop_or_mix_data(doc, message):
    with pytest.raises(RigError, match=message):
        parse_rig(doc)


def test_up_check_exits_2_naming_the_rig_file_line(tmp_path, capsys):
    rig = tmp_path / "rig.yaml"
    rig.write_text("rig:\n  valves:\n    - valve: brake_valve\n      namespace: /a\n      rate_hz: -10\n")
    rc, err = run_cli(capsys, "up", str(rig), "--check")
    assert rc == 2
    assert f"{rig}:5: valves[0]: rate_hz = -10 is outside [1, 100000]" in one_error_line(err)
    assert load_rig(Path(__file__).resolve().parent.parent / "config" / "rig_default.yaml").valves


def test_every_gap_fit_bound_lies_inside_the_plausible_ranges():
    """The gap diagnosis fits effect parameters within their bounds: no corner may be refused mid-fit."""
    import itertools

    from valve_emulators.gap.effects import catalogue
    from valve_emulators.models import VALVES

    checked = 0
    for effect in catalogue():
        if not hasattr(effect, "overrides"):
            continue
        for valve in VALVES:
            model = create(valve)
            names = [p.name for p in effect.parameters]
            try:
                effect.overrides(model, {p.name: p.lower for p in effect.parameters})
            except (KeyError, TypeError, ValueError):
                continue  # the effect is not one of this valve's
            for corner in itertools.product(*[(p.lower, p.upper) for p in effect.parameters]):
                try:
                    effect.augment_model(model, dict(zip(names, corner)))
                except ParameterError:
                    raise
                except ValueError as exc:
                    assert "no model variant reads" in str(exc)
                    break
                checked += 1
    assert checked >= 20
