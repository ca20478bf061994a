"""Calibration with a prior on every parameter (``calibration_set="prior"``).

The whole calibration pool is fitted at once, each value with a Gaussian prior
around its shipped value (MAP, Tikhonov-regularised least squares); effects are
then also fitted jointly with the pool. Checked: the solver reaches the
closed-form MAP point and its effective parameter count on a linear problem,
steps back from a combination the model refuses, and on fixed-seed truths of the
perturbed benchmark (every physical parameter drawn) it calls a parameter-error-only
truth parameter error and names a sensor offset fitted jointly with the calibration.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark, calibration, report
from valve_emulators.gap.baseline import effective_samples
from valve_emulators.models import VALVES, create
from valve_emulators.params import ParameterError


class _Linear:
    """A stand-in for an Evaluator: whitened residual ``A z - b`` (``refuse``: z[0] above it is refused)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, refuse: float | None = None) -> None:
        self.a, self.b, self.refuse = a, b, refuse
        self.evaluations = 0

    def residual(self, z: np.ndarray, *, whiten: bool = False) -> np.ndarray:
        assert whiten
        self.evaluations += 1
        if self.refuse is not None and z[0] > self.refuse:
            raise ParameterError("refused")
        return self.a @ z - self.b

    def dvalue_dz(self, z: np.ndarray) -> np.ndarray:
        return np.full(len(z), 2.0)


def _linear_problem(seed: int = 3, m: int = 400, k: int = 5):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, k)) * np.array([30.0, 10.0, 3.0, 0.3, 0.03])  # strong to unidentifiable directions
    z0 = np.full(k, 0.5)
    b = a @ (z0 + rng.normal(0, 0.05, k)) + rng.normal(size=m)
    return a, b, z0


def test_the_solver_reaches_the_map_point_and_counts_the_effective_parameters():
    a, b, z0 = _linear_problem()
    sd = np.full(len(z0), 0.1)
    ev = _Linear(a, b)
    solver = calibration.PriorSolver(z0, sd, n_jobs=2)
    z, jac = solver(ev, z0)
    assert jac is None
    r0 = a @ z0 - b
    c = min(effective_samples(r0 / np.std(r0)) / r0.size, 1.0)
    h_d = c * a.T @ a
    p = np.diag(1.0 / sd ** 2)
    z_map = z0 + np.linalg.solve(h_d + p, -c * a.T @ r0)
    assert z == pytest.approx(z_map, abs=2e-3)
    dof = float(np.trace(h_d @ np.linalg.inv(h_d + p)))
    assert solver.dof == pytest.approx(dof, rel=0.02)
    # the two weak directions are pinned by the prior: fewer effective parameters than parameters
    assert 2.5 < solver.dof < 4.0
    # posterior sd in value units (dvalue_dz = 2): the prior's for an unidentifiable direction
    assert solver.sd[-1] == pytest.approx(2.0 * 0.1, rel=0.05)
    assert solver.sd[0] < 0.01
    assert solver.cost["data"] + solver.cost["prior"] < solver.cost["start"]


def test_a_refused_combination_is_stepped_back_from_not_fatal():
    a, b, z0 = _linear_problem()
    sd = np.full(len(z0), 0.1)
    free, _ = calibration.PriorSolver(z0, sd)(_Linear(a, b), z0)
    limit = 0.5 * (z0[0] + free[0])  # the unconstrained optimum lies in the refused region
    assert free[0] > limit
    solver = calibration.PriorSolver(z0, sd)
    z, _ = solver(_Linear(a, b, refuse=limit), z0)
    assert z[0] <= limit
    assert solver.cost["data"] + solver.cost["prior"] < solver.cost["start"]


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_the_prior_is_ten_percent_of_an_undeclared_value_and_weak_on_a_declared_one(valve):
    model = create(valve)
    pool = calibration.calibration_pool(model)
    cal = calibration.Calibration(model, pool)
    sd = calibration.prior_sd(cal, pool, model)
    declared = {p.name for p in model.uncertain}
    for s, q in zip(sd, pool):
        if q.name in declared:
            assert s == calibration.DECLARED_PRIOR_SD
        else:
            assert q.log and s * math.log(q.upper / q.lower) == pytest.approx(calibration.PRIOR_SD)


@pytest.mark.slow
def test_on_perturbed_truths_parameter_error_is_called_so_and_an_offset_is_named_beside_it(tmp_path):
    cases = benchmark.perturbed_cases("servo_valve", 6, 2026)
    model = create("servo_valve")
    only = cases[5]  # every physical parameter drawn, no effect
    assert only.truth.kind == "parameters"
    diag = Diagnosis(model, calibration_set="prior").fit(only.train, only.heldout)
    v, cal = diag.verdict_, diag.calibration_
    assert cal.accepted and cal.selection["set"] == "prior", cal.reason
    assert cal.selection["pool"] == len(calibration.calibration_pool(model))
    assert 1.0 < cal.n_params < cal.selection["pool"]  # the effective count, not the pool size
    assert v.status == "parameter_error" and v.effect is None, v.reason
    assert cal.heldout_reduction >= 0.9
    offset = cases[3]  # the same kind of draw plus a flow sensor's offset
    assert [e.id for e, _ in offset.truth.effects] == ["sensor_offset"]
    diag = Diagnosis(model, calibration_set="prior").fit(offset.train, offset.heldout)
    v = diag.verdict_
    assert v.status == "explained" and v.effect == "sensor_offset", v.reason
    assert v.calibrated
    top = next(f for f in diag.candidates_ if f.candidate.ids == ["sensor_offset"] and f.fitted_on == "jointly")
    truth = offset.truth.effects[0][1]["offset"]
    assert top.values[0]["offset"] == pytest.approx(truth, rel=0.2)
    doc = diag.to_dict()
    assert doc["verdict"]["calibrated"] is True
    joint = [c for c in doc["candidates"] if c["fitted_on"] == "jointly"]
    assert joint and all(c["calibration"]["dof"] > 1.0 for c in joint if c["status"] == "fitted")
    # the JSON and the report carry the prior fit
    json_path = report.write_json(diag, tmp_path / "gap.json")
    assert json.loads(json_path.read_text())["calibration"]["selection"]["set"] == "prior"
    md = [p for p in report.write_report(diag, tmp_path / "report") if p.suffix == ".md"]
    assert md and "fitted at once, each with a Gaussian prior" in md[0].read_text()
