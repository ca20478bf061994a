"""Identifiable calibration must not take a catalogue effect's place.

``calibration.identify`` chooses the parameters to calibrate by how much of the
training residual they remove. A free physical parameter (or a few) that moves
the residual the way a catalogue effect does (a pure flow gain and a sensor's
span error) then absorbs that effect, and the verdict says ``parameter_error``
where the truth is missing physics. Each catalogue effect's sensitivity column
is computed on the same windows; a set whose span reproduces one (cosine above
``calibration.MIMIC_COSINE``) is not chosen.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark, calibration, report, verdict
from valve_emulators.gap.baseline import Problem
from valve_emulators.gap.data import whole
from valve_emulators.gap.effects import SensorGain
from valve_emulators.models import create


def test_mimicry_is_the_cosine_of_an_effect_with_the_span_of_the_parameters():
    rng = np.random.default_rng(3)
    a, b, other = rng.normal(size=(3, 500))
    cols = np.column_stack([a, b])
    orthogonal = other - cols @ np.linalg.lstsq(cols, other, rcond=None)[0]
    effects = {"in_span": 2.0 * a - 0.5 * b, "orthogonal": orthogonal}
    label, cos = calibration.mimicry(cols, effects)
    assert label == "in_span" and cos == pytest.approx(1.0, abs=1e-12)
    # a combination of the columns reproduces it; one column alone only in part
    label1, cos1 = calibration.mimicry(a[:, None], {"in_span": effects["in_span"]})
    expect = abs(np.dot(a, effects["in_span"])) / np.linalg.norm(a) / np.linalg.norm(effects["in_span"])
    assert cos1 == pytest.approx(expect, rel=1e-9) and cos1 < 0.99
    # an effect orthogonal to the span is not mimicked, whatever its size or sign
    assert calibration.mimicry(cols, {"orthogonal": -1e6 * effects["orthogonal"]})[1] == pytest.approx(0.0, abs=1e-9)
    assert calibration.mimicry(cols, {}) == (None, 0.0)
    assert 0.0 < calibration.MIMIC_COSINE < 1.0 and not math.isnan(calibration.MIMIC_COSINE)


def _problem(model, case):
    return Problem(model, [whole(case.train, "train")], [whole(case.heldout, "heldout")])


def _sensor_gain_case():
    """The servo valve with a span error of its flow sensor (drawn in its benchmark range), nothing else."""
    model = create("servo_valve")
    eff = SensorGain(signal="load_flow")
    case = benchmark.make_case(model, 0, eff, np.random.default_rng(81))
    assert case.truth.effect is eff and "undetectable" not in case.truth.label
    return model, case


def test_a_parameter_set_that_mimics_an_effect_is_not_chosen():
    model, case = _sensor_gain_case()
    pb = _problem(model, case)
    # without the test (every effect compared, none refused) the greedy choice takes a flow gain
    free, free_sel = calibration.identify(pb, mimic_cosine=math.inf)
    assert free, free_sel
    assert free_sel["chosen_mimicry"]["effect"] == "sensor_gain[load_flow]", free_sel
    assert free_sel["chosen_mimicry"]["cosine"] > calibration.MIMIC_COSINE
    params, sel = calibration.identify(pb)
    assert set(sel["effects_compared"]) >= {"sensor_gain[load_flow]", "temperature", "line_losses"}, sel
    assert sel["chosen_mimicry"]["cosine"] <= calibration.MIMIC_COSINE, sel
    excluded = sel["excluded_as_mimics"]
    # the servo valve's metering discharge coefficient is a pure flow gain: the span error's double
    assert excluded["metering_discharge_coefficient"]["effect"] == "sensor_gain[load_flow]", excluded
    assert {p.name for p in params}.isdisjoint(excluded)
    assert {p.name for p in free} & set(excluded)
    # switched off (mimic_cosine=None): no effect is compared, as before the test existed
    off, off_sel = calibration.identify(pb, mimic_cosine=None)
    assert "excluded_as_mimics" not in off_sel and "effects_compared" not in off_sel
    assert [p.name for p in off] == [p.name for p in free]


@pytest.mark.slow
def test_a_span_error_is_named_not_absorbed_by_an_identified_flow_gain(monkeypatch):
    model, case = _sensor_gain_case()
    diag = Diagnosis(model, pairs=False, calibration_set="identifiable").fit(case.train, case.heldout)
    v = diag.verdict_
    assert v.status == "explained" and v.effect == "sensor_gain", v.reason
    assert v.heldout_reduction >= 0.8
    assert "metering_discharge_coefficient" not in diag.calibration_.selection.get("chosen", [])
    # the same diagnosis without the mimicry test: the flow gain takes the effect's place
    identify = calibration.identify
    monkeypatch.setattr(calibration, "identify", lambda pb, **kw: identify(pb, **{**kw, "mimic_cosine": None}))
    free = Diagnosis(model, pairs=False, calibration_set="identifiable").fit(case.train, case.heldout)
    assert free.verdict_.status == "parameter_error" and free.verdict_.effect is None, free.verdict_.reason
    assert "metering_discharge_coefficient" in free.calibration_.selection["chosen"]


@pytest.mark.slow
def test_declared_parameters_are_exempt_from_the_mimicry_test():
    """The EPVA with two declared parameters moved (test_gap_calibration.py's truth): its spring rate
    moves the lift as a span error does, but it is a stated uncertainty and may be calibrated."""
    model = create("epva")
    truth = model.with_parameters({"valve_spring_rate": 1.2e4, "piston_damping": 50.0})
    case = benchmark.make_case(truth, 0, None, np.random.default_rng(61))
    pb = _problem(model, case)
    params, sel = calibration.identify(pb)
    names = [p.name for p in params]
    assert {"valve_spring_rate", "piston_damping"} <= set(names), sel
    assert not {p.name for p in model.uncertain} & set(sel["excluded_as_mimics"])
    # nothing exempt: the declared spring rate is refused as a mimic of the lift sensor's span error
    _none, strict = calibration.identify(pb, exempt=())
    assert strict["excluded_as_mimics"]["valve_spring_rate"]["effect"] == "sensor_gain[valve_lift]", strict
    assert "valve_spring_rate" not in strict.get("chosen", [])


@pytest.mark.slow
def test_a_sensor_gain_that_only_stands_in_for_the_calibration_is_not_named_beside_the_effect(tmp_path):
    """Servo case 17 of seed 2026: an input delay and drawn parameter error (no sensor effect). On the shipped
    model the best pair is the delay and a load-flow gain (a flow-gain error is a gain on the reading); on the
    calibrated model that gain removes nothing, so the verdict is the delay with the calibration."""
    case = benchmark.perturbed_cases("servo_valve", 18, 2026)[17]
    assert case.truth.ids == ["input_delay"]
    diag = Diagnosis(create("servo_valve")).fit(case.train, case.heldout)
    v = diag.verdict_
    on_shipped = [f for f in diag.candidates_ if f.fitted_on == "shipped" and f.score is not None]
    best_shipped = max(on_shipped, key=lambda f: f.score)
    assert best_shipped.candidate.ids == ["input_delay", "sensor_gain"]  # what was named before
    assert v.status == "explained" and v.effect == "input_delay" and v.calibrated, v.reason
    assert v.absorbed_by_calibration == ["sensor_gain[load_flow]"]
    assert "sensor_gain[load_flow] beside it on the shipped model does what the calibration does" in v.reason
    assert v.to_dict()["absorbed_by_calibration"] == ["sensor_gain[load_flow]"]
    # the rule can refuse: the delay itself is not absorbed (it removes a share of the calibrated model's gap)
    on_cal = [f for f in diag.candidates_ if f.fitted_on == "calibrated" and f.status == "fitted"]
    assert verdict._absorbed_by_calibration(("sensor_gain", "load_flow"), on_cal)
    assert not verdict._absorbed_by_calibration(("input_delay", None), on_cal)
    md = next(p for p in report.write_report(diag, tmp_path / "report") if p.suffix == ".md")
    assert "not named, the calibration does what it did beside the effect on the shipped model: " \
           "sensor_gain[load_flow]" in md.read_text()
