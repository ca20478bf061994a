"""How the gap benchmark drives a valve: :class:`Excitation` (each valve's ``gap.EXCITATION``).

A valve package declares its excitation in its ``gap`` module; the benchmark
(:mod:`valve_emulators.gap.benchmark`) turns it into training (steps, ramps) and
held-out (sines, chirp) traces.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ..models.base import ValveModel


@dataclass(frozen=True)
class Excitation:
    """How to drive a valve in its working range.

    A valve whose experiments drive more than its command (the EHPV's port
    pressures, the EPVA's two solenoids and supply) has an ``inputs``
    generator ``(model, kind, rate_hz, rng) -> inputs (n, n_in)`` for
    ``kind`` = "train" / "heldout"; the others get :func:`command_trace` on
    ``command``. ``truth`` narrows an effect's benchmark range for this valve
    (``{effect id: {parameter: (low, high)}}``): a command delay that is
    realistic for a brake pedal is not for an engine valve's solenoid.
    """

    command: str
    low: float  # command at rest
    working: tuple[float, float]  # the range where the valve modulates
    duration_s: float  # each of the train and held-out traces
    hold_s: tuple[float, float]  # step dwell range
    rate_limit: float | None = None  # command units per second for steps
    sine_hz: tuple[float, float] = (0.3, 1.5)
    chirp_hz: tuple[float, float] = (0.2, 3.0)
    binary: bool = False
    measured: tuple[str, ...] = ()
    inputs: Callable[[ValveModel, str, float, np.random.Generator], np.ndarray] | None = None
    truth: Mapping[str, Mapping[str, tuple[float, float]]] = field(default_factory=dict)


def generic_excitation(model: ValveModel) -> Excitation:
    """An excitation from the first input's declared range (a valve whose package declares none)."""
    sig = model.inputs[0]
    lo = sig.minimum if math.isfinite(sig.minimum) else sig.default - 1.0
    hi = sig.maximum if math.isfinite(sig.maximum) else sig.default + 1.0
    return Excitation(sig.name, sig.default, (lo + 0.1 * (hi - lo), lo + 0.9 * (hi - lo)), 4.0, (0.2, 0.6))


def rate_limited(target: np.ndarray, rate_limit: float | None, dt: float) -> np.ndarray:
    """``target`` slewed at ``rate_limit`` units per second (None: unchanged)."""
    if rate_limit is None:
        return target
    out = np.empty_like(target)
    y = target[0]
    step = rate_limit * dt
    for k, x in enumerate(target):
        y = y + min(max(x - y, -step), step)
        out[k] = y
    return out
