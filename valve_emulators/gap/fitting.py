"""Fitting candidate effects on the training data, scoring them on held-out data.

Each candidate (one effect, or a pair) is fitted in its normalised parameter
space ``z`` in [0, 1]^k (log-spaced where a parameter spans decades):

1. coarse: a design of starting points (a grid in 1-D and 2-D, a Latin
   hypercube beyond), each one replay of the fit data;
2. fine: bounded trust-region least squares (``scipy.optimize.least_squares``,
   TRF, forward differences) from the best two starts; effects whose
   objective has steps (quantisation) get a dense grid and a bounded scalar
   search instead;
3. final: one replay of every recording from its start with the fitted
   values gives the training gap, the held-out gap and the residuals.

Fit data. An effect that only transforms outputs re-uses the baseline replay
and is fitted on every training tick. An effect that needs new simulation is
fitted on at most ``fit_budget_s`` seconds of training data: the windows with
the largest baseline residual (at least one per operating regime present),
each warmed up from the baseline's recorded state for the effect's memory
(the model's settle time by default) so the wrong start is forgotten before
scoring begins. Effects with a long memory (a reservoir) and model variants
with another state vector are fitted from the trace start. Short training
data is always used whole, from the start.

Candidates are fitted in parallel threads: the stepper's compiled kernels
release the GIL (``nogil``).
"""

from __future__ import annotations

import itertools
import math
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from ..models.base import ValveModel
from .baseline import GapSummary, Problem, effective_samples
from .effects import Effect
from .replay import replay

#: longest window (s) of a windowed fit
WINDOW_S = 2.0
#: a fit whose every parameter lies within this (normalised) distance of the value that switches
#: its effect off is "at neutral": whatever it removes comes from the replay's numerics (a 0.1 ms
#: input lag reshuffling the brake valve's chatter), not from the effect
NEUTRAL_TOL = 0.02


@dataclass(frozen=True)
class Candidate:
    """One augmentation: a single effect or several applied together."""

    effects: tuple[Effect, ...]

    @property
    def label(self) -> str:
        return " + ".join(e.label for e in self.effects)

    @property
    def ids(self) -> list[str]:
        return [e.id for e in self.effects]

    @property
    def n_params(self) -> int:
        return sum(len(e.parameters) for e in self.effects)

    @property
    def smooth(self) -> bool:
        return all(e.smooth for e in self.effects)


@dataclass
class Window:
    """Ticks ``score_start:score_stop`` of recording ``rec`` scored; simulated from ``run_start``."""

    rec: int
    block: int  # index into problem.train
    run_start: int
    score_start: int
    score_stop: int


@dataclass
class Fit:
    """The result of fitting one candidate (plain attributes, see docs/gap.md)."""

    candidate: Candidate
    values: list[dict[str, float]] = field(default_factory=list)
    uncertainty: list[dict[str, float]] = field(default_factory=list)
    z: np.ndarray | None = None
    train: GapSummary | None = None
    heldout: GapSummary | None = None
    heldout_reduction: float | None = None
    heldout_reduction_raw: float | None = None
    score: float | None = None
    #: "shipped": fitted on the shipped model; "calibrated": on top of the calibrated one; "jointly": with
    #: every calibrated parameter at once (:func:`~valve_emulators.gap.calibration.fit_jointly`)
    fitted_on: str = "shipped"
    #: a joint fit's calibrated parameter values, prior cost (``|(z - z0) / sd|^2``) and effective parameter count
    calibration_values: dict[str, float] | None = None
    prior_cost: float = 0.0
    dof: float | None = None
    #: against the shipped model's baseline (= the two above for a fit on the shipped model); the
    #: score then counts the calibrated parameters too, so hypotheses compare on one footing
    heldout_reduction_shipped: float | None = None
    score_shipped: float | None = None
    evaluations: int = 0
    seconds: float = 0.0
    fit_data_s: float = 0.0
    status: str = "fitted"  # fitted | failed
    at_neutral: bool = False  # every parameter at the value that switches the effect off (NEUTRAL_TOL)
    message: str = ""
    outputs: dict[int, np.ndarray] = field(default_factory=dict)  # recording index -> full outputs

    @property
    def label(self) -> str:
        return self.candidate.label


class Evaluator:
    """Replays one candidate with given parameter values; residuals on the fit data."""

    def __init__(self, problem: Problem, candidate: Candidate, *, fit_budget_s: float = 8.0) -> None:
        self.problem = problem
        self.candidate = candidate
        ctx0 = problem.context(0)
        self.spec: list[tuple[int, str, float, float, bool]] = []
        for ei, eff in enumerate(candidate.effects):
            for p, (lo, hi, log) in zip(eff.parameters, eff.bounds(ctx0)):
                self.spec.append((ei, p.name, lo, hi, log))
        self.k = len(self.spec)
        self.simulates = any(e.needs_simulation(problem.context(i)) for e in candidate.effects
                             for i in range(len(problem.recordings)))
        memory = 0.0
        for e in candidate.effects:
            memory = max(memory, problem.model.settle_time if e.memory_s is None else e.memory_s)
        if self.simulates:
            probe = self.model_for(self.values(np.full(self.k, 0.5)))
            if len(probe.states) != len(problem.model.states):
                memory = math.inf  # another state vector: no baseline state to warm up from
        self.memory_s = memory
        self.windows = self._windows(fit_budget_s) if self.simulates else self._whole_train()
        self.evaluations = 0
        self._lock = threading.Lock()

    # -- parameters --------------------------------------------------------------
    def values(self, z: np.ndarray) -> list[dict[str, float]]:
        out: list[dict[str, float]] = [{} for _ in self.candidate.effects]
        for zi, (ei, name, lo, hi, log) in zip(np.clip(z, 0.0, 1.0), self.spec):
            out[ei][name] = float(math.exp(math.log(lo) + zi * (math.log(hi) - math.log(lo))) if log
                                  else lo + zi * (hi - lo))
        return out

    def z_of(self, values: Sequence[dict[str, float]]) -> np.ndarray:
        z = np.zeros(self.k)
        for i, (ei, name, lo, hi, log) in enumerate(self.spec):
            v = values[ei][name]
            z[i] = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log else (v - lo) / (hi - lo)
        return np.clip(z, 0.0, 1.0)

    def dvalue_dz(self, z: np.ndarray) -> np.ndarray:
        vals = self.values(z)
        d = np.zeros(self.k)
        for i, (ei, name, lo, hi, log) in enumerate(self.spec):
            d[i] = vals[ei][name] * (math.log(hi) - math.log(lo)) if log else hi - lo
        return d

    def model_for(self, values: Sequence[dict[str, float]]) -> ValveModel:
        model = self.problem.model
        for eff, v in zip(self.candidate.effects, values):
            model = eff.augment_model(model, v)
        return model

    # -- fit data ------------------------------------------------------------------
    def _whole_train(self) -> list[Window]:
        return [Window(self.problem.index(b.recording), bi, 0, b.start, b.stop)
                for bi, b in enumerate(self.problem.train)]

    def _windows(self, budget_s: float) -> list[Window]:
        pb = self.problem
        rate = pb.rate_hz
        train_s = sum(b.stop - b.start for b in pb.train) / rate
        if train_s <= 1.5 * budget_s or not math.isfinite(self.memory_s):
            if not math.isfinite(self.memory_s) and train_s > 1.5 * budget_s:
                # long memory: simulate from the start, score the first part of each block
                keep = budget_s * 2.0 / max(len(pb.train), 1)
                return [Window(pb.index(b.recording), bi, 0, b.start, min(b.stop, b.start + int(keep * rate)))
                        for bi, b in enumerate(pb.train)]
            return self._whole_train()
        w = max(int(WINDOW_S * rate), 2)
        tiles = []
        regimes = pb.model.regimes
        for bi, (b, d) in enumerate(zip(pb.train, pb.baseline_residuals(pb.train))):
            sq = sum(np.where(np.isfinite(r), r, 0.0) ** 2 for r in d.values())
            from .baseline import block_regimes

            reg = block_regimes(pb, b)
            for k0 in range(0, len(sq), w):
                seg = slice(k0, min(k0 + w, len(sq)))
                if seg.stop - seg.start < w // 4:
                    continue
                frac = np.bincount(reg[seg], minlength=len(regimes))[:len(regimes)] / (seg.stop - seg.start)
                tiles.append((float(np.sum(sq[seg])), bi, b.start + seg.start, b.start + seg.stop, frac))
        tiles.sort(key=lambda t: -t[0])
        chosen: list[int] = []
        used = 0.0
        for i, t in enumerate(tiles):
            if used >= budget_s:
                break
            chosen.append(i)
            used += (t[3] - t[2]) / rate
        # every regime present in the training data is in at least one window
        for r in range(len(regimes)):
            if any(tiles[i][4][r] > 0.2 for i in chosen):
                continue
            best = next((i for i, t in enumerate(tiles) if t[4][r] > 0.2 and i not in chosen), None)
            if best is not None:
                chosen.append(best)
        warm = int(math.ceil(self.memory_s * rate))
        every = pb.state_every
        wins = []
        for _, bi, k0, k1, _ in sorted((tiles[i] for i in chosen), key=lambda t: (t[1], t[2])):
            b = pb.train[bi]
            run = max(0, ((k0 - warm) // every) * every)
            if wins and wins[-1].block == bi and run <= wins[-1].score_stop:
                wins[-1].score_stop = k1  # contiguous with the previous window: one run
                continue
            wins.append(Window(pb.index(b.recording), bi, run, k0, k1))
        return wins

    @property
    def fit_data_s(self) -> float:
        return sum(w.score_stop - w.score_start for w in self.windows) / self.problem.rate_hz

    # -- replay ------------------------------------------------------------------------
    def outputs(self, values: Sequence[dict[str, float]], rec: int, run_start: int = 0,
                run_stop: int | None = None, *, model: ValveModel | None = None,
                noise: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Outputs of ticks ``run_start:run_stop`` with the candidate applied.

        ``noise`` (a dict) receives the per-tick noise variances the effects
        predict (:meth:`Effect.expected_noise`), each from the outputs as they
        reach that effect.
        """
        pb = self.problem
        recording = pb.recordings[rec]
        n = len(recording)
        run_stop = n if run_stop is None else run_stop
        effects = self.candidate.effects
        base = pb.baseline[rec]
        if not self.simulates:
            y = base.outputs[:run_stop]
            start = 0
        else:
            model = model or self.model_for(values)
            ctx = pb.context(rec, model)
            u = recording.inputs
            for eff, v in zip(effects, values):
                u = eff.transform_inputs(v, u, ctx)
            events = None
            for eff, v in zip(effects, values):
                ev_ = eff.input_events(v, u, ctx)
                if ev_ is not None:
                    events = ev_
            full_events = events
            t0 = float(recording.time[run_start])
            if run_start == 0:
                start_state = pb.initial_state(rec, model)
                every = pb.state_every if run_stop == n else 0
            else:
                start_state = base.states[run_start // pb.state_every]
                every = 0
            if events is not None:
                t_end = float(recording.time[run_stop - 1])
                sel = (events[0] > t0) & (events[0] <= t_end)
                events = (events[0][sel], events[1][sel])
                # the inputs at the run start are the delayed ones
                if run_start > 0:
                    prior = np.flatnonzero(full_events[0] <= t0 + 1e-9 * pb.dt)
                    u = u.copy()
                    if prior.size:
                        u[run_start] = full_events[1][prior[-1]]
            seg = u[run_start:run_stop]
            y = replay(model, pb.rate_hz, seg, t0=t0, start_state=start_state, events=events,
                       record_every=every).outputs
            start = run_start
        ordered = sorted(zip(effects, values), key=lambda ev_: ev_[0].order)
        ctx = pb.context(rec)
        for eff, v in ordered:
            if noise is not None:
                var = eff.expected_noise(v, y, ctx)
                if var:
                    noise.update(var)
            if type(eff).transform_outputs is not Effect.transform_outputs:
                y = eff.transform_outputs(v, y, ctx) if start == 0 else _transform_window(eff, v, y, ctx, start)
        if not self.simulates:
            return y[run_start:run_stop]
        return y

    def residual(self, z: np.ndarray, *, whiten: bool = False) -> np.ndarray:
        """Normalised residuals on the fit windows, one vector (``whiten``: each signal in units of its noise floor)."""
        values = self.values(z)
        model = self.model_for(values) if self.simulates else None
        parts = []
        pb = self.problem
        for w in self.windows:
            y = self.outputs(values, w.rec, w.run_start, w.score_stop, model=model)
            d = pb.residuals(pb.train[w.block], y, start=w.run_start, stop=w.score_stop)
            for s in pb.signals:
                r = d[s][max(0, w.score_start - max(pb.train[w.block].start, w.run_start)):]
                r = np.where(np.isfinite(r), r, 0.0)
                parts.append(r / max(pb.noise[s] / pb.ranges[s], WHITEN_FLOOR) if whiten else r)
        with self._lock:
            self.evaluations += 1
        return np.concatenate(parts) if parts else np.zeros(1)

    def cost(self, z: np.ndarray) -> float:
        r = self.residual(z)
        return float(np.dot(r, r))

    # -- final evaluation ------------------------------------------------------------
    def full(self, values: Sequence[dict[str, float]]) -> tuple[dict[int, np.ndarray], dict[int, dict]]:
        """Outputs of every recording, from its start, with the candidate applied, and predicted noise."""
        model = self.model_for(values) if self.simulates else None
        outs, noise = {}, {}
        for i in range(len(self.problem.recordings)):
            noise[i] = {}
            outs[i] = self.outputs(values, i, model=model, noise=noise[i])
        return outs, noise


def _noise_variances(problem: Problem, noise: dict[int, dict], blocks: Sequence) -> list[dict[str, np.ndarray]] | None:
    """Per-tick noise variances the candidate predicts on ``blocks`` (None: the data's floor)."""
    if not any(noise.values()):
        return None
    out = []
    for b in blocks:
        d = {s: arr[b.start:b.stop] for s, arr in noise[problem.index(b.recording)].items()}
        for s in problem.signals:
            d.setdefault(s, np.full(b.stop - b.start, problem.noise[s] ** 2))
        out.append(d)
    return out


def _transform_window(eff: Effect, values: dict[str, float], y: np.ndarray, ctx: object, start: int) -> np.ndarray:
    """Output transform of a window that starts at tick ``start`` of the recording."""
    sub = type(ctx)(**{**ctx.__dict__, "inputs": ctx.inputs[start:], "t0": ctx.t0 + start * ctx.dt})
    return eff.transform_outputs(values, y, sub)


# ---------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------
def _design(k: int, cheap: bool, rng: np.random.Generator) -> list[np.ndarray]:
    if k == 1:
        n = 25 if cheap else 6
        return [np.array([z]) for z in np.linspace(0.04, 0.96, n)]
    if k == 2:
        n = 7 if cheap else 3
        g = np.linspace(0.1, 0.9, n)
        return [np.array([a, b]) for a in g for b in g]
    n = (10 if cheap else 3) * k
    cuts = np.linspace(0.0, 1.0, n + 1)
    pts = np.column_stack([rng.permutation(cuts[:-1] + rng.uniform(0, 1.0 / n, n)) for _ in range(k)])
    return [p for p in pts]


def _least_squares(ev: Evaluator, z0: np.ndarray, max_nfev: int) -> tuple[np.ndarray, float, np.ndarray | None]:
    z0 = np.clip(z0, 1e-6, 1.0 - 1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = least_squares(ev.residual, z0, bounds=(np.zeros(ev.k), np.ones(ev.k)), method="trf",
                            diff_step=1e-2, x_scale=1.0, max_nfev=max_nfev, xtol=1e-4, ftol=1e-6)
    return res.x, float(2.0 * res.cost), res.jac


def _pattern_search(ev: Evaluator, z0: np.ndarray, c0: float, *, step: float = 0.125, min_step: float = 0.015,
                    max_evals: int = 30) -> tuple[np.ndarray, float]:
    """Compass search from ``z0``: the local search for a rough objective (no gradients)."""
    z, c = z0.copy(), c0
    used = 0
    while step >= min_step and used < max_evals:
        improved = False
        for i in range(ev.k):
            for sgn in (1.0, -1.0):
                zt = z.copy()
                zt[i] = min(max(z[i] + sgn * step, 0.0), 1.0)
                if zt[i] == z[i]:
                    continue
                ct = ev.cost(zt)
                used += 1
                if ct < c:
                    z, c, improved = zt, ct, True
                    break
            if improved:
                break
        if not improved:
            step *= 0.5
    return z, c


def _grid_then_scalar(ev: Evaluator, n: int = 41, extra: Sequence[float] = ()) -> tuple[np.ndarray, float, np.ndarray,
                                                                                        np.ndarray]:
    grid = np.linspace(0.0, 1.0, n)
    costs = np.array([ev.cost(np.array([z])) for z in grid])
    i = int(np.argmin(costs))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, n - 1)]
    for z in extra:  # data-driven starts: a tight bracket around each
        c = ev.cost(np.array([z]))
        if c < costs[i]:
            grid = np.append(grid, z)
            costs = np.append(costs, c)
            i = len(grid) - 1
            lo, hi = max(z - 0.002, 0.0), min(z + 0.002, 1.0)
    res = minimize_scalar(lambda z: ev.cost(np.array([z])), bounds=(lo, hi), method="bounded",
                          options={"xatol": 2e-4, "maxiter": 25})
    if res.fun < costs[i]:
        return np.array([res.x]), float(res.fun), grid, costs
    return np.array([grid[i]]), float(costs[i]), grid, costs


def _data_starts(ev: Evaluator) -> list[list[dict[str, float]]]:
    """Starting values the effects read off the training data (one list entry per effect)."""
    pb = ev.problem
    out = []
    for ei, eff in enumerate(ev.candidate.effects):
        for b in pb.train:
            ctx = pb.context(pb.index(b.recording))
            meas = {s_: v[b.start:b.stop] for s_, v in b.recording.measured.items()}
            for st in eff.data_starts(meas, ctx):
                vals: list[dict[str, float]] = [{} for _ in ev.candidate.effects]
                vals[ei] = st
                out.append(vals)
    return out


def neutral_z(ev: Evaluator) -> np.ndarray:
    """Each fitted parameter's neutral value (:attr:`EffectParameter.neutral`) in the normalised space."""
    ctx = ev.problem.context(0)
    out = np.zeros(ev.k)
    for i, (ei, name, lo, hi, log) in enumerate(ev.spec):
        eff = ev.candidate.effects[ei]
        p = next(q for q in eff.parameters if q.name == name)
        v = p.neutral * eff._relative_scale(p, ctx)
        if log:
            out[i] = (0.0 if v <= lo else 1.0 if v >= hi
                      else (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)))
        else:
            out[i] = min(max((v - lo) / (hi - lo), 0.0), 1.0)
    return out


def _fill(ev: Evaluator, partial: Sequence[dict[str, float]]) -> list[dict[str, float]]:
    """``partial`` values completed with mid-range values where missing."""
    mid = ev.values(np.full(ev.k, 0.5))
    return [{**m, **p} for m, p in zip(mid, partial)]


#: least noise floor (fraction of the output's range) a whitened residual is divided by: a quantised
#: reading's floor estimates near 0 (its differences are mostly 0), and a residual divided by it would
#: outweigh any prior (:class:`~valve_emulators.gap.calibration.PriorSolver`); 1e-4 = a tenth of the
#: benchmarks' noise (0.1 % of the range)
WHITEN_FLOOR = 1.0e-4

#: a replacement for the local least-squares step from ``start``: ``(evaluator, z0) -> (z, jacobian or None)``
Solver = Callable[["Evaluator", np.ndarray], tuple[np.ndarray, "np.ndarray | None"]]


def _central_jacobian(ev: Evaluator, z: np.ndarray, step: float) -> np.ndarray:
    """Central-difference Jacobian of the fit residual at ``z`` (normalised space, clipped to [0, 1])."""
    cols = []
    for i in range(ev.k):
        hi_, lo_ = z.copy(), z.copy()
        hi_[i] = min(z[i] + step, 1.0)
        lo_[i] = max(z[i] - step, 0.0)
        cols.append((ev.residual(hi_) - ev.residual(lo_)) / max(hi_[i] - lo_[i], 1e-12))
    return np.column_stack(cols)


def fit_candidate(problem: Problem, candidate: Candidate, *, fit_budget_s: float = 8.0, seed: int = 0,
                  start: Sequence[dict[str, float]] | None = None, solver: Solver | None = None) -> Fit:
    """Fit ``candidate`` on the training data (module docstring), then replay all data.

    ``solver`` (with ``start``) replaces the bounded least-squares run from ``start``
    (calibration's prior-weighted fit, :mod:`~valve_emulators.gap.calibration`); a solver that
    returns no Jacobian leaves the uncertainty to its caller.
    """
    t_wall = time.perf_counter()
    fit = Fit(candidate)
    try:
        ev = Evaluator(problem, candidate, fit_budget_s=fit_budget_s)
        rng = np.random.default_rng(seed)
        jac = None
        profile = None
        if ev.k == 0:
            z = np.zeros(0)
        elif start is not None:
            z0 = ev.z_of(start)
            free = [i for i, (ei, *_rest) in enumerate(ev.spec) if candidate.effects[ei].smooth]
            if solver is not None:
                z, jac = solver(ev, z0)
            elif len(free) == ev.k:
                z, _, jac = _least_squares(ev, z0, max_nfev=12 * ev.k)
            elif not free:  # only step-like parameters (a quantiser): a local pattern search from the start
                fd = min(e.fd_step for e in candidate.effects)
                z, _ = _pattern_search(ev, z0, ev.cost(z0), step=max(4 * fd, 0.01), min_step=fd / 2)
                jac = _central_jacobian(ev, z, fd)
            else:  # a step-like parameter stays at its single-effect value
                fixed = z0.copy()

                def sub(zf: np.ndarray) -> np.ndarray:
                    zz = fixed.copy()
                    zz[free] = zf
                    return ev.residual(zz)

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = least_squares(sub, np.clip(z0[free], 1e-6, 1 - 1e-6), bounds=(0.0, 1.0),
                                        diff_step=1e-2, max_nfev=12 * len(free), xtol=1e-4, ftol=1e-6)
                z = fixed.copy()
                z[free] = res.x
        elif not candidate.smooth and ev.k == 1:
            z, _, grid, costs = _grid_then_scalar(ev, extra=[float(ev.z_of(_fill(ev, st))[0])
                                                             for st in _data_starts(ev)])
            order_ = np.argsort(grid)
            profile = (grid[order_], costs[order_])
        elif not candidate.smooth:
            g = np.linspace(0.1, 0.9, 4)
            starts = [np.array(p) for p in itertools.product(g, repeat=ev.k)] if ev.k <= 2 else \
                _design(ev.k, False, rng)
            # data-driven starts: their parameters fixed, a grid over the others
            for st in _data_starts(ev):
                free = [i for i, (e_i, name, *_r) in enumerate(ev.spec) if name not in st[e_i]]
                z0 = ev.z_of(_fill(ev, st))
                for combo in itertools.product(np.linspace(0.05, 0.95, 8), repeat=len(free)):
                    zz = z0.copy()
                    zz[free] = combo
                    starts.append(zz)
            costs = [ev.cost(s_) for s_ in starts]
            i0 = int(np.argmin(costs))
            fd = min(e.fd_step for e in candidate.effects)
            z, _ = _pattern_search(ev, starts[i0], costs[i0], step=max(4 * fd, 0.01), min_step=fd / 2)
            jac = _central_jacobian(ev, z, fd)
        else:
            starts = _design(ev.k, not ev.simulates, rng)
            costs = [ev.cost(s) for s in starts]
            order = np.argsort(costs)
            best = (None, math.inf, None)
            picks = [starts[order[0]]]
            for i in order[1:]:
                if np.max(np.abs(starts[i] - picks[0])) > 0.3:
                    picks.append(starts[i])
                    break
            for z0 in picks:
                zz, c, jj = _least_squares(ev, z0, max_nfev=(20 if ev.simulates else 60) * ev.k)
                if c < best[1]:
                    best = (zz, c, jj)
            z, _, jac = best
        fit.z = z
        fit.at_neutral = bool(ev.k) and bool(np.all(np.abs(z - neutral_z(ev)) <= NEUTRAL_TOL))
        fit.values = ev.values(z)
        fit.fit_data_s = ev.fit_data_s
        fit.outputs, predicted_noise = ev.full(fit.values)
        tr = [problem.residuals(b, fit.outputs[problem.index(b.recording)]) for b in problem.train]
        ho = [problem.residuals(b, fit.outputs[problem.index(b.recording)]) for b in problem.heldout]
        nv_tr = _noise_variances(problem, predicted_noise, problem.train)
        nv_ho = _noise_variances(problem, predicted_noise, problem.heldout)
        fit.train = problem.summary(tr, nv_tr)
        fit.heldout = problem.summary(ho, nv_ho)
        # parameter uncertainty (1 sigma) from the fit data, inflated for correlated residuals
        fit.uncertainty = [{} for _ in candidate.effects]
        if ev.k and (jac is not None or profile is not None):
            r = ev.residual(z)
            m = max(r.size, 1)
            n_eff = effective_samples(r)
            s2 = float(np.dot(r, r)) / max(m - ev.k, 1)
        if jac is not None and ev.k:
            jtj = jac.T @ jac
            try:
                cov = np.linalg.pinv(jtj) * s2 * (m / n_eff)
                sd = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * np.abs(ev.dvalue_dz(z))
            except np.linalg.LinAlgError:  # pragma: no cover
                sd = np.full(ev.k, np.nan)
            for (ei, name, *_r), v in zip(ev.spec, sd):
                fit.uncertainty[ei][name] = float(v)
        elif profile is not None:
            grid, costs = profile
            cmin = max(float(np.min(costs)), 1e-300)
            ok = n_eff * np.log(np.maximum(costs, 1e-300) / cmin) <= 1.0
            zs = grid[ok]
            vals = [ev.values(np.array([g]))[0][ev.spec[0][1]] for g in (zs.min(), zs.max())]
            fit.uncertainty[0][ev.spec[0][1]] = float(abs(vals[1] - vals[0]) / 2.0)
        fit.evaluations = ev.evaluations
    except Exception as exc:  # a candidate that cannot be fitted is reported, not fatal
        fit.status = "failed"
        fit.message = f"{type(exc).__name__}: {exc}"
    fit.seconds = time.perf_counter() - t_wall
    return fit


class Progress:
    """A one-line progress bar on stderr (plain lines when stderr is not a terminal)."""

    def __init__(self, total: int, label: str = "fitting", enabled: bool = True) -> None:
        self.total = total
        self.done = 0
        self.label = label
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._t0 = time.perf_counter()
        self._lock = threading.Lock()
        if enabled:
            self._draw("")

    def _draw(self, what: str) -> None:
        width = 24
        filled = int(round(width * self.done / max(self.total, 1)))
        bar = "#" * filled + "-" * (width - filled)
        line = (f"gap: {self.label} [{bar}] {self.done}/{self.total} {time.perf_counter() - self._t0:5.1f} s"
                f"{('  ' + what) if what else ''}")
        if self.tty:
            sys.stderr.write("\r" + line[:120].ljust(120))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def step(self, what: str) -> None:
        with self._lock:
            self.done += 1
            if self.enabled:
                self._draw(what)

    def close(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def fit_all(problem: Problem, candidates: Sequence[Candidate], *, n_jobs: int = 2, fit_budget_s: float = 8.0,
            seed: int = 0, starts: Sequence[Sequence[dict[str, float]] | None] | None = None,
            progress: Progress | None = None, on_done: Callable[[Fit], None] | None = None) -> list[Fit]:
    """Fit every candidate, ``n_jobs`` at a time; results in the order given."""
    starts = list(starts) if starts is not None else [None] * len(candidates)
    out: list[Fit | None] = [None] * len(candidates)
    # the expensive (simulating) candidates first, so the pool ends evenly
    order = sorted(range(len(candidates)),
                   key=lambda i: -sum(e.needs_simulation(problem.context(0)) for e in candidates[i].effects))
    if n_jobs <= 1 or len(candidates) <= 1:
        for i in order:
            out[i] = fit_candidate(problem, candidates[i], fit_budget_s=fit_budget_s, seed=seed + i, start=starts[i])
            if progress:
                progress.step(candidates[i].label)
    else:
        with ThreadPoolExecutor(max_workers=n_jobs) as pool:
            futs = {pool.submit(fit_candidate, problem, candidates[i], fit_budget_s=fit_budget_s, seed=seed + i,
                                start=starts[i]): i for i in order}
            for f in as_completed(futs):
                i = futs[f]
                out[i] = f.result()
                if progress:
                    progress.step(candidates[i].label)
    return [f for f in out if f is not None]
