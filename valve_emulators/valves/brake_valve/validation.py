"""Brubaker (2015) chapter IV experiments and published numbers.

* Semi-static apply/release (sec. 4.1, Fig. 4.3): plunger at 0.08 in/s for
  5 s, then back at the same rate, with a short dwell at both ends.
* Sinusoidal response (sec. 4.2, Figs. 4.5-4.8, eqs. 4.1-4.3): a 0.2 in ramp
  over 1 s plus a 0.07 in sine at 4, 8 and 20 rad/s, 120 psig supply. The
  thesis reports the peak delivery pressure, and at 4 rad/s that the peak
  output lags the input peak by 0.14 s.

The top of each output cycle is a flat lap plateau, so the lag is measured
to the first time the output comes within 0.5 psi of its cycle peak.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...models.base import ValveModel
from ...simulate import simulate
from .model import INCH, PSI

#: sec. 4.2: peak delivery pressure (psig) per input frequency (rad/s), eqs. 4.1-4.3
PUBLISHED_PEAK_PSIG = {4.0: 110.6, 8.0: 93.1, 20.0: 68.0}
#: sec. 4.2 / Fig. 4.6: the peak output lags the peak input by 0.14 s at 4 rad/s
PUBLISHED_LAG_S = {4.0: 0.14}
#: the issue's tolerances: peaks within 5 %, lag within 0.04 s
PEAK_TOLERANCE = 0.05
LAG_TOLERANCE_S = 0.04

SINE_RAMP = 0.2 * INCH  # sec. 4.2: "a position ramp of 0.2 inch over 1 second"
SINE_AMPLITUDE = 0.07 * INCH  # sec. 4.2: "amplitude of .07 inches"
SEMI_STATIC_RATE = 0.08 * INCH  # sec. 4.1: ".08 in/sec for a duration of 5 seconds"


@dataclass
class SineResult:
    omega: float
    time: np.ndarray
    travel: np.ndarray
    delivery_psig: np.ndarray
    cycle_peaks_psig: np.ndarray
    cycle_lags_s: np.ndarray

    @property
    def peak_psig(self) -> float:
        return float(self.delivery_psig.max())

    @property
    def lag_s(self) -> float:
        return float(np.median(self.cycle_lags_s))


def sine_input(omega: float, duration: float, rate_hz: float, supply: float) -> tuple[np.ndarray, np.ndarray]:
    """Input rows (time, [travel, supply]) sampled once per tick."""
    t = np.arange(int(round(duration * rate_hz))) / rate_hz
    travel = SINE_RAMP * np.minimum(t, 1.0) + SINE_AMPLITUDE * np.sin(omega * t)
    return t, np.column_stack([travel, np.full_like(t, supply)])


def sine_experiment(model: ValveModel, omega: float, *, duration: float = 10.0,
                    rate_hz: float | None = None, **stepper_options: float) -> SineResult:
    """Sec. 4.2 experiment at ``omega`` rad/s; peaks and lags per full cycle after the ramp."""
    rate = rate_hz or model.default_rate_hz
    supply = model.default_inputs()[1]
    t, u = sine_input(omega, duration, rate, supply)
    res = simulate(model, t, u, rate, duration=duration, **stepper_options)
    p0 = model.value("atmospheric_pressure")
    psig = (res.column("delivery_pressure") - p0) / PSI
    travel = SINE_RAMP * np.minimum(res.time, 1.0) + SINE_AMPLITUDE * np.sin(omega * res.time)
    period = 2 * np.pi / omega
    peaks, lags = [], []
    k = 0
    while True:
        t_peak = (np.pi / 2 + 2 * np.pi * k) / omega
        k += 1
        if t_peak + period / 2 > res.time[-1]:
            break
        if t_peak < 1.0:
            continue
        sel = (res.time >= t_peak - period / 2) & (res.time < t_peak + period / 2)
        cycle, tc = psig[sel], res.time[sel]
        top = cycle.max()
        peaks.append(top)
        lags.append(tc[np.argmax(cycle >= top - 0.5)] - t_peak)
    return SineResult(omega, res.time, travel, psig, np.array(peaks), np.array(lags))


@dataclass
class SemiStaticResult:
    travel: np.ndarray
    delivery_psig: np.ndarray
    applying: np.ndarray  # bool per sample: plunger moving in


def semi_static(model: ValveModel, *, rate_hz: float | None = None, dwell: float = 0.5) -> SemiStaticResult:
    """Sec. 4.1 / Fig. 4.3: 0.08 in/s in for 5 s, out for 5 s, dwell at both ends."""
    rate = rate_hz or model.default_rate_hz
    total = dwell + 5.0 + 5.0 + dwell
    t = np.arange(int(round(total * rate))) / rate

    def travel(at: np.ndarray) -> np.ndarray:
        return SEMI_STATIC_RATE * (np.clip(at - dwell, 0.0, 5.0) - np.clip(at - dwell - 5.0, 0.0, 5.0))

    supply = model.default_inputs()[1]
    res = simulate(model, t, np.column_stack([travel(t), np.full_like(t, supply)]), rate, duration=total)
    tt = res.time
    travel_out = travel(tt)
    p0 = model.value("atmospheric_pressure")
    psig = (res.column("delivery_pressure") - p0) / PSI
    applying = tt <= dwell + 5.0
    return SemiStaticResult(travel_out, psig, applying)


def report(model: ValveModel | None = None, *, duration: float = 10.0) -> list[dict]:
    """Rows of the thesis comparison (what ``valve-emulators validate brake_valve`` prints)."""
    if model is None:
        from ...models import create

        model = create("brake_valve")
    rows = []
    for omega, published in PUBLISHED_PEAK_PSIG.items():
        res = sine_experiment(model, omega, duration=duration)
        rows.append({
            "quantity": f"peak delivery pressure at {omega:g} rad/s",
            "published": published, "model": round(res.peak_psig, 2), "unit": "psig",
            "tolerance": f"{PEAK_TOLERANCE:.0%}",
            "ok": abs(res.peak_psig - published) <= PEAK_TOLERANCE * published,
        })
        if omega in PUBLISHED_LAG_S:
            lag = PUBLISHED_LAG_S[omega]
            rows.append({
                "quantity": f"lag of the output peak at {omega:g} rad/s",
                "published": lag, "model": round(res.lag_s, 3), "unit": "s",
                "tolerance": f"{LAG_TOLERANCE_S} s", "ok": abs(res.lag_s - lag) <= LAG_TOLERANCE_S,
            })
    return rows


def bench_scenario(model: ValveModel) -> tuple[np.ndarray, np.ndarray]:
    """The 4 rad/s experiment (10 s), one input row per tick at the node rate."""
    return sine_input(4.0, 10.0, model.default_rate_hz, model.default_inputs()[1])


#: reference/baseline window of ``valve-emulators bench``: the first full cycle
#: after the ramp, through the 110.7 psig peak (apply, lap and release)
BENCH_WINDOW = (1.5, 3.1)
