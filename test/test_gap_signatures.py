"""Model-free evidence in the readings (valve_emulators.gap.signatures, docs/gap.md "Model-free evidence").

A quantised reading is found from the data's lattice, checked on the held-out
readings, and named when it is coarse against the noise; a zero offset is
measured where the valve sits at a stop; both whatever parameter error the
model has: on the perturbed benchmark (independent parameters, finer
stepping) and against readings quantised or shifted here by hand.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from valve_emulators.gap import Diagnosis, benchmark
from valve_emulators.gap.baseline import Problem
from valve_emulators.gap.data import Recording, noise_floor, whole
from valve_emulators.gap.signatures import (
    LATTICE_SHARE,
    find_lattice,
    lattice_share,
    lattices,
    reference_spread,
    rest_offsets,
)
from valve_emulators.gap.verdict import Verdict, with_evidence
from valve_emulators.models import create


def _quantised(y: np.ndarray, q: float, origin: float) -> np.ndarray:
    return origin + q * np.round((y - origin) / q)


def test_a_lattice_is_found_in_quantised_readings_and_none_in_continuous_ones():
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 4.0, 4000)
    truth = 0.3 + 0.2 * np.sin(2.0 * np.pi * t)
    noisy = truth + rng.normal(0.0, 1e-3, t.size)
    assert find_lattice(noisy) is None
    q, origin = 7.3e-3, 0.0123
    found = find_lattice(_quantised(noisy, q, origin))
    assert found is not None
    step, org, levels = found
    assert step == pytest.approx(q, rel=1e-9)
    assert lattice_share(_quantised(noisy, q, origin), step, org) == 1.0
    assert 50 < levels <= 0.4 / q + 2
    # a continuous reading lands on that lattice at chance (2 LATTICE_TOL), far below LATTICE_SHARE
    assert lattice_share(noisy, step, org) < 0.1
    # readings printed with 3 decimals are on a lattice of 1e-3 (the logger's precision) ...
    found = find_lattice(np.round(noisy, 3))
    assert found is not None and found[0] == pytest.approx(1e-3, rel=1e-6)
    # ... with 4 decimals more levels than half the readings: not looked for (finer than this noise anyway)
    assert find_lattice(np.round(noisy, 4)) is None


def _case_with(readings_of, valve: str = "servo_valve", index: int = 0):
    """A parameter-error-only perturbed case with its readings replaced by ``readings_of(y, range)``
    (the range of the training readings: one sensor for both recordings)."""
    case = benchmark.perturbed_cases(valve, index + 1, 2026)[index]
    assert case.truth.kind == "parameters"
    out = []
    for rec in (case.train, case.heldout):
        meas = {s: readings_of(v, float(np.ptp(case.train.measured[s]))) for s, v in rec.measured.items()}
        out.append(Recording(rec.name, rec.rate_hz, rec.time, rec.inputs, meas,
                             {s: noise_floor(v) for s, v in meas.items()}, []))
    return case, out[0], out[1]


def _problem(train: Recording, held: Recording) -> Problem:
    return Problem(create("servo_valve"), [whole(train, "train")], [whole(held, "heldout")])


@pytest.mark.parametrize(("steps_per_noise", "material"), [(10.0, True), (0.5, False)])
def test_a_lattice_is_named_only_when_coarse_against_the_noise(steps_per_noise, material):
    """Coarse (10 noise sd per step, the benchmark's truths: 7-25): material; dithered (0.5): a lattice
    that holds but is noise, which the noise floor already counts (a DBC scale finer than the sensor's noise)."""
    sigma = benchmark.NOISE_FRACTION

    def quantise(v: np.ndarray, rng: float) -> np.ndarray:
        return _quantised(v, steps_per_noise * sigma * rng, 0.37 * sigma * rng)

    _, train, held = _case_with(quantise)
    (lat,) = lattices(_problem(train, held))
    assert lat.holds and lat.share_train == 1.0 and lat.share_heldout == 1.0
    assert lat.step == pytest.approx(steps_per_noise * sigma * float(np.ptp(train.measured[lat.signal])), rel=0.05)
    assert lat.material is material
    if not material:
        assert lat.noise > lat.quantisation_rms


def test_a_lattice_the_held_out_readings_do_not_share_does_not_hold():
    sigma = benchmark.NOISE_FRACTION
    _, train, held = _case_with(lambda v, rng: _quantised(v, 10.0 * sigma * rng, 0.0))
    other = {s: _quantised(v, 13.7 * sigma * float(np.ptp(train.measured[s])), 0.0) for s, v in held.measured.items()}
    held = Recording(held.name, held.rate_hz, held.time, held.inputs, other, held.noise, [])
    (lat,) = lattices(_problem(train, held))
    assert lat.share_train == 1.0 and lat.share_heldout < LATTICE_SHARE
    assert not lat.holds and not lat.material


def test_continuous_readings_have_no_lattice():
    _, train, held = _case_with(lambda v, rng: v)
    assert lattices(_problem(train, held)) == []


class _Lat:
    """A stand-in lattice for the verdict's composition."""

    effect = "sensor_quantization"

    def __init__(self, signal: str, material: bool = True) -> None:
        self.signal, self.step, self.material, self.holds = signal, 0.01, material, True
        self.params = {"step": self.step}

    def describe(self) -> str:
        return f"{self.signal} on a lattice of {self.step}"

    def to_dict(self) -> dict:
        return {"signal": self.signal, "step": self.step, "material": self.material, "holds": True}


def test_the_verdict_names_a_material_lattice_beside_whatever_else_it_found():
    pe = Verdict("parameter_error", confidence="high", calibrated=True, reason="calibration closes 95 %",
                 parameter_share=0.95, missing_physics_share=0.0, unexplained_share=0.05)
    v = with_evidence(pe, [_Lat("flow")], [])
    assert (v.status, v.effect, v.signal, v.confidence, v.params) == (
        "explained", "sensor_quantization", "flow", "high", {"step": 0.01})
    assert "the rest is parameter error" in v.reason and v.detected == [_Lat("flow").to_dict()]
    un = with_evidence(Verdict("unexplained", reason="no candidate", parameter_share=0.3, missing_physics_share=0.0,
                               unexplained_share=0.7), [_Lat("flow")], [])
    assert (un.status, un.effect, un.confidence) == ("explained", "sensor_quantization", "low")
    one = Verdict("explained", effect="input_lag", signal=None, params={"tau": 0.01}, uncertainty={"tau": 1e-3},
                  family="actuation", confidence="high", reason="lag")
    both = with_evidence(one, [_Lat("flow")], [])
    assert both.effect == ["input_lag", "sensor_quantization"] and both.signal == [None, "flow"]
    assert both.params == [{"tau": 0.01}, {"step": 0.01}] and both.uncertainty == [{"tau": 1e-3}, None]
    assert both.family == ["actuation", "sensor"] and both.confidence == "high"
    pair = Verdict("explained", effect=["input_lag", "sensor_gain"], signal=[None, "flow"], params=[{}, {}],
                   uncertainty=[None, None], family=["actuation", "sensor"], confidence="low")
    three = with_evidence(pair, [_Lat("flow")], [])
    assert three.effect == ["input_lag", "sensor_gain", "sensor_quantization"]
    assert len(three.signal) == len(three.params) == len(three.uncertainty) == len(three.family) == 3
    # already named on that signal, not material, or no gap: unchanged
    named = Verdict("explained", effect="sensor_quantization", signal="flow", params={"step": 0.01})
    assert with_evidence(named, [_Lat("flow")], []).effect == "sensor_quantization"
    assert with_evidence(Verdict("unexplained"), [_Lat("flow", material=False)], []).status == "unexplained"
    quiet = with_evidence(Verdict("no_significant_gap"), [_Lat("flow")], [])
    assert quiet.status == "no_significant_gap" and quiet.detected


class _Off(_Lat):
    effect = "sensor_offset"

    def __init__(self, signal: str) -> None:
        super().__init__(signal)
        self.params = {"offset": 0.02}


def test_an_offset_taken_off_the_readings_is_named_with_the_share_of_the_gap_it_closed():
    """The readings were corrected before every hypothesis: the shares are of the raw (uncorrected) gap."""
    raw, corrected = SimpleNamespace(excess_gap=0.05), SimpleNamespace(excess_gap=0.01)
    # the offset was the whole gap: the corrected readings match to the noise floor
    v = with_evidence(Verdict("no_significant_gap"), [_Off("p")], [], corrected, None, raw)
    assert (v.status, v.effect, v.params, v.confidence) == ("explained", "sensor_offset", {"offset": 0.02}, "high")
    assert v.missing_physics_share == pytest.approx(0.8) and v.heldout_reduction == pytest.approx(0.8)
    assert v.parameter_share + v.missing_physics_share + v.unexplained_share == pytest.approx(1.0)
    # beside parameter error: every share scaled to the raw gap
    pe = Verdict("parameter_error", confidence="high", calibrated=True, parameter_share=0.75,
                 missing_physics_share=0.0, unexplained_share=0.25)
    v = with_evidence(pe, [_Off("p")], [], corrected, None, raw)
    assert (v.parameter_share, v.missing_physics_share, v.unexplained_share) == pytest.approx((0.15, 0.8, 0.05))
    assert v.confidence == "high" and "the rest is parameter error" in v.reason
    # the offset taken off opens the gap (the model departs the other way): it closes nothing
    v = with_evidence(Verdict("unexplained", parameter_share=0.0, missing_physics_share=0.0, unexplained_share=1.0),
                      [_Off("p")], [], raw, None, corrected)
    assert v.missing_physics_share == 0.0 and v.confidence == "low" and "opens" in v.reason


def test_a_quantised_engine_valve_lift_is_named_under_parameter_error():
    """Perturbed EPVA case 6 (seed 2026): the truth's parameters drawn independently, stepped 8x finer, its lift
    quantised; without the lattice the verdict was `unexplained` (the parameter error swamps what rounding the
    model's lift could remove)."""
    case = benchmark.perturbed_cases("epva", 7, 2026)[6]
    assert case.truth.label == "sensor_quantization"
    (eff, vals), = case.truth.effects
    diag = Diagnosis(create("epva")).fit(case.train, case.heldout)
    v = diag.verdict_
    assert (v.status, v.effect, v.signal) == ("explained", "sensor_quantization", eff.signal)
    assert v.params["step"] == pytest.approx(vals["step"], rel=1e-6)
    doc = diag.to_dict()
    (lat,) = doc["signatures"]["lattices"]
    assert lat["material"] and lat["step"] == pytest.approx(vals["step"], rel=1e-6)
    assert lat in doc["verdict"]["detected"]
    # its rest windows hold an offset within the seat's spread: listed, not named
    assert [o["material"] for o in doc["signatures"]["rest_offsets"]] == [False]


# -- a zero offset at a stop ------------------------------------------------------------------------
def _brake_problem(index: int, shift=None) -> tuple[benchmark.PerturbedCase, Problem]:
    case = benchmark.perturbed_cases("brake_valve", index + 1, 2026)[index]
    recs = [case.train, case.heldout]
    if shift is not None:
        recs = [Recording(r.name, r.rate_hz, r.time, r.inputs, {s: v + shift[k] for s, v in r.measured.items()},
                          r.noise, []) for k, r in enumerate(recs)]
    return case, Problem(create("brake_valve"), [whole(recs[0], "train")], [whole(recs[1], "heldout")])


def test_the_exhausted_brake_valve_is_a_stop_its_reference_no_parameter_moves():
    """At rest the delivery chamber is exhausted to ambient: every pool parameter at its bounds, a 5 % pedal
    nudge (inside the free travel) and every modelled physics effect leave it within 1e-4 of the range; the
    servo valve's null is no stop (a 5 % current nudge moves its load flow by ~10 % of the range)."""
    _, pb = _brake_problem(0)
    assert reference_spread(pb, "delivery_pressure") < 1e-4
    case = benchmark.perturbed_cases("servo_valve", 1, 2026)[0]
    pb_s = Problem(create("servo_valve"), [whole(case.train, "train")], [whole(case.heldout, "heldout")])
    assert reference_spread(pb_s, "load_flow") > 0.05


@pytest.mark.parametrize("index", [0, 4, 5])
def test_no_offset_is_named_at_a_stop_under_parameter_error_or_an_unmodelled_exhaust(index):
    """Perturbed brake cases 0 and 5 (parameter error only) and 4 (a restricted exhaust, out of the catalogue)."""
    case, pb = _brake_problem(index)
    assert case.truth.kind in ("parameters", "outside")
    (off,) = rest_offsets(pb)
    assert off.windows >= 2 and off.windows_heldout >= 1 and off.holds
    assert not off.material and abs(off.offset) < 1e-3 * off.range


def test_an_offset_added_to_the_readings_is_measured_at_the_stops():
    _, pb0 = _brake_problem(0)
    rng = pb0.ranges["delivery_pressure"]
    _, pb = _brake_problem(0, shift=(0.01 * rng, 0.01 * rng))
    (off,) = rest_offsets(pb)
    assert off.material and off.offset == pytest.approx(0.01 * off.range, rel=0.02)
    assert off.offset_heldout == pytest.approx(off.offset, rel=0.05)
    # another offset on the held-out recording: not one sensor's zero, not named
    _, pb2 = _brake_problem(0, shift=(0.01 * rng, -0.01 * rng))
    (off2,) = rest_offsets(pb2)
    assert not off2.holds and not off2.material


def test_a_brake_pressure_sensor_offset_is_named_under_parameter_error():
    """Perturbed brake case 3 (seed 2026): its delivery-pressure sensor reads 0.8 % of the range low beside a
    parameter error of every physical parameter; `unexplained` without the rest windows."""
    case = benchmark.perturbed_cases("brake_valve", 4, 2026)[3]
    assert case.truth.label == "sensor_offset"
    diag = Diagnosis(create("brake_valve")).fit(case.train, case.heldout)
    v = diag.verdict_
    named = v.effect if isinstance(v.effect, list) else [v.effect]
    assert v.status == "explained" and "sensor_offset" in named
    doc = diag.to_dict()
    (off,) = doc["signatures"]["rest_offsets"]
    assert off["material"] and off["offset"] < 0
    # against the calibrated baseline (the brake valve's default: every parameter with a prior) the offset
    # closes a share of what calibration leaves (measured 32 %); against the shipped model, 31 % of the range
    # off under the parameter error, nothing
    assert diag.calibration_set == "prior" and diag.calibration_.accepted
    raw_cal = doc["baseline"]["raw"]["calibrated"]["excess_gap"]
    assert raw_cal > doc["baseline"]["calibrated"]["excess_gap"]
    assert v.heldout_reduction == pytest.approx(1.0 - doc["baseline"]["calibrated"]["excess_gap"] / raw_cal)
    assert v.heldout_reduction > 0.2 and v.heldout_reduction_shipped < 0.05
    assert v.parameter_share + v.missing_physics_share + v.unexplained_share == pytest.approx(1.0)
    assert v.missing_physics_share > 0.0
