"""Scores and the verdict: which effect explains the gap, or honestly none.

Score of a candidate (higher is better, in nats): the held-out
log-likelihood gain over the baseline with a BIC penalty per fitted
parameter, on the held-out data's effective sample count ``n``
(:func:`~valve_emulators.gap.baseline.effective_samples` of the baseline's
held-out residual, so a smooth, correlated residual does not count as
thousands of independent samples)::

    score = n ln(SSE_baseline / SSE_candidate) - k ln(n)

A pair must beat the best single effect's score: its extra parameters have
to earn their place on data they were not fitted on.

Held-out reduction: the share of the *excess* gap (the gap above the noise
floor, :mod:`~valve_emulators.gap.baseline`) that the candidate removes on
the held-out data, ``1 - excess_after / excess_before``. (The raw NRMSE ratio
is reported too; it cannot reach 1 on noisy data however right the effect.)

Verdict:

* ``no_significant_gap``: on all data the baseline's residual is within
  :data:`NOISE_RATIO` of the noise floor, or its excess gap is below
  :data:`MIN_EXCESS_GAP` of the output's range, for every measured output,
  and no candidate has a decisive held-out score (:data:`DECISIVE_SCORE`
  with :data:`HIGH_CONFIDENCE` reduction);
* ``explained``: the best-scoring candidate (single, or a pair when no single
  one removes :data:`PAIR_TRIGGER` of the excess gap) has a positive score
  and removes at least :data:`MIN_REDUCTION` of the held-out excess gap.
  ``confidence`` is ``high`` when it removes :data:`HIGH_CONFIDENCE` or more
  and no other effect comes within :data:`AMBIGUITY` of it, else ``low``
  (the nearest physical family, not a proof);
* ``unexplained``: no candidate does; the nearest one is named, never
  attributed.

With a calibration (:mod:`~valve_emulators.gap.calibration`) three hypotheses
compete on their held-out score *against the shipped model* (BIC, every
fitted parameter counted): the best effect fitted on the shipped model
(missing physics alone), the calibration alone (parameter error alone), and
the best single effect refitted on top of the calibrated model (both). The
shipped model's significance still decides ``no_significant_gap``. Then:

* ``parameter_error``: calibration alone scores highest and removes at least
  :data:`MIN_REDUCTION` of the shipped model's held-out excess gap:
  parameter error, no missing physics; ``confidence`` ``high`` when it removes
  :data:`PARAMETER_CONFIDENCE` and no calibrated parameter sits at a bound;
* ``explained``: an effect (alone, or on top of the calibration) scores
  highest and removes :data:`MIN_REDUCTION` of the excess gap of the baseline
  it was fitted on.

With ``calibration_set="prior"`` a fourth hypothesis competes: the best
effect (or pair) fitted *jointly* with every pool parameter
(:func:`~valve_emulators.gap.calibration.fit_jointly`, ``fitted_on ==
"jointly"``), its reduction against the calibration alone (accepted or not),
its ``score_shipped`` counting the effective parameters and subtracting the
prior cost, as the calibration alone's score does.

Parameter error before missing physics, in a pair too: when the best
hypothesis is a pair fitted on the shipped model and one of its effects,
refitted on top of the accepted calibration, removes nothing there (its fit
sits at neutral or removes less than :data:`AMBIGUITY` of the calibrated
model's held-out excess gap), that effect is doing what the calibrated
parameters do (a sensor's gain beside a flow-gain error). It is not named:
the verdict is the rest of the pair fitted on (or jointly with) the
calibration, when that qualifies, and ``absorbed_by_calibration`` lists it.

A quantised reading and a zero offset at a stop are measured in the data,
not fitted (:mod:`~valve_emulators.gap.signatures`): material evidence names
``sensor_quantization`` / ``sensor_offset`` beside the verdict above
(:func:`with_evidence`).

Every verdict splits the shipped model's held-out excess gap ``E0`` into
``parameter_share = (E0 - E1) / E0`` (closed by calibration, ``E1`` the
calibrated baseline's), ``missing_physics_share = (E1 - E2) / E0`` (closed by
the named effect, ``E2`` after it) and ``unexplained_share = E2 / E0``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .baseline import GapSummary
from .fitting import Fit
from .signatures import Evidence

#: baseline RMS / noise floor below which a gap is noise
NOISE_RATIO = 1.2
#: excess gap (fraction of the output range) below which a gap is negligible
MIN_EXCESS_GAP = 1.0e-3
#: least held-out excess-gap reduction that counts as an explanation
MIN_REDUCTION = 0.5
#: held-out reduction for a confident attribution
HIGH_CONFIDENCE = 0.8
#: pairs are tried when the best single effect removes less than this
PAIR_TRIGGER = 0.8
#: held-out reduction by calibration for a confident ``parameter_error`` (a
#: wrong nominal value is closed almost entirely; an undeclared cause is mimicked
#: only in part, as the EPVA's restricted inlet by its spring and damping: 81 %)
PARAMETER_CONFIDENCE = 0.9
#: another effect within this held-out reduction of the best makes it ambiguous
AMBIGUITY = 0.05
#: a held-out score (nats) this high is decisive evidence of a structured gap even
#: when the baseline looks like noise (a quantised reading whose flips the noise
#: floor counts as noise); pure noise never scores above 0 on held-out data
DECISIVE_SCORE = 20.0


def reduction(before: GapSummary, after: GapSummary) -> tuple[float | None, float | None]:
    """(excess-gap reduction, raw NRMSE reduction) from ``before`` to ``after``."""
    ex = 1.0 - after.excess_gap / before.excess_gap if before.excess_gap > 0 else None
    raw = 1.0 - after.gap / before.gap if before.gap > 0 else None
    if ex is not None and raw is not None and raw < 0.0:
        # a candidate that predicts more noise (a quantiser) must not "explain"
        # a gap it makes larger
        ex = min(ex, raw)
    return ex, raw


def score(before: GapSummary, after: GapSummary, n_params: int, n_eff: float) -> float:
    """BIC-penalised held-out log-likelihood gain (see the module docstring)."""
    sse_b = max(before.sse, 1e-300)
    sse_a = max(after.sse, 1e-300)
    n = max(n_eff, 2.0)
    return float(n * math.log(sse_b / sse_a) - n_params * math.log(n))


def significant(summary: GapSummary) -> tuple[bool, str]:
    """Is there a gap beyond the noise floor in any output (see module doc)?"""
    reasons = []
    hit = False
    for s in summary.signals:
        ratio = s.rms / s.noise if s.noise > 0 else math.inf
        big = ratio > NOISE_RATIO and s.excess_gap > MIN_EXCESS_GAP
        hit |= big
        reasons.append(f"{s.signal}: RMS {s.rms:.4g} = {ratio:.2f} x noise floor {s.noise:.4g}, "
                       f"excess gap {s.excess_gap:.2%} of range")
    return hit, "; ".join(reasons)


@dataclass
class Verdict:
    """The diagnosis' conclusion (plain attributes, see docs/gap.md)."""

    status: str  # explained | parameter_error | no_significant_gap | unexplained
    effect: str | list[str] | None = None
    signal: str | list[str | None] | None = None
    params: dict | list[dict] | None = None
    uncertainty: dict | list[dict] | None = None
    heldout_reduction: float | None = None
    confidence: str | None = None  # high | low (explained only)
    family: str | list[str] | None = None
    nearest: dict | None = None
    ambiguous_with: list[str] = field(default_factory=list)
    reason: str = ""
    #: the split of the shipped model's held-out excess gap (module docstring)
    parameter_share: float | None = None
    missing_physics_share: float | None = None
    unexplained_share: float | None = None
    calibrated: bool = False  # the candidates were fitted on a calibrated model
    #: the chosen effect's reduction against the shipped baseline (explained only)
    heldout_reduction_shipped: float | None = None
    #: model-free evidence in the readings (:mod:`~valve_emulators.gap.signatures`): every piece that holds
    detected: list[dict] = field(default_factory=list)
    #: effects of the best pair on the shipped model that the calibration does instead (module docstring)
    absorbed_by_calibration: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"status": self.status, "effect": self.effect, "signal": self.signal, "params": self.params,
                "uncertainty": self.uncertainty, "heldout_reduction": self.heldout_reduction,
                "heldout_reduction_shipped": self.heldout_reduction_shipped,
                "confidence": self.confidence, "family": self.family, "nearest": self.nearest,
                "ambiguous_with": self.ambiguous_with, "reason": self.reason, "calibrated": self.calibrated,
                "parameter_share": self.parameter_share, "missing_physics_share": self.missing_physics_share,
                "unexplained_share": self.unexplained_share, "detected": self.detected,
                "absorbed_by_calibration": self.absorbed_by_calibration}


def _one_or_list(items: list) -> object:
    return items[0] if len(items) == 1 else items


def _shares(e0: float, e1: float, e2: float) -> tuple[float | None, float | None, float | None]:
    """(parameter, missing physics, unexplained) shares of the shipped excess gap ``e0``."""
    if not e0 > 0.0:
        return None, None, None
    e1 = min(e1, e0)
    e2 = min(e2, e1)
    return (e0 - e1) / e0, (e1 - e2) / e0, e2 / e0


def _best(fits: Sequence[Fit]) -> tuple[Fit | None, list[Fit]]:
    """The explaining candidate among ``fits`` (one baseline) and every one that qualifies."""
    ranked = sorted(fits, key=lambda f: -f.score)
    good = [f for f in ranked if f.score > 0 and f.heldout_reduction >= MIN_REDUCTION and not f.at_neutral]
    if not good:
        return None, []
    top = good[0]
    singles = [f for f in good if len(f.candidate.effects) == 1]
    if len(top.candidate.effects) > 1 and singles:
        # a pair only if it beats the best single on score and adds a clear reduction
        s0 = singles[0]
        if not (top.score > s0.score and top.heldout_reduction >= s0.heldout_reduction + AMBIGUITY):
            top = s0
    return top, good


def decide(all_data: GapSummary, fits: Sequence[Fit], *, shipped_heldout: GapSummary | None = None,
           calibration: Any = None, evidence: Sequence[Evidence] = (),
           raw_heldout: GapSummary | None = None, raw_calibrated_heldout: GapSummary | None = None) -> Verdict:
    """The verdict from the baseline's gap on all data and the scored fits.

    ``all_data`` and ``shipped_heldout``: the shipped model's baseline;
    ``calibration``: a :class:`~valve_emulators.gap.calibration.CalibrationResult`
    (used when accepted). Three hypotheses compete on their held-out score
    against the shipped model (module docstring): the best effect on the
    shipped model, calibration alone, the best effect on the calibrated model.
    ``evidence``: model-free evidence in the readings (:func:`~valve_emulators.gap.signatures.evidence`);
    a material piece is named beside that verdict (:func:`with_evidence`); ``raw_heldout``: the
    shipped model's held-out gap before a measured offset was taken off the readings,
    ``raw_calibrated_heldout`` the calibrated model's.
    """
    v = _decide(all_data, fits, shipped_heldout=shipped_heldout, calibration=calibration)
    return with_evidence(v, evidence, fits, shipped_heldout, calibration, raw_heldout, raw_calibrated_heldout)


def with_evidence(v: Verdict, evidence: Sequence[Evidence], fits: Sequence[Fit],
                  shipped_heldout: GapSummary | None = None, calibration: Any = None,
                  raw_heldout: GapSummary | None = None, raw_calibrated: GapSummary | None = None) -> Verdict:
    """``v`` with every material piece of model-free evidence named as its effect on its signal.

    A lattice in the readings (``sensor_quantization``) and an offset at a stop
    (``sensor_offset``) are measured in the data, whatever the model's parameters
    (:mod:`~valve_emulators.gap.signatures`), so a parameter error that no
    calibration closes does not hide them (the model-based hypotheses score an
    effect by the share of the gap it removes, which such an error can swamp).
    A material offset has been taken off the readings before every hypothesis
    (``raw_heldout``: the shipped model's held-out gap on the readings with it):
    its share of the gap is what taking it off closed on the held-out data, and
    every other share is scaled to the raw gap. When calibration was accepted
    (``raw_calibrated``: the calibrated model's held-out gap on the readings with
    the offset) its held-out reduction is, like an effect's, against the
    calibrated baseline, and a verdict the evidence makes splits the raw gap from
    the calibrated model's (parameter error: what calibration closes on the raw
    readings; missing physics: what taking the offset off closes beyond it); the
    shipped model's reduction is ``heldout_reduction_shipped``. Under a parameter
    error the shipped model is too far off for the offset to show in its gap.

    * ``explained`` by other effects: the evidence is added to them;
    * ``parameter_error`` or ``unexplained``: ``explained`` by the evidence; a lattice's share of the
      gap from its effect's fit on the baseline the verdict's split uses (the calibrated one when
      calibration was accepted);
    * ``no_significant_gap``: unchanged, unless an offset taken off was the gap: then ``explained``
      by it.

    Confidence ``high`` for a verdict the evidence makes when what is left unexplained is at most
    ``1 - HIGH_CONFIDENCE`` of the gap or matches to the noise floor, else ``low``; an ``explained``
    verdict keeps its own.
    Every piece that holds is listed in ``detected``, material or not.
    """
    v.detected = [e.to_dict() for e in evidence if e.holds]
    named = set()
    if v.status == "explained":
        effs = v.effect if isinstance(v.effect, list) else [v.effect]
        sigs = v.signal if isinstance(v.signal, list) else [v.signal] * len(effs)
        named = set(zip(effs, sigs))
    add = [e for e in evidence if e.material and (e.effect, e.signal) not in named]
    applied = raw_heldout is not None and any(e.effect == "sensor_offset" for e in add)
    if not add or (v.status == "no_significant_gap" and not applied):
        return v
    e0 = shipped_heldout.excess_gap if shipped_heldout is not None else 0.0
    e_raw = raw_heldout.excess_gap if raw_heldout is not None else e0
    scale = min(e0 / e_raw, 1.0) if e_raw > 0 else 1.0
    taken = 1.0 - scale if applied else 0.0  # the offsets' share of the raw held-out excess gap

    def scaled(x: float | None) -> float | None:
        return None if x is None else x * scale

    found = "; ".join(e.describe() for e in add) + ": measured in the data (not fitted)"
    if applied:
        found += (f"; with the offset taken off the shipped model's held-out excess gap is {e0:.2%} of the range "
                  f"({e_raw:.2%} with it: {'closes' if e0 <= e_raw else 'opens'} {abs(e_raw - e0) / e_raw:.0%})")
    ids = [e.effect for e in add]
    sigs_q: list[str | None] = [e.signal for e in add]
    params_q = [e.params for e in add]
    if v.status == "explained":
        m = len(v.effect) if isinstance(v.effect, list) else 1

        def listed(x: object) -> list:
            return list(x) if m > 1 and isinstance(x, list) else [x] * m

        v.effect = listed(v.effect) + ids
        v.signal = listed(v.signal) + sigs_q
        v.params = listed(v.params) + params_q
        v.uncertainty = listed(v.uncertainty) + [None] * len(add)
        v.family = listed(v.family) + ["sensor"] * len(add)
        v.reason += f"; and {found}"
        if applied and v.parameter_share is not None:
            v.parameter_share, v.unexplained_share = scaled(v.parameter_share), scaled(v.unexplained_share)
            v.missing_physics_share = scaled(v.missing_physics_share) + taken
        return v
    on = "calibrated" if v.calibrated else "shipped"
    if v.parameter_share is None:  # no_significant_gap (or no shares): the rest is the whole corrected gap
        ps, ms, us = 0.0, 0.0, 1.0
    else:
        ps, ms, us = v.parameter_share, v.missing_physics_share, v.unexplained_share
    red = red_shipped = taken if applied else None
    lattice = [e for e in add if e.effect != "sensor_offset"]
    q = None
    if len(lattice) == 1 and shipped_heldout is not None and v.status != "no_significant_gap":
        want = [(lattice[0].effect, lattice[0].signal)]
        q = next((f for f in rank(fits) if f.status == "fitted" and f.heldout is not None and f.fitted_on == on
                  and [(e.id, e.signal) for e in f.candidate.effects] == want), None)
        if q is not None:
            e1 = calibration.baseline["heldout"].excess_gap if on == "calibrated" else e0
            ps, ms, us = _shares(e0, e1, q.heldout.excess_gap)
            if not applied:
                red, red_shipped = q.heldout_reduction, q.heldout_reduction_shipped
    ps, ms, us = ps * scale, ms * scale + taken, us * scale
    cal = _accepted(calibration)
    if applied and cal is not None and raw_calibrated is not None and raw_calibrated.excess_gap > 0:
        # against the calibrated baseline: its gap with the offset, without it (and with a lattice's fit)
        e1r, e1 = raw_calibrated.excess_gap, cal.baseline["heldout"].excess_gap
        red = 1.0 - e1 / e1r
        e2 = q.heldout.excess_gap if q is not None and q.fitted_on == "calibrated" else e1
        ps, ms, us = _shares(e_raw, e1r, e2)
    conf = "high" if v.status == "no_significant_gap" or us <= 1.0 - HIGH_CONFIDENCE else "low"
    rest = {"parameter_error": "the rest is parameter error", "unexplained": "the rest of the gap is unexplained",
            "no_significant_gap": "the rest matches to the noise floor"}
    return Verdict("explained", effect=_one_or_list(ids), signal=_one_or_list(sigs_q), params=_one_or_list(params_q),
                   uncertainty=None, heldout_reduction=red, heldout_reduction_shipped=red_shipped, confidence=conf,
                   family=_one_or_list(["sensor"] * len(add)),
                   nearest=v.nearest, calibrated=v.calibrated, parameter_share=ps, missing_physics_share=ms,
                   unexplained_share=us, detected=v.detected,
                   reason=f"{found}; {rest[v.status]} ({v.reason})")


def _accepted(calibration: Any) -> Any:
    """``calibration`` if it was accepted and has a baseline (the calibrated model the effects stand on), else None."""
    return calibration if calibration is not None and calibration.accepted and calibration.baseline else None


def _keys(f: Fit) -> list[tuple[str, str | None]]:
    return [(e.id, e.signal) for e in f.candidate.effects]


def _absorbed_by_calibration(key: tuple[str, str | None], on_cal: Sequence[Fit]) -> bool:
    """Whether the calibrated model leaves effect ``key`` (id, signal) nothing: its single refitted on it sits at
    neutral or removes less than :data:`AMBIGUITY` of the calibrated model's held-out excess gap."""
    mine = [f for f in on_cal if _keys(f) == [key]]
    return bool(mine) and (mine[0].at_neutral or mine[0].heldout_reduction < AMBIGUITY)


def _decide(all_data: GapSummary, fits: Sequence[Fit], *, shipped_heldout: GapSummary | None = None,
            calibration: Any = None) -> Verdict:
    """:func:`decide` before the model-free evidence (:func:`with_evidence`)."""
    sig, why = significant(all_data)
    cal = _accepted(calibration)
    e0 = shipped_heldout.excess_gap if shipped_heldout is not None else 0.0
    e1 = cal.baseline["heldout"].excess_gap if cal is not None else e0
    ok = [f for f in fits if f.status == "fitted" and f.score is not None and f.heldout_reduction is not None]
    shipped = [f for f in ok if f.fitted_on == "shipped"]
    on_cal = [f for f in ok if f.fitted_on == "calibrated"]
    joint = [f for f in ok if f.fitted_on == "jointly"]
    nearest = None
    if ok:
        by_red = max(ok, key=lambda f: f.heldout_reduction_shipped if f.heldout_reduction_shipped is not None
                     else f.heldout_reduction)
        nearest = {"effect": _one_or_list(by_red.candidate.ids), "heldout_reduction": by_red.heldout_reduction,
                   "score": by_red.score, "fitted_on": by_red.fitted_on}
    decisive = [f for f in sorted(ok, key=lambda f: -f.score)
                if f.score > DECISIVE_SCORE and f.heldout_reduction >= HIGH_CONFIDENCE and not f.at_neutral]
    if not sig and decisive:
        sig = True
        why += f"; but {decisive[0].label} scores {decisive[0].score:.0f} on held-out data"
    if not sig:
        return Verdict("no_significant_gap", nearest=nearest, calibrated=False,
                       reason=f"the baseline matches to the noise floor ({why})")
    top_a, good_a = _best(shipped)
    top_b, good_b = None, []
    if cal is not None:
        top_b, good_b = _best(on_cal)
    options: list[tuple[float, str]] = []
    if top_a is not None:
        options.append((top_a.score_shipped if top_a.score_shipped is not None else top_a.score, "effect"))
    if top_b is not None and top_b.score_shipped is not None:
        options.append((top_b.score_shipped, "both"))
    top_c, good_c = _best(joint)
    if top_c is not None and top_c.score_shipped is not None:
        options.append((top_c.score_shipped, "joint"))
    param_red = calibration.heldout_reduction if cal is not None else None
    if cal is not None and param_red is not None and param_red >= MIN_REDUCTION:
        options.append((cal.score, "parameters"))
    ps, ms, us = _shares(e0, e1, e1) if cal is not None else _shares(e0, e0, e0)
    if not options:
        best = nearest["heldout_reduction"] if nearest else None
        return Verdict("unexplained", nearest=nearest, calibrated=cal is not None, parameter_share=ps,
                       missing_physics_share=ms, unexplained_share=us,
                       reason=f"gap beyond noise ({why}) but no candidate removes {MIN_REDUCTION:.0%} of the held-out "
                       f"excess gap with a positive score" + (f" (best {best:.0%})" if best is not None else "")
                       + (f"; {calibration.reason}" if cal is not None else ""))
    _, kind = max(options, key=lambda o: o[0])
    absorbed: list[str] = []
    if kind == "effect" and cal is not None and top_a is not None and len(top_a.candidate.effects) > 1:
        keys = _keys(top_a)
        taken = [k for k in keys if _absorbed_by_calibration(k, on_cal)]
        rest_keys = [k for k in keys if k not in taken]
        alts = [f for f in on_cal + joint if _keys(f) == rest_keys and f.score > 0
                and f.heldout_reduction >= MIN_REDUCTION and not f.at_neutral and f.score_shipped is not None]
        if taken and alts:
            alt = max(alts, key=lambda f: f.score_shipped)
            if alt.fitted_on == "calibrated":
                kind, top_b = "both", alt
            else:
                kind, top_c = "joint", alt
            absorbed = [e.label for e, k in zip(top_a.candidate.effects, keys) if k in taken]
    if kind == "parameters":
        rest = ("no effect explains what it leaves" if top_b is None else
                f"{top_b.label} on top of it scores lower ({top_b.score_shipped:.1f})")
        at_bound = calibration.at_bounds()
        conf = "high" if param_red >= PARAMETER_CONFIDENCE and not at_bound else "low"
        if at_bound:
            rest += f"; {', '.join(at_bound)} at a bound"
        return Verdict("parameter_error", nearest=nearest, heldout_reduction=param_red, calibrated=True,
                       confidence=conf, parameter_share=ps, missing_physics_share=ms, unexplained_share=us,
                       reason=f"parameter error, no missing physics: {calibration.reason}; {rest}")
    top, good = {"effect": (top_a, good_a), "both": (top_b, good_b), "joint": (top_c, good_c)}[kind]
    rivals = [f for f in good if f is not top and set(f.candidate.ids) != set(top.candidate.ids)
              and f.heldout_reduction >= top.heldout_reduction - AMBIGUITY
              and not set(f.candidate.ids) >= set(top.candidate.ids)]
    conf = "high" if top.heldout_reduction >= HIGH_CONFIDENCE and not rivals else "low"
    effs = top.candidate.effects
    why_top = f"{top.label} removes {top.heldout_reduction:.0%} of the held-out excess gap (score {top.score:.1f})"
    if kind in ("both", "joint"):
        e1_ = e1
        if kind == "joint":  # the calibration alone's held-out excess gap, accepted or not
            alone = calibration.alone_heldout() if calibration is not None else None
            e1_ = alone.excess_gap if alone is not None else e0
        ps, ms, us = _shares(e0, e1_, top.heldout.excess_gap)
        how = "of the calibrated model" if kind == "both" else "of the calibration alone, fitted jointly with it"
        why_top += (f" {how}; of the shipped model's, calibration (parameter error) closes "
                    f"{ps:.0%} and {top.label} (missing physics) {ms:.0%}")
        if absorbed:
            why_top += (f"; {' and '.join(absorbed)} beside it on the shipped model does what the calibration "
                        f"does (on the calibrated model it removes nothing): parameter error, not named")
    else:
        ps, ms, us = _shares(e0, e0, top.heldout.excess_gap)
        if cal is not None:
            why_top += f"; it scores higher alone ({top.score:.1f}) than with the calibration"
    return Verdict(
        "explained", effect=_one_or_list([e.id for e in effs]), signal=_one_or_list([e.signal for e in effs]),
        params=_one_or_list(top.values), uncertainty=_one_or_list(top.uncertainty),
        heldout_reduction=top.heldout_reduction, confidence=conf,
        family=_one_or_list([e.family for e in effs]), nearest=nearest,
        ambiguous_with=[f.label for f in rivals], calibrated=kind in ("both", "joint"), parameter_share=ps,
        missing_physics_share=ms, unexplained_share=us, heldout_reduction_shipped=top.heldout_reduction_shipped,
        absorbed_by_calibration=absorbed, reason=why_top)


def rank(fits: Sequence[Fit]) -> list[Fit]:
    """Fits by held-out score against the shipped model (comparable across baselines), failed ones last."""
    def key(f: Fit) -> tuple[bool, float]:
        s = f.score_shipped if f.score_shipped is not None else f.score
        return (f.status != "fitted", -(s if s is not None else -np.inf))

    return sorted(fits, key=key)
