"""Replay of measured inputs through a (possibly augmented) model.

The same :class:`~valve_emulators.stepper.FixedRateStepper` and the same
conventions as :func:`valve_emulators.simulate.simulate`: the model starts at
its rest state for the first inputs, ``outputs[0]`` is that state's output and
``outputs[k]`` the output at the end of tick ``k - 1``; inputs are held
between samples and a sample inside a tick splits it. On top of ``simulate``
this can start from a given state (a window warmed up from the baseline's
state) and record the state at regular ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.base import ValveModel
from ..stepper import FAILED, FixedRateStepper


@dataclass
class ReplayResult:
    outputs: np.ndarray  # (n, n_outputs) at the tick times
    states: np.ndarray | None  # (n_recorded, n_states): state at ticks 0, every, 2 every, ...
    every: int
    failed_ticks: int


def replay(model: ValveModel, rate_hz: float, inputs: np.ndarray, *, t0: float = 0.0,
           start_state: np.ndarray | None = None, events: tuple[np.ndarray, np.ndarray] | None = None,
           record_every: int = 0) -> ReplayResult:
    """Run ``inputs`` (one row per tick) through ``model`` at ``rate_hz``.

    ``events`` = ``(times, input_rows)`` replaces the per-tick input rows by
    arbitrary (sub-tick) input changes, e.g. a delayed command; ``inputs[0]``
    then still sets the starting inputs. ``record_every`` > 0 records the state
    before every ``record_every``-th tick.
    """
    u = np.ascontiguousarray(inputs, dtype=np.float64)
    n = u.shape[0]
    rest = model.rest_state(u[0]) if start_state is None else np.asarray(start_state, dtype=np.float64)
    stepper = FixedRateStepper(model, rate_hz, inputs=u[0], rest_state=rest)
    stepper.reset(rest, time=t0)
    dt = 1.0 / rate_hz
    out = np.zeros((n, len(model.outputs)))
    out[0] = stepper.outputs()
    if events is None:
        ev_t = t0 + np.arange(1, n) * dt
        ev_u = u[1:]
    else:
        ev_t = np.ascontiguousarray(events[0], dtype=np.float64)
        ev_u = np.ascontiguousarray(events[1], dtype=np.float64)
    failed = 0
    states = None
    if record_every <= 0:
        y, status = stepper.run(n - 1, ev_t, ev_u)
        out[1:] = y
        failed = int(np.count_nonzero(status == FAILED))
    else:
        n_rec = (n - 1) // record_every + 1
        states = np.zeros((n_rec, len(model.states)))
        k = 0
        j = 0
        i = 0
        while k < n - 1:
            if k % record_every == 0:
                states[i] = stepper.state
                i += 1
            m = min(record_every, n - 1 - k)
            t_end = t0 + (k + m) * dt
            # the events of this chunk: up to (not including) the chunk's end
            j_end = int(np.searchsorted(ev_t, t_end - 1e-9 * dt, side="left"))
            y, status = stepper.run(m, ev_t[j:j_end], ev_u[j:j_end])
            out[k + 1:k + 1 + m] = y
            failed += int(np.count_nonzero(status == FAILED))
            j = j_end
            k += m
        states = states[:i]
    return ReplayResult(out, states, record_every, failed)


def rest_outputs(model: ValveModel, rate_hz: float, u: np.ndarray | None = None) -> np.ndarray:
    """The outputs of ``model`` settled at rest at constant inputs ``u`` (default: its defaults)."""
    u = model.default_inputs() if u is None else u
    rest = model.rest_state(u)
    return FixedRateStepper(model, rate_hz, state=rest, inputs=u, rest_state=rest).outputs()
