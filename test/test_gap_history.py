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
from valve_emulators.gap.history import KINDS, REST, _forget_tick, burn_in, choose, lead_in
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


# ---------------------------------------------------------------------------
# unscored burn-in: traces cut mid-transient
# ---------------------------------------------------------------------------
def _cut_moving(model, seed: int, name: str) -> tuple[Recording, int]:
    """A benchmark excitation replayed from rest, cut anywhere (inputs moving or not) where a rest
    start is furthest from the truth over the first settle time: a file that starts mid-transient."""
    rng = np.random.default_rng(seed)
    rate = model.default_rate_hz
    u = benchmark.excitation_inputs(model, "train", rng)
    y = replay(model, rate, u).outputs
    ex = benchmark.excitation_for(model)
    col = model.output_names().index(ex.measured[0] if ex.measured else model.output_names()[0])
    w = max(2, int(round(model.settle_time * rate)))
    n = len(u)
    best, k_best = -1.0, n // 2
    for k in range(n // 4, 3 * n // 4 - w, max(1, n // 200)):
        d = float(np.sqrt(np.mean((replay(model, rate, u[k:k + w]).outputs[:, col] - y[k:k + w, col]) ** 2)))
        if d > best:
            best, k_best = d, k
    rng_y = float(np.ptp(y[:, col]))
    sig = model.output_names()[col]
    meas = y[k_best:, col] + rng.normal(0.0, benchmark.NOISE_FRACTION * rng_y, n - k_best)
    t = np.arange(k_best, n) / rate
    rec = Recording(name, rate, t, u[k_best:].copy(), {sig: meas}, {sig: noise_floor(meas)}, [f"cut at {k_best}"])
    return rec, col


def _rms(pb: Problem, block, col: int, lo: int, hi: int) -> float:
    sig = pb.signals[0]
    y = pb.baseline[pb.index(block.recording)].outputs[lo:hi, col]
    return float(np.sqrt(np.mean((block.recording.measured[sig][lo:hi] - y) ** 2)))


@pytest.mark.parametrize("valve", ["servo_valve", "ehpv", "epva"])
def test_a_trace_cut_mid_transient_is_scored_only_after_the_model_forgets_its_start(valve):
    """The burn-in covers the start-up residual a rest start leaves, on train and held-out data alike."""
    model = create(valve)
    train, col = _cut_moving(model, 11, "train")
    held, _ = _cut_moving(model, 22, "heldout")
    pb = Problem(model, [whole(train, "train")], [whole(held, "heldout")])
    bi = burn_in(pb)
    assert bi.names == [r.name for r in pb.recordings]
    assert all(bi.forgets), bi.to_dict()
    for rec, n, cap in zip(pb.recordings, bi.ticks, bi.cap_s):
        block = next(b for b in pb.blocks if b.recording is rec)
        noise = rec.noise[pb.signals[0]]
        assert 0 < n <= cap * pb.rate_hz + 1
        # the cut is mid-transient: a rest start is far off at first (else the test is vacuous) ...
        assert _rms(pb, block, col, 0, n) > 5.0 * noise, (rec.name, n)
        # ... and at the noise floor once the burn-in is over
        assert _rms(pb, block, col, n, len(rec)) < 1.5 * noise, (rec.name, n, bi.to_dict())
    # chosen from the inputs and the model only: measured data that differ give the same burn-in
    shifted = Recording(held.name, held.rate_hz, held.time, held.inputs,
                        {s: v + 0.3 * np.ptp(v) for s, v in held.measured.items()}, held.noise, [])
    pb2 = Problem(model, [whole(train, "train")], [whole(shifted, "heldout")])
    assert burn_in(pb2).ticks == bi.ticks


def test_a_friction_bound_lap_gets_no_burn_in_its_history_is_estimated():
    model = create("brake_valve")
    train, _ = _cut_trace(model, "train", 101, "train")
    held, _ = _cut_trace(model, "train", 202, "heldout")
    bi = burn_in(Problem(model, [whole(train, "train")], [whole(held, "heldout")]))
    assert bi.forgets == [False, False] and bi.ticks == [0, 0], bi.to_dict()
    assert all(m is None for m in bi.memory)


def test_the_forget_tick_is_where_the_start_up_spread_has_decayed_to_the_memory_level():
    e2 = np.zeros(1000)
    e2[:100] = 400.0  # a start-up spread of 20 noise floors
    # windows of 50 ticks, cap at 200: nothing after the cap, so the level is 0 and the
    # burn-in ends at the first window whose RMS is within AGREE_WINDOW_RMS (one tick of 400 left)
    assert _forget_tick(e2, 50, 0, 200) == (99, 0.0)
    e2[600:603] = 100.0  # a short pulse after the cap: window RMS sqrt(300/50) = 2.4
    k, level = _forget_tick(e2, 50, 0, 200)
    assert k == 99 and level == pytest.approx(np.sqrt(6.0))
    e2[600:620] = 100.0  # a memory level of sqrt(2000/50) = 6.3 noise floors: the start-up decays to it sooner
    k, level = _forget_tick(e2, 50, 0, 200)
    assert level == pytest.approx(np.sqrt(40.0)) and k == 95
    assert _forget_tick(np.zeros(500), 50, 30, 200) == (30, 0.0)  # not before the first scored tick


@pytest.mark.slow
def test_the_diagnosis_of_an_epva_trace_cut_mid_transient_reports_its_burn_in_and_names_no_effect():
    model = create("epva")
    train, _ = _cut_moving(model, 11, "train")
    held, _ = _cut_moving(model, 22, "heldout")
    diag = Diagnosis(model).fit(train, held)
    doc = diag.to_dict()
    rows = doc["history"]["burn_in"]["recordings"]
    assert [r["recording"] for r in rows] == ["train", "heldout"] and all(r["burn_in_s"] > 0 for r in rows)
    assert diag.problem_.heldout[0].start == diag.burn_in_.ticks[1] > 0
    assert diag.verdict_.effect is None, diag.verdict_.reason
    off = Diagnosis(model, burn_in=False).fit(train, held)
    assert off.burn_in_ is None and off.to_dict()["history"]["burn_in"] is None
    assert diag.baseline_["heldout"].excess_gap < 0.3 * off.baseline_["heldout"].excess_gap
