"""Sadooghi et al. (2010): the flow-current test and Table 1.

The paper's experiment (sec. "Experimental results and model validation"):
input current 0-35 mA "in 50 steps", pilot at 45 bar, main supply at the
nominal 100 bar, unloaded jack, steady flow at each step. Table 1 reduces the
curve to four numbers; the paper does not say how, so we define them here
(and apply the same definitions to the model's curve):

* saturation flow: the largest flow of the sweep (the plateau);
* saturation current: the first current at which the flow reaches 98 % of
  the saturation flow (linear interpolation between sweep points);
* flow gain: least-squares slope of the sweep points whose flow lies between
  10 % and 60 % of the saturation flow ("the slope of the linear zone", Fig. 20);
* dead zone: the current below which the flow stays under 1 % of the
  saturation flow (interpolated).

:func:`sweep` runs the emulator itself (the fixed-rate stepper at the node
rate, one hold per step); :func:`static_sweep` solves the paper's own steady
procedure (eq. 19 by bisection, eqs. 26-29, spool force balance), used by
:func:`calibrate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...models import create
from ...models.base import ValveModel
from ...stepper import FixedRateStepper

LPM = 1.0 / 60000.0  # m^3/s per L/min
MA = 1.0e-3

#: Table 1 (and the text around it)
PUBLISHED = {
    "flow_gain": 0.355,            # L/min/mA, experiment (simulation: 0.352)
    "flow_gain_simulated": 0.352,
    "saturation_flow": 5.0,        # L/min, experiment and simulation
    "saturation_current": 20.0,    # mA, experiment and simulation
    "dead_zone": 0.0,              # mA, experiment
    "dead_zone_simulated": 1.0,    # mA, the paper's simulation with l_p ~ +0.01 mm
    "flexure_stiffness": 12.86,    # N m/rad, Fig. 9
    "pilot_pressure_drop": 38.0,   # bar, eq. 28
}

#: the issue's tolerances for the tests and the report
TOLERANCE = {
    "flow_gain": 0.05,             # relative
    "saturation_flow": 0.10,       # relative
    "saturation_current": 2.0,     # mA absolute
    "dead_zone_max": 1.0,          # mA: at most the paper's simulated 1 mA
}

#: "0 to 35 mA in 50 steps"
SWEEP_CURRENTS = np.linspace(0.0, 35.0e-3, 51)


def characteristics(currents: Sequence[float], flows: Sequence[float]) -> dict[str, float]:
    """Table 1's four numbers from a flow-current curve (module docstring definitions).

    ``currents`` in A, ``flows`` in m^3/s (a rising curve from 0); returns
    gain in L/min/mA, flows in L/min, currents in mA.
    """
    i = np.asarray(currents, dtype=float) / MA
    q = np.asarray(flows, dtype=float) / LPM
    q_sat = float(np.max(q))
    j = int(np.argmax(q >= 0.98 * q_sat))
    i_sat = float(np.interp(0.98 * q_sat, [q[j - 1], q[j]], [i[j - 1], i[j]])) if j > 0 else float(i[0])
    lin = (q > 0.10 * q_sat) & (q < 0.60 * q_sat)
    gain = float(np.polyfit(i[lin], q[lin], 1)[0]) if lin.sum() >= 2 else float("nan")
    j = int(np.argmax(q > 0.01 * q_sat))
    dead = float(np.interp(0.01 * q_sat, [q[j - 1], q[j]], [i[j - 1], i[j]])) if j > 0 else float(i[0])
    return {"flow_gain": gain, "saturation_flow": q_sat, "saturation_current": i_sat, "dead_zone": dead,
            "linear_points": int(lin.sum())}


def nominal_inputs(model: ValveModel, current: float = 0.0) -> np.ndarray:
    """Default inputs (100 bar supply, tank return, unloaded) with ``current``."""
    u = model.default_inputs()
    u[model.input_names().index("current")] = current
    return u


def sweep(
    model: ValveModel | None = None,
    currents: Sequence[float] = SWEEP_CURRENTS,
    hold: float = 0.02,
    rate_hz: float | None = None,
    inputs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's step sweep on the emulator: (currents, flow at the end of each hold).

    Each current is held ``hold`` seconds (10 spool time constants) and the
    flow is read at the end of the hold, as the paper times the jack at
    constant current. Runs the fixed-rate stepper at ``rate_hz`` (default:
    the node rate).
    """
    model = model or create("servo_valve")
    rate = rate_hz or model.default_rate_hz
    currents = np.asarray(currents, dtype=float)
    u0 = nominal_inputs(model) if inputs is None else np.array(inputs, dtype=float)
    ic = model.input_names().index("current")
    u_first = u0.copy()
    u_first[ic] = currents[0]
    st = FixedRateStepper(model, rate, state=model.steady_state(u_first), inputs=u_first)
    n_hold = int(round(hold * rate))
    ev_t = np.arange(1, len(currents)) * n_hold / rate
    ev_u = np.repeat(u0[None, :], len(currents) - 1, axis=0)
    ev_u[:, ic] = currents[1:]
    y, status = st.run(n_hold * len(currents), ev_t, ev_u)
    iq = model.output_names().index("load_flow")
    flows = y[n_hold - 1::n_hold, iq]
    return currents, flows


def static_sweep(model: ValveModel | None = None, currents: Sequence[float] = SWEEP_CURRENTS,
                 inputs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The same sweep by the paper's steady procedure (no dynamics): (currents, flows)."""
    model = model or create("servo_valve")
    currents = np.asarray(currents, dtype=float)
    flows, _ = model.steady_flow_curve(currents, inputs)
    return currents, flows


def calibrate(model: ValveModel | None = None) -> dict[str, float]:
    """Re-derive the three calibrated main-stage values from Table 1.

    Unknown in the text: spool spring stiffness, slot width, service-port
    passage. They are solved (static curve, definitions above) for the
    experimental flow gain 0.355 L/min/mA, saturation flow 5 L/min and
    saturation current 20 mA. The dead zone is not a target: it follows from
    the lap. Returns the three values (SI).
    """
    from scipy.optimize import fsolve

    base = model or create("servo_valve")
    names = ("spool_spring_stiffness", "slot_width", "port_passage_area")
    x0 = np.log([base.value(n) for n in names])

    def residual(v: np.ndarray) -> list[float]:
        m = base.with_parameters(dict(zip(names, np.exp(v).tolist(), strict=True)))
        c = characteristics(*static_sweep(m))
        return [c["flow_gain"] / PUBLISHED["flow_gain"] - 1.0,
                c["saturation_flow"] / PUBLISHED["saturation_flow"] - 1.0,
                c["saturation_current"] / PUBLISHED["saturation_current"] - 1.0]

    sol = fsolve(residual, x0, xtol=1e-10)
    return dict(zip(names, np.exp(sol).tolist(), strict=True))


def step_response(
    model: ValveModel | None = None,
    current: float = 10.0e-3,
    duration: float = 0.02,
    rate_hz: float = 100000.0,
) -> dict[str, float]:
    """Current step 0 -> ``current`` at nominal pressures from the rest state.

    Returns the 63.2 % times (s) of the flapper and the spool (the first-stage
    and spool time constants), the flapper's overshoot and the 10-90 % rise of
    the load flow, on a fine-rate run (default 100 kHz) of the same stepper.
    """
    model = model or create("servo_valve")
    u0 = nominal_inputs(model, 0.0)
    u1 = nominal_inputs(model, current)
    st = FixedRateStepper(model, rate_hz, state=model.steady_state(u0), inputs=u1)
    n = int(round(duration * rate_hz))
    y, _ = st.run(n)
    t = np.arange(1, n + 1) / rate_hz
    names = model.output_names()
    out: dict[str, float] = {}
    final = model.steady_state(u1)
    xf_final = final[0] * model.value("flapper_radius")
    for key, idx, fin in (("flapper", names.index("flapper_position"), xf_final),
                          ("spool", names.index("spool_position"), final[4])):
        s = y[:, idx] / fin
        k = int(np.argmax(s >= 1.0 - np.exp(-1.0)))
        out[f"{key}_time_constant"] = float(np.interp(1.0 - np.exp(-1.0), [s[k - 1], s[k]], [t[k - 1], t[k]]))
        out[f"{key}_overshoot"] = float(max(s.max() - 1.0, 0.0))
    q = y[:, names.index("load_flow")]
    qf = q[-1]
    t10 = float(t[np.argmax(q >= 0.1 * qf)])
    t90 = float(t[np.argmax(q >= 0.9 * qf)])
    out["flow_rise_10_90"] = t90 - t10
    return out


def report(model: ValveModel | None = None) -> list[dict]:
    """Table 1 against the emulator's sweep (node rate), as comparison rows."""
    model = model or create("servo_valve")
    c = characteristics(*sweep(model))
    neg_i, neg_q = sweep(model, -SWEEP_CURRENTS)
    cn = characteristics(-neg_i, -neg_q)
    rows = [
        {"quantity": "flow gain (linear zone)", "published": PUBLISHED["flow_gain"], "model": c["flow_gain"],
         "unit": "L/min/mA", "tolerance": "5 %",
         "ok": abs(c["flow_gain"] / PUBLISHED["flow_gain"] - 1.0) <= TOLERANCE["flow_gain"]},
        {"quantity": "saturation flow", "published": PUBLISHED["saturation_flow"], "model": c["saturation_flow"],
         "unit": "L/min", "tolerance": "10 %",
         "ok": abs(c["saturation_flow"] / PUBLISHED["saturation_flow"] - 1.0) <= TOLERANCE["saturation_flow"]},
        {"quantity": "saturation current", "published": PUBLISHED["saturation_current"],
         "model": c["saturation_current"], "unit": "mA", "tolerance": "2 mA",
         "ok": abs(c["saturation_current"] - PUBLISHED["saturation_current"]) <= TOLERANCE["saturation_current"]},
        {"quantity": "dead zone", "published": PUBLISHED["dead_zone"], "model": c["dead_zone"], "unit": "mA",
         "tolerance": "<= 1 mA (paper's simulation)", "ok": c["dead_zone"] <= TOLERANCE["dead_zone_max"]},
        {"quantity": "flow gain, negative current", "published": PUBLISHED["flow_gain"], "model": cn["flow_gain"],
         "unit": "L/min/mA", "tolerance": "5 % (symmetric valve)",
         "ok": abs(cn["flow_gain"] / PUBLISHED["flow_gain"] - 1.0) <= TOLERANCE["flow_gain"]},
    ]
    return rows


def bench_scenario(model: ValveModel) -> tuple[np.ndarray, np.ndarray]:
    """4 s of +/-15 mA square steps every 50 ms plus a 37 Hz, 5 mA sine, one row per tick."""
    rate = model.default_rate_hz
    t = np.arange(int(round(4.0 * rate))) / rate
    current = 15.0e-3 * np.sign(np.sin(2 * np.pi * 10.0 * t) + 1e-12) + 5.0e-3 * np.sin(2 * np.pi * 37.0 * t)
    u = np.tile(nominal_inputs(model, 0.0), (len(t), 1))
    u[:, model.input_names().index("current")] = current
    return t, u


#: reference/baseline window of ``valve-emulators bench``: four current steps
BENCH_WINDOW = (0.5, 0.7)
