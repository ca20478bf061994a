"""Identifiability-driven calibration: the parameters calibrated are chosen by their sensitivity on the data.

The pool is every physical parameter with a plausible range that no catalogue
effect sets; one forward difference per pool parameter, an SVD of the
noise-whitened Jacobian, and the parameters that are identifiable and worth their
penalty chosen greedily. A truth whose error is in one undeclared parameter
must come out as parameter error with that parameter chosen by name and
fitted near its true value; the shipped model itself needs no parameter.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark, calibration, truths
from valve_emulators.gap.baseline import Problem
from valve_emulators.gap.data import whole
from valve_emulators.models import VALVES, create


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_the_pool_is_the_declared_and_the_physical_parameters_within_their_plausible_range(valve):
    model = create(valve)
    pool = calibration.calibration_pool(model)
    names = [p.name for p in pool]
    assert len(names) == len(set(names))
    assert names[:len(model.uncertain)] == [p.name for p in model.uncertain]
    assert len(pool) > 2 * len(model.uncertain)
    forbidden = calibration.effect_targets() | truths.FIXED | truths.TABLE_AXES | set(truths.regularisation_of(model))
    declared = {p.name for p in model.uncertain}
    for p in pool:
        if p.name in declared:
            continue
        par = model.parameters[p.name]
        assert p.name not in forbidden and not p.name.endswith("_initial"), p.name
        assert not isinstance(par.value, list)
        v = float(par.value)
        assert p.log and p.lower < v < p.upper, (p.name, p.lower, v, p.upper)
        assert p.upper / v <= calibration.POOL_SPAN * (1 + 1e-12) and v / p.lower <= calibration.POOL_SPAN * (1 + 1e-12)
        if par.plausible is not None:
            assert par.plausible[0] <= p.lower and p.upper <= par.plausible[1], p.name


def _problem(model, case):
    return Problem(model, [whole(case.train, "train")], [whole(case.heldout, "heldout")])


def test_the_shipped_model_needs_no_parameter():
    model = create("servo_valve")
    case = benchmark.make_case(model, 0, None, np.random.default_rng(71))
    params, sel = calibration.identify(_problem(model, case))
    assert params == [] and sel["directions"] == 0, sel
    assert sel["replays"] == sel["pool"] + 1


#: an undeclared parameter of the servo valve moved (the torque motor's armature damping, +40 %)
UNDECLARED = {"armature_damping": 1.5e-3 * 1.4}


@pytest.mark.slow
def test_an_undeclared_parameter_error_is_found_by_name_and_called_parameter_error():
    model = create("servo_valve")
    assert not set(UNDECLARED) & {p.name for p in model.uncertain}
    truth = model.with_parameters(UNDECLARED)
    case = benchmark.make_case(truth, 0, None, np.random.default_rng(72))
    diag = Diagnosis(model, pairs=False, calibration_set="identifiable").fit(case.train, case.heldout)
    cal = diag.to_dict()["calibration"]
    sel = cal["selection"]
    assert sel["set"] == "identifiable" and "fallback" not in sel, sel
    chosen = [p["name"] for p in cal["parameters"]]
    assert chosen == sel["chosen"] == ["armature_damping"], sel
    assert sel["replays"] == len(calibration.calibration_pool(model)) + 1
    v = diag.verdict_
    assert v.status == "parameter_error" and v.effect is None, v.reason
    assert cal["heldout_reduction"] >= 0.8
    fitted = diag.calibration_.values["armature_damping"]
    assert fitted == pytest.approx(UNDECLARED["armature_damping"], rel=0.1)
    # the BIC penalty counts the calibrated parameters actually fitted
    assert diag.calibration_.n_params == len(chosen)
    # the declared three (which mimic it through the spool's gains)
    declared = Diagnosis(model, pairs=False, calibration_set="declared").fit(case.train, case.heldout)
    dcal = declared.to_dict()["calibration"]
    assert {p["name"] for p in dcal["parameters"]} == {p.name for p in model.uncertain}
    assert dcal["selection"] == {"set": "declared"}


def test_an_unknown_calibration_set_is_refused():
    with pytest.raises(ValueError, match="calibration set"):
        Diagnosis(create("servo_valve"), calibration_set="all")


@pytest.mark.parametrize("valve, expected", [("servo_valve", "prior"), ("brake_valve", "prior"),
                                             ("ehpv", "declared"), ("epva", "declared")])
def test_the_default_calibration_set_is_the_valves_own(valve, expected):
    """``"auto"`` (the default) takes ``ValveModel.calibration_set``: the whole pool with a prior where the
    perturbed benchmark showed the declared parameters leave parameter error to effects (docs/gap.md)."""
    model = create(valve)
    assert model.calibration_set == expected
    assert Diagnosis(model).calibration_set == expected
    assert Diagnosis(model, calibration_set="declared").calibration_set == "declared"
