"""EPVA experiments of Ma, Zhu, Schock (2010), section 4, and their published numbers.

Table 1 is the test matrix: supply 30/40 psig, solenoid period 100/40/24 ms
(1200/3000/5000 rpm), duty 30/25 %, delay between the two solenoids 3/5 ms.
Solenoid 2 has the period and duty of solenoid 1, delayed (sec. 3.2). The
text of sec. 4.2 reports lift and rise time for tests 1-6 (30 psig), the
dwell's "few oscillations" from the oil compressibility and the damper
engaging about 1 mm from the seat ("slope of the response largely
decreased", then a gradual approach); tests 7-18 are only in Figs. 12-13,
which the extraction lost, so the matrix reports the model's numbers for them
without a published value.

Metric definitions (the paper does not define them):

* ``max_lift``: largest lift in the measured cycle.
* ``rise_time``: from seat departure (lift first above 2 % of the cycle's
  maximum) to full lift (first above 98 %), the "rising time" read off a lift
  trace. Tick outputs are interpolated linearly between ticks.
* ``opening_duration``: time the lift stays above 2 % of its maximum.
* ``seating_velocity``: valve velocity as the lift returns through 50 um
  above the seat (interpolated between ticks; the damper makes the approach
  velocity nearly constant there); NaN if it does not seat within the cycle.

Experiments start from the rest state, run ``n_cycles`` solenoid cycles and
measure the last one, so the 5000 rpm tests include the previous cycle's
residue as the engine would. Solenoid edges are passed to the stepper as
events, so they land at their exact times inside a tick.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...models.base import ValveModel
from ...stepper import FixedRateStepper

PSI = 6894.757293168361  # Pa per psi
P_ATM = 101325.0

#: Table 1: test -> (supply psig, period ms, duty %, delay ms)
TABLE1: dict[int, tuple[float, float, float, float]] = {
    1: (30.0, 100.0, 30.0, 3.0), 2: (30.0, 100.0, 30.0, 5.0),
    3: (30.0, 40.0, 30.0, 3.0), 4: (30.0, 40.0, 30.0, 5.0),
    5: (30.0, 24.0, 30.0, 3.0), 6: (30.0, 24.0, 30.0, 5.0),
    7: (40.0, 100.0, 30.0, 3.0), 8: (40.0, 100.0, 30.0, 5.0),
    9: (40.0, 100.0, 25.0, 3.0), 10: (40.0, 100.0, 25.0, 5.0),
    11: (40.0, 40.0, 30.0, 3.0), 12: (40.0, 40.0, 30.0, 5.0),
    13: (40.0, 40.0, 25.0, 3.0), 14: (40.0, 40.0, 25.0, 5.0),
    15: (40.0, 24.0, 30.0, 3.0), 16: (40.0, 24.0, 30.0, 5.0),
    17: (40.0, 24.0, 25.0, 3.0), 18: (40.0, 24.0, 25.0, 5.0),
}

#: Sec. 4.2 text: test -> {quantity: value (SI)}
PUBLISHED: dict[int, dict[str, float]] = {
    1: {"max_lift": 3.8e-3, "rise_time": 5.0e-3},
    2: {"max_lift": 6.0e-3, "rise_time": 6.0e-3},
    3: {"max_lift": 4.0e-3, "rise_time": 5.0e-3},
    4: {"max_lift": 6.0e-3, "rise_time": 6.0e-3},
    5: {"max_lift": 4.0e-3, "rise_time": 5.0e-3},
    6: {"max_lift": 5.0e-3, "rise_time": 6.0e-3},
}
TOLERANCE = {"max_lift": 0.5e-3, "rise_time": 1.0e-3}
#: sec. 4.2: "the hydraulic damper is engaged when the valve is roughly 1 mm away from its seat"
DAMPER_ENGAGE_LIFT = 1.0e-3

LEAD_IN = 5.0e-3  # s at rest before the first solenoid edge
RISE_LOW, RISE_HIGH = 0.02, 0.98
SEAT_HEIGHT = 5.0e-5  # m: the seating velocity is taken as the valve passes 50 um above its seat


@dataclass(frozen=True)
class Experiment:
    """One row of Table 1 (a "test" of the paper) in SI units."""

    number: int
    supply_pressure: float  # Pa absolute
    period: float  # s
    duty: float  # fraction
    delay: float  # s

    @classmethod
    def of(cls, number: int) -> Experiment:
        psig, period_ms, duty_pct, delay_ms = TABLE1[number]
        return cls(number, P_ATM + psig * PSI, period_ms * 1e-3, duty_pct / 100.0, delay_ms * 1e-3)

    @property
    def supply_psig(self) -> float:
        return (self.supply_pressure - P_ATM) / PSI


def solenoid_events(test: Experiment, n_cycles: int, t0: float = LEAD_IN) -> tuple[np.ndarray, np.ndarray]:
    """Edge times and the inputs ``(solenoid_1, solenoid_2, supply_pressure)`` from each edge on.

    Solenoid 1 is on for ``duty * period`` from ``t0 + k period``; solenoid 2
    the same, ``delay`` later (sec. 3.2, Fig. 6).
    """
    edges: list[tuple[float, int, float]] = []
    on = test.duty * test.period
    for k in range(n_cycles):
        start = t0 + k * test.period
        edges += [(start, 0, 1.0), (start + on, 0, 0.0),
                  (start + test.delay, 1, 1.0), (start + test.delay + on, 1, 0.0)]
    edges.sort(key=lambda e: e[0])
    s = [0.0, 0.0]
    times: list[float] = []
    rows: list[list[float]] = []
    for te, which, val in edges:
        s[which] = val
        if times and abs(times[-1] - te) < 1e-12:
            rows[-1] = [s[0], s[1], test.supply_pressure]
        else:
            times.append(te)
            rows.append([s[0], s[1], test.supply_pressure])
    return np.array(times), np.array(rows)


def input_rows(test: Experiment | int, n_cycles: int = 3, rate_hz: float | None = None) -> list[tuple[float, ...]]:
    """Rows ``(time, solenoid_1, solenoid_2, supply_pressure)`` of a test's inputs.

    ``rate_hz=None``: a row at t = 0 and at every edge (zero-order hold: each
    row holds until the next), plus a final row at the end of the last cycle.
    With a rate: the same signal sampled every ``1/rate_hz`` (sample at or
    after each edge).
    """
    test = Experiment.of(test) if isinstance(test, int) else test
    times, rows = solenoid_events(test, n_cycles)
    t_end = LEAD_IN + n_cycles * test.period
    if rate_hz is None:
        out = [(0.0, 0.0, 0.0, test.supply_pressure)]
        out += [(float(t), *map(float, r)) for t, r in zip(times, rows, strict=True)]
        out.append((t_end, *map(float, rows[-1])))
        return out
    n = int(round(t_end * rate_hz)) + 1
    out = []
    for i in range(n):
        t = i / rate_hz
        j = int(np.searchsorted(times, t + 1e-12, side="right")) - 1
        r = rows[j] if j >= 0 else (0.0, 0.0, test.supply_pressure)
        out.append((t, float(r[0]), float(r[1]), float(r[2])))
    return out


def write_input_csv(test: Experiment | int, path: str | Path, n_cycles: int = 3, rate_hz: float | None = None) -> Path:
    """Write a test's input CSV (``time,solenoid_1,solenoid_2,supply_pressure``) for
    ``valve-emulators simulate epva --inputs IN.csv --out OUT.csv``."""
    from ...models import create
    from ...simulate import signal_units, write_csv

    path = Path(path)
    rows = np.array(input_rows(test, n_cycles, rate_hz), dtype=np.float64).reshape(-1, 4)
    write_csv(path, rows[:, 0], ["solenoid_1", "solenoid_2", "supply_pressure"], rows[:, 1:],
              signal_units(create("epva")))
    return path


def write_all_input_csvs(directory: str | Path, n_cycles: int = 3) -> list[Path]:
    """One ``epva_test_NN.csv`` per Table 1 test in ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    return [write_input_csv(n, d / f"epva_test_{n:02d}.csv", n_cycles) for n in TABLE1]


#: ``valve-emulators bench`` scenario: Table 1 tests back to back (test, cycles)
BENCH_SEQUENCE: tuple[tuple[int, int], ...] = ((1, 2), (2, 2), (3, 3), (4, 3), (5, 5), (6, 5),
                                               (8, 2), (12, 3), (16, 5), (17, 5))
#: reference/baseline window of the bench: the 5000 rpm, 30 psig cycles of test 5
BENCH_WINDOW = (0.7, 0.8)


def scenario_events(sequence: Sequence[tuple[int, int]] = BENCH_SEQUENCE) -> tuple[np.ndarray, np.ndarray, float]:
    """Edge times and inputs of Table 1 tests run back to back, and the total duration.

    Each test starts ``LEAD_IN`` after the previous one's last cycle ends (at
    rest, both coils off); the supply pressure changes there.
    """
    times: list[float] = []
    rows: list[np.ndarray] = []
    t0 = 0.0
    for number, cycles in sequence:
        ex = Experiment.of(number)
        et, eu = solenoid_events(ex, cycles, t0=t0 + LEAD_IN)
        times.append(t0)
        rows.append(np.array([0.0, 0.0, ex.supply_pressure]))
        times.extend(et.tolist())
        rows.extend(list(eu))
        t0 += LEAD_IN + cycles * ex.period
    return np.array(times), np.array(rows), t0


def bench_scenario(model: ValveModel) -> tuple[np.ndarray, np.ndarray]:
    """(time, inputs) one row per tick at the node rate: :data:`BENCH_SEQUENCE`
    (1200, 3000 and 5000 rpm at 30 and 40 psig, 1.6 s), edges held from the
    first tick at or after them (the bench drives ``tick(u)`` without events)."""
    rate = model.default_rate_hz
    times, rows, total = scenario_events()
    t = np.arange(int(round(total * rate))) / rate
    idx = np.searchsorted(times, t + 1e-12, side="right") - 1
    return t, rows[np.maximum(idx, 0)]


def default_model() -> ValveModel:
    from ...models import create

    return create("epva")


def simulate(
    model: ValveModel, test: Experiment | int, *, rate_hz: float | None = None, n_cycles: int = 3,
    rtol: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run a Table 1 test with the fixed-rate stepper; returns (tick times, outputs).

    Starts from the rest state at the test's supply pressure; the solenoid
    edges are events (exact sub-tick times).
    """
    test = Experiment.of(test) if isinstance(test, int) else test
    rate = model.default_rate_hz if rate_hz is None else rate_hz
    u0 = np.array([0.0, 0.0, test.supply_pressure])
    stepper = FixedRateStepper(model, rate, state=model.rest_state(u0), inputs=u0, rtol=rtol)
    ev_t, ev_u = solenoid_events(test, n_cycles)
    n = int(math.ceil((LEAD_IN + n_cycles * test.period) * rate - 1e-9))
    y, _status = stepper.run(n, ev_t, ev_u)
    t = (np.arange(n) + 1.0) / rate
    return t, y


def simulate_ticks(
    stepper: object, test: Experiment | int, rate_hz: float, *, n_cycles: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Run a test tick by tick through ``stepper.tick(u, events)`` (any stepper with
    the :class:`FixedRateStepper` surface, e.g. the ``SolveIvpStepper`` reference).

    The stepper must start at time 0 in the rest state at the test's supply
    pressure. Returns (tick end times, outputs per tick).
    """
    test = Experiment.of(test) if isinstance(test, int) else test
    ev_t, ev_u = solenoid_events(test, n_cycles)
    n = int(math.ceil((LEAD_IN + n_cycles * test.period) * rate_hz - 1e-9))
    dt = 1.0 / rate_hz
    out = []
    j = 0
    for k in range(n):
        t_end = (k + 1) * dt
        events = []
        while j < len(ev_t) and ev_t[j] < t_end:
            events.append((float(ev_t[j]), ev_u[j].copy()))
            j += 1
        stepper.tick(None, events)
        out.append(stepper.outputs())
    return (np.arange(n) + 1.0) * dt, np.array(out)


def _first_crossing(t: np.ndarray, x: np.ndarray, level: float, start: int = 0, rising: bool = True) -> float:
    """Time x first crosses ``level`` at or after index ``start`` (linear interpolation), NaN if never."""
    xs = x[start:]
    hit = np.nonzero(xs >= level)[0] if rising else np.nonzero(xs <= level)[0]
    if hit.size == 0:
        return math.nan
    i = start + int(hit[0])
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    f = (level - x0) / (x1 - x0) if x1 != x0 else 1.0
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def cycle_metrics(t: np.ndarray, lift: np.ndarray, vel: np.ndarray, t_start: float, period: float) -> dict[str, float]:
    """Max lift, rise time, opening duration and seating velocity of the cycle starting at ``t_start``."""
    sel = np.nonzero((t >= t_start) & (t < t_start + period))[0]
    # include the sample before the window so interpolation can start there
    i0 = max(int(sel[0]) - 1, 0)
    i1 = int(sel[-1]) + 1
    tt, yy, vv = t[i0:i1], lift[i0:i1], vel[i0:i1]
    ymax = float(yy.max())
    i_peak = int(yy.argmax())
    t_lo = _first_crossing(tt, yy, RISE_LOW * ymax)
    t_hi = _first_crossing(tt, yy, RISE_HIGH * ymax)
    t_close = _first_crossing(tt, yy, RISE_LOW * ymax, start=i_peak, rising=False)
    # seating: first downward crossing of SEAT_HEIGHT after the peak
    t_seat = _first_crossing(tt, yy, SEAT_HEIGHT, start=i_peak, rising=False)
    if math.isfinite(t_seat):
        v_seat = float(np.interp(t_seat, tt, vv))
    else:
        v_seat = math.nan
    return {
        "max_lift": ymax,
        "rise_time": t_hi - t_lo,
        "opening_duration": t_close - t_lo,
        "seating_velocity": v_seat,
        "t_open": t_lo - t_start,
        "t_seat": t_seat - t_start,
    }


def dwell_oscillation(
    t: np.ndarray, lift: np.ndarray, test: Experiment, t_start: float, prominence: float = 1.0e-5,
) -> dict[str, float]:
    """The dwell's "swing motion on the top" (sec. 4.2) in the cycle starting at ``t_start``.

    Window: from the first lift maximum (the end of the expansion) to the
    solenoid 1 release edge. Returns the number of oscillation peaks (local
    maxima at least ``prominence`` above the neighbouring minima), the peak-to-peak
    swing after the first maximum, and the mean oscillation frequency.
    """
    t_off = t_start + test.duty * test.period
    sel = np.nonzero((t >= t_start) & (t <= t_off))[0]
    yy = lift[sel]
    tt = t[sel]
    # first local maximum of the opening stroke
    d = np.diff(yy)
    first = int(np.nonzero((d[:-1] > 0) & (d[1:] <= 0))[0][0]) + 1 if np.any((d[:-1] > 0) & (d[1:] <= 0)) else 0
    yy = yy[first:]
    tt = tt[first:]
    peaks = []
    trough = yy[0]
    candidate = None
    for i in range(1, len(yy) - 1):
        if yy[i] <= yy[i - 1] and yy[i] <= yy[i + 1]:
            if candidate is not None and yy[candidate] - max(trough, yy[i]) >= prominence:
                peaks.append(candidate)
            trough = yy[i]
            candidate = None
        elif yy[i] >= yy[i - 1] and yy[i] >= yy[i + 1]:
            candidate = i
    freq = math.nan
    if len(peaks) >= 2:
        freq = (len(peaks) - 1) / float(tt[peaks[-1]] - tt[peaks[0]])
    return {"n_peaks": float(len(peaks)), "swing": float(yy.max() - yy.min()), "frequency": freq,
            "lift": float(yy[0])}


def damper_seating(t: np.ndarray, lift: np.ndarray, vel: np.ndarray, t_start: float, period: float) -> dict[str, float]:
    """The return stroke of the cycle starting at ``t_start`` (sec. 4.2, eq. 31).

    ``return_speed``: largest closing speed; ``engage_lift``: the lift at which
    the closing speed, after that maximum, has fallen to half of it (the
    damper "engaged ... roughly 1 mm away from its seat"); ``approach_speed``:
    median closing speed while the lift is between 0.1 and 0.5 mm (the
    "gradual" final approach); ``final_mm_time``: time from 1 mm to 50 um.
    """
    sel = np.nonzero((t >= t_start) & (t < t_start + period))[0]
    tt, yy, vv = t[sel], lift[sel], vel[sel]
    i_peak = int(yy.argmax())
    speed = -vv[i_peak:]
    i_max = int(speed.argmax())
    v_max = float(speed[i_max])
    after = np.nonzero(speed[i_max:] < 0.5 * v_max)[0]
    engage = float(yy[i_peak + i_max + int(after[0])]) if after.size else math.nan
    band = (yy[i_peak:] > 1.0e-4) & (yy[i_peak:] < 5.0e-4) & (np.arange(len(speed)) > i_max)
    approach = float(np.median(speed[band])) if np.any(band) else math.nan
    t1 = _first_crossing(tt, yy, 1.0e-3, start=i_peak + i_max, rising=False)
    t2 = _first_crossing(tt, yy, SEAT_HEIGHT, start=i_peak + i_max, rising=False)
    return {"return_speed": v_max, "engage_lift": engage, "approach_speed": approach, "final_mm_time": t2 - t1}


def experiment_metrics(
    model: ValveModel | None = None, test: Experiment | int = 1, *, rate_hz: float | None = None, n_cycles: int = 3,
    rtol: float | None = None,
) -> dict[str, float]:
    """Metrics of the last cycle of a Table 1 test."""
    model = default_model() if model is None else model
    test = Experiment.of(test) if isinstance(test, int) else test
    t, y = simulate(model, test, rate_hz=rate_hz, n_cycles=n_cycles, rtol=rtol)
    names = model.output_names()
    lift = y[:, names.index("valve_lift")]
    vel = y[:, names.index("valve_velocity")]
    return cycle_metrics(t, lift, vel, LEAD_IN + (n_cycles - 1) * test.period, test.period)


def run_matrix(
    model: ValveModel | None = None, tests: Iterable[int] = tuple(TABLE1), *, rate_hz: float | None = None,
    n_cycles: int = 3,
) -> list[dict[str, float]]:
    """The whole Table 1 matrix: one row per test (SI units), with the published values where the text has them."""
    model = default_model() if model is None else model
    rows = []
    for n in tests:
        test = Experiment.of(n)
        m = experiment_metrics(model, test, rate_hz=rate_hz, n_cycles=n_cycles)
        pub = PUBLISHED.get(n, {})
        rows.append({
            "test": n,
            "supply_psig": test.supply_psig,
            "period": test.period,
            "duty": test.duty,
            "delay": test.delay,
            "max_lift": m["max_lift"],
            "published_max_lift": pub.get("max_lift", math.nan),
            "rise_time": m["rise_time"],
            "published_rise_time": pub.get("rise_time", math.nan),
            "opening_duration": m["opening_duration"],
            "seating_velocity": m["seating_velocity"],
        })
    return rows


def format_matrix(rows: Sequence[dict[str, float]]) -> str:
    """The matrix as a Markdown table (mm, ms, m/s)."""

    def f(v: float, scale: float, fmt: str = "{:.2f}") -> str:
        return "-" if not math.isfinite(v) else fmt.format(v * scale)

    lines = [
        "| test | supply (psig) | period (ms) | duty (%) | delay (ms) | max lift (mm) | paper | "
        "rise (ms) | paper | open (ms) | seating v (m/s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['test']} | {r['supply_psig']:.0f} | {r['period'] * 1e3:.0f} | {r['duty'] * 100:.0f} | "
            f"{r['delay'] * 1e3:.0f} | {f(r['max_lift'], 1e3)} | {f(r['published_max_lift'], 1e3, '{:.1f}')} | "
            f"{f(r['rise_time'], 1e3)} | {f(r['published_rise_time'], 1e3, '{:.0f}')} | "
            f"{f(r['opening_duration'], 1e3, '{:.1f}')} | {f(r['seating_velocity'], 1.0, '{:.3f}')} |"
        )
    return "\n".join(lines)


def report(model: ValveModel | None = None) -> list[dict]:
    """Published vs model for every number the text of sec. 4.2 states (tests 1-6)."""
    model = default_model() if model is None else model
    rows = []
    for n, pub in PUBLISHED.items():
        m = experiment_metrics(model, n)
        for q, unit, scale in (("max_lift", "mm", 1e3), ("rise_time", "ms", 1e3)):
            rows.append({
                "quantity": f"test {n} {q.replace('_', ' ')}",
                "published": pub[q] * scale,
                "model": m[q] * scale,
                "unit": unit,
                "tolerance": TOLERANCE[q] * scale,
                "ok": bool(abs(m[q] - pub[q]) <= TOLERANCE[q]),
            })
    t, y = simulate(model, 1)
    names = model.output_names()
    dmp = damper_seating(t, y[:, names.index("valve_lift")], y[:, names.index("valve_velocity")],
                         LEAD_IN + 2 * Experiment.of(1).period, Experiment.of(1).period)
    rows.append({
        "quantity": "test 1 damper engagement lift",
        "published": DAMPER_ENGAGE_LIFT * 1e3,
        "model": dmp["engage_lift"] * 1e3,
        "unit": "mm",
        "tolerance": 0.5,
        "ok": bool(abs(dmp["engage_lift"] - DAMPER_ENGAGE_LIFT) <= 0.5e-3),
    })
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m valve_emulators.valves.epva.validation [--csv DIR] [--rate HZ]``: print the matrix."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", metavar="DIR", help="write one input CSV per Table 1 test into DIR")
    ap.add_argument("--rate", type=float, default=None, help="tick rate (default: the model's)")
    args = ap.parse_args(argv)
    if args.csv:
        for path in write_all_input_csvs(args.csv):
            print(path)
        return 0
    print(format_matrix(run_matrix(rate_hz=args.rate)))
    for row in report():
        print(f"{row['quantity']}: paper {row['published']:.2f} {row['unit']}, model {row['model']:.2f} "
              f"(+-{row['tolerance']:.2f}) {'ok' if row['ok'] else 'MISS'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
