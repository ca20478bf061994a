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
"""

from __future__ import annotations

import math
import time
from collections.abc import Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..models.base import UncertainParameter, ValveModel
from .baseline import GapSummary, Problem, effective_samples
from .effects import Effect, EffectParameter, ParameterEffect, catalogue
from .fitting import Candidate, Evaluator, Fit, fit_candidate, neutral_z

#: least held-out excess-gap reduction for a calibration to be used
MIN_GAIN = 0.05
#: which parameters are calibrated: the model's declarations (default) or chosen on the data
CALIBRATION_SETS = ("declared", "identifiable")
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

    @property
    def n_params(self) -> int:
        """Number of calibrated parameters (counted in the BIC penalty)."""
        return len(self.declared)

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


def _whitened_residual(ev: Evaluator, z: np.ndarray) -> np.ndarray:
    """:meth:`Evaluator.residual` with every signal divided by its noise floor (in range units)."""
    values = ev.values(z)
    model = ev.model_for(values)
    pb = ev.problem
    parts = []
    for w in ev.windows:
        y = ev.outputs(values, w.rec, w.run_start, w.score_stop, model=model)
        d = pb.residuals(pb.train[w.block], y, start=w.run_start, stop=w.score_stop)
        for s_ in pb.signals:
            r = d[s_][max(0, w.score_start - max(pb.train[w.block].start, w.run_start)):]
            scale = max(pb.noise[s_] / pb.ranges[s_], 1e-9)
            parts.append(np.where(np.isfinite(r), r, 0.0) / scale)
    return np.concatenate(parts) if parts else np.zeros(1)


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
                ref = r0 if ev_e.simulates else _whitened_residual(ev_e, z_neutral)
                col = _whitened_residual(ev_e, ev_e.z_of([vals])) - ref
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
    r0 = _whitened_residual(ev, z0)
    steps = np.zeros(len(pool))
    for j, (p, q) in enumerate(zip(cal.parameters, pool)):
        dz = (math.log1p(SENSITIVITY_STEP) / math.log(q.upper / q.lower) if q.log
              else SENSITIVITY_STEP * abs(p.neutral) / (q.upper - q.lower))
        steps[j] = dz if z0[j] + dz <= 1.0 else -dz  # away from the nearer bound

    def column(j: int) -> np.ndarray | None:
        z = z0.copy()
        z[j] += steps[j]
        try:
            return (_whitened_residual(ev, z) - r0) / steps[j]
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


def calibrate(problem: Problem, shipped_heldout: GapSummary, n_eff: float, *, fit_budget_s: float = 8.0,
              seed: int = 0, calibration_set: str = "declared", n_jobs: int = 2) -> CalibrationResult:
    """Fit ``problem.model``'s uncertain parameters on the training data and judge them on held-out data.

    ``calibration_set``: ``"identifiable"`` chooses them with :func:`identify` (the declared ones
    when no direction qualifies), ``"declared"`` takes ``ValveModel.uncertain``.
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
    if not params:
        params = list(model.uncertain)
    if not params:
        return CalibrationResult("skipped", f"{type(model).__name__} declares no uncertain parameters",
                                 selection=selection)
    cal = Calibration(model, params)
    declared = [p.describe() for p in cal.declared]
    shipped = cal.shipped()
    fit = fit_candidate(problem, Candidate((cal,)), fit_budget_s=fit_budget_s, seed=seed, start=[shipped])
    out = CalibrationResult("failed", fit.message, declared, shipped, fit=fit, selection=selection)
    if fit.status != "fitted" or fit.heldout is None:
        return out
    out.values = dict(fit.values[0])
    out.uncertainty = dict(fit.uncertainty[0]) if fit.uncertainty else {}
    red, _raw = reduction(shipped_heldout, fit.heldout)
    out.heldout_reduction = red
    out.score = score(shipped_heldout, fit.heldout, len(cal.parameters), n_eff)
    moved = ", ".join(f"{k} {shipped[k]:.4g} -> {v:.4g}" for k, v in out.values.items())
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


__all__ = ["CALIBRATION_SETS", "Calibration", "CalibrationResult", "MIMIC_COSINE", "MIN_GAIN", "calibrate",
           "calibration_pool", "effect_columns", "effect_targets", "identify", "mimicry"]
