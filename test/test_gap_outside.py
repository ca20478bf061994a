"""Honesty: an effect outside the catalogue is not attributed, and still located.

Brake valve: a restricted exhaust port (a discharge coefficient of 0.15-0.35 on
eq. 3.26's exhaust area), which no catalogue effect describes; it slows only
the release. The other valves' out-of-catalogue truths (each valve's ``gap.OUTSIDE``, ``benchmark.outside_for``):
the EHPV's reverse main-stage conductance 10-20 % low (only reverse flow), a
servo valve's torque-motor null bias (the flow curve shifted along the
current), an EPVA's restricted supply inlet (a slower charge, a lower lift).
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark
from valve_emulators.gap.effects import catalogue
from valve_emulators.models import create
from valve_emulators.valves.brake_valve.gap import ExhaustRestriction

pytestmark = pytest.mark.slow  # module fixture and tests run the out-of-catalogue gap cases


@pytest.fixture(scope="module")
def diagnosis():
    model = create("brake_valve")
    case = benchmark.make_case(model, 0, ExhaustRestriction(), np.random.default_rng(31), outside=True)
    assert "exhaust_restriction" not in [e.id for e in catalogue()]
    return Diagnosis(model).fit(case.train, case.heldout)


def test_the_verdict_is_unexplained_or_a_low_confidence_family(diagnosis):
    v = diagnosis.verdict_
    assert v.status == "unexplained" or (v.status == "explained" and v.confidence == "low"), v.reason


def test_the_localisation_points_at_the_release_regime(diagnosis):
    regimes = {r["regime"]: r for r in diagnosis.localization_ if r["kind"] == "regime"}
    worst = max(regimes, key=lambda k: regimes[k]["share"])
    assert worst == "release"
    assert regimes["release"]["share"] > 0.8
    assert regimes["release"]["share"] > regimes["release"]["time_fraction"]


@pytest.mark.parametrize("valve,seed", [("servo_valve", 32), ("ehpv", 33), ("epva", 34)])
def test_other_valves_out_of_catalogue_truths_are_honest_and_located(valve, seed):
    model = create(valve)
    effect = benchmark.outside_for(valve)[0]
    assert effect.id not in [e.id for e in catalogue()]
    case = benchmark.make_case(model, 0, effect, np.random.default_rng(seed), outside=True)
    diag = Diagnosis(model).fit(case.train, case.heldout)
    v = diag.verdict_
    # issue 12: calibrating the declared parameters may mimic part of an undeclared cause (the EPVA's
    # inlet restriction by its spring and damping); honest then is parameter_error with low confidence
    assert v.status == "unexplained" or (v.status in ("explained", "parameter_error") and v.confidence == "low"), \
        v.reason
    regimes = {r["regime"]: r for r in diag.localization_ if r["kind"] == "regime"}
    worst = max(regimes, key=lambda k: regimes[k]["share"])
    assert worst in effect.regimes, (worst, effect.regimes)
    assert sum(regimes[r]["share"] for r in effect.regimes) > sum(regimes[r]["time_fraction"] for r in effect.regimes)
