"""Baseline replay, gap metrics and localisation: where the model departs.

:class:`Problem` holds what every fit shares: the model, the train and
held-out blocks, the measured signals with their ranges and noise floors,
and the baseline (the model as shipped, replayed through the same stepper).

Metrics (per measured output, over the scored ticks of a block):

* ``rms``: RMS of the residual ``measured - model`` in the output's unit;
* ``gap``: NRMSE, ``rms / range`` (range = max - min of the measured output
  over all data);
* ``excess_gap``: the part above the noise floor,
  ``sqrt(max(rms^2 - noise^2, 0)) / range``. A perfect model has
  ``excess_gap`` ~ 0 however noisy the sensor.

Localisation (:func:`localise`) splits the baseline's squared residual by
output, by the model's own operating regimes (``regimes`` + ``regime_of``),
into the worst time windows, and into frequency bands, and fits the
signature ``residual ~ a (y - y0) + b dy/dt + c`` that tells a static gain
error (``a``) from a lag (``-b`` seconds) from an offset (``c``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..models.base import ValveModel
from .data import Block, Recording
from .effects import EffectContext
from .history import REST, lead_in, start_state
from .replay import ReplayResult, replay, rest_outputs

#: baseline states are recorded every this many seconds (window warm-ups start there)
STATE_EVERY_S = 0.1


def effective_samples(r: np.ndarray) -> float:
    """Number of independent samples in a correlated residual series.

    ``n / (1 + 2 sum rho_k)`` with the autocorrelation ``rho_k`` summed up to
    its first drop below 0.05 (Bartlett/Kish). White noise gives ``n``; a
    smooth residual far fewer. At least ``min(n, 10)``.
    """
    r = np.asarray(r, dtype=np.float64)
    r = r[np.isfinite(r)]
    n = r.size
    if n < 3:
        return float(max(n, 1))
    x = r - r.mean()
    var = float(np.dot(x, x))
    if var <= 0.0:
        return float(n)
    m = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(x, m)
    ac = np.fft.irfft(f * np.conj(f), m)[:n] / var
    below = np.flatnonzero(ac[1:] < 0.05)
    last = int(below[0]) + 1 if below.size else n
    tau = 1.0 + 2.0 * float(np.sum(ac[1:last]))
    return float(min(n, max(min(n, 10), n / max(tau, 1.0))))


@dataclass
class SignalGap:
    """Gap of one measured output over some ticks."""

    signal: str
    samples: int
    rms: float
    gap: float
    excess_gap: float
    noise: float
    range: float
    sse: float  # sum of squared normalised residuals

    def to_dict(self) -> dict:
        return {"signal": self.signal, "samples": self.samples, "rms": self.rms, "gap": self.gap,
                "excess_gap": self.excess_gap, "noise": self.noise, "range": self.range}


@dataclass
class GapSummary:
    """Gap of all measured outputs over a set of blocks."""

    signals: list[SignalGap]

    @property
    def gap(self) -> float:
        """RMS over outputs of each output's NRMSE."""
        return float(math.sqrt(np.mean([s.gap ** 2 for s in self.signals]))) if self.signals else 0.0

    @property
    def excess_gap(self) -> float:
        return float(math.sqrt(np.mean([s.excess_gap ** 2 for s in self.signals]))) if self.signals else 0.0

    @property
    def sse(self) -> float:
        return float(sum(s.sse for s in self.signals))

    @property
    def samples(self) -> int:
        return int(sum(s.samples for s in self.signals))

    def to_dict(self) -> dict:
        return {"gap": self.gap, "excess_gap": self.excess_gap, "signals": [s.to_dict() for s in self.signals]}


class Problem:
    """Model, data blocks, measured signals and the baseline replay."""

    def __init__(self, model: ValveModel, train: Sequence[Block], heldout: Sequence[Block], *,
                 rate_hz: float | None = None, history: str = REST) -> None:
        self.model = model
        #: the kind of history every recording starts from (:mod:`~valve_emulators.gap.history`)
        self.history = history
        self.rate_hz = float(rate_hz or model.default_rate_hz)
        self.train = list(train)
        self.heldout = list(heldout)
        recs: list[Recording] = []
        for b in self.train + self.heldout:
            if all(b.recording is not r for r in recs):
                recs.append(b.recording)
            if abs(b.recording.rate_hz - self.rate_hz) > 1e-9 * self.rate_hz:
                raise ValueError(f"{b.recording.name}: recorded on a {b.recording.rate_hz:g} Hz grid, "
                                 f"the problem runs at {self.rate_hz:g} Hz")
        self.recordings = recs
        names = model.output_names()
        self.signals = [s for s in names if any(s in r.measured for r in recs)]
        self.signal_columns = [names.index(s) for s in self.signals]
        self.ranges: dict[str, float] = {}
        self.noise: dict[str, float] = {}
        for s in self.signals:
            vals = np.concatenate([r.measured[s][np.isfinite(r.measured[s])] for r in recs if s in r.measured])
            w = [(np.isfinite(r.measured[s]).sum(), r.noise.get(s, 0.0)) for r in recs if s in r.measured]
            self.noise[s] = float(math.sqrt(sum(n * v * v for n, v in w) / max(sum(n for n, _ in w), 1)))
            rng = float(np.ptp(vals)) if vals.size else 0.0
            self.ranges[s] = max(rng, 10.0 * self.noise[s], 1e-12 * max(1.0, float(np.abs(vals).max(initial=0.0))))
        y_rest = rest_outputs(model, self.rate_hz)
        self.references = {n: float(y_rest[i]) for i, n in enumerate(names)}
        self.state_every = max(1, int(round(STATE_EVERY_S * self.rate_hz)))
        self.baseline: dict[int, ReplayResult] = {}
        self._lead_ins = {i: lead_in(model, history, rec.inputs, self.rate_hz) for i, rec in enumerate(recs)}
        for i, rec in enumerate(recs):
            self.baseline[i] = replay(model, self.rate_hz, rec.inputs, t0=float(rec.time[0]),
                                      start_state=self.initial_state(i), record_every=self.state_every)

    def initial_state(self, i: int, model: ValveModel | None = None) -> np.ndarray | None:
        """State of ``model`` (default the problem's) at recording ``i``'s first tick; None = rest there.

        The recording's lead-in (its :attr:`history`) replayed from rest with
        that model, so an augmented model (another variant, other parameters)
        gets the same history through its own physics.
        """
        rows = self._lead_ins[i]
        if rows is None:
            return None
        return start_state(model or self.model, rows, self.rate_hz, float(self.recordings[i].time[0]))

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    # -- indexing -------------------------------------------------------------
    def index(self, recording: Recording) -> int:
        return next(i for i, r in enumerate(self.recordings) if r is recording)

    def context(self, i: int, model: ValveModel | None = None) -> EffectContext:
        rec = self.recordings[i]
        return EffectContext(model or self.model, self.rate_hz, rec.inputs, float(rec.time[0]), self.ranges,
                             self.references, self.signals, self.noise)

    @property
    def blocks(self) -> list[Block]:
        return self.train + self.heldout

    # -- residuals -------------------------------------------------------------
    def residuals(self, block: Block, outputs: np.ndarray, start: int | None = None,
                  stop: int | None = None) -> dict[str, np.ndarray]:
        """Normalised residual ``(measured - model) / range`` per measured output.

        ``outputs`` covers the recording's ticks from ``start`` (default the
        recording start) on; ticks outside ``block`` or unmeasured are NaN.
        """
        rec = block.recording
        k0 = 0 if start is None else start
        k1 = k0 + outputs.shape[0] if stop is None else stop
        lo, hi = max(block.start, k0), min(block.stop, k1)
        out = {}
        for s, col in zip(self.signals, self.signal_columns):
            r = np.full(max(hi - lo, 0), np.nan)
            if s in rec.measured and hi > lo:
                r = (rec.measured[s][lo:hi] - outputs[lo - k0:hi - k0, col]) / self.ranges[s]
            out[s] = r
        return out

    def summary(self, residuals: Sequence[dict[str, np.ndarray]],
                noise_variance: Sequence[dict[str, np.ndarray]] | None = None) -> GapSummary:
        """Gap metrics of the concatenated residual dicts (see module doc).

        ``noise_variance`` (aligned with ``residuals``, per tick, output
        units squared) replaces the data's noise floor where a candidate
        predicts its own (a quantiser after the noise).
        """
        sigs = []
        for s in self.signals:
            r = np.concatenate([d[s] for d in residuals if s in d]) if residuals else np.zeros(0)
            ok = np.isfinite(r)
            noise = self.noise[s]
            if noise_variance is not None and all(s in nv for nv in noise_variance):
                v = np.concatenate([nv[s] for nv in noise_variance])
                if v.size == r.size and ok.any():
                    noise = float(math.sqrt(np.mean(v[ok])))
            r = r[ok]
            n = int(r.size)
            rng = self.ranges[s]
            sse = float(np.dot(r, r))
            rms = float(math.sqrt(sse / n)) * rng if n else 0.0
            excess = math.sqrt(max(rms * rms - noise * noise, 0.0)) / rng
            sigs.append(SignalGap(s, n, rms, rms / rng, excess, noise, rng, sse))
        return GapSummary(sigs)

    def baseline_residuals(self, blocks: Sequence[Block]) -> list[dict[str, np.ndarray]]:
        return [self.residuals(b, self.baseline[self.index(b.recording)].outputs) for b in blocks]


# ---------------------------------------------------------------------------
# localisation
# ---------------------------------------------------------------------------
BANDS_HZ = (0.0, 0.1, 1.0, 10.0, 100.0, math.inf)


def block_regimes(problem: Problem, block: Block) -> np.ndarray:
    """The model's regime index at every sample of ``block`` (from the baseline replay's outputs)."""
    i = problem.index(block.recording)
    y = problem.baseline[i].outputs[block.start:block.stop]
    u = block.recording.inputs[block.start:block.stop]
    outs = {n: y[:, j] for j, n in enumerate(problem.model.output_names())}
    ins = {n: u[:, j] for j, n in enumerate(problem.model.input_names())}
    return np.asarray(problem.model.regime_of(outs, ins), dtype=np.int64)


def localise(problem: Problem, *, n_windows: int = 3, window_s: float | None = None) -> list[dict]:
    """Where the baseline's squared residual lies (see the module docstring).

    Returns a list of records, each with a ``kind``: ``output``, ``regime``,
    ``window``, ``band`` and ``signature`` (docs/gap.md has every field).
    """
    blocks = problem.blocks
    res = problem.baseline_residuals(blocks)
    total = sum(float(np.nansum(r ** 2)) for d in res for r in d.values())
    # the part of the squared residual the noise explains, per tick
    noise_sq = {s: (problem.noise[s] / problem.ranges[s]) ** 2 for s in problem.signals}
    total = max(total, 1e-300)
    found: list[dict] = []
    summ = problem.summary(res)
    for sg in summ.signals:
        found.append({"kind": "output", "signal": sg.signal, "share": sg.sse / total, "gap": sg.gap,
                      "excess_gap": sg.excess_gap, "noise": sg.noise, "range": sg.range})
    # regimes
    names = list(problem.model.regimes)
    sse_r = np.zeros(len(names))
    excess_r = np.zeros(len(names))
    ticks_r = np.zeros(len(names))
    n_all = 0
    for b, d in zip(blocks, res):
        reg = block_regimes(problem, b)
        n_all += reg.size
        for s, r in d.items():
            ok = np.isfinite(r)
            sq = np.where(ok, r, 0.0) ** 2
            sse_r += np.bincount(reg, weights=sq, minlength=len(names))[:len(names)]
            excess_r += np.bincount(reg, weights=np.where(ok, sq - noise_sq[s], 0.0), minlength=len(names))[:len(names)]
        ticks_r += np.bincount(reg, minlength=len(names))[:len(names)]
    ex_total = max(float(np.clip(excess_r, 0.0, None).sum()), 1e-300)
    for k, name in enumerate(names):
        tf = ticks_r[k] / max(n_all, 1)
        share = float(sse_r[k] / total)
        found.append({"kind": "regime", "regime": name, "share": share, "time_fraction": float(tf),
                      "excess_share": float(max(excess_r[k], 0.0) / ex_total),
                      "intensity": float(share / tf) if tf > 0 else 0.0})
    # worst windows
    rate = problem.rate_hz
    dur = sum((b.stop - b.start) for b in blocks) / rate
    w_s = window_s or float(np.clip(dur / 40.0, 0.25, 2.0))
    w = max(2, int(round(w_s * rate)))
    cands = []
    for bi, (b, d) in enumerate(zip(blocks, res)):
        sq = sum(np.where(np.isfinite(r), r, 0.0) ** 2 for r in d.values())
        reg = block_regimes(problem, b)
        for k0 in range(0, max(len(sq) - w // 2, 1), w // 2):
            seg = slice(k0, min(k0 + w, len(sq)))
            e = float(np.sum(sq[seg]))
            cands.append((e, bi, seg, reg[seg]))
    cands.sort(key=lambda c: -c[0])
    taken: list[tuple[int, slice]] = []
    for e, bi, seg, reg in cands:
        if len(taken) >= n_windows:
            break
        if any(tb == bi and seg.start < ts.stop and ts.start < seg.stop for tb, ts in taken):
            continue
        taken.append((bi, seg))
        b = blocks[bi]
        share_by = {names[k]: float(v) / max(len(reg), 1) for k, v in
                    enumerate(np.bincount(reg, minlength=len(names))[:len(names)]) if v}
        d = res[bi]
        worst_sig = max(d, key=lambda s: float(np.nansum(d[s][seg] ** 2)))
        found.append({"kind": "window", "recording": b.recording.name, "role": b.role,
                      "t_start": float(b.recording.time[b.start + seg.start]),
                      "t_end": float(b.recording.time[b.start + seg.stop - 1]), "share": e / total,
                      "regime": max(share_by, key=share_by.get) if share_by else None,
                      "regime_fractions": share_by, "signal": worst_sig})
    # frequency bands and the gain / lag / offset signature
    for s, col in zip(problem.signals, problem.signal_columns):
        found.extend(_bands(problem, blocks, res, s, col))
        found.append(_signature(problem, blocks, res, s, col))
    return found


def _bands(problem: Problem, blocks: Sequence[Block], res: Sequence[dict], s: str, col: int) -> list[dict]:
    """Share of the residual power and the measured/model transfer in decade bands."""
    from scipy.signal import csd, welch

    rate = problem.rate_hz
    power = None
    cross = None
    auto = None
    freqs = None
    weight = 0
    for b, d in zip(blocks, res):
        r = d[s]
        if np.count_nonzero(np.isfinite(r)) < 64:
            continue
        i = problem.index(b.recording)
        model = problem.baseline[i].outputs[b.start:b.stop, col]
        meas = b.recording.measured[s][b.start:b.stop]
        ok = np.isfinite(meas)
        meas = np.where(ok, meas, model)
        fin = np.isfinite(r)
        if fin.mean() < 0.99:  # sparse samples: interpolate the residual between them
            k = np.flatnonzero(fin)
            r = np.interp(np.arange(len(r)), k, r[k])
        r = np.where(np.isfinite(r), r, 0.0) * problem.ranges[s]
        nper = int(min(len(r), max(256, 2 ** int(math.log2(max(len(r) // 4, 256))))))
        f, p_r = welch(r, fs=rate, nperseg=nper, detrend=False)
        _, p_xy = csd(model - model.mean(), meas - meas.mean(), fs=rate, nperseg=nper)
        _, p_xx = welch(model - model.mean(), fs=rate, nperseg=nper)
        # the mean (DC) goes into the lowest band: welch without detrending keeps it in bin 0
        if power is None or len(f) != len(freqs):
            if power is not None:
                continue
            power, cross, auto, freqs = p_r * len(r), p_xy * len(r), p_xx * len(r), f
        else:
            power += p_r * len(r)
            cross += p_xy * len(r)
            auto += p_xx * len(r)
        weight += len(r)
    if power is None:
        return []
    tot = max(float(np.sum(power)), 1e-300)
    out = []
    for lo, hi in zip(BANDS_HZ[:-1], BANDS_HZ[1:]):
        sel = (freqs >= lo) & (freqs < hi)
        if not sel.any():
            continue
        rec = {"kind": "band", "signal": s, "f_low": lo, "f_high": hi if math.isfinite(hi) else rate / 2,
               "share": float(np.sum(power[sel]) / tot)}
        a = float(np.sum(auto[sel]))
        if a > 0:
            h = complex(np.sum(cross[sel])) / a
            rec["gain"] = abs(h)
            rec["phase_deg"] = math.degrees(math.atan2(h.imag, h.real))
        out.append(rec)
    return out


def _signature(problem: Problem, blocks: Sequence[Block], res: Sequence[dict], s: str, col: int) -> dict:
    """Least-squares ``residual ~ a (y - y0) + b dy/dt + c`` over all blocks."""
    rows = []
    rhs = []
    ref = problem.references[s]
    for b, d in zip(blocks, res):
        i = problem.index(b.recording)
        y = problem.baseline[i].outputs[b.start:b.stop, col]
        dy = np.gradient(y, 1.0 / problem.rate_hz)
        r = d[s] * problem.ranges[s]
        ok = np.isfinite(r)
        rows.append(np.column_stack([y[ok] - ref, dy[ok], np.ones(int(ok.sum()))]))
        rhs.append(r[ok])
    a_mat = np.vstack(rows)
    r = np.concatenate(rhs)
    scale = np.maximum(np.abs(a_mat).max(axis=0), 1e-300)
    coef, *_ = np.linalg.lstsq(a_mat / scale, r, rcond=None)
    coef = coef / scale
    fit = a_mat @ coef
    ss = float(np.dot(r, r))
    explained = 1.0 - float(np.dot(r - fit, r - fit)) / ss if ss > 0 else 0.0
    return {"kind": "signature", "signal": s, "gain_error": float(coef[0]), "lag_s": float(-coef[1]),
            "offset": float(coef[2]), "explained_share": explained}
