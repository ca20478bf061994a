"""Speed and accuracy of the stepper, measured side by side in one run.

For each valve, on the scenario its validation module names
(``bench_scenario``), at the node's default rate:

* the compiled stepper in the node's real-time loop: compute time per tick
  (what the node's thread spends per tick, its sleeping excluded), real-time
  factor from it, median, p99.9 and worst tick;
* the same stepper driven by ``FixedRateStepper.tick()`` from Python (what a
  user embedding it in a Python loop gets), and ``simulate``'s compiled loop;
* the same model stepped tick by tick with ``solve_ivp`` Radau, BDF and LSODA
  (restarted every tick, as inputs change there);
* the error of each against a tight reference (Radau, rtol 1e-8) on the
  first output signal, over the scenario's ``BENCH_WINDOW`` (the baselines
  and the reference start there from the compiled stepper's state).

Timing lives here and never in pass/fail tests: machines are shared.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from . import valves
from .models import VALVES, create
from .models.base import ValveModel
from .stepper import FixedRateStepper
from .stepper.reference import SolveIvpStepper


@dataclass
class BenchRow:
    valve: str
    stepper: str
    rate_hz: float
    simulated_s: float
    real_time_factor: float
    median_tick_us: float
    p999_tick_us: float
    worst_tick_us: float
    max_error: float  # vs the reference, in the first output's unit
    error_unit: str


def scenario(model: ValveModel) -> tuple[np.ndarray, np.ndarray]:
    """(time, inputs) of the valve's benchmark scenario (one row per tick)."""
    module = _validation(model)
    return module.bench_scenario(model)


def _validation(model: ValveModel) -> ModuleType:
    """The valve's validation module (its paper's experiments: the benchmark scenario lives there)."""
    module = valves.get(model.name).validation()
    if module is None:
        raise ValueError(f"{model.name} has no validation module: no benchmark scenario")
    return module


def _drive(stepper: object, inputs: np.ndarray, k0: int, k1: int, snapshot_at: int | None = None,
           wall_budget: float = np.inf) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
    """Tick ``stepper`` through rows ``k0..k1-1`` (or until ``wall_budget`` s);
    first output and tick times of the ticks done."""
    n = k1 - k0
    y = np.empty(n)
    dts = np.empty(n)
    snap = None
    pc = time.perf_counter
    t_start = pc()
    for i in range(n):
        if pc() - t_start > wall_budget:
            return y[:i], dts[:i], pc() - t_start, snap
        if snapshot_at is not None and k0 + i == snapshot_at:
            snap = stepper.state.copy()
        a = pc()
        stepper.tick(inputs[k0 + i])
        dts[i] = pc() - a
        y[i] = stepper.outputs()[0]
    return y, dts, pc() - t_start, snap


def _node_loop(model: ValveModel, rate: float, u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The node's compiled real-time tick (``realtime_chunk``), one tick per call, deadlines already due.

    Returns the compiled compute time of every tick (what the node's thread
    spends per tick, sleeping excluded) and the first output after it.
    """
    from .stepper import realtime as rt

    st = FixedRateStepper(model, rate, inputs=u[0])
    inbox = rt.Inbox()
    clock = np.zeros(rt.CK_SIZE, dtype=np.int64)
    clock[rt.CK_PERIOD] = int(round(1e9 / rate))
    clock[rt.CK_ORIGIN] = time.monotonic_ns() - 10**12  # every deadline has passed: no sleeping
    clock[rt.CK_MAX_LATE] = 2**62  # ... and no time jumps: one tick per call
    ts = np.zeros(2, dtype=np.int64)
    hist = rt.new_hist()
    step_ns = np.empty(n, dtype=np.int64)
    y = np.empty(n)
    t_base = st.time
    for k in range(n):
        for i, value in enumerate(u[k]):
            if value != st.u[i]:
                inbox.put(i, float(value), 0)  # received long ago: applied at the tick start
        clock[rt.CK_K_END] = clock[rt.CK_K] + 1
        clock[rt.CK_STEP_SUM] = 0
        st.realtime_chunk(clock, t_base, inbox, hist, ts)
        step_ns[k] = clock[rt.CK_STEP_SUM]
        y[k] = st.outputs()[0]
    return step_ns, y


def bench_valve(name: str, *, seconds: float | None = None, window: tuple[float, float] | None = None,
                variant: str | None = None, baseline_budget_s: float = 30.0) -> list[BenchRow]:
    """Rows for the compiled stepper and the solve_ivp baselines of one valve.

    The compiled stepper runs the whole scenario (or ``seconds`` of it); the
    Radau rtol=1e-8 reference and the baselines run over ``window`` (default:
    the scenario's own ``bench_window``), all starting from the compiled
    stepper's state at the window start. Each baseline gets at most
    ``baseline_budget_s`` of wall time. Where the model declares ``literal``
    overrides (its regularisations removed: the paper's equations as printed),
    LSODA is also run on that literal model, which is what a user without the
    regularisation would integrate.
    """
    model = create(name, variant=variant)
    label = name if variant is None else f"{name} ({variant})"
    rate = model.default_rate_hz
    t, u = scenario(model)
    n_all = len(t) if seconds is None else min(len(t), int(round(seconds * rate)))
    if window is None:
        window = getattr(_validation(model), "BENCH_WINDOW", (0.0, min(2.0, n_all / rate)))
    k0 = int(round(window[0] * rate))
    k1 = min(n_all, int(round(window[1] * rate)))
    unit = model.outputs[0].unit

    warm = FixedRateStepper(model, rate, inputs=u[0])  # compile / load the cache outside the timing
    warm.tick(u[0])
    ours = FixedRateStepper(model, rate, inputs=u[0])
    y, dts, wall, snap = _drive(ours, u, 0, n_all, snapshot_at=k0)

    def from_snapshot(method: str, rtol: float, atol_fraction: float | None = None) -> SolveIvpStepper:
        st = SolveIvpStepper(model, rate, method=method, rtol=rtol, atol_fraction=atol_fraction,
                             state=snap, inputs=u[k0])
        st.time = k0 / rate
        st._tick_index = k0  # noqa: SLF001  (align the tick grid with the window)
        return st

    y_ref, _, _, _ = _drive(from_snapshot("Radau", 1e-8, model.atol_fraction * 1e-4), u, k0, k1)
    step_ns, y_node = _node_loop(model, rate, u, n_all)
    rows = [
        BenchRow(label, "compiled TR-BDF2, node's real-time loop (compute per tick)", rate, n_all / rate,
                 n_all / rate / (step_ns.sum() * 1e-9), float(np.median(step_ns) * 1e-3),
                 float(np.percentile(step_ns, 99.9) * 1e-3), float(step_ns.max() * 1e-3),
                 float(np.abs(y_node[k0:k1] - y_ref).max()), unit),
        BenchRow(label, "compiled TR-BDF2, FixedRateStepper.tick() from Python", rate, n_all / rate,
                 n_all / rate / wall, float(np.median(dts) * 1e6), float(np.percentile(dts, 99.9) * 1e6),
                 float(dts.max() * 1e6), float(np.abs(y[k0:k1] - y_ref).max()), unit),
    ]
    batch = FixedRateStepper(model, rate, inputs=u[0])
    t_b = time.perf_counter()
    yb_all, _ = batch.run(n_all, t[:n_all], u[:n_all])
    wall_b = time.perf_counter() - t_b
    rows.append(BenchRow(label, "compiled TR-BDF2, simulate's compiled loop (mean tick)", rate, n_all / rate,
                         n_all / rate / wall_b, wall_b / n_all * 1e6, float("nan"), float("nan"),
                         float(np.abs(yb_all[k0:k1, 0] - y_ref).max()), unit))
    variants = [(m, f"solve_ivp {m} (rtol 1e-4)", model) for m in ("Radau", "BDF", "LSODA")]
    if model.literal:
        variants.append(("LSODA", "solve_ivp LSODA (rtol 1e-4), literal model", model.with_parameters(model.literal)))
    for method, what, mdl in variants:
        st = SolveIvpStepper(mdl, rate, method=method, rtol=1e-4, state=snap, inputs=u[k0])
        st.time = k0 / rate
        st._tick_index = k0  # noqa: SLF001  (align the tick grid with the window)
        yb, dtb, wallb, _ = _drive(st, u, k0, k1, wall_budget=baseline_budget_s)
        done = len(yb)
        rows.append(BenchRow(label, what, rate, done / rate, done / rate / wallb, float(np.median(dtb) * 1e6),
                             float(np.percentile(dtb, 99.9) * 1e6), float(dtb.max() * 1e6),
                             float(np.abs(yb - y_ref[:done]).max()), unit))
    return rows


def machine_description() -> str:
    import os

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {system}"


def format_rows(rows: list[BenchRow]) -> str:
    head = ("| valve | stepper | rate Hz | simulated s | real-time factor | median tick us | p99.9 tick us "
            "| worst tick us | max error vs Radau 1e-8 |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r.valve} | {r.stepper} | {r.rate_hz:g} | {r.simulated_s:g} | {r.real_time_factor:.1f} "
            f"| {r.median_tick_us:.1f} | {_opt(r.p999_tick_us)} | {_opt(r.worst_tick_us)} "
            f"| {r.max_error:.4g} {r.error_unit} |")
    return "\n".join(lines)


def _opt(value: float) -> str:
    return "-" if value != value else f"{value:.1f}"  # NaN: not measured per tick


def speedups(rows: list[BenchRow]) -> dict[str, float]:
    """Per valve: compiled real-time factor over the best solve_ivp one."""
    out = {}
    for valve in dict.fromkeys(r.valve for r in rows):
        ours = [r for r in rows if r.valve == valve and "real-time loop" in r.stepper]
        base = [r for r in rows if r.valve == valve and r.stepper.startswith("solve_ivp")]
        if ours and base:
            out[valve] = ours[0].real_time_factor / max(b.real_time_factor for b in base)
    return out


def all_valves() -> list[str]:
    return sorted(VALVES)
