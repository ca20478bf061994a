"""The sim-to-real gap diagnosis: one estimator object (scikit-learn style).

    >>> from valve_emulators.models import create
    >>> from valve_emulators.gap import Diagnosis, load
    >>> model = create("brake_valve")
    >>> diag = Diagnosis(model).fit(load("rig.csv", model))        # doctest: +SKIP
    >>> diag.verdict_.status, diag.verdict_.effect                 # doctest: +SKIP
    ('explained', 'stick_slip_friction')

Configured in the constructor, :meth:`Diagnosis.fit` chooses the history
the traces start from (:mod:`~valve_emulators.gap.history`), runs the
baseline and localisation, reads the model-free evidence in the readings
(:mod:`~valve_emulators.gap.signatures`), calibrates the model's uncertain parameters
(:mod:`~valve_emulators.gap.calibration`), fits the candidates on top of the
calibrated model, pairs and verdict; every result is a plain
attribute ending in ``_``; :meth:`Diagnosis.to_dict` is the documented JSON
(docs/gap.md). The diagnosis never special-cases a valve: it uses the model
interface (signals, ``regimes``/``regime_of``, parameters, variants) only.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Sequence

import numpy as np

from ..models.base import ValveModel
from ..stepper import kernels_for
from .baseline import GapSummary, Problem, effective_samples, localise
from .calibration import CalibrationResult, calibrate, fit_jointly
from .data import Block, Recording, split, whole
from .effects import Effect, catalogue
from .fitting import Candidate, Evaluator, Fit, Progress, fit_all
from .history import KINDS, REST, BurnIn, HistoryChoice, burn_in, choose
from .signatures import Evidence, Lattice, RestOffset, evidence
from .verdict import PAIR_TRIGGER, Verdict, decide, rank, reduction, score, significant

SCHEMA = "valve_emulators.gap/2"
#: singles whose best pairs are tried
PAIR_POOL = 3
#: singles fitted jointly with every calibrated parameter (``calibration_set="prior"``)
JOINT_POOL = 3


def _without_offsets(blocks: tuple[list[Block], list[Block]],
                     offsets: Sequence[RestOffset]) -> tuple[list[Block], list[Block]]:
    """``blocks`` on recordings whose readings have each measured offset taken off (the offset is the
    sensor's: measured at a stop, :mod:`~valve_emulators.gap.signatures`); blocks of one recording share
    its corrected copy, noise floors are unchanged."""
    by_signal = {o.signal: o.offset for o in offsets}
    copies: dict[int, Recording] = {}

    def fixed(rec: Recording) -> Recording:
        if id(rec) not in copies:
            meas = {s: v - by_signal[s] if s in by_signal else v for s, v in rec.measured.items()}
            notes = rec.notes + [f"{s}: measured offset {by_signal[s]:.6g} taken off (at a stop)"
                                 for s in rec.measured if s in by_signal]
            copies[id(rec)] = dataclasses.replace(rec, measured=meas, notes=notes)
        return copies[id(rec)]

    return tuple([dataclasses.replace(b, recording=fixed(b.recording)) for b in group] for group in blocks)


def _baseline_gaps(pb: Problem) -> dict[str, GapSummary]:
    """The gap of ``pb``'s baseline replay on its training, held-out and all blocks."""
    return {"train": pb.summary(pb.baseline_residuals(pb.train)),
            "heldout": pb.summary(pb.baseline_residuals(pb.heldout)),
            "all": pb.summary(pb.baseline_residuals(pb.blocks))}


def _fitted_singles(fits: Sequence[Fit]) -> list[Fit]:
    """The fitted and scored single-effect fits of ``fits``, best first."""
    return [f for f in rank(fits) if f.status == "fitted" and f.score is not None and len(f.candidate.effects) == 1]


def _composable(a: Effect, b: Effect) -> bool:
    """Can ``a`` and ``b`` be fitted as a pair? Two sub-tick input-event effects do not compose."""
    return not (type(a).input_events is not Effect.input_events and type(b).input_events is not Effect.input_events)


class Diagnosis:
    """Where the model departs from measured data, which effect explains it, and by how much.

    Parameters
    ----------
    model:
        The valve model as shipped (or with ``--params``): the baseline.
    effects:
        Candidate effects (default: the whole :func:`~valve_emulators.gap.effects.catalogue`;
        the ones that do not apply to ``model`` are listed in ``skipped_``).
    n_jobs:
        Candidates fitted in parallel (threads; the stepper releases the GIL).
    fit_budget_s:
        Seconds of training data a simulating candidate is fitted on
        (windows, see :mod:`~valve_emulators.gap.fitting`).
    pairs:
        Try pairs of effects when no single one removes ``PAIR_TRIGGER`` of the gap.
    train_fraction:
        Share of a single trace used for training when no held-out trace is given.
    progress:
        Draw a progress bar on stderr while fitting.
    calibrate:
        Calibrate the model's declared uncertain parameters (``ValveModel.uncertain``)
        before fitting effects (when the shipped model's gap is significant).
    calibration_set:
        Which parameters calibration fits: ``"auto"`` (the default: the model's own choice,
        ``ValveModel.calibration_set``), ``"declared"`` (the model's ``uncertain`` declarations),
        ``"identifiable"`` (chosen on the training data from every physical parameter with a
        plausible range, :func:`~valve_emulators.gap.calibration.identify`) or ``"prior"`` (every such
        parameter at once, each with a prior around its nominal value).
    history:
        ``"auto"``: choose the history the traces start from on the training data
        (:mod:`~valve_emulators.gap.history`); or one of its kinds (``"rest"``:
        settled at the first row, as before).
    burn_in:
        ``True``: leave unscored the ticks of each recording before the model
        provably forgets where it started (:func:`~valve_emulators.gap.history.burn_in`;
        none when it does not forget within its cap); ``False``: score from the first row.
    """

    def __init__(self, model: ValveModel, effects: Sequence[Effect] | None = None, *, n_jobs: int = 2,
                 fit_budget_s: float = 8.0, pairs: bool = True, train_fraction: float = 0.6, seed: int = 0,
                 progress: bool = False, rate_hz: float | None = None, calibrate: bool = True,
                 history: str = "auto", calibration_set: str = "auto", burn_in: bool = True) -> None:
        from .calibration import CALIBRATION_SETS

        if calibration_set == "auto":
            calibration_set = model.calibration_set
        if calibration_set not in CALIBRATION_SETS:
            raise ValueError(f"unknown calibration set {calibration_set!r}; one of {', '.join(CALIBRATION_SETS)}")
        if history != "auto" and history not in KINDS:
            raise ValueError(f"unknown history {history!r}; one of auto, {', '.join(KINDS)}")
        self.model = model
        self.effects = list(catalogue() if effects is None else effects)
        self.n_jobs = n_jobs
        self.fit_budget_s = fit_budget_s
        self.pairs = pairs
        self.train_fraction = train_fraction
        self.seed = seed
        self.progress = progress
        self.rate_hz = rate_hz
        self.calibrate = calibrate
        self.history = history
        self.calibration_set = calibration_set
        self.burn_in = burn_in

    # ------------------------------------------------------------------------------
    def fit(self, train: Recording, heldout: Recording | None = None) -> Diagnosis:
        """Diagnose ``train`` (and ``heldout``; without it ``train`` is split)."""
        t_start = time.perf_counter()
        if heldout is None:
            b_train, b_held, how = split(train, self.train_fraction)
        else:
            b_train, b_held = whole(train, "train"), whole(heldout, "heldout")
            how = f"train on {train.name} ({train.duration:.3f} s), score on {heldout.name} ({heldout.duration:.3f} s)"
        self.split_ = how
        blocks = ([b_train], [b_held])
        first = REST if self.history == "auto" else self.history
        pb = Problem(self.model, *blocks, rate_hz=self.rate_hz, history=first)
        # an unscored burn-in where the model forgets its start (the same scored ticks for every hypothesis)
        self.burn_in_: BurnIn | None = burn_in(pb) if self.burn_in else None
        if self.burn_in_ is not None and any(self.burn_in_.ticks):
            blocks = tuple([self._after_burn_in(b, pb) for b in group] for group in blocks)
            pb = Problem(self.model, *blocks, rate_hz=self.rate_hz, history=first)
        # model-free evidence: a lattice in the readings, an offset at a stop: measured, not fitted
        self.evidence_: list[Evidence] = evidence(pb)
        # a measured zero offset is the sensor's, whatever the model: every hypothesis sees readings without it
        self.corrected_: list[RestOffset] = [e for e in self.evidence_ if isinstance(e, RestOffset) and e.material]
        self.raw_baseline_: dict[str, GapSummary] | None = None
        #: the calibrated model's gap on the readings with the offset (set below when calibration is accepted)
        self.raw_calibrated_: dict[str, GapSummary] | None = None
        raw_blocks = blocks
        if self.corrected_:
            self.raw_baseline_ = _baseline_gaps(pb)
            blocks = _without_offsets(blocks, self.corrected_)
            pb = Problem(self.model, *blocks, rate_hz=self.rate_hz, history=first)
        self.history_: HistoryChoice = self._history(pb)
        if self.history_.kind != pb.history:
            pb = Problem(self.model, *blocks, rate_hz=self.rate_hz, history=self.history_.kind)
        self.shipped_problem_ = pb
        t_base = time.perf_counter()
        self.baseline_ = _baseline_gaps(pb)
        self.heldout_effective_samples_ = self._n_eff(pb)
        self.localization_ = localise(pb)
        t_cal = time.perf_counter()
        # parameter error first: calibrate the declared uncertain parameters
        if not self.calibrate:
            self.calibration_ = CalibrationResult("skipped", "calibration switched off")
        elif not significant(self.baseline_["all"])[0]:
            self.calibration_ = CalibrationResult("skipped", "the shipped model matches to the noise floor")
        else:
            self.calibration_ = calibrate(pb, self.baseline_["heldout"], self.heldout_effective_samples_,
                                          fit_budget_s=self.fit_budget_s, seed=self.seed,
                                          calibration_set=self.calibration_set, n_jobs=self.n_jobs)
        self.history_calibrated_: HistoryChoice | None = None
        self.calibrated_problem_: Problem | None = None
        self._cal_n_eff = self.heldout_effective_samples_
        if self.calibration_.accepted:
            model_c = self.calibration_.model
            pbc = Problem(model_c, *blocks, rate_hz=self.rate_hz, history=pb.history)
            if self.history == "auto":
                self.history_calibrated_ = self._history(pbc)
                if self.history_calibrated_.kind != pbc.history:
                    pbc = Problem(model_c, *blocks, rate_hz=self.rate_hz, history=self.history_calibrated_.kind)
            self.calibration_.baseline = _baseline_gaps(pbc)
            if self.corrected_:  # what the offset is worth against the calibrated baseline
                self.raw_calibrated_ = _baseline_gaps(Problem(model_c, *raw_blocks, rate_hz=self.rate_hz,
                                                              history=pbc.history))
            self._cal_n_eff = self._n_eff(pbc)
            self.calibrated_problem_ = pbc
        self.problem_ = pb
        t_cal_end = time.perf_counter()
        # candidates on the shipped model (missing physics alone)
        self.skipped_: list[dict] = []
        singles: list[Candidate] = []
        for eff in self.effects:
            why = eff.applies_to(self.model)
            if why:
                self.skipped_.append({"effect": eff.id, "reason": why})
                continue
            for bound in eff.for_signals(pb.signals):
                singles.append(Candidate((bound,)))
        self._compile(singles)
        t_fit = time.perf_counter()
        bar = Progress(len(singles), "fitting", enabled=self.progress)
        fits = fit_all(pb, singles, n_jobs=self.n_jobs, fit_budget_s=self.fit_budget_s, seed=self.seed,
                       progress=bar)
        bar.close()
        self._score(fits)
        self.pairs_tried_ = False
        best = max((f.heldout_reduction for f in fits if f.heldout_reduction is not None), default=None)
        if self.pairs and best is not None and best < PAIR_TRIGGER and self.baseline_["heldout"].excess_gap > 0:
            pair_fits = self._fit_pairs(fits)
            self._score(pair_fits)
            fits = fits + pair_fits
            self.pairs_tried_ = bool(pair_fits)
        # parameter error and missing physics together: the singles refitted on the calibrated model
        if self.calibrated_problem_ is not None:
            fits = fits + self._fit_on_calibrated(fits)
        # ... and, with a prior on every parameter, the best singles fitted jointly with the calibration
        t_joint = time.perf_counter()
        if self.calibration_set == "prior" and self.calibration_.fit is not None:
            fits = fits + self._fit_jointly(fits)
        t_joint_end = time.perf_counter()
        self.candidates_ = rank(fits)
        self.verdict_: Verdict = decide(self.baseline_["all"], self.candidates_,
                                        shipped_heldout=self.baseline_["heldout"], calibration=self.calibration_,
                                        evidence=self.evidence_,
                                        raw_heldout=self.raw_baseline_["heldout"] if self.raw_baseline_ else None,
                                        raw_calibrated_heldout=(self.raw_calibrated_["heldout"]
                                                                if self.raw_calibrated_ else None))
        t_end = time.perf_counter()
        self.timing_ = {"total_s": t_end - t_start, "baseline_s": t_base - t_start,
                        "localization_s": t_cal - t_base, "calibration_s": t_cal_end - t_cal, "fit_s": t_end - t_fit,
                        "joint_s": t_joint_end - t_joint,
                        "n_jobs": self.n_jobs, "candidates": len(fits)}
        return self

    def _after_burn_in(self, block: Block, pb: Problem) -> Block:
        """``block`` without its recording's burn-in (only the recording's first block starts there)."""
        rec = block.recording
        first = min(b.start for b in pb.blocks if b.recording is rec)
        n = self.burn_in_.ticks[pb.index(rec)] if self.burn_in_ is not None else 0
        if block.start != first or n <= 0:
            return block
        return dataclasses.replace(block, start=min(block.start + n, block.stop - 1))

    def _history(self, pb: Problem) -> HistoryChoice:
        if self.history != "auto":
            return HistoryChoice(self.history, {}, 0.0 if self.history == REST else 2.0 * pb.model.settle_time)
        return choose(pb)

    @staticmethod
    def _n_eff(pb: Problem) -> float:
        held_res = pb.baseline_residuals(pb.heldout)
        r = np.concatenate([np.concatenate([d[s] for s in pb.signals]) for d in held_res])
        return effective_samples(r[np.isfinite(r)])

    # ------------------------------------------------------------------------------
    def _compile(self, candidates: Sequence[Candidate]) -> None:
        """Compile every model class a candidate will run (before threads start)."""
        seen = {type(self.model)}
        for c in candidates:
            try:
                ev = Evaluator(self.problem_, c, fit_budget_s=self.fit_budget_s)
                m = ev.model_for(ev.values(np.full(ev.k, 0.5)))
            except Exception:  # the fit reports it
                continue
            if type(m) not in seen:
                seen.add(type(m))
                kernels_for(type(m))
                m.rest_state(m.default_inputs())

    def _score(self, fits: Sequence[Fit], calibrated: bool = False) -> None:
        shipped = self.baseline_["heldout"]
        before = self.calibration_.baseline["heldout"] if calibrated else shipped
        n_eff = self._cal_n_eff if calibrated else self.heldout_effective_samples_
        k_cal = self.calibration_.n_params if calibrated else 0
        for f in fits:
            if f.status != "fitted" or f.heldout is None:
                continue
            f.fitted_on = "calibrated" if calibrated else "shipped"
            f.heldout_reduction, f.heldout_reduction_raw = reduction(before, f.heldout)
            f.score = score(before, f.heldout, f.candidate.n_params, n_eff)
            # -2 log prior of the calibrated values (0 without a prior)
            self._against_shipped(f, f.candidate.n_params + k_cal, self.calibration_.prior_cost if calibrated else 0.0)

    def _against_shipped(self, f: Fit, n_params: float, prior_cost: float) -> None:
        """``f``'s reduction and score against the shipped model's held-out gap, ``n_params`` counted in
        the penalty and ``prior_cost`` subtracted (the calibrated parameters' share of both)."""
        shipped = self.baseline_["heldout"]
        f.heldout_reduction_shipped = reduction(shipped, f.heldout)[0]
        f.score_shipped = score(shipped, f.heldout, n_params, self.heldout_effective_samples_) - prior_cost

    def _fit_on_calibrated(self, fits: Sequence[Fit]) -> list[Fit]:
        """Every fitted single refitted on top of the calibrated model, started from its values.

        All of them, not the best few on the shipped model: an effect whose fit on the shipped
        model the parameter error spoils (seal leakage beside wrong friction levels) ranks low there.
        """
        good = _fitted_singles(fits)
        if not good:
            return []
        bar = Progress(len(good), "on calibrated", enabled=self.progress)
        out = fit_all(self.calibrated_problem_, [f.candidate for f in good], n_jobs=self.n_jobs,
                      fit_budget_s=self.fit_budget_s, seed=self.seed + 200, starts=[f.values for f in good],
                      progress=bar)
        bar.close()
        self._score(out, calibrated=True)
        return out

    def _fit_jointly(self, fits: Sequence[Fit]) -> list[Fit]:
        """The :data:`JOINT_POOL` best singles (any baseline) refitted with every pool parameter at once.

        Then, when none of them removes :data:`~valve_emulators.gap.verdict.PAIR_TRIGGER` of what the
        calibration alone leaves, the pair of the best two (started from their joint values). Scored
        against the calibration alone (``score``, ``heldout_reduction``; the effects' share of the
        effective parameters and of the prior cost) and against the shipped model (``score_shipped``:
        every effective parameter counted and the prior cost subtracted, as for the calibration alone).
        """
        picked: list[Fit] = []
        for f in _fitted_singles(fits):
            if f.candidate.label not in {p.candidate.label for p in picked}:
                picked.append(f)
            if len(picked) == JOINT_POOL:
                break
        bar = Progress(len(picked), "jointly ", enabled=self.progress)  # (+1 once the pair is known to run)
        out = []
        for f in picked:
            out.append(self._joint(f.candidate.effects, f.values))
            bar.step(f.candidate.label)
        ok = sorted((f for f in out if f.status == "fitted" and f.score is not None), key=lambda f: -f.score)
        if self.pairs and len(ok) >= 2 and (ok[0].heldout_reduction or 0.0) < PAIR_TRIGGER:
            a, b = ok[0], ok[1]
            ea, eb = a.candidate.effects[0], b.candidate.effects[0]
            if _composable(ea, eb):
                bar.total += 1
                out.append(self._joint((ea, eb), a.values + b.values))
                bar.step(f"{ea.label} + {eb.label}")
        bar.close()
        return out

    def _joint(self, effects: Sequence[Effect], starts: Sequence[dict[str, float]]) -> Fit:
        """One joint fit (:func:`~valve_emulators.gap.calibration.fit_jointly`), scored (see :meth:`_fit_jointly`)."""
        cal = self.calibration_
        f = fit_jointly(self.problem_, effects, starts, cal, fit_budget_s=self.fit_budget_s, seed=self.seed + 300,
                        n_jobs=self.n_jobs)
        if f.status != "fitted" or f.heldout is None or f.dof is None:
            return f
        shipped = self.baseline_["heldout"]
        alone = cal.alone_heldout()
        before = alone if alone is not None else shipped
        n_eff = self.heldout_effective_samples_
        f.heldout_reduction, f.heldout_reduction_raw = reduction(before, f.heldout)
        f.score = score(before, f.heldout, max(f.dof - (cal.dof or 0.0), 0.0), n_eff) - (f.prior_cost - cal.prior_cost)
        self._against_shipped(f, f.dof, f.prior_cost)
        return f

    def _fit_pairs(self, fits: Sequence[Fit]) -> list[Fit]:
        """Pairs of the :data:`PAIR_POOL` best singles, and the best single with every other fitted one
        (forward stepwise selection: a second effect that the first one masks, alone nowhere near the
        top, e.g. a sensor gain beside an input lag), each started from the two singles' values."""
        ranked = _fitted_singles(fits)
        good = [f for f in ranked if (f.heldout_reduction or 0) > 0][:PAIR_POOL]
        combos = list(itertools.combinations(good, 2))
        if good:
            combos += [(good[0], f) for f in ranked if all(f is not g for g in good)]
        pairs = []
        starts = []
        for a, b in combos:
            ea, eb = a.candidate.effects[0], b.candidate.effects[0]
            if ea.label == eb.label:
                continue
            if not _composable(ea, eb):
                continue
            pairs.append(Candidate((ea, eb)))
            starts.append(a.values + b.values)
        if not pairs:
            return []
        bar = Progress(len(pairs), "pairs  ", enabled=self.progress)
        out = fit_all(self.problem_, pairs, n_jobs=self.n_jobs, fit_budget_s=self.fit_budget_s, seed=self.seed + 100,
                      starts=starts, progress=bar)
        bar.close()
        return out

    # ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The result as the JSON document of docs/gap.md."""
        pb = self.problem_
        base = self.baseline_

        def summ(s: GapSummary) -> dict:
            return s.to_dict()

        cands = []
        for f in self.candidates_:
            effs = f.candidate.effects
            cands.append({
                "effect": effs[0].id if len(effs) == 1 else [e.id for e in effs],
                "label": f.label,
                "signal": effs[0].signal if len(effs) == 1 else [e.signal for e in effs],
                "family": effs[0].family if len(effs) == 1 else [e.family for e in effs],
                "params": (f.values[0] if len(effs) == 1 else f.values) if f.values else None,
                "uncertainty": (f.uncertainty[0] if len(effs) == 1 else f.uncertainty) if f.uncertainty else None,
                "n_params": f.candidate.n_params,
                "train_gap": f.train.gap if f.train else None,
                "heldout_gap": f.heldout.gap if f.heldout else None,
                "heldout_excess_gap": f.heldout.excess_gap if f.heldout else None,
                "heldout_reduction": f.heldout_reduction,
                "heldout_reduction_raw": f.heldout_reduction_raw,
                "fitted_on": f.fitted_on,
                "calibration": ({"values": f.calibration_values, "prior_cost": f.prior_cost, "dof": f.dof}
                                if f.fitted_on == "jointly" else None),
                "at_neutral": f.at_neutral,
                "heldout_reduction_shipped": f.heldout_reduction_shipped,
                "score_shipped": f.score_shipped,
                "score": f.score,
                "status": f.status,
                "message": f.message,
                "evaluations": f.evaluations,
                "fit_data_s": f.fit_data_s,
                "seconds": f.seconds,
            })
        recs = {r.name: r.notes for r in pb.recordings}
        cb = self.calibration_.baseline if self.calibration_.accepted else None
        raw, rc = self.raw_baseline_, self.raw_calibrated_
        return {
            "schema": SCHEMA,
            "valve": self.model.name,
            "model": {"class": type(self.model).__name__, "title": self.model.title, "source": self.model.source,
                      "rate_hz": pb.rate_hz, "regimes": list(self.model.regimes)},
            "data": {"split": self.split_, "blocks": [b.describe() for b in pb.blocks], "signals": pb.signals,
                     "noise": pb.noise, "ranges": pb.ranges, "notes": recs},
            "baseline": {
                "gap": base["heldout"].gap, "excess_gap": base["heldout"].excess_gap,
                "train_gap": base["train"].gap, "all_gap": base["all"].gap,
                "train": summ(base["train"]), "heldout": summ(base["heldout"]), "all": summ(base["all"]),
                "heldout_effective_samples": self.heldout_effective_samples_,
                "raw": ({"gap": raw["heldout"].gap, "excess_gap": raw["heldout"].excess_gap,
                         "train": summ(raw["train"]), "heldout": summ(raw["heldout"]), "all": summ(raw["all"]),
                         "calibrated": ({"gap": rc["heldout"].gap, "excess_gap": rc["heldout"].excess_gap,
                                         "heldout": summ(rc["heldout"])} if rc else None)}
                        if raw else None),
                "calibrated": ({"gap": cb["heldout"].gap, "excess_gap": cb["heldout"].excess_gap,
                                "train_gap": cb["train"].gap, "all_gap": cb["all"].gap, "train": summ(cb["train"]),
                                "heldout": summ(cb["heldout"]), "all": summ(cb["all"])} if cb else None),
            },
            "history": {**self.history_.to_dict(),
                        "calibrated": self.history_calibrated_.to_dict() if self.history_calibrated_ else None,
                        "used": self.problem_.history,
                        "burn_in": self.burn_in_.to_dict() if self.burn_in_ is not None else None},
            "calibration": self.calibration_.to_dict(),
            "localization": self.localization_,
            "signatures": {"lattices": [e.to_dict() for e in self.evidence_ if isinstance(e, Lattice)],
                           "rest_offsets": [e.to_dict() for e in self.evidence_ if isinstance(e, RestOffset)],
                           "corrected": [{"signal": o.signal, "offset": o.offset} for o in self.corrected_]},
            "candidates": cands,
            "skipped": self.skipped_,
            "pairs_tried": self.pairs_tried_,
            "verdict": self.verdict_.to_dict(),
            "timing": self.timing_,
        }


__all__ = ["Block", "Diagnosis", "SCHEMA"]
