"""Unknown history: traces that start mid-history are replayed from a history chosen on the training data.

Each trace is the shipped model replayed on a benchmark excitation and cut
where "settled at the first row's inputs" is furthest from the state the
excitation left (a lap held by friction after an apply, a pilot or latch
mid-travel): the part before the cut is the lead-in the file does not
contain. The diagnosis must pick, on the training trace alone, a history
whose replay of the *held-out* trace (cut elsewhere, from another
excitation) removes most of the start-up residual that ``rest`` leaves.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark
from valve_emulators.gap.baseline import STATE_EVERY_S, Problem
from valve_emulators.gap.data import Recording, noise_floor, whole
from valve_emulators.gap.history import KINDS, REST, choose, lead_in
from valve_emulators.gap.replay import replay
from valve_emulators.models import create

VALVES = ["brake_valve", "servo_valve", "ehpv", "epva"]


def _startup_window(model) -> int:
    """Ticks scored as "start-up": four settle times."""
    return int(round(4.0 * model.settle_time * model.default_rate_hz))


def _cut_trace(model, kind: str, seed: int, name: str) -> tuple[Recording, int]:
    """A benchmark excitation replayed from rest, cut where a rest start is furthest from the truth."""
    rng = np.random.default_rng(seed)
    rate = model.default_rate_hz
    u = benchmark.excitation_inputs(model, kind, rng)
    every = max(1, int(round(STATE_EVERY_S * rate)))
    y = replay(model, rate, u, record_every=every).outputs
    col = model.output_names().index(benchmark.excitation_for(model).measured[0]
                                     if benchmark.excitation_for(model).measured else model.output_names()[0])
    w = _startup_window(model)
    n = len(u)
    # a file starts while the inputs hold (the bench was idle at the command it then held)
    h = max(2, int(round(model.settle_time * rate)))
    span = range(max(n // 4, h), 3 * n // 4 - w)
    held = [k for k in span if np.ptp(u[k - h:k + 1], axis=0).max() == 0.0] or list(span)
    best, k_best = -1.0, n // 2
    for k in held[:: max(1, len(held) // 24)]:
        y_rest = replay(model, rate, u[k:k + w]).outputs[:, col]
        d = float(np.sqrt(np.mean((y_rest - y[k:k + w, col]) ** 2)))
        if d > best:
            best, k_best = d, int(k)
    rng_y = float(np.ptp(y[:, col]))
    sig = model.output_names()[col]
    # the file keeps the bench's clock (the same tick times and chunks as the truth's replay: the
    # brake valve's chatter after a fast release depends on them, a known limit in docs/gap.md)
    k_best = (k_best // every) * every
    meas = y[k_best:, col] + rng.normal(0.0, benchmark.NOISE_FRACTION * rng_y, n - k_best)
    t = np.arange(k_best, n) / rate
    rec = Recording(name, rate, t, u[k_best:].copy(), {sig: meas}, {sig: noise_floor(meas)}, [f"cut at {k_best}"])
    return rec, col


def _startup_rms(pb: Problem, col: int, w: int) -> float:
    b = pb.heldout[0]
    sig = pb.signals[0]
    y = pb.baseline[pb.index(b.recording)].outputs[:w, col]
    return float(np.sqrt(np.mean((b.recording.measured[sig][:w] - y) ** 2)))


#: valve -> does it keep a memory of its history at held inputs (a friction-bound lap)?
MEMORY = {"brake_valve": True, "servo_valve": False, "ehpv": False, "epva": False}


@pytest.mark.parametrize("valve", VALVES)
def test_a_mid_history_trace_is_replayed_from_a_history_that_removes_the_start_up_residual(valve):
    model = create(valve)
    train, col = _cut_trace(model, "train", 101, "train")
    held, _ = _cut_trace(model, "train", 202, "heldout")
    blocks = ([whole(train, "train")], [whole(held, "heldout")])
    rest = Problem(model, *blocks)
    choice = choose(rest)
    assert choice.kind in KINDS and choice.train_sse[REST] is not None
    chosen = Problem(model, *blocks, history=choice.kind)
    w = _startup_window(model)
    noise = held.noise[rest.signals[0]]
    before, after = _startup_rms(rest, col, w), _startup_rms(chosen, col, w)
    # on every valve the held-out start-up, replayed from the history chosen on the training trace,
    # is at the noise floor and no worse than from rest
    assert after < 1.5 * noise, (choice.kind, before, after, noise, choice.train_sse)
    assert after <= 1.05 * before, (choice.kind, before, after)
    if MEMORY[valve]:
        # a friction-bound lap: settled at the first row is far off, the chosen history removes it
        assert before > 10.0 * noise, (before, noise)
        assert choice.kind != REST
        assert after < 0.1 * before, (choice.kind, before, after, choice.train_sse)
    else:
        # the valve forgets within its settle time at held inputs: rest is right and kept
        assert before < 1.5 * noise, (before, noise)


def test_lead_ins_end_at_the_first_row_and_rest_has_none():
    model = create("brake_valve")
    u = np.tile(model.default_inputs(), (10, 1))
    u[:, 0] = 0.006
    assert lead_in(model, REST, u, 1000.0) is None
    for kind in ("from_below", "from_full"):
        rows = lead_in(model, kind, u, 1000.0)
        assert rows is not None and rows.shape[1] == u.shape[1]
        np.testing.assert_allclose(rows[-int(model.settle_time * 1000):], np.broadcast_to(u[0], (500, u.shape[1])))
    assert lead_in(model, "from_below", u, 1000.0)[0, 0] == 0.0
    assert lead_in(model, "from_full", u, 1000.0)[0, 0] == model.inputs[0].maximum
    assert lead_in(model, "from_above", u, 1000.0) is None  # the recording never goes above its first row
    with pytest.raises(ValueError, match="unknown history"):
        lead_in(model, "sideways", u, 1000.0)


@pytest.mark.slow
def test_the_diagnosis_reports_the_history_and_names_no_effect_for_a_mid_history_start():
    """End to end: the shipped model itself, cut mid-history: the start-up is history, not an effect.

    (The held-out trace also holds a stretch of the brake valve's chatter after a fast
    release, a known limit, which no history or effect reproduces: the verdict may be
    ``unexplained`` but must not name an effect.)
    """
    model = create("brake_valve")
    train, col = _cut_trace(model, "train", 101, "train")
    held, _ = _cut_trace(model, "train", 202, "heldout")
    diag = Diagnosis(model).fit(train, held)
    doc = diag.to_dict()
    assert doc["history"]["used"] == diag.problem_.history == "from_below"
    assert {c["kind"] for c in doc["history"]["candidates"]} == set(KINDS)
    assert diag.verdict_.effect is None, diag.verdict_.reason
    assert diag.verdict_.status in ("no_significant_gap", "unexplained")
    rest = Problem(model, [whole(train, "train")], [whole(held, "heldout")])
    rest_excess = rest.summary(rest.baseline_residuals(rest.heldout)).excess_gap
    assert diag.baseline_["heldout"].excess_gap < 0.3 * rest_excess
    w = _startup_window(model)
    assert _startup_rms(diag.problem_, col, w) < 1.5 * held.noise["delivery_pressure"]
