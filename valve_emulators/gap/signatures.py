"""Model-free evidence: what the measured readings show whatever the model's parameters.

Every hypothesis of the diagnosis is a model run (shipped, calibrated, with
an effect), so a parameter error the calibration cannot close stays in every
residual and can hide an effect that is plainly there. Some effects leave a
mark in the readings themselves that no parameter of a continuous model can
make; those are found in the data, before any model is run.

The one built: a **quantised reading** (:class:`Lattice`). A continuous model
predicts a continuous output, and a reading with continuous noise takes a new
value at every sample; readings that all lie on a lattice ``origin + k q`` were
digitised (an ADC, a CAN signal's scaling, a logger's print precision). The
lattice is found from the distinct values (the smallest gap between them,
refined as their common divisor) and must hold for
:data:`LATTICE_SHARE` of the training readings **and** of the held-out ones
(the same ``q`` and origin: checked on data it was not found on).

A lattice always exists in logged data; it matters only when it is coarse
against the noise before it (a dithered quantiser is noise, which the noise
floor already counts). **Material**: the quantiser's own error, ``q / sqrt 12``
(Widrow & Kollar 2008, *Quantization Noise*, eq. 4.11; uniform for a reading
that crosses many steps), exceeds both the readings' noise floor
(:func:`~valve_emulators.gap.data.noise_floor`; a coarse quantiser at rest reads
the same value at consecutive samples, so its floor is near 0) and
:data:`~valve_emulators.gap.verdict.MIN_EXCESS_GAP` of the output's range
(a gap below it is negligible). A material lattice is a detection of
``sensor_quantization`` on that signal, with its step measured, not fitted;
:func:`~valve_emulators.gap.verdict.decide` names it beside what the
model-based hypotheses find (docs/gap.md "Model-free evidence").

The second: a **zero offset at a stop** (:class:`RestOffset`). Where the
valve sits at a stop (seated, exhausted to ambient, closed), its output is
the same whatever its parameters: the reference. That is checked, not
assumed (:func:`reference_spread`): the rest output with every calibration-pool
parameter at either bound, every command input nudged by :data:`NUDGE` of
its recorded range (a stop does not move; the servo valve's null, a
high-gain point, does) and every other input at its recorded extremes. Rest
windows: the command inputs at rest and the shipped model at its reference,
after a margin, not at the start of a recording (the bench's history there
is unknown), and flat in the readings. The readings' offset from the
reference there, the same on the held-out windows, and far beyond what the
reference's spread and the noise allow, is a sensor's zero offset: a
parameter error cannot make it (the spread bounds what one can), and a
sensor gain about the reference leaves it at 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .replay import rest_outputs

#: at most this share of the readings distinct for a lattice to be looked for
LATTICE_DISTINCT = 0.5
#: a reading within this many steps of a lattice point is on it
LATTICE_TOL = 0.01
#: least share of the readings on the lattice (training and held-out)
LATTICE_SHARE = 0.99
#: the quantiser's error RMS per step, 1 / sqrt(12)
UNIFORM_RMS = 1.0 / math.sqrt(12.0)


def find_lattice(values: np.ndarray) -> tuple[float, float, int] | None:
    """``(step, origin, levels)`` of the lattice the finite ``values`` lie on, or None.

    The smallest gap between distinct values, refined as the least-squares
    common divisor of all gaps (a gap of ``k`` steps counts ``k`` times);
    the origin is the lowest value. None when (almost) every value is distinct
    or fewer than 3 are; whether the values are on it: :func:`lattice_share`.
    """
    y = np.asarray(values, dtype=np.float64)
    y = y[np.isfinite(y)]
    u = np.unique(y)
    if u.size < 3 or u.size > LATTICE_DISTINCT * y.size:
        return None
    d = np.diff(u)
    d = d[d > 1e-9 * max(float(u[-1] - u[0]), 1e-300)]
    if d.size == 0:
        return None
    q = float(np.min(d))
    k = np.maximum(np.round(d / q), 1.0)
    q = float(np.sum(d * k) / np.sum(k * k))
    return q, float(u[0]), int(u.size)


def lattice_share(values: np.ndarray, step: float, origin: float) -> float:
    """Share of the finite ``values`` within :data:`LATTICE_TOL` steps of ``origin + k step``."""
    y = np.asarray(values, dtype=np.float64)
    y = y[np.isfinite(y)]
    if y.size == 0 or not step > 0.0:
        return 0.0
    f = (y - origin) / step
    return float(np.mean(np.abs(f - np.round(f)) <= LATTICE_TOL))


@dataclass(frozen=True)
class Lattice:
    """A measured signal's readings on a lattice (see the module docstring)."""

    effect: ClassVar[str] = "sensor_quantization"

    signal: str
    step: float
    origin: float
    levels: int  # distinct training readings
    share_train: float
    share_heldout: float | None  # None: no held-out readings of the signal
    noise: float  # the readings' noise floor (output units)
    range: float  # the output's range (output units)
    #: the readings lie on it (training and held-out)
    holds: bool
    #: it holds and the quantiser's error exceeds the noise floor and the negligible gap
    material: bool

    @property
    def params(self) -> dict[str, float]:
        return {"step": self.step}

    @property
    def quantisation_rms(self) -> float:
        """The quantiser's error RMS, ``step / sqrt 12``."""
        return self.step * UNIFORM_RMS

    def describe(self) -> str:
        held = f", {self.share_heldout:.1%} of the held-out" if self.share_heldout is not None else ""
        return (f"the readings of {self.signal} lie on a lattice of {self.step:.4g} ({self.levels} levels; "
                f"{self.share_train:.1%} of the training readings{held}): quantisation error "
                f"{self.quantisation_rms:.3g} RMS against a noise floor of {self.noise:.3g}")

    def to_dict(self) -> dict:
        return {"signal": self.signal, "effect": self.effect, "step": self.step, "origin": self.origin,
                "levels": self.levels, "share_train": self.share_train, "share_heldout": self.share_heldout,
                "quantisation_rms": self.quantisation_rms, "noise": self.noise, "range": self.range,
                "holds": self.holds, "material": self.material}


def lattices(problem: object, min_gap: float | None = None) -> list[Lattice]:
    """The lattice of every measured signal of ``problem`` (a :class:`~valve_emulators.gap.baseline.Problem`)
    whose training readings have one; ``min_gap`` (fraction of the range) defaults to
    :data:`~valve_emulators.gap.verdict.MIN_EXCESS_GAP`."""
    min_gap = _negligible(min_gap)
    out = []
    for s in problem.signals:
        train = _readings(problem.train, s)
        found = find_lattice(train)
        if found is None:
            continue
        q, origin, levels = found
        share_t = lattice_share(train, q, origin)
        held = _readings(problem.heldout, s)
        share_h = lattice_share(held, q, origin) if np.isfinite(held).any() else None
        holds = share_t >= LATTICE_SHARE and (share_h is None or share_h >= LATTICE_SHARE)
        noise, rng = float(problem.noise[s]), float(problem.ranges[s])
        material = holds and q * UNIFORM_RMS > max(noise, min_gap * rng)
        out.append(Lattice(s, q, origin, levels, share_t, share_h, noise, rng, holds, material))
    return out


def _negligible(min_gap: float | None) -> float:
    """``min_gap``, default :data:`~valve_emulators.gap.verdict.MIN_EXCESS_GAP` (imported late: verdict imports
    this module)."""
    if min_gap is not None:
        return min_gap
    from .verdict import MIN_EXCESS_GAP

    return MIN_EXCESS_GAP


def _readings(blocks: Sequence, signal: str) -> np.ndarray:
    """The readings of ``signal`` inside ``blocks`` (concatenated; unmeasured blocks add none)."""
    parts = [b.recording.measured[signal][b.start:b.stop] for b in blocks if signal in b.recording.measured]
    return np.concatenate(parts) if parts else np.zeros(0)


# ---------------------------------------------------------------------------
# a zero offset where the valve sits at a stop
# ---------------------------------------------------------------------------
#: a command input moved by this share of its recorded range leaves a stop's output where it is
NUDGE = 0.05
#: a rest window starts this share of the settle time after the command and the model came to rest
REST_MARGIN = 0.05
#: least ticks of a rest window (after its margin)
REST_MIN_TICKS = 20
#: the model counts as at its reference within max(this, 2 x the reference's spread) of the range
AT_REFERENCE = 1.0e-4
#: an offset is named beyond this many times the reference's spread ...
SPREAD_FACTOR = 10.0
#: ... and this many standard errors
OFFSET_SE = 6.0
#: training and held-out offsets agree within max(AGREE_SE standard errors, AGREE_SHARE of the offset)
AGREE_SE = 4.0
AGREE_SHARE = 0.25
#: a window whose halves differ by more than this many standard errors (or 1e-4 of the range) is still moving
FLAT_SE = 4.0
#: standard error of a median of n Gaussian samples, in sd / sqrt(n): sqrt(pi / 2)
MEDIAN_SE = 1.2533  # sqrt(pi / 2)


@dataclass(frozen=True)
class RestOffset:
    """A measured signal's offset from its reference where the valve sits at a stop (module docstring)."""

    effect: ClassVar[str] = "sensor_offset"

    signal: str
    reference: float  # the model's output at rest (output units)
    spread: float  # the reference's spread under parameter error and input nudges, fraction of the range
    offset: float  # training windows (output units)
    se: float
    windows: int
    ticks: int
    offset_heldout: float | None
    se_heldout: float | None
    windows_heldout: int
    range: float
    holds: bool  # held-out windows agree
    material: bool  # it holds and is beyond the spread, the standard error and the negligible gap

    @property
    def params(self) -> dict[str, float]:
        return {"offset": self.offset}

    def describe(self) -> str:
        held = (f", {self.offset_heldout:.4g} on {self.windows_heldout} held-out"
                if self.offset_heldout is not None else ", no held-out rest window")
        return (f"at rest (a stop) the readings of {self.signal} sit {self.offset:.4g} ({self.offset / self.range:.2%} "
                f"of range) from the reference {self.reference:.6g} on {self.windows} training windows{held}; "
                f"parameter error and input nudges move the reference by {self.spread:.2%} of range at most")

    def to_dict(self) -> dict:
        return {"signal": self.signal, "effect": self.effect, "offset": self.offset, "se": self.se,
                "reference": self.reference, "spread": self.spread, "windows": self.windows, "ticks": self.ticks,
                "offset_heldout": self.offset_heldout, "se_heldout": self.se_heldout,
                "windows_heldout": self.windows_heldout, "range": self.range, "holds": self.holds,
                "material": self.material}


def _rest_output(model: object, u: np.ndarray, col: int, rate_hz: float) -> float:
    return float(rest_outputs(model, rate_hz, u)[col])


def reference_spread(problem: object, signal: str) -> float:
    """Largest move of ``signal``'s rest output (fraction of its range) under parameter error and input nudges.

    From the rest at the default inputs: every :func:`~valve_emulators.gap.calibration.calibration_pool`
    parameter at its lower and upper bound (a refused combination is skipped), every command input
    moved by :data:`NUDGE` of its recorded range (within its declared limits), every other input at
    its recorded minimum and maximum, every catalogue effect that changes the physics at the top of
    its realistic range. Near 0 at a stop; large where the output has gain at rest.
    """
    from .calibration import calibration_pool
    from .history import command_columns

    model = problem.model
    col = model.output_names().index(signal)
    rate = problem.rate_hz
    u0 = np.asarray(model.default_inputs(), dtype=np.float64)
    y0 = problem.references[signal]
    rows = np.concatenate([b.recording.inputs[b.start:b.stop] for b in problem.train])
    cmds = command_columns(model)
    inputs = []
    for j in range(u0.size):
        col_j = rows[:, j]
        if j in cmds:
            step = NUDGE * float(np.ptp(col_j))
            for v in (u0[j] + step, u0[j] - step):
                if step > 0.0 and model.inputs[j].minimum <= v <= model.inputs[j].maximum:
                    inputs.append((j, v))
        else:
            inputs += [(j, float(np.min(col_j))), (j, float(np.max(col_j)))]
    ys = []
    for j, v in inputs:
        u = u0.copy()
        u[j] = v
        ys.append(_rest_output(model, u, col, rate))
    for par in calibration_pool(model):
        for v in (par.lower, par.upper):
            try:
                ys.append(_rest_output(model.with_parameters({par.name: v}), u0, col, rate))
            except (ValueError, ArithmeticError):
                continue  # a combination the model refuses
    for eff, values in _physics_at_their_largest(model):
        try:
            ys.append(_rest_output(eff.augment_model(model, values), u0, col, rate))
        except (ValueError, ArithmeticError):
            continue
    dev = [abs(y - y0) for y in ys if math.isfinite(y)]
    return max(dev, default=0.0) / problem.ranges[signal]


def _physics_at_their_largest(model: object) -> list[tuple[object, dict[str, float]]]:
    """Every catalogue effect that changes ``model``'s physics, each at the top of its realistic range
    (both signs where signed): what modelled physics, not a sensor, could do at a stop."""
    from .effects import Effect, catalogue

    out = []
    for eff in catalogue():
        if type(eff).augment_model is Effect.augment_model or eff.applies_to(model):
            continue
        for sign in (1.0, -1.0):
            vals = {}
            for p in eff.parameters:
                top = p.truth[1] if p.truth is not None else p.upper
                vals[p.name] = sign * top if p.signed else top
            out.append((eff, vals))
            if not any(p.signed for p in eff.parameters):
                break
    return out


def _rest_windows(problem: object, block: object, signal: str, tol: float) -> list[np.ndarray]:
    """``measured - reference`` in each rest window of ``block`` (module docstring)."""
    from .history import command_columns

    model = problem.model
    rec = block.recording
    if signal not in rec.measured:
        return []
    col = model.output_names().index(signal)
    y = problem.baseline[problem.index(rec)].outputs[:, col]
    ref = problem.references[signal]
    u0 = np.asarray(model.default_inputs(), dtype=np.float64)
    ok = np.abs(y - ref) <= tol
    for j in command_columns(model):
        ok &= np.abs(rec.inputs[:, j] - u0[j]) <= 1e-9 * max(1.0, abs(u0[j]))
    meas = rec.measured[signal]
    ok &= np.isfinite(meas)
    ok[: block.start] = False
    ok[block.stop:] = False
    margin = max(1, int(math.ceil(REST_MARGIN * model.settle_time * problem.rate_hz)))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        if a <= block.start:
            continue  # the bench's history before the block is unknown: it may not have been at rest yet
        a += margin
        if b - a < REST_MIN_TICKS:
            continue
        r = meas[a:b] - ref
        h = (b - a) // 2
        sd = _robust_sd(r)
        se_half = MEDIAN_SE * sd / math.sqrt(h)
        moved = abs(float(np.median(r[:h]) - np.median(r[h:])))
        if moved > max(FLAT_SE * se_half, AT_REFERENCE * problem.ranges[signal]):
            continue  # still moving
        out.append(r)
    return out


def _robust_sd(r: np.ndarray) -> float:
    return 1.4826 * float(np.median(np.abs(r - np.median(r))))


def _offset(windows: list[np.ndarray]) -> tuple[float, float, int]:
    """(offset, its standard error, ticks) over ``windows``: the tick-weighted mean of their medians."""
    n = np.array([w.size for w in windows], dtype=np.float64)
    med = np.array([float(np.median(w)) for w in windows])
    off = float(np.sum(n * med) / np.sum(n))
    sd = _robust_sd(np.concatenate([w - m for w, m in zip(windows, med)]))
    return off, MEDIAN_SE * sd / math.sqrt(float(np.sum(n))), int(np.sum(n))


def rest_offsets(problem: object, min_gap: float | None = None) -> list[RestOffset]:
    """The offset at a stop of every measured signal of ``problem`` with training and held-out rest windows."""
    min_gap = _negligible(min_gap)
    out = []
    for s in problem.signals:
        rng = float(problem.ranges[s])
        coarse = AT_REFERENCE * rng
        if not any(_rest_windows(problem, b, s, coarse) for b in problem.train):
            continue  # never at rest at its reference in the training data: nothing to check
        spread = reference_spread(problem, s)
        tol = max(AT_REFERENCE, 2.0 * spread) * rng
        w_t = [w for b in problem.train for w in _rest_windows(problem, b, s, tol)]
        w_h = [w for b in problem.heldout for w in _rest_windows(problem, b, s, tol)]
        if not w_t:
            continue
        off, se, ticks = _offset(w_t)
        off_h = se_h = None
        holds = False
        if w_h:
            off_h, se_h, _ = _offset(w_h)
            holds = abs(off_h - off) <= max(AGREE_SE * math.hypot(se, se_h), AGREE_SHARE * abs(off))
        material = holds and abs(off) > max(SPREAD_FACTOR * spread * rng, OFFSET_SE * se, min_gap * rng)
        out.append(RestOffset(s, problem.references[s], spread, off, se, len(w_t), ticks, off_h, se_h, len(w_h),
                              rng, holds, material))
    return out


#: model-free evidence: what :func:`evidence` returns
Evidence = Lattice | RestOffset


def evidence(problem: object) -> list[Evidence]:
    """Every piece of model-free evidence in ``problem``'s readings: lattices, then offsets at a stop."""
    return [*lattices(problem), *rest_offsets(problem)]


__all__ = ["Evidence", "LATTICE_DISTINCT", "LATTICE_SHARE", "LATTICE_TOL", "Lattice", "RestOffset", "evidence",
           "find_lattice", "lattice_share", "lattices", "reference_spread", "rest_offsets"]
