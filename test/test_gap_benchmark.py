"""The diagnosis names withheld effects on generated cases (a fixed-seed subset of the benchmark).

Each truth is the shipped model plus one catalogue effect with random
parameters in its realistic range, replayed through the same stepper on a
training excitation (steps, ramps) and a different held-out one (sines, a
chirp), plus 0.1 % measurement noise. The diagnosis is not told the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark
from valve_emulators.gap.effects import catalogue
from valve_emulators.models import create

pytestmark = pytest.mark.slow  # the gap benchmark: minutes

#: (valve, effect id, seed): one per kind of augmentation (input, output, physics)
CASES = [
    ("brake_valve", "input_lag", 11),
    ("brake_valve", "sensor_offset", 12),
    ("brake_valve", "seal_leakage", 13),
    ("brake_valve", "supply_droop", 14),
    ("servo_valve", "lap_error", 15),
    ("servo_valve", "magnetic_hysteresis", 16),
    ("servo_valve", "line_losses", 17),
    ("servo_valve", "temperature", 18),
    ("ehpv", "pilot_friction", 19),
    ("ehpv", "flow_force", 20),
    ("epva", "latch_compliance", 21),
    ("epva", "input_delay", 22),
]


@pytest.mark.parametrize("valve,effect,seed", CASES, ids=[f"{v}-{e}" for v, e, _ in CASES])
def test_a_withheld_effect_is_named_and_removes_most_of_the_held_out_gap(valve, effect, seed):
    model = create(valve)
    case = benchmark.make_case(model, 0, catalogue([effect])[0], np.random.default_rng(seed))
    diag = Diagnosis(model).fit(case.train, case.heldout)
    v = diag.verdict_
    assert v.status == "explained", v.reason
    assert v.effect == effect, f"truth {effect} {case.truth.values}, verdict {v.effect}: {v.reason}"
    assert v.heldout_reduction >= 0.7
    # the fitted parameters are near the truth (within 20 % of the parameter's fit range)
    eff = next(f for f in diag.candidates_ if f.candidate.ids == [effect])
    ctx = diag.problem_.context(0)
    for p, (lo, hi, log) in zip(eff.candidate.effects[0].parameters, eff.candidate.effects[0].bounds(ctx)):
        true, fitted = case.truth.values[p.name], eff.values[0][p.name]
        if log:
            assert abs(np.log(fitted / true)) <= 0.2 * np.log(hi / lo), (p.name, true, fitted)
        else:
            assert abs(fitted - true) <= 0.2 * (hi - lo), (p.name, true, fitted)


@pytest.mark.parametrize("valve,seed", [("brake_valve", 21), ("servo_valve", 22), ("ehpv", 23), ("epva", 24)])
def test_no_false_alarm_on_a_clean_case(valve, seed):
    """The truth is the model itself plus noise: the verdict must be no_significant_gap."""
    model = create(valve)
    case = benchmark.make_case(model, 0, None, np.random.default_rng(seed))
    diag = Diagnosis(model).fit(case.train, case.heldout)
    assert diag.verdict_.status == "no_significant_gap", diag.verdict_.reason
    assert diag.verdict_.effect is None
    # and no candidate earns a meaningful held-out reduction with a positive score
    assert not any((f.score or -1) > 0 and (f.heldout_reduction or 0) > 0.5 for f in diag.candidates_)


def test_benchmark_run_reports_accuracy_reduction_and_false_alarms():
    res = benchmark.run(["servo_valve"], 3, 5, log=lambda s: None)
    summary = res.summary()
    assert summary["cases"] == 3
    assert "top-1 accuracy" in summary and "false alarms on clean cases" in summary
    table = res.table()
    assert table.startswith("| truth \\ verdict |")
    # the JSON of the same run (gap benchmark --json): each case as the table counts it
    import json

    data = json.loads(json.dumps(res.to_dict(), default=float))
    assert data["benchmark"] == "blind" and data["summary"] == summary
    assert [(c["truth"], c["predicted"]) for c in data["cases"]] == [(r.case.truth.label, r.predicted)
                                                                      for r in res.results]
    for c in data["cases"]:
        assert f"| {c['truth']} |" in table and c["predicted"] in table
