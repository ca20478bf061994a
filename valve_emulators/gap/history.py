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

A trace cut while the valve moves starts in a state no lead-in reaches. Before
the history is chosen, :func:`burn_in` finds, per recording and from the model
and the inputs alone, the ticks before the model provably forgets where it
started (replays from :func:`spanning_starts` agree); they are not scored. A
model that does not forget within the cap (a friction-bound lap) gets none.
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


def command_columns(model: ValveModel) -> list[int]:
    """Columns of the command inputs (``command_inputs``; the first input where none are declared)."""
    names = model.input_names()
    cmds = [n for n in getattr(model, "command_inputs", ()) if n in names] or [names[0]]
    return [names.index(n) for n in cmds]


def _lead_start(model: ValveModel, kind: str, inputs: np.ndarray) -> np.ndarray:
    """The input row a lead-in of ``kind`` settles at: the first row with the command inputs moved
    to the declared minimum (``from_below``), the recording's highest value (``from_above``) or the
    declared maximum (``from_full``; the recording's extreme where a limit is not declared)."""
    start = np.asarray(inputs[0], dtype=np.float64).copy()
    for j in command_columns(model):
        sig = model.inputs[j]
        col = inputs[:, j]
        if kind == "from_below":
            start[j] = sig.minimum if np.isfinite(sig.minimum) else float(np.min(col))
        elif kind == "from_above":
            start[j] = float(np.max(col))
        else:  # from_full
            start[j] = sig.maximum if np.isfinite(sig.maximum) else float(np.max(col))
    return start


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
    start = _lead_start(model, kind, inputs)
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


# ---------------------------------------------------------------------------
# unscored burn-in: the ticks before the model provably forgets its start
# ---------------------------------------------------------------------------
#: the burn-in may take at most this share of a block ...
BURN_IN_MAX_SHARE = 0.25
#: ... and at most this many settle times
BURN_IN_MAX_SETTLE = 2.0
#: the replays' spread (max - min) of each measured output is taken in noise floors (at least
#: :data:`AGREE_RANGE` of the output's range) and averaged (RMS) over windows of a tenth of a
#: settle time; the burn-in ends where every later window is at most :data:`AGREE_WINDOW_RMS`
#: or the memory level the recording keeps after the cap, whichever is larger ...
AGREE_WINDOW_RMS = 3.0
AGREE_RANGE = 3e-4
#: ... and a model whose memory level after the cap exceeds this does not forget (no burn-in)
MEMORY_MAX = 5.0
#: replays whose states agree to this share of their scale have converged for good
CONVERGED = 1e-9
#: states the recording's own replay passes through, used as start states: evenly spread ...
VISITED_STARTS = 6
#: ... and mid-stroke (where the outputs move fastest, one per transient)
MID_STROKE_STARTS = 8
#: the replay from rest records its states this many times per settle time
VISITED_PER_SETTLE = 50


def spanning_starts(model: ValveModel, inputs: np.ndarray, rate_hz: float, t_first: float,
                    visited: np.ndarray | None = None, outputs: np.ndarray | None = None,
                    separation: int = 1) -> list[np.ndarray]:
    """Start states that span where a trace starting at ``inputs[0]`` may be.

    Rest at the first row; the end state of every lead-in of :data:`KINDS`;
    the states settled with the command inputs at their declared minimum and
    maximum (the first row then arrives as a step); and states the
    recording's own replay passes through (``visited``, recorded at regular
    ticks; :data:`VISITED_STARTS` of them evenly spread, plus
    those where an output of ``outputs`` (one row per recorded state) is
    lowest and highest, and :data:`MID_STROKE_STARTS` where the outputs move
    fastest, at least ``separation`` records apart): the bench may have been
    anywhere the valve goes on this trace, mid-stroke included.
    """
    u0 = np.asarray(inputs[0], dtype=np.float64)
    starts = [model.rest_state(u0)]
    for kind in KINDS[1:]:
        rows = lead_in(model, kind, inputs, rate_hz)
        if rows is not None:
            starts.append(start_state(model, rows, rate_hz, t_first))
    for kind in ("from_below", "from_full"):  # the lead-ins' own extremes, settled there
        u = _lead_start(model, kind, inputs)
        if not np.allclose(u, u0):
            starts.append(model.rest_state(u))
    if visited is not None and len(visited) > 1:
        pick = set(np.linspace(1, len(visited) - 1, min(VISITED_STARTS, len(visited) - 1)).astype(int).tolist())
        if outputs is not None and len(outputs) == len(visited):
            scale = np.maximum(np.nanmax(outputs, axis=0) - np.nanmin(outputs, axis=0), 1e-300)
            for c in range(outputs.shape[1]):
                col = outputs[:, c]
                if np.isfinite(col).any():
                    pick.update((int(np.nanargmin(col)), int(np.nanargmax(col))))
            # mid-stroke: where the outputs move fastest, one per transient (apart by ``separation`` records)
            speed = np.nan_to_num(np.abs(np.diff(outputs, axis=0)) / scale).max(axis=1)
            taken: list[int] = []
            for k in np.argsort(-speed):
                if len(taken) >= MID_STROKE_STARTS or speed[k] <= 0.0:
                    break
                if all(abs(int(k) - j) >= separation for j in taken):
                    taken.append(int(k))
            pick.update(k + 1 for k in taken)
        starts.extend(np.asarray(visited[k], dtype=np.float64).copy() for k in sorted(pick))
    return starts


@dataclass
class BurnIn:
    """The unscored burn-in of each recording: how long until the model forgets where it started.

    Every list is aligned with the problem's ``recordings``.
    """

    names: list[str]
    #: burn-in ticks (0: none), on the grid of ``rate_hz``
    ticks: list[int]
    rate_hz: float
    #: True when the replays from every spanning start agree within the cap
    forgets: list[bool]
    cap_s: list[float]
    starts: list[int]
    #: the memory level after the cap (largest windowed RMS spread, noise floors): the start
    #: dependence the burn-in leaves (None when the model does not forget)
    memory: list[float | None]

    @property
    def seconds(self) -> list[float]:
        return [n / self.rate_hz for n in self.ticks]

    def to_dict(self) -> dict:
        rows = zip(self.names, self.seconds, self.forgets, self.cap_s, self.starts, self.memory)
        return {"recordings": [{"recording": n, "burn_in_s": s, "forgets": f, "cap_s": c, "start_states": k,
                                "memory_noise_rms": m} for n, s, f, c, k, m in rows],
                "agree_window_noise_rms": AGREE_WINDOW_RMS, "memory_max_noise_rms": MEMORY_MAX,
                "max_share": BURN_IN_MAX_SHARE, "max_settle_times": BURN_IN_MAX_SETTLE,
                "chosen_on": "each recording's inputs and the model (no measured data)"}


def _run_all(model: ValveModel, rate_hz: float, starts: list[np.ndarray], u: np.ndarray, t0: float,
             k0: int, k1: int, steppers: list | None) -> tuple[np.ndarray, list]:
    """Outputs of ticks ``k0:k1`` of every start's replay (the steppers carried on from ``k0``)."""
    if steppers is None:
        steppers = []
        for x0 in starts:
            st = FixedRateStepper(model, rate_hz, inputs=u[0], rest_state=x0)
            st.reset(x0, time=t0)
            steppers.append(st)
    ys = []
    for st in steppers:
        parts = [st.outputs()[None, :]] if k0 == 0 else []
        a = max(k0, 1)
        if k1 > a:
            y, _ = st.run(k1 - a, t0 + np.arange(a, k1) / rate_hz, u[a:k1])
            parts.append(y)
        ys.append(np.vstack(parts) if parts else np.zeros((0, len(model.outputs))))
    return np.stack(ys), steppers


def _window_rms(e2: np.ndarray, w: int) -> np.ndarray:
    """RMS of ``e2`` (squared spread) over every window of ``w`` ticks, by its first tick."""
    w = max(1, min(w, len(e2)))
    c = np.concatenate([[0.0], np.cumsum(e2)])
    return np.sqrt((c[w:] - c[:-w]) / w)


def _forget_tick(e2: np.ndarray, window: int, first: int, cap: int) -> tuple[int, float]:
    """Where the start dependence has decayed to the recording's memory level, and that level.

    ``e2``: the replays' squared spread per tick (noise floors^2). The level
    is the largest ``window``-tick RMS of the windows starting at ``cap`` or
    later (0 when none does); the burn-in ends at the first tick from which
    every window is at most ``max(AGREE_WINDOW_RMS, level)``, not before
    ``first`` (the first scored tick).
    """
    r = _window_rms(e2, window)
    level = float(r[cap:].max()) if cap < len(r) else 0.0
    bad = np.flatnonzero(r > max(AGREE_WINDOW_RMS, level))
    return max(first, int(bad[-1]) + 1 if bad.size else 0), level


def _state_spread(steppers: list) -> float:
    x = np.stack([st.state for st in steppers])
    scale = np.maximum(np.abs(x).max(axis=0), 1e-300)
    return float(((x.max(axis=0) - x.min(axis=0)) / scale).max())


def burn_in(problem: object) -> BurnIn:
    """Ticks of each recording before the model provably forgets its start state.

    Each recording's inputs are replayed from every :func:`spanning_starts`
    state, and the spread (max - min over the replays) of each measured output
    taken in noise floors (at least :data:`AGREE_RANGE` of its range), as an
    RMS over windows of a tenth of a settle time. The memory level is the
    largest window after the cap (:data:`BURN_IN_MAX_SETTLE` settle times, at
    most :data:`BURN_IN_MAX_SHARE` of the recording's shortest block): a model
    whose level exceeds :data:`MEMORY_MAX` does not forget (a friction-bound
    lap) and gets no burn-in; its history is what :func:`choose` estimates.
    Otherwise the burn-in ends where every later window is within
    ``max(AGREE_WINDOW_RMS, level)``: what is scored depends on where the
    trace started no more than the rest of the recording does, and the level
    is reported (a residual memory that a fast stroke amplifies included).
    Replays whose states agree to :data:`CONVERGED` are not continued. Uses
    the model and the inputs only, so training and held-out recordings are
    treated the same way. ``problem`` is a
    :class:`~valve_emulators.gap.baseline.Problem`; the visited starts are
    states of a replay from rest (:data:`VISITED_PER_SETTLE` per settle time).
    """
    from .replay import replay

    pb = problem
    model = pb.model
    rate = pb.rate_hz
    out = BurnIn([], [], rate, [], [], [], [])
    settle = max(1, int(round(model.settle_time * rate)))
    window = max(2, settle // 10)
    unit = np.array([max(pb.noise[s], AGREE_RANGE * pb.ranges[s]) for s in pb.signals])
    for rec in pb.recordings:
        blocks = [b for b in pb.blocks if b.recording is rec]
        first = min(b.start for b in blocks)
        last = max(b.stop for b in blocks)
        shortest = min(b.stop - b.start for b in blocks)
        cap = first + min(int(BURN_IN_MAX_SETTLE * settle), int(BURN_IN_MAX_SHARE * shortest))
        u = np.ascontiguousarray(rec.inputs, dtype=np.float64)
        t0 = float(rec.time[0])
        # the states the recording's replay from rest visits
        every = max(1, settle // VISITED_PER_SETTLE)
        seen = replay(model, rate, u[:last], t0=t0, record_every=every)
        starts = spanning_starts(model, u, rate, t0, seen.states,
                                 seen.outputs[np.arange(len(seen.states)) * every][:, pb.signal_columns],
                                 separation=max(1, settle // every))
        e2 = np.zeros(last)
        steppers = None
        k0 = 0
        ok = True
        while k0 < last:
            # up to the cap and one settle time beyond it first, then a settle time at a time
            k1 = min(last, cap + settle + window if k0 == 0 else k0 + settle)
            y, steppers = _run_all(model, rate, starts, u, t0, k0, k1, steppers)
            sp = (y.max(axis=0) - y.min(axis=0))[:, pb.signal_columns] / unit
            e2[k0:k1] = np.where(np.isfinite(sp), sp, 1e6).max(axis=1) ** 2
            k0 = k1
            if _forget_tick(e2[:k0], window, first, cap)[1] > MEMORY_MAX:
                ok = False  # the memory level after the cap is already too high: it does not forget
                break
            if _state_spread(steppers) < CONVERGED:
                break  # converged for good: the rest of the spread is zero
        k, level = _forget_tick(e2, window, first, cap)
        ok = ok and level <= MEMORY_MAX and k <= cap
        n = max(k - first, 0) if ok else 0
        out.names.append(rec.name)
        out.ticks.append(n)
        out.forgets.append(bool(ok))
        out.cap_s.append((cap - first) / rate)
        out.starts.append(len(starts))
        out.memory.append(level if ok else None)
    return out
