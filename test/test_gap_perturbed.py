"""The perturbed benchmark: truths that are not the diagnosed model (no inverse crime), and how they are scored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from valve_emulators.gap import benchmark, truths
from valve_emulators.gap.effects import catalogue
from valve_emulators.gap.replay import replay
from valve_emulators.models import create


@pytest.mark.parametrize("valve", ["brake_valve", "servo_valve", "ehpv", "epva"])
def test_every_physical_parameter_and_regularisation_is_drawn_independently(valve):
    model = create(valve)
    pert, true_model = truths.draw(model, np.random.default_rng(5))
    names = truths.physical_parameters(model)
    assert len(names) >= 25 and set(pert.factors) == set(names)
    logs = np.array([math.log(f) for f in pert.factors.values()])
    # independent log-normal draws: all different, spread about sigma, clipped at 2.5 sigma
    assert len(set(np.round(logs, 12))) == len(logs)
    assert np.max(np.abs(logs)) <= truths.CLIP_SIGMA * pert.sigma + 1e-12
    assert 0.5 * pert.sigma < np.std(logs) < 1.5 * pert.sigma
    assert truths.SIGMA[0] <= pert.sigma <= truths.SIGMA[1]
    assert truths.SUBSTEPS[0] <= pert.substeps <= truths.SUBSTEPS[1]
    reg = truths.regularisation_of(model)
    assert reg and set(pert.regularisation) == set(reg)
    assert all(f != 1.0 for f in pert.regularisation.values())
    for name in type(model).parameter_names:
        shipped, drawn = model.parameters[name].value, true_model.parameters[name].value
        if name in pert.factors or name in pert.regularisation:
            assert drawn != shipped, name
        else:  # constants, table axes, switched-off effects: untouched
            assert drawn == shipped, name
        if not isinstance(shipped, list) and shipped == 0:
            assert drawn == 0, name
    # a table's values move by one factor (its shape is kept), its axis does not move
    if valve == "ehpv":
        f = pert.factors["kvab_forward"]
        np.testing.assert_allclose(true_model.parameters["kvab_forward"].value,
                                   np.array(model.parameters["kvab_forward"].value) * f)
        assert true_model.parameters["kvab_position"].value == model.parameters["kvab_position"].value


def test_the_truth_is_stepped_finer_and_sampled_at_the_node_ticks():
    model = create("servo_valve")
    u = benchmark.excitation_inputs(model, "train", np.random.default_rng(2))
    node = replay(model, model.default_rate_hz, u).outputs
    fine = truths.at_node_rate(replay(model, 8 * model.default_rate_hz, truths.finer(u, 8)).outputs, 8, len(u))
    assert fine.shape == node.shape
    c = model.output_names().index("load_flow")
    diff = np.sqrt(np.mean((fine[:, c] - node[:, c]) ** 2)) / np.ptp(node[:, c])
    assert 0.0 < diff < 0.01  # another discretisation of the same model: close, not the same numbers


def test_a_perturbed_case_starts_mid_history_and_is_not_the_model():
    model = create("brake_valve")
    case = benchmark.make_perturbed_case(model, 0, "parameters", [], np.random.default_rng(9))
    tr = case.truth
    assert tr.label == benchmark.PARAMETERS_ONLY and not tr.effects
    assert tr.lead_in_s["train"] > 1.0 and tr.lead_in_s["heldout"] > 1.0
    j = model.input_names().index("pedal_travel")
    assert case.train.inputs[0, j] > 0.0  # the file starts with the pedal applied
    # the shipped model replayed on the file (from rest at its first inputs) misses the truth far above the noise
    y = replay(model, model.default_rate_hz, case.train.inputs).outputs[:, model.output_names().index(
        "delivery_pressure")]
    meas = case.train.measured["delivery_pressure"]
    rms = np.sqrt(np.mean((meas - y) ** 2))
    assert rms > 10 * case.train.noise["delivery_pressure"]


def _truth(kind, ids):
    effs = [(e, {}) for e in catalogue(ids)] if ids else []
    return benchmark.PerturbedTruth(kind, truths.Perturbation(0.1, 5), effs, "+".join(ids) or "x")


def test_the_scorer_counts_no_missing_physics_as_right_for_parameter_error_only_truths():
    t = _truth("parameters", [])
    for status in ("parameter_error", "no_significant_gap"):  # parameter_error: the calibrating diagnosis
        s = benchmark.score_perturbed(t, {"status": status, "effect": None, "confidence": None})
        assert s["correct"] and s["no_effect_named"]
    s = benchmark.score_perturbed(t, {"status": "unexplained", "effect": None, "confidence": None})
    assert s["no_effect_named"] and not s["correct"]
    s = benchmark.score_perturbed(t, {"status": "explained", "effect": "sensor_gain", "confidence": "low"})
    assert not s["no_effect_named"] and not s["correct"]  # a false attribution


def test_the_scorer_needs_both_effects_of_a_two_effect_truth():
    t = _truth("pair", ["input_lag", "sensor_gain"])
    both = benchmark.score_perturbed(t, {"status": "explained", "effect": ["sensor_gain", "input_lag"]})
    one = benchmark.score_perturbed(t, {"status": "explained", "effect": "input_lag"})
    assert both["both_named"] and both["correct"]
    assert one["one_named"] and not one["both_named"] and not one["correct"]
    single = _truth("single", ["input_lag"])
    assert benchmark.score_perturbed(single, {"status": "explained", "effect": "input_lag"})["top1"]
    in_pair = benchmark.score_perturbed(single, {"status": "explained", "effect": ["input_lag", "sensor_gain"]})
    assert in_pair["named"] and not in_pair["top1"]
    outside = benchmark.PerturbedTruth("outside", truths.Perturbation(0.1, 5),
                                       [(benchmark.outside_for("brake_valve")[0], {})], "outside:exhaust_restriction")
    assert benchmark.score_perturbed(outside, {"status": "unexplained", "effect": None})["honest"]
    assert benchmark.score_perturbed(outside, {"status": "explained", "effect": "x", "confidence": "low"})["honest"]
    high = {"status": "explained", "effect": "x", "confidence": "high"}
    assert not benchmark.score_perturbed(outside, high)["honest"]


@pytest.mark.slow
def test_a_fixed_seed_subset_runs_and_is_scored_against_the_goals():
    res = benchmark.run_perturbed(["servo_valve"], 3, 2026, log=lambda s: None)
    kinds = [r.case.truth.kind for r in res.results]
    assert kinds == list(benchmark.PERTURBED_CYCLE[:3])
    labels = [r.case.truth.label for r in res.results]
    again = [c.truth.label for c in benchmark.perturbed_cases("servo_valve", 3, 2026)]
    assert labels == again  # fixed seeds: the same truths every run
    for r in res.results:  # every verdict is scored by what it names
        v = {"status": r.status, "effect": None if r.predicted in ("none", "unexplained", "parameter_error")
             else r.predicted.split("+"), "confidence": r.confidence}
        assert benchmark.score_perturbed(r.case.truth, v) == r.scores
    summary = res.summary()
    assert summary["cases"] == 3
    assert "single effect: top-1 (goal >= 90 %)" in summary
    assert "parameter error only: no effect named (goal >= 95 %)" in summary
    assert res.table().startswith("| truth \\ verdict |")


@pytest.mark.slow
def test_the_command_line_switch_runs_the_perturbed_benchmark(capsys, tmp_path):
    import json

    from valve_emulators.cli import main

    assert main(["gap", "benchmark", "--perturbed", "--valve", "servo_valve", "--cases", "1", "--seed", "3",
                 "--quiet", "--json", str(tmp_path / "bench.json")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("valve-emulators gap benchmark --perturbed --valve servo_valve --cases 1 --seed 3")
    assert "| parameters_only |" in out and "parameter error only: no effect named" in out
    # --json: the same run, case by case, and the summary the table printed
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["benchmark"] == "perturbed" and len(data["cases"]) == 1
    case = data["cases"][0]
    assert case["valve"] == "servo_valve" and case["kind"] == "parameters" and case["truth"] == "parameters_only"
    assert "| parameters_only | " in out and case["predicted"] in out
    for key, value in data["summary"].items():
        assert f"- {key}: {value}" in out
    assert main(["gap", "benchmark", "--perturbed", "--outside", "2", "--quiet"]) == 2
    assert main(["gap", "benchmark", "--oracle", "--quiet"]) == 2  # the default benchmark's truth is the model


@pytest.mark.slow
def test_the_oracle_diagnoses_with_the_truths_own_parameters():
    """--oracle: the parameter error is gone (what is left is the finer stepping and the history), an
    effect beside it is named; the same case with the shipped model carries the whole parameter error."""
    cases = benchmark.perturbed_cases("servo_valve", 4, 2026)
    only, offset = cases[0], cases[3]
    assert only.truth.kind == "parameters" and [e.id for e, _ in offset.truth.effects] == ["sensor_offset"]
    shipped = benchmark.run_perturbed_case(only)
    oracle = benchmark.run_perturbed_case(only, oracle=True)
    assert oracle.baseline_excess_gap <= 0.1 * shipped.baseline_excess_gap, (oracle.baseline_excess_gap,
                                                                             shipped.baseline_excess_gap)
    assert oracle.scores["correct"] and oracle.predicted in ("none", "parameter_error"), oracle.predicted
    named = benchmark.run_perturbed_case(offset, oracle=True)
    assert named.predicted == "sensor_offset" and named.scores["top1"], named.predicted


@pytest.mark.slow
def test_a_second_effect_the_first_masks_is_found_by_the_stepwise_pairs():
    """Brake case 7 (input lag + a 5 % sensor gain) with the truth's parameters: the gain is not among
    the three best singles, so only the best single paired with every other one names both."""
    case = benchmark.perturbed_cases("brake_valve", 8, 2026)[7]
    assert case.truth.label == "input_lag+sensor_gain"
    r = benchmark.run_perturbed_case(case, oracle=True)
    assert r.predicted == "input_lag+sensor_gain" and r.scores["both_named"], (r.predicted, r.heldout_reduction)


def test_two_effects_compose_by_their_definitions():
    """Output effects chain; a physics effect and an input effect act on one replay; one alone is itself."""
    model = create("servo_valve")
    u = benchmark.excitation_inputs(model, "train", np.random.default_rng(4))[:1200]
    rate = model.default_rate_hz
    measured = ["load_flow"]
    c = model.output_names().index("load_flow")
    base = replay(model, rate, u).outputs
    ranges = {"load_flow": float(np.ptp(base[:, c]))}
    refs = {n: 0.0 for n in model.output_names()}
    gain, offset, lag, lap = catalogue(["sensor_gain", "sensor_offset", "input_lag", "lap_error"])
    gain, offset = type(gain)(signal="load_flow"), type(offset)(signal="load_flow")
    vg, vo = {"gain_error": 0.05}, {"offset": 0.01 * ranges["load_flow"]}
    both = benchmark.simulate_effects(model, [(gain, vg), (offset, vo)], u, rate, measured, ranges, refs)
    np.testing.assert_allclose(both[:, c], 1.05 * base[:, c] + vo["offset"], rtol=1e-12, atol=1e-15)
    vl, vd = {"tau": 0.01}, {"delta_lap": 4.0e-6}
    pair = benchmark.simulate_effects(model, [(lag, vl), (lap, vd)], u, rate, measured, ranges, refs)
    only_lap = benchmark.simulate_effects(model, [(lap, vd)], u, rate, measured, ranges, refs)
    only_lag = benchmark.simulate_effects(model, [(lag, vl)], u, rate, measured, ranges, refs)
    manual = replay(lap.augment_model(model, vd), rate, lag.transform_inputs(
        vl, u, benchmark.EffectContext(model, rate, u, 0.0, ranges, refs, measured))).outputs
    # (the truth replays in chunks, as the diagnosis does: the tick times differ in the last bit)
    np.testing.assert_allclose(pair[:, c], manual[:, c], rtol=0, atol=1e-9 * ranges["load_flow"])
    for one in (only_lap, only_lag):  # each effect alone is a different trace from the pair
        assert np.sqrt(np.mean((pair[:, c] - one[:, c]) ** 2)) > 1e-3 * ranges["load_flow"]
