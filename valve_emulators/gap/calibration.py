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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..models.base import ValveModel
from .baseline import GapSummary, Problem
from .effects import EffectParameter, ParameterEffect
from .fitting import Candidate, Fit, fit_candidate

#: least held-out excess-gap reduction for a calibration to be used
MIN_GAIN = 0.05


class Calibration(ParameterEffect):
    """The model's declared uncertain parameters as one fitted "effect" (``set`` targets)."""

    id = "calibration"
    title = "calibration of the uncertain nominal parameters"
    family = "parameter"
    source = "the model's `uncertain` declarations"

    def __init__(self, model: ValveModel) -> None:
        super().__init__()
        self.declared = tuple(model.uncertain)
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
    #: the calibrated model's baseline (filled in by the diagnosis when accepted)
    baseline: dict[str, GapSummary] | None = None
    model: ValveModel | None = None

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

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
            "evaluations": f.evaluations if f is not None else 0,
            "fit_data_s": f.fit_data_s if f is not None else 0.0,
            "seconds": f.seconds if f is not None else 0.0,
        }


def calibrate(problem: Problem, shipped_heldout: GapSummary, n_eff: float, *, fit_budget_s: float = 8.0,
              seed: int = 0) -> CalibrationResult:
    """Fit ``problem.model``'s uncertain parameters on the training data and judge them on held-out data."""
    from .verdict import reduction, score

    model = problem.model
    if not model.uncertain:
        return CalibrationResult("skipped", f"{type(model).__name__} declares no uncertain parameters")
    cal = Calibration(model)
    declared = [p.describe() for p in cal.declared]
    shipped = cal.shipped()
    fit = fit_candidate(problem, Candidate((cal,)), fit_budget_s=fit_budget_s, seed=seed, start=[shipped])
    out = CalibrationResult("failed", fit.message, declared, shipped, fit=fit)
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


__all__ = ["Calibration", "CalibrationResult", "MIN_GAIN", "calibrate"]
