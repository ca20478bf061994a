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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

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
    def quantisation_rms(self) -> float:
        """The quantiser's error RMS, ``step / sqrt 12``."""
        return self.step * UNIFORM_RMS

    def describe(self) -> str:
        held = f", {self.share_heldout:.1%} of the held-out" if self.share_heldout is not None else ""
        return (f"the readings of {self.signal} lie on a lattice of {self.step:.4g} ({self.levels} levels; "
                f"{self.share_train:.1%} of the training readings{held}): quantisation error "
                f"{self.quantisation_rms:.3g} RMS against a noise floor of {self.noise:.3g}")

    def to_dict(self) -> dict:
        return {"signal": self.signal, "effect": "sensor_quantization", "step": self.step, "origin": self.origin,
                "levels": self.levels, "share_train": self.share_train, "share_heldout": self.share_heldout,
                "quantisation_rms": self.quantisation_rms, "noise": self.noise, "range": self.range,
                "holds": self.holds, "material": self.material}


def lattices(problem: object, min_gap: float | None = None) -> list[Lattice]:
    """The lattice of every measured signal of ``problem`` (a :class:`~valve_emulators.gap.baseline.Problem`)
    whose training readings have one; ``min_gap`` (fraction of the range) defaults to
    :data:`~valve_emulators.gap.verdict.MIN_EXCESS_GAP`."""
    if min_gap is None:
        from .verdict import MIN_EXCESS_GAP

        min_gap = MIN_EXCESS_GAP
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


def _readings(blocks: Sequence, signal: str) -> np.ndarray:
    """The readings of ``signal`` inside ``blocks`` (concatenated; unmeasured blocks add none)."""
    parts = [b.recording.measured[signal][b.start:b.stop] for b in blocks if signal in b.recording.measured]
    return np.concatenate(parts) if parts else np.zeros(0)


__all__ = ["LATTICE_DISTINCT", "LATTICE_SHARE", "LATTICE_TOL", "Lattice", "find_lattice", "lattice_share",
           "lattices"]
