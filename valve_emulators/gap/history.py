"""Unknown history: the state a trace starts in, chosen on the training data.

A measured trace may start mid-history: a brake pedal already applied, the
balance piston held in a friction-bound lap that depends on whether the
pedal came from below or from above. Replaying "settled at the first row's
inputs" (:data:`REST`) then starts in another state, and the start-up
residual looks like missing physics. The initial state is a nuisance to
estimate, from a small set of candidate histories, each a *lead-in* of the
command inputs (the model's ``command_inputs``, else its first input; the
other inputs held at the first row) replayed from rest before the trace and
not scored:

* ``rest``: no lead-in, settled at the first row (the replay as before);
* ``from_below``: settled with the command at its lower limit (the signal's
  declared minimum, else the lowest value in the recording), ramped to the
  first row over :func:`ramp_s` and held there for the same time (an apply);
* ``from_above``: the same from the highest value the recording reaches (a
  lap approached after a larger apply);
* ``from_full``: the same from the signal's declared maximum (full travel),
  else the recording's highest value.

A lead-in ends with a hold at the first row's inputs of one settle time
(``ValveModel.settle_time``), so only the memory the model keeps at constant
inputs (friction laps, a stuck pilot, a charged latch) distinguishes the
histories. :func:`choose` replays each on the training blocks and keeps the
one with the least squared residual; ``rest`` stays unless another lowers the
training SSE by :data:`MIN_GAIN`. The held-out recordings get the same kind of
history built from their own first row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.base import ValveModel
from ..stepper import FixedRateStepper

REST = "rest"
#: the candidate histories, in order of preference on a tie
KINDS = (REST, "from_below", "from_above", "from_full")
#: a history other than ``rest`` must lower the training SSE by this share
MIN_GAIN = 0.02


def ramp_s(model: ValveModel) -> float:
    """Duration (s) of the lead-in's ramp and of its final hold: one settle time."""
    return float(model.settle_time)


def _command_columns(model: ValveModel) -> list[int]:
    names = model.input_names()
    cmds = [n for n in getattr(model, "command_inputs", ()) if n in names] or [names[0]]
    return [names.index(n) for n in cmds]


def lead_in(model: ValveModel, kind: str, inputs: np.ndarray, rate_hz: float) -> np.ndarray | None:
    """Lead-in input rows (one per tick, before the trace's first tick) of history ``kind``.

    ``inputs`` are the recording's tick-grid inputs. None for ``rest`` or when
    the lead-in would start at the first row (identical to ``rest``).
    """
    if kind == REST:
        return None
    if kind not in KINDS:
        raise ValueError(f"unknown history {kind!r}; one of {', '.join(KINDS)}")
    u0 = np.asarray(inputs[0], dtype=np.float64)
    start = u0.copy()
    for j in _command_columns(model):
        sig = model.inputs[j]
        col = inputs[:, j]
        if kind == "from_below":
            start[j] = sig.minimum if np.isfinite(sig.minimum) else float(np.min(col))
        elif kind == "from_above":
            start[j] = float(np.max(col))
        else:  # from_full
            start[j] = sig.maximum if np.isfinite(sig.maximum) else float(np.max(col))
    if np.allclose(start, u0, rtol=0.0, atol=1e-12 * max(1.0, float(np.max(np.abs(u0))))):
        return None
    n_ramp = max(1, int(round(ramp_s(model) * rate_hz)))
    n_hold = max(1, int(round(ramp_s(model) * rate_hz)))
    frac = np.clip(np.arange(n_ramp + n_hold) / n_ramp, 0.0, 1.0)
    return start[None, :] + frac[:, None] * (u0 - start)[None, :]


def start_state(model: ValveModel, rows: np.ndarray, rate_hz: float, t_first: float) -> np.ndarray:
    """The state at the trace's first tick after replaying lead-in ``rows`` from rest at ``rows[0]``."""
    n = rows.shape[0]
    dt = 1.0 / rate_hz
    rest = model.rest_state(rows[0])
    st = FixedRateStepper(model, rate_hz, inputs=rows[0], rest_state=rest)
    t0 = t_first - n * dt
    st.reset(rest, time=t0)
    st.run(n, t0 + np.arange(1, n) * dt, rows[1:])
    return st.state.copy()


@dataclass
class HistoryChoice:
    """Which history was chosen and what each candidate scored on the training data."""

    kind: str
    #: per candidate kind: training SSE (normalised residual, all measured outputs) or None
    #: when its lead-in is identical to ``rest`` on every training recording
    train_sse: dict[str, float | None]
    lead_in_s: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "candidates": [{"kind": k, "train_sse": v} for k, v in self.train_sse.items()],
                "lead_in_s": self.lead_in_s, "chosen_on": "train", "min_gain": MIN_GAIN}


def choose(problem: object, kinds: tuple[str, ...] = KINDS) -> HistoryChoice:
    """The history with the least training SSE on ``problem``'s model (see the module docstring).

    ``problem`` is a :class:`~valve_emulators.gap.baseline.Problem`; each kind
    is replayed on the training recordings up to the end of their training
    block.
    """
    from .replay import replay

    pb = problem
    model = pb.model
    sse: dict[str, float | None] = {}
    for kind in kinds:
        rows = [lead_in(model, kind, b.recording.inputs, pb.rate_hz) for b in pb.train]
        if kind != REST and all(r is None for r in rows):
            sse[kind] = None  # the same replay as rest
            continue
        total = 0.0
        for b, lead in zip(pb.train, rows):
            rec = b.recording
            x0 = None if lead is None else start_state(model, lead, pb.rate_hz, float(rec.time[0]))
            # the baseline's chunked replay (tick times identical to it bit for bit)
            y = replay(model, pb.rate_hz, rec.inputs[:b.stop], t0=float(rec.time[0]), start_state=x0,
                       record_every=pb.state_every).outputs
            total += sum(float(np.nansum(r ** 2)) for r in pb.residuals(b, y).values())
        sse[kind] = total
    base = sse[REST]
    best = REST
    for kind in kinds:
        v = sse[kind]
        if v is not None and base is not None and v < (1.0 - MIN_GAIN) * base and v < (sse[best] or np.inf):
            best = kind
    return HistoryChoice(best, sse, 2.0 * ramp_s(model))
