"""Parameter error before missing physics: calibrating the uncertain nominal parameters.

Every valve declares the nominal parameters its paper leaves uncertain
(``ValveModel.uncertain``: name, unit, bounds, source; e.g. the brake valve's
o-ring friction levels, "based on random guess" in Brubaker's Appendix B).
Before any effect is fitted, the diagnosis fits these on the training data:
the same bounded trust-region least squares as a smooth candidate effect
(:func:`~valve_emulators.gap.fitting.fit_candidate`, normalised parameter
space, the same fit windows and warm-ups), started from the shipped values
(few evaluations: ``12 k`` least-squares steps for ``k`` parameters).

The calibration is *accepted* when it earns its parameters on the held-out
data like a candidate does: a positive BIC score
(:func:`~valve_emulators.gap.verdict.score`) and at least :data:`MIN_GAIN` of
the held-out excess gap removed. The best effects are then refitted on top
of the calibrated model, and the verdict (:func:`~valve_emulators.gap.verdict.decide`)
lets effect alone, calibration alone and both compete on the held-out data,
and splits the held-out excess gap of the shipped model into the part
calibration closes (parameter error), the part an effect closes beyond it
(missing physics) and the rest.

Which parameters (``calibration_set``). ``"declared"``: the model's
``uncertain`` declarations, as above. ``"identifiable"`` (opt-in): chosen
on the training data by :func:`identify` from every physical parameter with a
plausible range (:func:`calibration_pool`: the declared ones with their bounds,
every other scalar physical parameter within :data:`POOL_SPAN` of its shipped
value and inside its plausible range; never a constant, a table, a
regularisation constant or a parameter a catalogue effect sets). One forward
difference per pool parameter (a 5 % step, one replay of at most
:data:`SENSITIVITY_BUDGET_S` seconds of the fit windows each) gives the
Jacobian of the noise-whitened residual in the normalised parameter space.
Parameters are then chosen greedily (forward selection, at most
:data:`MAX_DIRECTIONS`): at each step the one that, with those already chosen,
removes most of the linearised training residual (least squares on the chosen
columns, ``c = n_eff / n`` for correlated residuals), kept only while the step
removes more than the BIC penalty ``log n_eff`` and the chosen columns stay
identifiable (``c s_min^2 >=`` :data:`MIN_INFORMATION`, ``s_min`` their smallest
singular value: each direction they span is pinned to a tenth of its range, 1
sigma) and mimic no catalogue effect: each applicable effect's sensitivity
column is computed on the same windows (:func:`effect_columns`: the effect
switched on at the low end of its benchmark range), and a set of undeclared
parameters whose columns' span reproduces one (:func:`mimicry`: the cosine
between the effect's column and its projection on the span above
:data:`MIMIC_COSINE`) is not chosen, so calibration cannot win alone by
absorbing an effect through a parameter nobody declared uncertain (the servo
valve's metering discharge coefficient is a pure flow gain, cosine 1.000 with
``sensor_gain``). The declared parameters are exempt: they are the paper's
stated uncertainties, and calibration alone, effect alone and both compete
for them on held-out data as with the declared set. Those parameters are calibrated as above. None qualifies:
the declared set.

``"prior"`` (the servo and brake valves' default, ``ValveModel.calibration_set``): the
whole pool at once, each value with a Gaussian prior around its shipped value
(:data:`PRIOR_SD` of its log for an undeclared parameter, :data:`DECLARED_PRIOR_SD` of
its range for a declared one), fitted as a maximum a posteriori estimate (:class:`PriorSolver`); the BIC penalty
counts its effective parameters and the score subtracts the prior cost.
The best singles (and then the pair of the best two) are also fitted
*jointly* with the whole pool (:func:`fit_jointly`), so parameter error and
missing physics compete on one footing (docs/gap.md, "Every parameter at once,
with a prior").
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Collection, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..models.base import UncertainParameter, ValveModel
from ..params import ParameterError
from .baseline import GapSummary, Problem, effective_samples
from .effects import Effect, EffectParameter, ParameterEffect, catalogue
from .fitting import NEUTRAL_TOL, Candidate, Evaluator, Fit, fit_candidate, neutral_z

#: least held-out excess-gap reduction for a calibration to be used
MIN_GAIN = 0.05
#: which parameters are calibrated: the model's declarations (default), chosen on the data, or all with a prior
CALIBRATION_SETS = ("declared", "identifiable", "prior")
#: ``"prior"``: prior standard deviation of an undeclared parameter's error, in natural log (10 %: a
#: nominal value read off a drawing or a data sheet; the perturbed benchmark draws 5-15 %)
PRIOR_SD = 0.10
#: ``"prior"``: prior standard deviation of a declared parameter, in units of its normalised range
#: (its bounds are the paper's stated uncertainty: a weak prior inside them)
DECLARED_PRIOR_SD = 0.5
#: ``"prior"``: most Jacobians of the prior-weighted fit (each ``pool + 1`` replays of the fit windows);
#: measured on the perturbed benchmark, 6-14 until :data:`PRIOR_TOL`; at 8 the calibration alone stopped short
#: (servo case 0 of seed 2026: 98 % closed) and an effect fitted jointly after it won by finishing the fit
PRIOR_ITERATIONS = 20
#: ``"prior"``: most Jacobians of a joint fit (:func:`fit_jointly`; it starts at the converged calibration)
JOINT_ITERATIONS = 4
#: ``"prior"``: normalised forward-difference steps of its Jacobian, tried in turn until a fit moves. 1 % of a
#: pool parameter's normalised range (~0.4 % of its value) first; the EHPV's training cost is rough at that
#: step (its changes with a 0.005 and a 0.01 step of a weak parameter differ in sign, ~5e3 of 7e6) and from
#: that Jacobian no trust-region step was accepted (perturbed case 0 of seed 2026: calibration rejected,
#: 0 %); at 5 %: 94 %. 5 % throughout cost the brake valve (case 5: 95 % -> 52 % closed), hence in turn
PRIOR_STEPS = (0.01, 0.05)
#: ``"prior"``: relative tolerance (cost and step) at which its fit stops
PRIOR_TOL = 1e-4
#: an undeclared pool parameter is calibrated within shipped / SPAN .. shipped * SPAN (and its plausible range)
POOL_SPAN = 1.5
#: relative step of the sensitivity's forward differences
SENSITIVITY_STEP = 0.05
#: seconds of fit windows one sensitivity replay covers (bounds its cost: one replay per pool parameter)
SENSITIVITY_BUDGET_S = 3.0
#: most directions (= parameters) calibrated
MAX_DIRECTIONS = 4
#: least information ``c s_i^2`` of a kept direction (its 1-sigma uncertainty <= 1/sqrt of it, in range units)
MIN_INFORMATION = 100.0
#: a set of pool parameters mimics a catalogue effect when the cosine between the effect's sensitivity
#: column and its projection on the parameters' columns exceeds this (module doc); such a set is not chosen.
#: 0.99: calibrating the set would absorb >= 98 % of the effect's sum of squares on the training windows
#: (its orthogonal part is <= 14 % of it), i.e. the two are the same hypothesis on these data
MIMIC_COSINE = 0.99


class Calibration(ParameterEffect):
    """Parameters calibrated as one fitted "effect" (``set`` targets): the declared ones, or ``parameters``."""

    id = "calibration"
    title = "calibration of the uncertain nominal parameters"
    family = "parameter"
    source = "the model's `uncertain` declarations"

    def __init__(self, model: ValveModel, parameters: Sequence[UncertainParameter] | None = None) -> None:
        super().__init__()
        self.declared = tuple(model.uncertain if parameters is None else parameters)
        self.parameters = tuple(EffectParameter(p.name, p.unit, p.source, p.lower, p.upper, log=p.log,
                                                neutral=model.value(p.name)) for p in self.declared)
        self.targets = {p.name: (p.name, "set") for p in self.declared}
        self.requires_parameters = tuple(p.name for p in self.declared)

    def shipped(self) -> dict[str, float]:
        return {p.name: p.neutral for p in self.parameters}


@dataclass
class CalibrationResult:
    """What calibration did (plain attributes; ``to_dict`` is the JSON's ``calibration``)."""

    status: str  # accepted | rejected | skipped | failed
    reason: str
    declared: list[dict] = field(default_factory=list)
    shipped: dict[str, float] = field(default_factory=dict)
    values: dict[str, float] = field(default_factory=dict)
    uncertainty: dict[str, float] = field(default_factory=dict)
    fit: Fit | None = None
    heldout_reduction: float | None = None  # of the shipped held-out excess gap
    score: float | None = None
    #: how the calibrated parameters were chosen (:func:`identify`; ``{"set": "declared"}`` otherwise)
    selection: dict[str, Any] = field(default_factory=dict)
    #: the calibrated model's baseline (filled in by the diagnosis when accepted)
    baseline: dict[str, GapSummary] | None = None
    model: ValveModel | None = None

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

    #: effective number of fitted parameters of a prior-weighted calibration (:class:`PriorSolver`)
    dof: float | None = None
    #: its prior cost ``|(z - z0) / sd|^2`` (-2 log prior density, in the score's units; 0 without a prior)
    prior_cost: float = 0.0

    def alone_heldout(self) -> GapSummary | None:
        """The calibration alone's held-out gap, accepted or not (what a joint fit is measured against):
        the calibrated baseline when accepted, else its fit's held-out replay; None without a fit."""
        if self.accepted and self.baseline:
            return self.baseline["heldout"]
        return self.fit.heldout if self.fit is not None else None

    @property
    def n_params(self) -> float:
        """Number of calibrated parameters counted in the BIC penalty (the effective number with a prior)."""
        return len(self.declared) if self.dof is None else self.dof

    def at_bounds(self, tolerance: float = 0.01) -> list[str]:
        """Calibrated parameters within ``tolerance`` of their (normalised) range from a bound."""
        out = []
        for d in self.declared:
            v = self.values.get(d["name"])
            if v is None:
                continue
            lo, hi = d["bounds"]
            z = (math.log(v / lo) / math.log(hi / lo)) if d["log"] else (v - lo) / (hi - lo)
            if z <= tolerance or z >= 1.0 - tolerance:
                out.append(d["name"])
        return out

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        params = []
        for d in self.declared:
            n = d["name"]
            params.append({**d, "shipped": self.shipped.get(n), "fitted": self.values.get(n),
                           "uncertainty": self.uncertainty.get(n)})
        return {
            "status": self.status, "reason": self.reason, "parameters": params,
            "train_gap": f.train.gap if f is not None and f.train else None,
            "heldout_gap": f.heldout.gap if f is not None and f.heldout else None,
            "heldout_excess_gap": f.heldout.excess_gap if f is not None and f.heldout else None,
            "heldout_reduction": self.heldout_reduction, "score": self.score,
            "selection": self.selection,
            "evaluations": f.evaluations if f is not None else 0,
            "fit_data_s": f.fit_data_s if f is not None else 0.0,
            "seconds": f.seconds if f is not None else 0.0,
        }


def effect_targets() -> set[str]:
    """Every model parameter a catalogue effect sets, scales or needs (calibration must not take its place)."""
    out: set[str] = set()
    for eff in catalogue():
        out |= set(eff.requires_parameters)
        if isinstance(eff, ParameterEffect):
            out |= {t for t, _ in eff.targets.values()}
            for opts in eff.optional_targets.values():
                out |= {t for t, _ in opts}
    return out


def calibration_pool(model: ValveModel) -> list[UncertainParameter]:
    """The parameters :func:`identify` may choose from, with their calibration bounds.

    The declared ``uncertain`` ones (their bounds), then every scalar, positive physical
    parameter (:func:`~valve_emulators.gap.truths.physical_parameters`: not a constant of
    nature, a reference value, a switch, a table or a regularisation constant; not an initial
    state ``*_initial``: that is the history's, :mod:`~valve_emulators.gap.history`) that no
    catalogue effect sets, bounded to ``shipped / POOL_SPAN .. shipped * POOL_SPAN`` inside its
    plausible range (log scale).
    """
    from .truths import physical_parameters

    out = list(model.uncertain)
    taken = {p.name for p in out} | effect_targets()
    for name in physical_parameters(model):
        par = model.parameters[name]
        if name in taken or name.endswith("_initial") or isinstance(par.value, (list, bool)):
            continue
        v = float(par.value)
        if not (v > 0.0 and math.isfinite(v)):
            continue
        lo, hi = v / POOL_SPAN, v * POOL_SPAN
        if par.plausible is not None:
            lo, hi = max(lo, par.plausible[0]), min(hi, par.plausible[1])
        if not lo < v < hi:
            continue
        why = f"undeclared: shipped / {POOL_SPAN:g} .. x {POOL_SPAN:g}, inside its plausible range"
        out.append(UncertainParameter(name, par.unit, lo, hi, why, log=True))
    return out


def effect_columns(problem: Problem, ev: Evaluator, r0: np.ndarray,
                   effects: Sequence[Effect] | None = None) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Each applicable catalogue effect's sensitivity column on ``ev``'s fit windows.

    The change of the noise-whitened training residual (as :func:`identify`'s columns, the same
    windows and warm-ups) when the effect is switched on at the low end of its benchmark range
    (the smallest true effect; a nuisance parameter at its neutral value), from the shipped model:
    a secant, since most effects are off at a bound (a delay of 0). ``r0`` is the shipped model's
    residual on those windows; an effect that needs no simulation is referred to itself at its
    neutral values instead (the baseline replay, not the windowed one). Returns ``(columns by
    effect label, effects not compared and why)``: an effect whose model variant has another state
    vector cannot start a window from the baseline's recorded state.
    """
    pb = problem
    ctx0 = pb.context(0)
    cols: dict[str, np.ndarray] = {}
    skipped: dict[str, str] = {}
    windowed = any(w.run_start > 0 for w in ev.windows)
    for eff in (catalogue() if effects is None else effects):
        if eff.applies_to(pb.model):
            continue
        for bound in eff.for_signals(pb.signals):
            try:
                ev_e = Evaluator(pb, Candidate((bound,)), fit_budget_s=ev.fit_data_s)
                vals: dict[str, float] = {}
                z_neutral = neutral_z(ev_e)
                neutral = ev_e.values(z_neutral)[0]
                for p, (lo, _hi, _log, _signed) in zip(bound.parameters, bound.truth_range(ctx0)):
                    vals[p.name] = neutral[p.name] if (p.truth is None or p.nuisance) else lo
                if windowed and ev_e.simulates and len(ev_e.model_for([vals]).states) != len(pb.model.states):
                    skipped[bound.label] = "another state vector: no window can start from the baseline's state"
                    continue
                ev_e.windows = ev.windows
                ref = r0 if ev_e.simulates else ev_e.residual(z_neutral, whiten=True)
                col = ev_e.residual(ev_e.z_of([vals]), whiten=True) - ref
            except Exception as exc:  # an effect the model refuses at that value: not compared
                skipped[bound.label] = f"{type(exc).__name__}: {exc}"
                continue
            if col.shape == r0.shape and np.all(np.isfinite(col)) and float(np.dot(col, col)) > 0.0:
                cols[bound.label] = col
            else:
                skipped[bound.label] = "no finite, non-zero sensitivity on the fit windows"
    return cols, skipped


def mimicry(columns: np.ndarray, effects: dict[str, np.ndarray]) -> tuple[str | None, float]:
    """The effect whose column the span of ``columns`` reproduces best, and that cosine.

    The cosine between an effect's column ``e`` and its orthogonal projection on the span:
    ``|Q^T e| / |e|`` (``Q`` an orthonormal basis of ``columns``); 1 when a combination of the
    parameters moves the residual exactly as the effect does.
    """
    if not effects or columns.size == 0:
        return None, 0.0
    q, _ = np.linalg.qr(columns)
    best: tuple[str | None, float] = (None, 0.0)
    for label, e in effects.items():
        cos = float(np.linalg.norm(q.T @ e) / max(float(np.linalg.norm(e)), 1e-300))
        if cos > best[1]:
            best = (label, cos)
    return best


def identify(problem: Problem, *, n_jobs: int = 2, max_directions: int = MAX_DIRECTIONS,
             min_information: float = MIN_INFORMATION,
             budget_s: float = SENSITIVITY_BUDGET_S, mimic_cosine: float | None = MIMIC_COSINE,
             effects: Sequence[Effect] | None = None,
             exempt: Collection[str] | None = None) -> tuple[list[UncertainParameter], dict[str, Any]]:
    """The parameters to calibrate on ``problem``'s training data, and how they were chosen (module doc).

    Costs one replay of at most ``budget_s`` seconds of fit windows per pool parameter (plus one),
    ``n_jobs`` at a time, and one per applicable catalogue effect (:func:`effect_columns`; none
    with ``mimic_cosine=None``, which switches the mimicry test off). ``effects``: the catalogue
    effects a chosen set must not mimic (default the whole :func:`~.effects.catalogue`); ``exempt``: the
    parameters the mimicry test does not apply to (default the model's declared ``uncertain``
    ones). Returns
    ``(parameters, selection)``; ``parameters`` is empty when no parameter is identifiable, worth
    its penalty and whose undeclared part mimics no effect.
    """
    t0 = time.perf_counter()
    model = problem.model
    pool = calibration_pool(model)
    sel: dict[str, Any] = {"set": "identifiable", "pool": len(pool)}
    if not pool:
        return [], {**sel, "reason": "no parameter with a plausible range"}
    cal = Calibration(model, pool)
    ev = Evaluator(problem, Candidate((cal,)), fit_budget_s=budget_s)
    z0 = ev.z_of([cal.shipped()])
    r0 = ev.residual(z0, whiten=True)
    steps = np.zeros(len(pool))
    for j, (p, q) in enumerate(zip(cal.parameters, pool)):
        dz = (math.log1p(SENSITIVITY_STEP) / math.log(q.upper / q.lower) if q.log
              else SENSITIVITY_STEP * abs(p.neutral) / (q.upper - q.lower))
        steps[j] = dz if z0[j] + dz <= 1.0 else -dz  # away from the nearer bound

    def column(j: int) -> np.ndarray | None:
        z = z0.copy()
        z[j] += steps[j]
        try:
            return (ev.residual(z, whiten=True) - r0) / steps[j]
        except Exception:  # a step the model refuses (validate): that parameter is not used
            return None

    if n_jobs > 1:
        with ThreadPoolExecutor(max_workers=n_jobs) as pool_x:
            cols = list(pool_x.map(column, range(len(pool))))
    else:
        cols = [column(j) for j in range(len(pool))]
    ok = [j for j, c in enumerate(cols) if c is not None and np.all(np.isfinite(c))]
    sel.update(replays=len(pool) + 1, window_s=round(ev.fit_data_s, 3))
    if not ok:
        return [], {**sel, "reason": "no finite sensitivity", "seconds": time.perf_counter() - t0}
    jac = np.column_stack([cols[j] for j in ok])
    eff_cols: dict[str, np.ndarray] = {}
    if mimic_cosine is not None:
        eff_cols, eff_skipped = effect_columns(problem, ev, r0, effects)
        sel.update(mimic_cosine=mimic_cosine, effects_compared=sorted(eff_cols), effects_not_compared=eff_skipped)
    excluded: dict[str, dict[str, Any]] = {}
    # stated uncertainties: exempt from the mimicry test
    declared = {p.name for p in model.uncertain} if exempt is None else set(exempt)
    m = max(r0.size, 1)
    n_eff = effective_samples(r0 / max(float(np.std(r0)), 1e-300))
    c = min(n_eff / m, 1.0)
    sv = np.linalg.svd(jac, compute_uv=False)
    penalty = math.log(max(n_eff, 2.0))
    r2 = float(np.dot(r0, r0))
    # greedy forward selection: the column that, with those chosen, removes most of the linearised
    # training residual, while the chosen sub-Jacobian stays identifiable (its smallest singular value)
    chosen_cols: list[int] = []
    gains: list[float] = []
    infos: list[float] = []
    last = 0.0
    for _step in range(max_directions):
        best: tuple[float, float, int] | None = None
        for j in range(jac.shape[1]):
            if j in chosen_cols:
                continue
            a = jac[:, chosen_cols + [j]]
            s_min = float(np.linalg.svd(a, compute_uv=False)[-1])
            if c * s_min ** 2 < min_information:
                continue
            if mimic_cosine is not None and pool[ok[j]].name not in declared:
                # with the undeclared ones chosen it moves the residual as an effect does
                und = [i for i in chosen_cols + [j] if pool[ok[i]].name not in declared]
                label, cos = mimicry(jac[:, und], eff_cols)
                if cos > mimic_cosine:
                    name = pool[ok[j]].name
                    if name not in excluded:
                        excluded[name] = {"effect": label, "cosine": round(cos, 4),
                                          "with": [pool[ok[i]].name for i in und if i != j]}
                    continue
            coef = np.linalg.lstsq(a, r0, rcond=None)[0]
            res = r0 - a @ coef
            g = c * (r2 - float(np.dot(res, res)))
            if best is None or g > best[0]:
                best = (g, c * s_min ** 2, j)
        if best is None or best[0] - last < penalty:
            break
        chosen_cols.append(best[2])
        gains.append(best[0])
        infos.append(best[1])
        last = best[0]
    sel.update(singular_values=[float(x) for x in sv[:8]], information=[float(c * x ** 2) for x in sv[:8]],
               gain=gains, chosen_information=infos, penalty=penalty, directions=len(chosen_cols))
    if mimic_cosine is not None:
        und = [i for i in chosen_cols if pool[ok[i]].name not in declared]
        label, cos = mimicry(jac[:, und], eff_cols) if und else (None, 0.0)
        sel.update(excluded_as_mimics=excluded, chosen_mimicry={"effect": label, "cosine": round(cos, 4)})
    if not chosen_cols:
        sel.update(reason="no parameter identifiable above the noise and worth its penalty",
                   seconds=time.perf_counter() - t0)
        return [], sel
    chosen = sorted(int(ok[j]) for j in chosen_cols)
    params = [pool[j] for j in chosen]
    sel.update(chosen=[p.name for p in params], seconds=time.perf_counter() - t0,
               reason=f"{len(chosen)} of {len(ok)} parameters chosen: each removes more than its penalty "
                      f"({penalty:.1f}) of the linearised training residual, together identifiable "
                      f"(information >= {min_information:g})"
                      + ("" if mimic_cosine is None else
                         f" and mimicking no catalogue effect (cosine <= {mimic_cosine:g}; "
                         f"{len(excluded)} parameters excluded as mimics)"))
    return params, sel


class PriorSolver:
    """Maximum a posteriori fit of every pool parameter (``calibration_set="prior"``).

    Minimises ``c |r(z)|^2 + |(z - z0) / sd|^2`` over the normalised parameters ``z`` in
    [0, 1]: ``r`` the training residual on the fit windows in units of each signal's noise floor
    (:meth:`Evaluator.residual` ``whiten=True``), ``c = n_eff / n`` for its correlation (the
    effective sample count of the shipped model's residual,
    :func:`~valve_emulators.gap.baseline.effective_samples`), ``z0`` the shipped values and ``sd``
    the prior standard deviation of each parameter (:data:`PRIOR_SD` of its log for an undeclared
    one, :data:`DECLARED_PRIOR_SD` of its range for a declared one): Gaussian errors of the data
    and of the nominal values, i.e. Tikhonov-regularised nonlinear least squares (Kaipio &
    Somersalo 2005, sec. 3.3; Tarantola 2005, sec. 3.2). Bounded trust-region least squares
    (``scipy.optimize.least_squares``, TRF) with at most :data:`PRIOR_ITERATIONS` Jacobians, each
    a forward difference per parameter computed ``n_jobs`` at a time (the stepper releases the
    GIL). A direction the data do not pin stays at its shipped value instead of wandering, so all
    parameters can be fitted at once where an unregularised fit of more than a few is degenerate.

    ``z0`` may be ``None`` with ``centre`` the prior's values (one dict per effect of the candidate):
    the call then takes ``z0`` from the evaluator it fits with (no second evaluator for the centre).

    After the call: ``evaluator`` the one it fitted with; ``dof`` the effective number of fitted
    parameters, ``tr(H_d (H_d + P)^-1)``
    (``H_d`` the data's Gauss-Newton Hessian, ``P`` the prior's; Hastie, Tibshirani & Friedman
    2009, eq. 3.50), counted in the BIC penalty in place of the pool size; ``sd`` each parameter's
    posterior standard deviation (value units); ``iterations``, ``evaluations``.
    """

    def __init__(self, z0: np.ndarray | None, sd: np.ndarray, n_jobs: int = 2, iterations: int | None = None,
                 centre: Sequence[Mapping[str, float]] | None = None) -> None:
        if z0 is None and centre is None:
            raise ValueError("PriorSolver needs z0 or centre")
        self.centre = centre
        self.z0 = np.asarray(z0, float) if z0 is not None else np.full(len(sd), np.nan)
        self.max_iterations = PRIOR_ITERATIONS if iterations is None else iterations
        self.sd_z = np.asarray(sd, float)
        self.n_jobs = max(1, n_jobs)
        self.dof = float(len(sd))
        self.sd: np.ndarray = np.full(len(sd), np.nan)
        self.evaluator: Evaluator | None = None
        self.iterations = 0
        self.evaluations = 0
        self.step = PRIOR_STEPS[0]
        self.cost: dict[str, float] = {}

    def __call__(self, ev: Evaluator, z_start: np.ndarray) -> tuple[np.ndarray, None]:
        from scipy.optimize import least_squares

        self.evaluator = ev
        if self.centre is not None:
            self.z0 = ev.z_of(self.centre)
        r0 = ev.residual(self.z0, whiten=True)
        n_eff = effective_samples(r0 / max(float(np.std(r0)), 1e-300))
        root_c = math.sqrt(min(n_eff / max(r0.size, 1), 1.0))
        cache: dict[bytes, np.ndarray] = {}
        refused = float(np.sqrt(np.dot(r0, r0))) * root_c * 1e3 / math.sqrt(max(r0.size, 1)) + 1e6

        def data(z: np.ndarray) -> np.ndarray | None:
            try:
                return root_c * ev.residual(z, whiten=True)
            except ParameterError:  # a combination the model refuses (validate: a seat inside its poppet)
                return None

        def fun(z: np.ndarray) -> np.ndarray:
            key = np.asarray(z, float).tobytes()
            if key not in cache:
                cache.clear()
                d = data(z)
                # refused: a residual far above any reachable one, so the trust region steps back
                cache[key] = np.concatenate([np.full(r0.size, refused) if d is None else d, (z - self.z0) / self.sd_z])
            return cache[key]

        def jac(z: np.ndarray) -> np.ndarray:
            f0 = fun(z)

            def column(j: int) -> np.ndarray:
                first = self.step if z[j] + self.step <= 1.0 else -self.step
                for h in (first, -first):
                    zz = z.copy()
                    zz[j] = min(max(zz[j] + h, 0.0), 1.0)
                    d = data(zz)
                    if d is not None and zz[j] != z[j]:
                        return (np.concatenate([d, (zz - self.z0) / self.sd_z]) - f0) / (zz[j] - z[j])
                return np.zeros(f0.size)  # refused both ways: this parameter does not move in this step

            with ThreadPoolExecutor(max_workers=self.n_jobs) as pool_x:
                return np.column_stack(list(pool_x.map(column, range(len(z)))))

        x0 = np.clip(z_start, 0.0, 1.0)
        for self.step in PRIOR_STEPS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = least_squares(fun, x0, jac=jac, bounds=(0.0, 1.0), method="trf",
                                    max_nfev=self.max_iterations, xtol=PRIOR_TOL, ftol=PRIOR_TOL)
            if np.any(res.x != x0):  # a step was accepted: this Jacobian is good enough
                break
        k = len(self.z0)
        m = res.fun.size - k
        jd = res.jac[:m]
        h_d = jd.T @ jd
        cov = np.linalg.pinv(h_d + np.diag(1.0 / self.sd_z ** 2))
        self.dof = float(np.trace(h_d @ cov))
        self.sd = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * np.abs(ev.dvalue_dz(res.x))
        self.iterations = int(res.njev or 0)
        self.evaluations = ev.evaluations
        f = res.fun
        start = root_c * r0  # the data part at z0 (its prior part is 0): no replay again
        self.cost = {"data": float(np.dot(f[:m], f[:m])), "prior": float(np.dot(f[m:], f[m:])),
                     "start": float(np.dot(start, start))}
        return res.x, None


def prior_sd(cal: Calibration, params: Sequence[UncertainParameter], model: ValveModel) -> np.ndarray:
    """Each parameter's prior standard deviation in its normalised coordinate (:class:`PriorSolver`)."""
    declared = {p.name for p in model.uncertain}
    out = np.empty(len(params))
    for j, (p, q) in enumerate(zip(cal.parameters, params)):
        if q.name in declared:
            out[j] = DECLARED_PRIOR_SD
        elif q.log:
            out[j] = PRIOR_SD / math.log(q.upper / q.lower)
        else:
            out[j] = PRIOR_SD * abs(p.neutral) / (q.upper - q.lower)
    return out


#: ``"prior"``: prior standard deviation (normalised units) of a smooth effect parameter in a joint fit: flat
JOINT_EFFECT_SD = 1.0e3
#: ... of a rough one (a quantisation step): it keeps its single-effect value
JOINT_PINNED_SD = 1.0e-6


def fit_jointly(problem: Problem, effects: Sequence[Effect], starts: Sequence[dict[str, float]],
                calibration: CalibrationResult, *, fit_budget_s: float = 8.0, seed: int = 0, n_jobs: int = 2) -> Fit:
    """``effects`` (one or a pair) fitted together with every pool parameter (``calibration_set="prior"``).

    One :class:`PriorSolver` run over the pool (its prior) and the effects' parameters (flat, or
    pinned at their ``starts`` for a rough effect), started from the calibration's values (the shipped
    ones when it failed) and ``starts`` (the effects' own fits). Parameter error and missing physics
    are then fitted on one footing: a parameter that can mimic part of an effect takes only what its
    prior allows, and an effect that the calibration alone could not reach (a large sensor offset
    under which the calibration was rejected) is fitted with the calibration beside it. Returns the
    effects' :class:`~valve_emulators.gap.fitting.Fit` (its candidate the effects alone;
    ``calibration_values``, ``prior_cost`` and ``dof`` of the joint fit attached; scored by the caller).
    """
    model = problem.model
    params = calibration_pool(model)
    cal = Calibration(model, params)
    cand = Candidate((cal, *effects))
    sd = np.concatenate([prior_sd(cal, params, model)]
                        + [np.full(len(e.parameters), JOINT_EFFECT_SD if e.smooth else JOINT_PINNED_SD)
                           for e in effects])
    solver = PriorSolver(None, sd, n_jobs=n_jobs, iterations=JOINT_ITERATIONS, centre=[cal.shipped(), *starts])
    cal_start = {**cal.shipped(), **(calibration.values or {})}
    fit = fit_candidate(problem, cand, fit_budget_s=fit_budget_s, seed=seed, start=[cal_start, *starts],
                        solver=solver)
    k = len(params)
    if fit.status == "fitted":
        fit.calibration_values = dict(fit.values[0])
        fit.values = fit.values[1:]
        sd_e = iter(solver.sd[k:])
        fit.uncertainty = [{p.name: float(next(sd_e)) for p in e.parameters} for e in effects]
        fit.prior_cost = solver.cost["prior"]
        fit.dof = solver.dof
        if fit.z is not None:
            fit.z = fit.z[k:]
            fit.at_neutral = (solver.evaluator is not None and bool(fit.z.size) and bool(
                np.all(np.abs(fit.z - neutral_z(solver.evaluator)[k:]) <= NEUTRAL_TOL)))
    fit.candidate = Candidate(tuple(effects))
    fit.fitted_on = "jointly"
    return fit


def calibrate(problem: Problem, shipped_heldout: GapSummary, n_eff: float, *, fit_budget_s: float = 8.0,
              seed: int = 0, calibration_set: str = "declared", n_jobs: int = 2) -> CalibrationResult:
    """Fit ``problem.model``'s uncertain parameters on the training data and judge them on held-out data.

    ``calibration_set``: ``"identifiable"`` chooses them with :func:`identify` (the declared ones
    when no direction qualifies), ``"declared"`` takes ``ValveModel.uncertain``, ``"prior"`` fits
    the whole :func:`calibration_pool` at once with a prior on every value (:class:`PriorSolver`).
    """
    from .verdict import reduction, score

    if calibration_set not in CALIBRATION_SETS:
        raise ValueError(f"unknown calibration set {calibration_set!r}; one of {', '.join(CALIBRATION_SETS)}")
    model = problem.model
    params: list[UncertainParameter] = []
    selection: dict[str, Any] = {"set": "declared"}
    if calibration_set == "identifiable":
        try:
            params, selection = identify(problem, n_jobs=n_jobs)
        except Exception as exc:  # the sensitivity could not be computed: the declared set, reported
            params, selection = [], {"set": "identifiable", "reason": f"{type(exc).__name__}: {exc}"}
        if not params:
            selection["fallback"] = "declared"
    elif calibration_set == "prior":
        params = calibration_pool(model)
        selection = {"set": "prior", "pool": len(params), "prior_sd": PRIOR_SD, "declared_prior_sd": DECLARED_PRIOR_SD}
    if not params:
        params = list(model.uncertain)
    if not params:
        return CalibrationResult("skipped", f"{type(model).__name__} declares no uncertain parameters",
                                 selection=selection)
    cal = Calibration(model, params)
    declared = [p.describe() for p in cal.declared]
    shipped = cal.shipped()
    solver = None
    if calibration_set == "prior":
        solver = PriorSolver(None, prior_sd(cal, params, model), n_jobs=n_jobs, centre=[shipped])
    fit = fit_candidate(problem, Candidate((cal,)), fit_budget_s=fit_budget_s, seed=seed, start=[shipped],
                        solver=solver)
    out = CalibrationResult("failed", fit.message, declared, shipped, fit=fit, selection=selection)
    if fit.status != "fitted" or fit.heldout is None:
        return out
    out.values = dict(fit.values[0])
    out.uncertainty = dict(fit.uncertainty[0]) if fit.uncertainty else {}
    if solver is not None:
        out.dof = solver.dof
        out.prior_cost = solver.cost["prior"]
        out.uncertainty = {p.name: float(v) for p, v in zip(cal.parameters, solver.sd)}
        selection.update(dof=round(solver.dof, 2), iterations=solver.iterations, step=solver.step, cost=solver.cost)
    red, _raw = reduction(shipped_heldout, fit.heldout)
    out.heldout_reduction = red
    out.score = score(shipped_heldout, fit.heldout, out.n_params, n_eff) - out.prior_cost
    if solver is not None:  # only the parameters that moved beyond a tenth of their prior are worth reading
        shown = {k: v for k, v, z, z0, sd in zip(out.values, out.values.values(), fit.z, solver.z0, solver.sd_z)
                 if abs(z - z0) > 0.1 * sd}
    else:
        shown = out.values
    moved = ", ".join(f"{k} {shipped[k]:.4g} -> {v:.4g}" for k, v in shown.items())
    if red is not None and red >= MIN_GAIN and out.score > 0.0 and math.isfinite(out.score):
        out.status = "accepted"
        out.reason = (f"calibration ({moved}) removes {red:.0%} of the shipped model's held-out excess gap "
                      f"(score {out.score:.1f})")
        out.model = cal.augment_model(model, out.values)
    else:
        out.status = "rejected"
        red_txt = "-" if red is None else f"{red:.0%}"
        out.reason = (f"calibration ({moved}) removes {red_txt} of the held-out excess gap with score "
                      f"{out.score:.1f}: not used (needs >= {MIN_GAIN:.0%} and a positive score)")
    return out


__all__ = ["CALIBRATION_SETS", "Calibration", "CalibrationResult", "MIMIC_COSINE", "MIN_GAIN", "PriorSolver",
           "calibrate", "fit_jointly", "calibration_pool", "effect_columns", "effect_targets", "identify", "mimicry",
           "prior_sd"]
