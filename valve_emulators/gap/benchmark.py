"""Blind benchmark: can the diagnosis name an effect it was not told about?

For each valve, each case draws a truth: the shipped model plus one
catalogue effect (uniformly among those that apply to the valve) with random
parameters in the effect's realistic range (``EffectParameter.truth``), or no
effect at all (a clean case). The truth is replayed through the same stepper
on two different excitations -- training: rate-limited steps and ramps;
held-out: sines and a chirp -- and white measurement noise is added
(:data:`NOISE_FRACTION` of the output's range; quantisation acts after the
noise, like an ADC). The diagnosis gets only the noisy traces. Results: a
confusion table (truth x verdict), top-1 accuracy on effect cases, the median
held-out reduction of the verdicts, and the false alarms on clean cases.

The excitation of each valve (its package's ``gap.EXCITATION``,
:class:`~valve_emulators.gap.excitation.Excitation`) names its command input,
the working range and the time scale; valves without one get a generic one
from the command signal's declared range. Out-of-catalogue truths (its
package's ``gap.OUTSIDE``, :func:`outside_for`) check that an effect the catalogue does not hold gives
``unexplained`` (or a low-confidence nearest family), never a confident
wrong answer.

That benchmark's truth is the diagnosed model itself (the inverse crime).
The perturbed benchmark (:func:`run_perturbed`, ``--perturbed``) draws truths
that are not: every physical parameter and regularisation constant drawn,
stepped finer, traces starting mid-history (:mod:`.truths`), then no effect
(parameter error only), one or two catalogue effects, or one outside the
catalogue; :func:`score_perturbed` scores each kind against its goal.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..models import VALVES, create
from ..models.base import ValveModel
from ..valves import gap_attribute
from .baseline import STATE_EVERY_S
from .data import Recording, noise_floor
from .diagnosis import Diagnosis
from .effects import Effect, EffectContext, InputDelay, catalogue
from .excitation import Excitation, generic_excitation, rate_limited
from .replay import replay, rest_outputs
from .truths import SIGMA, Perturbation, at_node_rate, finer
from .truths import draw as draw_perturbation

#: measurement noise, standard deviation as a fraction of the output's range
NOISE_FRACTION = 1.0e-3
#: a drawn truth must move the clean output by this RMS (fraction of range,
#: twice the noise) on one of the traces, else it is redrawn (up to DRAWS
#: times) and, failing that, counted as undetectable: an effect that does not
#: show in the measured signal cannot be diagnosed from it
VISIBLE = 2.0 * NOISE_FRACTION
DRAWS = 8


#: excitations that win over the valves' own (``tools/gap_speed.py`` lengthens one); empty as shipped
EXCITATIONS: dict[str, Excitation] = {}


def excitation_for(model: ValveModel) -> Excitation:
    """How the benchmark drives ``model``'s valve.

    :data:`EXCITATIONS`, else its package's ``gap.EXCITATION``, else :func:`.excitation.generic_excitation`.
    """
    if model.name in EXCITATIONS:
        return EXCITATIONS[model.name]
    own = gap_attribute(model.name, "EXCITATION", None)
    return own if own is not None else generic_excitation(model)


def outside_for(valve: str) -> tuple[Effect, ...]:
    """The valve's truths outside the catalogue (its package's ``gap.OUTSIDE``; none if it declares none)."""
    return tuple(gap_attribute(valve, "OUTSIDE", ()))


def command_trace(ex: Excitation, kind: str, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """The command for ``kind`` = "train" (steps, ramps) or "heldout" (sines, chirp).

    Training steps go up in staircases and come back with a full release: a
    step *down* to a partial level makes the brake valve model chatter
    (a limit cycle between exhaust open and lap whose phase depends on the
    solver's sub-step sequence), which no effect can be fitted to.
    """
    n = int(round(ex.duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    lo, hi = ex.working
    u = np.full(n, ex.low, dtype=np.float64)
    rest = int(0.05 * ex.duration_s * rate_hz)
    k = rest
    if ex.binary:
        # pulse trains: on for a random time, off for a random time
        while k < n - rest:
            on = int(rng.uniform(*ex.hold_s) * rate_hz)
            off = int(rng.uniform(*ex.hold_s) * rate_hz * (1.0 if kind == "train" else 0.5))
            u[k:min(k + on, n - rest)] = hi
            k += on + off
        return u
    if kind == "train":
        # staircases of 1-3 apply steps, each ended by a full release
        level = ex.low
        while k < 0.7 * n:
            hold = int(rng.uniform(*ex.hold_s) * rate_hz)
            if level != ex.low and (level > hi - 0.15 * (hi - lo) or rng.uniform() < 0.35):
                level = ex.low
            else:
                base = lo if level == ex.low else level
                level = rng.uniform(base, min(hi, base + 0.6 * (hi - lo)))
            u[k:k + hold] = level
            k += hold
        u[k:] = ex.low
        # a ramp from rest over the working range and back
        r0 = max(int(0.72 * n), k)
        r1 = int(0.95 * n)
        m = (r0 + r1) // 2
        u[r0:m] = np.linspace(ex.low, hi, m - r0)
        u[m:r1] = np.linspace(hi, ex.low, r1 - m)
        u[r1:] = ex.low
        return rate_limited(u, ex.rate_limit, 1.0 / rate_hz)
    # held-out: a sine then a chirp around the middle of the working range
    mid, amp = 0.5 * (lo + hi), 0.5 * (hi - lo) * rng.uniform(0.6, 1.0)
    s1 = int(0.45 * n)
    f = rng.uniform(*ex.sine_hz)
    tt = t[k:s1] - t[k]
    ramp_in = np.minimum(tt / 0.2 / max(1.0, 1.0 / f), 1.0)
    u[k:s1] = mid + amp * ramp_in * np.sin(2 * np.pi * f * tt)
    c0, c1 = ex.chirp_hz
    e1 = int(0.95 * n)
    tc = t[s1:e1] - t[s1]
    span = max(tc[-1], 1e-9)
    phase = 2 * np.pi * (c0 * tc + (c1 - c0) * tc ** 2 / (2 * span))
    u[s1:e1] = mid + amp * np.sin(phase)
    u[e1:] = ex.low
    return rate_limited(u, (ex.rate_limit or 0.0) * 4 or None, 1.0 / rate_hz)


def excitation_inputs(model: ValveModel, kind: str, rng: np.random.Generator) -> np.ndarray:
    """The input matrix (one row per tick at the node rate) of a ``kind`` = train / heldout trace."""
    ex = excitation_for(model)
    rate = model.default_rate_hz
    if ex.inputs is not None:
        return ex.inputs(model, kind, rate, rng)
    return inputs_for(model, command_trace(ex, kind, rate, rng))


def inputs_for(model: ValveModel, command: np.ndarray) -> np.ndarray:
    u = np.tile(model.default_inputs(), (len(command), 1))
    j = model.input_names().index(excitation_for(model).command)
    sig = model.inputs[j]
    u[:, j] = np.clip(command, sig.minimum, sig.maximum)
    return u


@dataclass
class Truth:
    """What a case really is (hidden from the diagnosis)."""

    effect: Effect | None
    values: dict[str, float] = field(default_factory=dict)
    label: str = "none"


def simulate_truth(model: ValveModel, truth: Truth, inputs: np.ndarray, rate_hz: float, measured: Sequence[str],
                   ranges: dict[str, float], references: dict[str, float]) -> np.ndarray:
    """The true outputs (no noise) for ``inputs``: the effect by its definition."""
    eff = truth.effect
    mdl = model
    # the same chunked replay as the diagnosis (the tick times of a run in
    # chunks differ in the last bit from one run, and the brake valve's stuck
    # pistons remember such differences)
    every = max(1, int(round(STATE_EVERY_S * rate_hz)))
    if eff is None:
        return replay(mdl, rate_hz, inputs, record_every=every).outputs
    if isinstance(eff, InputDelay):
        eff = InputDelay(signal=eff.signal, inputs=eff.inputs, exact=True)
    mdl = eff.augment_model(model, truth.values)
    ctx = EffectContext(mdl, rate_hz, inputs, 0.0, ranges, references, list(measured))
    u = eff.transform_inputs(truth.values, inputs, ctx)
    ev = eff.input_events(truth.values, u, ctx)
    y = replay(mdl, rate_hz, u, events=ev, record_every=every).outputs
    if type(eff).transform_outputs is not Effect.transform_outputs and eff.id != "sensor_quantization":
        y = eff.transform_outputs(truth.values, y, ctx)
    return y


def _draw(effect: Effect, ctx: EffectContext, rng: np.random.Generator) -> dict[str, float]:
    vals = {}
    narrowed = excitation_for(ctx.model).truth.get(effect.id, {})
    for p, (lo, hi, log, signed) in zip(effect.parameters, effect.truth_range(ctx)):
        if p.nuisance:  # a parameter of the measurement: the benchmark's own noise
            vals[p.name] = NOISE_FRACTION * ctx.ranges[effect.signal]
            continue
        if p.name in narrowed:
            lo, hi = narrowed[p.name]
        v = math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi)
        if signed and rng.uniform() < 0.5:
            v = -v
        vals[p.name] = float(v)
    return vals


@dataclass
class Case:
    valve: str
    index: int
    truth: Truth
    train: Recording
    heldout: Recording


def make_case(model: ValveModel, index: int, truth_effect: Effect | None, rng: np.random.Generator,
              *, outside: bool = False) -> Case:
    """One benchmark case: excitations, truth replay, noise."""
    ex = excitation_for(model)
    rate = model.default_rate_hz
    measured = list(ex.measured or (model.output_names()[0],))
    cols = [model.output_names().index(s) for s in measured]
    u_tr = excitation_inputs(model, "train", rng)
    u_ho = excitation_inputs(model, "heldout", rng)
    clean_tr = replay(model, rate, u_tr).outputs
    ranges = {s: float(np.ptp(clean_tr[:, c])) or 1.0 for s, c in zip(measured, cols)}
    y_rest = rest_outputs(model, rate)
    refs = {n: float(y_rest[i]) for i, n in enumerate(model.output_names())}
    truth = Truth(None)
    clean = {"train": clean_tr, "heldout": None}
    truth_y: dict[str, np.ndarray] = {}
    if truth_effect is not None:
        eff = truth_effect
        if eff.per_output and eff.signal is None:
            eff = type(eff)(signal=measured[0])
        ctx = EffectContext(model, rate, u_tr, 0.0, ranges, refs, measured)
        label = eff.id if not outside else f"outside:{eff.id}"
        clean["heldout"] = replay(model, rate, u_ho).outputs
        for _attempt in range(DRAWS):
            vals = _draw(eff, ctx, rng)
            truth = Truth(eff, vals, label)
            truth_y = {name: simulate_truth(model, truth, u, rate, measured, ranges, refs)
                       for name, u in (("train", u_tr), ("heldout", u_ho))}
            seen = dict(truth_y)
            if eff.id == "sensor_quantization":  # quantised after the noise: see it without noise
                seen = {nm: eff.transform_outputs(vals, y_, ctx) for nm, y_ in truth_y.items()}
            visible = max(float(np.sqrt(np.mean((seen[nm][:, c] - clean[nm][:, c]) ** 2))) / ranges[s]
                          for nm in seen for s, c in zip(measured, cols))
            if visible >= VISIBLE:
                break
        else:
            truth = Truth(eff, vals, f"{label} (undetectable)")
    recs = []
    for name, u in (("train", u_tr), ("heldout", u_ho)):
        y = truth_y[name] if name in truth_y else simulate_truth(model, truth, u, rate, measured, ranges, refs)
        t = np.arange(len(u)) / rate
        meas = {}
        noise = {}
        for s, c in zip(measured, cols):
            sigma = NOISE_FRACTION * ranges[s]
            v = y[:, c] + rng.normal(0.0, sigma, len(t))
            if truth.effect is not None and truth.effect.id == "sensor_quantization":
                q = truth.values["step"]
                v = refs[s] + q * np.round((v - refs[s]) / q)
            meas[s] = v
            noise[s] = noise_floor(v)
        recs.append(Recording(f"case{index}_{name}", rate, t, u, meas, noise, [f"benchmark case {index}"]))
    return Case(model.name, index, truth, recs[0], recs[1])


# ---------------------------------------------------------------------------
# running it
# ---------------------------------------------------------------------------
@dataclass
class CaseResult:
    case: Case
    status: str
    predicted: str
    heldout_reduction: float | None
    confidence: str | None
    seconds: float
    correct: bool | None
    worst_regime: str | None = None  # the localisation's largest regime share


def predicted_label(verdict: dict) -> str:
    if verdict["status"] == "no_significant_gap":
        return "none"
    if verdict["status"] in ("unexplained", "parameter_error"):
        return verdict["status"]
    eff = verdict["effect"]
    return "+".join(eff) if isinstance(eff, list) else str(eff)


def run_case(case: Case, *, n_jobs: int = 2, fit_budget_s: float = 8.0,
             calibration_set: str = "auto") -> CaseResult:
    model = create(case.valve)
    t0 = time.perf_counter()
    diag = Diagnosis(model, n_jobs=n_jobs, fit_budget_s=fit_budget_s,
                     calibration_set=calibration_set).fit(case.train, case.heldout)
    v = diag.verdict_.to_dict()
    pred = predicted_label(v)
    truth = case.truth.label
    if truth.startswith("outside:"):
        correct = v["status"] == "unexplained" or v["confidence"] == "low"
    else:
        correct = pred == truth
    regimes = [r for r in diag.localization_ if r["kind"] == "regime"]
    worst = max(regimes, key=lambda r: r["share"])["regime"] if regimes else None
    return CaseResult(case, v["status"], pred, v["heldout_reduction"], v["confidence"],
                      time.perf_counter() - t0, correct, worst)


def effects_for(model: ValveModel) -> list[Effect]:
    return [e for e in catalogue() if e.applies_to(model) is None]


def cases(valve: str, n: int, seed: int, *, clean_every: int = 6) -> list[Case]:
    """``n`` cases of ``valve``: every ``clean_every``-th is clean, the rest cycle through the effects."""
    model = create(valve)
    rng = np.random.default_rng(seed)
    effs = effects_for(model)
    out = []
    order = list(rng.permutation(len(effs)))
    j = 0
    for i in range(n):
        if clean_every and i % clean_every == clean_every - 1:
            eff = None
        else:
            if j and j % len(effs) == 0:
                order = list(rng.permutation(len(effs)))
            eff = effs[order[j % len(effs)]]
            j += 1
        out.append(make_case(model, i, eff, np.random.default_rng([seed, i])))
    return out


def confusion_markdown(results: list, summary: dict) -> str:
    """Markdown confusion table of benchmark results (rows: truth label, columns: verdict), then ``summary``."""
    rows = sorted({r.case.truth.label for r in results})
    cols = sorted({r.predicted for r in results} | {"none", "unexplained"})
    counts = Counter((r.case.truth.label, r.predicted) for r in results)
    lines = ["| truth \\ verdict | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for t in rows:
        lines.append(f"| {t} | " + " | ".join(str(counts.get((t, c), 0) or ".") for c in cols) + " |")
    lines.append("")
    lines.extend(f"- {k}: {v}" for k, v in summary.items())
    return "\n".join(lines)


@dataclass
class BenchmarkResult:
    results: list[CaseResult]

    def table(self) -> str:
        """Markdown confusion table (rows: truth, columns: verdict) and the summary."""
        return confusion_markdown(self.results, self.summary())

    def to_dict(self) -> dict[str, Any]:
        """The run as JSON-ready data (``gap benchmark --json``): every case, then the summary."""
        cases = [{"valve": r.case.valve, "index": r.case.index, "truth": r.case.truth.label, "status": r.status,
                  "predicted": r.predicted, "confidence": r.confidence, "heldout_reduction": r.heldout_reduction,
                  "correct": r.correct, "worst_regime": r.worst_regime, "seconds": r.seconds}
                 for r in self.results]
        return {"benchmark": "blind", "cases": cases, "summary": self.summary()}

    def summary(self) -> dict:
        eff = [r for r in self.results if r.case.truth.effect is not None and not r.case.truth.label.startswith("out")
               and "undetectable" not in r.case.truth.label]
        hidden = [r for r in self.results if "undetectable" in r.case.truth.label]
        clean = [r for r in self.results if r.case.truth.effect is None]
        outside = [r for r in self.results if r.case.truth.label.startswith("outside:")]
        red = [r.heldout_reduction for r in eff if r.correct and r.heldout_reduction is not None]
        out = {
            "cases": len(self.results),
            "effect cases": len(eff),
            "top-1 accuracy": f"{sum(r.correct for r in eff) / len(eff):.1%}" if eff else "n/a",
            "median held-out reduction (correct verdicts)": f"{statistics.median(red):.1%}" if red else "n/a",
            "median held-out reduction (all explained)": (
                f"{statistics.median([r.heldout_reduction for r in eff if r.heldout_reduction is not None]):.1%}"
                if any(r.heldout_reduction is not None for r in eff) else "n/a"),
            "undetectable truths (not scored)": len(hidden),
            "clean cases": len(clean),
            "false alarms on clean cases": sum(r.predicted != "none" for r in clean),
            "median seconds per case": f"{statistics.median([r.seconds for r in self.results]):.1f}",
        }
        if outside:
            out["out-of-catalogue cases"] = len(outside)
            out["out-of-catalogue honest (unexplained or low confidence)"] = sum(bool(r.correct) for r in outside)
            out["out-of-catalogue located (largest regime share where the effect acts)"] = sum(
                r.worst_regime in getattr(r.case.truth.effect, "regimes", ()) for r in outside)
        by_valve: dict[str, list[CaseResult]] = defaultdict(list)
        for r in eff:
            by_valve[r.case.valve].append(r)
        if len(by_valve) > 1:
            for v, rs in by_valve.items():
                out[f"top-1 accuracy {v}"] = f"{sum(r.correct for r in rs) / len(rs):.1%}"
        return out


def run(valves: Sequence[str] | None = None, n_cases: int = 12, seed: int = 0, *, n_jobs: int = 2,
        outside: int = 0, log: Callable[[str], None] | None = None,
        calibration_set: str = "auto") -> BenchmarkResult:
    """Run the benchmark (``valve-emulators gap benchmark``)."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    results = []
    for valve in valves or sorted(VALVES):
        batch = cases(valve, n_cases, seed)
        truths = outside_for(valve)
        if outside and truths:
            model = create(valve)
            for i in range(outside):
                eff = truths[i % len(truths)]
                batch.append(make_case(model, 1000 + i, eff, np.random.default_rng([seed, 1000 + i]), outside=True))
        for case in batch:
            r = run_case(case, n_jobs=n_jobs, calibration_set=calibration_set)
            results.append(r)
            vals = ", ".join(f"{k}={v:.3g}" for k, v in case.truth.values.items())
            red = f"{r.heldout_reduction:.0%}" if r.heldout_reduction is not None else "-"
            log(f"{valve} case {case.index:3d}: truth {case.truth.label}({vals}) -> {r.predicted} "
                f"[{r.status}, {r.confidence or '-'}] reduction {red} regime {r.worst_regime} "
                f"{'not scored' if 'undetectable' in case.truth.label else ('ok' if r.correct else 'MISS')} "
                f"({r.seconds:.1f} s)")
    return BenchmarkResult(results)


# ---------------------------------------------------------------------------
# the perturbed benchmark (``--perturbed``): truths that are not the model
# ---------------------------------------------------------------------------
#: the kinds of truth, cycled per block of 8 cases: 2 parameter-error-only, 3 single effects,
#: 2 pairs of effects, 1 effect outside the catalogue (24 cases = 6 / 9 / 6 / 3)
PERTURBED_CYCLE = ("parameters", "single", "pair", "single", "outside", "parameters", "single", "pair")
#: the label of a truth that is parameter error only (no effect)
PARAMETERS_ONLY = "parameters_only"
#: verdict statuses that name no missing physics (``parameter_error``: a calibration closes the gap)
NO_MISSING_PHYSICS = ("no_significant_gap", "parameter_error")
#: share of each trace that the lead-in's tail takes (the trace starts mid-history)
LEAD_TAIL = (0.1, 0.25)


@dataclass
class PerturbedTruth:
    """A perturbed case's truth: the perturbation, and 0, 1 or 2 effects (or one outside the catalogue)."""

    kind: str  # "parameters" | "single" | "pair" | "outside"
    perturbation: Perturbation
    effects: list[tuple[Effect, dict[str, float]]]
    label: str
    undetectable: bool = False
    lead_in_s: dict[str, float] = field(default_factory=dict)  # trace -> seconds replayed before the file starts

    @property
    def ids(self) -> list[str]:
        return [e.id for e, _ in self.effects]


@dataclass
class PerturbedCase:
    valve: str
    index: int
    truth: PerturbedTruth
    train: Recording
    heldout: Recording


def simulate_effects(model: ValveModel, effects: Sequence[tuple[Effect, Mapping[str, float]]], inputs: np.ndarray,
                     rate_hz: float, measured: Sequence[str], ranges: dict[str, float],
                     references: dict[str, float], *, substeps: int = 1) -> np.ndarray:
    """True outputs (no noise, before quantisation) at the node ticks, the effects composed by their definitions.

    All effects' physics (``augment_model``) on one model, their input
    transforms in turn, the one input-event effect (a delay, exact), the
    output transforms in turn; quantisation is left to the caller (it acts
    after the noise). ``substeps`` > 1 steps the model that many times finer
    than ``rate_hz`` (inputs held per node tick) and samples the outputs at
    the node ticks.
    """
    m = max(1, int(substeps))
    u = finer(inputs, m) if m > 1 else np.asarray(inputs, dtype=np.float64)
    rate = rate_hz * m
    effs = [(InputDelay(signal=e.signal, inputs=e.inputs, exact=True) if isinstance(e, InputDelay) else e, v)
            for e, v in effects]
    mdl = model
    for e, v in effs:
        mdl = e.augment_model(mdl, v)
    ctx = EffectContext(mdl, rate, u, 0.0, ranges, references, list(measured))
    for e, v in effs:
        u = e.transform_inputs(v, u, ctx)
    events = None
    for e, v in effs:
        ev = e.input_events(v, u, ctx)
        if ev is not None:
            if events is not None:
                raise ValueError("two effects with input events cannot be composed")
            events = ev
    every = max(1, int(round(STATE_EVERY_S * rate)))
    y = replay(mdl, rate, u, events=events, record_every=every).outputs
    for e, v in effs:
        if type(e).transform_outputs is not Effect.transform_outputs and e.id != "sensor_quantization":
            y = e.transform_outputs(v, y, ctx)
    return at_node_rate(y, m, len(inputs)) if m > 1 else y


def _lead_cut(model: ValveModel, lead: np.ndarray, n_main: int, rng: np.random.Generator) -> int:
    """Where the file starts in the lead-in: its tail is LEAD_TAIL of the trace, preferably with the command applied."""
    ex = excitation_for(model)
    j = model.input_names().index(ex.command)
    n = len(lead)
    lo = max(1, n - int(LEAD_TAIL[1] * n_main))
    hi = max(lo + 1, n - int(LEAD_TAIL[0] * n_main))
    idx = np.arange(lo, min(hi, n - 1))
    applied = idx[lead[idx, j] != ex.low]
    pool = applied if applied.size else idx
    return int(rng.choice(pool)) if pool.size else n // 2


def _pick_effects(kind: str, effs: Sequence[Effect], outside: Sequence[Effect], counter: int,
                  rng: np.random.Generator, single: Effect | None = None) -> list[Effect]:
    if kind == "parameters":
        return []
    if kind == "outside":
        return [outside[counter % len(outside)]]
    if kind == "single":
        return [single if single is not None else effs[int(rng.integers(len(effs)))]]
    for _ in range(50):  # a pair: two different effects, at most one with input events (a delay)
        a, b = (effs[i] for i in rng.choice(len(effs), 2, replace=False))
        if not (isinstance(a, InputDelay) and isinstance(b, InputDelay)):
            return sorted([a, b], key=lambda e: e.id)
    raise RuntimeError("no composable pair of effects")


def make_perturbed_case(model: ValveModel, index: int, kind: str, effects: Sequence[Effect],
                        rng: np.random.Generator, *, sigma: tuple[float, float] = SIGMA) -> PerturbedCase:
    """One case of the perturbed benchmark (module doc of :mod:`.truths`): a truth that is not ``model``.

    The truth's model is ``model`` with every physical parameter and
    regularisation constant drawn (:func:`.truths.draw`), stepped
    ``substeps`` times finer than the node rate; each trace is a lead-in
    (a training-kind excitation) replayed and cut off, then the excitation:
    the file starts with the valve in whatever state the lead-in left. Then
    ``effects`` (0, 1 or 2 from the catalogue, or one outside it) with
    parameters drawn in their benchmark ranges; each must move the output by
    :data:`VISIBLE` over the perturbed truth without it (checked at the node
    rate, :data:`DRAWS` draws), else the case is marked undetectable (not
    scored). Noise as in :func:`make_case`. ``sigma``: the range of the
    per-case log-normal sigma of the parameters.
    """
    ex = excitation_for(model)
    rate = model.default_rate_hz
    measured = list(ex.measured or (model.output_names()[0],))
    cols = [model.output_names().index(s) for s in measured]
    pert, true_model = draw_perturbation(model, rng, sigma=sigma)
    full: dict[str, np.ndarray] = {}
    cut: dict[str, int] = {}
    for name in ("train", "heldout"):
        lead = excitation_inputs(model, "train", rng)
        main = excitation_inputs(model, name, rng)
        cut[name] = _lead_cut(model, lead, len(main), rng)
        full[name] = np.vstack([lead, main])
    base = {nm: replay(true_model, rate, u, record_every=max(1, int(round(STATE_EVERY_S * rate)))).outputs
            for nm, u in full.items()}
    ranges = {s: float(np.ptp(base["train"][cut["train"]:, c])) or 1.0 for s, c in zip(measured, cols)}
    y_rest = rest_outputs(true_model, rate)
    refs = {n: float(y_rest[i]) for i, n in enumerate(model.output_names())}
    ctx = EffectContext(true_model, rate, full["train"][cut["train"]:], 0.0, ranges, refs, measured)
    chosen: list[tuple[Effect, dict[str, float]]] = []
    undetectable = False
    for eff in effects:
        if eff.per_output and eff.signal is None:
            eff = type(eff)(signal=measured[0])
        for _attempt in range(DRAWS):
            vals = _draw(eff, ctx, rng)
            seen = {}
            for nm, u in full.items():
                y = simulate_effects(true_model, [(eff, vals)], u, rate, measured, ranges, refs)
                if eff.id == "sensor_quantization":
                    y = eff.transform_outputs(vals, y, ctx)
                seen[nm] = y
            visible = max(float(np.sqrt(np.mean((seen[nm][cut[nm]:, c] - base[nm][cut[nm]:, c]) ** 2))) / ranges[s]
                          for nm in seen for s, c in zip(measured, cols))
            if visible >= VISIBLE:
                break
        else:
            undetectable = True
        chosen.append((eff, vals))
    if kind == "parameters":
        label = PARAMETERS_ONLY
    elif kind == "outside":
        label = f"outside:{chosen[0][0].id}"
    else:
        label = "+".join(e.id for e, _ in chosen)
    if undetectable:
        label += " (undetectable)"
    truth = PerturbedTruth(kind, pert, chosen, label, undetectable,
                           {nm: cut[nm] / rate for nm in full})
    recs = []
    quant = [(e, v) for e, v in chosen if e.id == "sensor_quantization"]
    for name, u in full.items():
        y = simulate_effects(true_model, chosen, u, rate, measured, ranges, refs, substeps=pert.substeps)
        c0 = cut[name]
        y, u_file = y[c0:], u[c0:]
        t = np.arange(len(u_file)) / rate
        meas = {}
        noise = {}
        for s, c in zip(measured, cols):
            v = y[:, c] + rng.normal(0.0, NOISE_FRACTION * ranges[s], len(t))
            for e, vals in quant:
                if e.signal not in (None, s):
                    continue
                q = vals["step"]
                v = refs[s] + q * np.round((v - refs[s]) / q)
            meas[s] = v
            noise[s] = noise_floor(v)
        recs.append(Recording(f"perturbed{index}_{name}", rate, t, u_file, meas, noise,
                              [f"perturbed benchmark case {index}"]))
    return PerturbedCase(model.name, index, truth, recs[0], recs[1])


def perturbed_cases(valve: str, n: int, seed: int, *, sigma: tuple[float, float] = SIGMA) -> list[PerturbedCase]:
    """``n`` perturbed cases of ``valve``; the kind of truth cycles through :data:`PERTURBED_CYCLE`.

    Single-effect truths cycle through the valve's effects in a shuffled
    order (each effect once before any twice); pairs are drawn at random.
    """
    model = create(valve)
    effs = effects_for(model)
    outside = outside_for(valve)
    order_rng = np.random.default_rng([seed, 7919])
    order = list(order_rng.permutation(len(effs)))
    out = []
    n_outside = n_single = 0
    for i in range(n):
        kind = PERTURBED_CYCLE[i % len(PERTURBED_CYCLE)]
        if kind == "outside" and not outside:
            kind = "single"
        rng = np.random.default_rng([seed, 7919, i])
        single = None
        if kind == "single":
            if n_single and n_single % len(effs) == 0:
                order = list(order_rng.permutation(len(effs)))
            single = effs[order[n_single % len(effs)]]
            n_single += 1
        chosen = _pick_effects(kind, effs, outside, n_outside, rng, single)
        n_outside += kind == "outside"
        out.append(make_perturbed_case(model, i, kind, chosen, rng, sigma=sigma))
    return out


def named_effects(verdict: Mapping) -> list[str]:
    """The effect ids a verdict attributes the gap to (none for every status that names none)."""
    eff = verdict.get("effect")
    if eff is None:
        return []
    return [str(e) for e in eff] if isinstance(eff, (list, tuple)) else [str(eff)]


def score_perturbed(truth: PerturbedTruth, verdict: Mapping) -> dict[str, bool | None]:
    """How a verdict fares on a perturbed truth (None: the measure does not apply to this kind).

    * parameter error only: ``no_effect_named`` (any verdict that names no
      effect: ``parameter_error``, ``no_significant_gap``, ``unexplained``) and
      ``correct`` (``parameter_error`` or ``no_significant_gap``: "no missing
      physics"); naming an effect is a false attribution;
    * one effect: ``top1`` (the verdict is exactly it), ``named`` (it is in the verdict);
    * two effects: ``both_named``, ``one_named``;
    * outside the catalogue: ``honest`` (``unexplained`` or low confidence).
    """
    named = named_effects(verdict)
    status = verdict.get("status")
    out: dict[str, bool | None] = {"no_effect_named": None, "correct": None, "top1": None, "named": None,
                                   "both_named": None, "one_named": None, "honest": None}
    if truth.kind == "parameters":
        out["no_effect_named"] = not named
        out["correct"] = not named and status in NO_MISSING_PHYSICS
    elif truth.kind == "single":
        out["top1"] = named == truth.ids
        out["named"] = truth.ids[0] in named
        out["correct"] = out["top1"]
    elif truth.kind == "pair":
        hit = len(set(truth.ids) & set(named))
        out["both_named"] = hit == 2
        out["one_named"] = hit >= 1
        out["correct"] = out["both_named"]
    else:
        out["honest"] = status == "unexplained" or verdict.get("confidence") == "low"
        out["correct"] = out["honest"]
    return out


@dataclass
class PerturbedResult:
    case: PerturbedCase
    status: str
    predicted: str
    confidence: str | None
    heldout_reduction: float | None
    seconds: float
    scores: dict[str, bool | None]
    worst_regime: str | None = None
    #: the diagnosed model's held-out excess gap (fraction of range) and its RMS / noise floor (the shipped
    #: model's; the truth's own parameters' with ``oracle``)
    baseline_excess_gap: float | None = None
    baseline_noise_ratio: float | None = None


def run_perturbed_case(case: PerturbedCase, *, n_jobs: int = 2, fit_budget_s: float = 8.0,
                       calibration_set: str = "auto", oracle: bool = False) -> PerturbedResult:
    """Diagnose one perturbed case with the shipped model; ``oracle``: with the truth's own parameter
    values and regularisation constants instead (told what no bench engineer knows: what is left is
    the effects, the finer stepping, the unknown history and the noise, so the verdicts bound from
    above what any calibration could reach on these data)."""
    model = create(case.valve)
    if oracle:
        model = case.truth.perturbation.apply(model)
    t0 = time.perf_counter()
    diag = Diagnosis(model, n_jobs=n_jobs, fit_budget_s=fit_budget_s,
                     calibration_set=calibration_set).fit(case.train, case.heldout)
    v = diag.verdict_.to_dict()
    named = named_effects(v)
    pred = "none" if v["status"] == "no_significant_gap" else ("+".join(sorted(named)) if named else v["status"])
    regimes = [r for r in diag.localization_ if r["kind"] == "regime"]
    worst = max(regimes, key=lambda r: r["share"])["regime"] if regimes else None
    seconds = time.perf_counter() - t0
    base = diag.to_dict()["baseline"]
    sigs = base["heldout"]["signals"]
    ratio = max((s["rms"] / s["noise"] for s in sigs if s.get("noise")), default=None)
    return PerturbedResult(case, v["status"], pred, v.get("confidence"), v.get("heldout_reduction"),
                           seconds, score_perturbed(case.truth, v), worst, base.get("excess_gap"), ratio)


def _share(rs: Sequence[PerturbedResult], key: str) -> str:
    vals = [r.scores[key] for r in rs if r.scores[key] is not None]
    return f"{sum(bool(x) for x in vals)}/{len(vals)} = {sum(bool(x) for x in vals) / len(vals):.1%}" if vals else "n/a"


@dataclass
class PerturbedBenchmarkResult:
    results: list[PerturbedResult]
    #: diagnosed with the truths' own parameter values (:func:`run_perturbed_case` ``oracle``)
    oracle: bool = False

    def scored(self) -> list[PerturbedResult]:
        return [r for r in self.results if not r.case.truth.undetectable]

    def table(self) -> str:
        """Markdown confusion table (rows: truth, columns: verdict) and the summary against the goals."""
        return confusion_markdown(self.results, self.summary())

    def to_dict(self) -> dict[str, Any]:
        """The run as JSON-ready data (``gap benchmark --perturbed --json``): every case, then the summary."""
        cases = []
        for r in self.results:
            tr = r.case.truth
            cases.append({
                "valve": r.case.valve, "index": r.case.index, "kind": tr.kind, "truth": tr.label,
                "effects": [{"id": e.id, "signal": e.signal, "values": dict(v)} for e, v in tr.effects],
                "undetectable": tr.undetectable, "status": r.status, "predicted": r.predicted,
                "confidence": r.confidence, "heldout_reduction": r.heldout_reduction, "scores": r.scores,
                "worst_regime": r.worst_regime, "baseline_excess_gap": r.baseline_excess_gap,
                "baseline_noise_ratio": r.baseline_noise_ratio, "seconds": r.seconds})
        return {"benchmark": "perturbed", "oracle": self.oracle, "cases": cases, "summary": self.summary()}

    def summary(self) -> dict[str, str | int]:
        s = self.scored()
        by = {k: [r for r in s if r.case.truth.kind == k] for k in ("parameters", "single", "pair", "outside")}
        red = [r.heldout_reduction for r in by["single"] + by["pair"]
               if r.scores["correct"] and r.heldout_reduction is not None]
        out: dict[str, str | int] = {
            "cases": len(self.results),
            "undetectable truths (not scored)": len(self.results) - len(s),
            "single effect: top-1 (goal >= 90 %)": _share(by["single"], "top1"),
            "single effect: named, alone or in a pair": _share(by["single"], "named"),
            "two effects: both named (goal >= 70 %)": _share(by["pair"], "both_named"),
            "two effects: at least one named": _share(by["pair"], "one_named"),
            "parameter error only: no effect named (goal >= 95 %)": _share(by["parameters"], "no_effect_named"),
            "parameter error only: parameter_error or no_significant_gap": _share(by["parameters"], "correct"),
            "out of catalogue: unexplained or low confidence (goal >= 90 %)": _share(by["outside"], "honest"),
            "out of catalogue: located (largest regime share where it acts)": (
                f"{sum(r.worst_regime in getattr(r.case.truth.effects[0][0], 'regimes', ()) for r in by['outside'])}"
                f"/{len(by['outside'])}" if by["outside"] else "n/a"),
            "median held-out reduction (correct effect verdicts, vs the shipped model)":
                f"{statistics.median(red):.1%}" if red else "n/a",
            "median seconds per case (diagnosis)": f"{statistics.median([r.seconds for r in self.results]):.1f}",
        }
        valves = sorted({r.case.valve for r in s})
        if len(valves) > 1:
            for valve in valves:
                mine = {k: [r for r in rs if r.case.valve == valve] for k, rs in by.items()}
                out[f"{valve}: top-1 / both named / no effect named / honest"] = " / ".join(
                    _share(mine[k], key) for k, key in (("single", "top1"), ("pair", "both_named"),
                                                         ("parameters", "no_effect_named"), ("outside", "honest")))
        gaps = [r.baseline_excess_gap for r in by["parameters"] if r.baseline_excess_gap is not None]
        ratios = [r.baseline_noise_ratio for r in by["parameters"] if r.baseline_noise_ratio is not None]
        if gaps:
            out[f"parameter error only: {'oracle' if self.oracle else 'shipped'} model's held-out excess gap, "
                "median (range)"] = (
                f"{statistics.median(gaps):.2%} ({min(gaps):.2%}-{max(gaps):.2%}) of the output range, "
                f"{statistics.median(ratios):.0f} x the noise floor")
        return out


def run_perturbed(valves: Sequence[str] | None = None, n_cases: int = 24, seed: int = 0, *, n_jobs: int = 2,
                  sigma: tuple[float, float] = SIGMA, log: Callable[[str], None] | None = None,
                  calibration_set: str = "auto", oracle: bool = False) -> PerturbedBenchmarkResult:
    """Run the perturbed benchmark (``valve-emulators gap benchmark --perturbed [--oracle]``)."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    results = []
    for valve in valves or sorted(VALVES):
        for case in perturbed_cases(valve, n_cases, seed, sigma=sigma):
            r = run_perturbed_case(case, n_jobs=n_jobs, calibration_set=calibration_set, oracle=oracle)
            results.append(r)
            tr = case.truth
            vals = "; ".join(f"{e.id}: " + ", ".join(f"{k}={x:.3g}" for k, x in v.items()) for e, v in tr.effects)
            red = f"{r.heldout_reduction:.0%}" if r.heldout_reduction is not None else "-"
            base = f"{r.baseline_excess_gap:.2%}" if r.baseline_excess_gap is not None else "-"
            verdict = ("not scored" if tr.undetectable else ("ok" if r.scores["correct"] else "MISS"))
            log(f"{valve} case {case.index:3d} [{tr.kind}, sigma {tr.perturbation.sigma:.0%}, "
                f"x{tr.perturbation.substeps} finer, {'oracle' if oracle else 'shipped'} model's excess gap {base}]: "
                f"truth {tr.label}({vals}) -> "
                f"{r.predicted} "
                f"[{r.status}, {r.confidence or '-'}] reduction {red} regime {r.worst_regime} {verdict} "
                f"({r.seconds:.1f} s)")
    return PerturbedBenchmarkResult(results, oracle=oracle)
