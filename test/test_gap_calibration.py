"""Parameter error before missing physics: the declared uncertain parameters are calibrated first.

A truth that is the shipped model with two of its declared uncertain
parameters moved inside their bounds (and nothing else) must come out as
``parameter_error`` with no effect named; a truth with moved parameters and
one catalogue effect must name the effect and report both shares of the
held-out gap. The diagnosis is not told the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark, calibration
from valve_emulators.gap.effects import ParameterEffect, catalogue
from valve_emulators.models import VALVES, create

#: valve -> declared parameters moved inside their bounds (the truth)
MOVED = {
    "brake_valve": {"piston_friction": 40.0, "delivery_volume": 7.0e-4},
    "servo_valve": {"spool_spring_stiffness": 5.0e4, "nozzle_discharge_coefficient": 0.68},
    "ehpv": {"modulating_spring_preload": 27.0, "bias_spring_preload": 14.0},
    "epva": {"valve_spring_rate": 1.2e4, "piston_damping": 50.0},
}


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_every_valve_declares_uncertain_parameters_with_bounds_and_a_source(valve):
    model = create(valve)
    assert len(model.uncertain) >= 2
    effect_targets = set()
    for eff in catalogue():
        effect_targets |= set(eff.requires_parameters)
        if isinstance(eff, ParameterEffect):
            effect_targets |= {t for t, _ in eff.targets.values()}
    for p in model.uncertain:
        assert p.name in model.parameter_names, p.name
        assert p.lower < model.value(p.name) < p.upper, (p.name, p.lower, model.value(p.name), p.upper)
        assert p.source and p.unit == model.parameters[p.name].unit, (p.name, p.unit, model.parameters[p.name].unit)
        # calibration must not be able to absorb a catalogue effect by its own parameter
        assert p.name not in effect_targets, p.name
    for name, value in MOVED[valve].items():
        p = next(q for q in model.uncertain if q.name == name)
        assert p.lower < value < p.upper and not math.isclose(value, model.value(name))


@pytest.mark.slow
@pytest.mark.parametrize("calibration_set", ["declared", "identifiable"])
@pytest.mark.parametrize("valve", sorted(MOVED))
def test_a_parameter_error_only_truth_is_parameter_error_and_names_no_effect(valve, calibration_set):
    model = create(valve)
    truth = model.with_parameters(MOVED[valve])
    case = benchmark.make_case(truth, 0, None, np.random.default_rng(61))
    diag = Diagnosis(model, calibration_set=calibration_set).fit(case.train, case.heldout)
    v = diag.verdict_
    assert v.status == "parameter_error", v.reason
    assert v.effect is None and v.confidence == "high"
    assert v.parameter_share >= 0.8 and v.missing_physics_share == 0.0, v.to_dict()
    cal = diag.to_dict()["calibration"]
    assert cal["status"] == "accepted" and cal["heldout_reduction"] >= 0.8
    names = {p["name"] for p in cal["parameters"]}
    if calibration_set == "declared":
        assert names == {p.name for p in model.uncertain}
    else:  # chosen by their sensitivity from the pool (test_gap_identify.py)
        assert names <= {p.name for p in calibration.calibration_pool(model)}
        assert len(names) == diag.calibration_.n_params <= calibration.MAX_DIRECTIONS
    # the shipped model's gap was well beyond the noise: this is not a clean case
    assert diag.baseline_["heldout"].excess_gap > 5.0 * diag.calibration_.baseline["heldout"].excess_gap
    # every candidate is scored against the calibrated baseline and, beside it, the shipped one
    fitted = [f for f in diag.candidates_ if f.status == "fitted"]
    assert fitted and all(f.heldout_reduction_shipped is not None for f in fitted)
    assert {f.fitted_on for f in fitted} <= {"shipped", "calibrated"}


@pytest.mark.slow
def test_a_parameter_error_plus_an_effect_names_the_effect_and_reports_both_shares():
    """An error in two of the declared parameters and a leaking seal, with the declared calibration.

    Not the brake valve's default (every parameter with a prior): there the pool absorbs the leakage
    (61 % of the held-out excess gap closed, the poppet spring's preload and rate and the seal rubber's
    c2 at a bound; then `parameter_error`), a known limit in docs/gap.md ("Which calibration: each
    valve's own").
    """
    model = create("brake_valve")
    truth = model.with_parameters({"piston_friction": 35.0, "delivery_volume": 6.5e-4})
    case = benchmark.make_case(truth, 0, catalogue(["seal_leakage"])[0], np.random.default_rng(62))
    diag = Diagnosis(model, calibration_set="declared").fit(case.train, case.heldout)
    v = diag.verdict_
    assert v.status == "explained" and v.effect == "seal_leakage", v.reason
    assert v.calibrated
    # calibration (friction) mimics part of the leakage (both move the hysteresis): the
    # parameter share is an upper bound, the effect's a lower one; both are reported
    assert v.parameter_share >= 0.2 and v.missing_physics_share >= 0.02, v.to_dict()
    assert v.heldout_reduction >= 0.5
    assert v.parameter_share + v.missing_physics_share + v.unexplained_share == pytest.approx(1.0)
    doc = diag.to_dict()
    assert doc["baseline"]["calibrated"]["excess_gap"] < doc["baseline"]["excess_gap"]
    top = next(c for c in doc["candidates"] if c["effect"] == "seal_leakage" and c["fitted_on"] == "calibrated")
    # against the shipped model, calibration and the effect together remove more than calibration alone
    assert top["heldout_reduction_shipped"] > v.parameter_share
    alone = next(c for c in doc["candidates"] if c["effect"] == "seal_leakage" and c["fitted_on"] == "shipped")
    assert top["score_shipped"] > alone["score_shipped"]


def test_without_calibration_the_same_truth_is_not_called_parameter_error():
    model = create("servo_valve")
    truth = model.with_parameters(MOVED["servo_valve"])
    case = benchmark.make_case(truth, 0, None, np.random.default_rng(61))
    diag = Diagnosis(model, calibrate=False, pairs=False).fit(case.train, case.heldout)
    assert diag.calibration_.status == "skipped"
    assert diag.verdict_.status != "parameter_error"
    assert diag.to_dict()["baseline"]["calibrated"] is None


def test_a_quantiser_is_refitted_from_its_values_not_failed():
    """A candidate with only step-like parameters, refitted from a start (the refit on the calibrated
    model), is searched locally from it: it used to fail (``max_nfev`` 0 for no free parameter)."""
    from valve_emulators.gap.baseline import Problem
    from valve_emulators.gap.data import whole
    from valve_emulators.gap.effects import SensorQuantization
    from valve_emulators.gap.fitting import Candidate, Evaluator, fit_candidate

    case = benchmark.perturbed_cases("epva", 7, 2026)[6]  # truth: sensor_quantization
    pb = Problem(create("epva"), [whole(case.train, "train")], [whole(case.heldout, "heldout")])
    cand = Candidate((SensorQuantization(signal="valve_lift"),))
    first = fit_candidate(pb, cand)
    assert first.status == "fitted", first.message
    moved = [{k: v * 1.3 for k, v in first.values[0].items()}]
    again = fit_candidate(pb, cand, start=moved)
    assert again.status == "fitted", again.message
    assert again.heldout is not None and set(again.uncertainty[0]) == set(first.values[0])
    # a local search: never worse on the fit data than where it started
    ev = Evaluator(pb, cand)
    assert ev.cost(again.z) <= ev.cost(ev.z_of(moved))
