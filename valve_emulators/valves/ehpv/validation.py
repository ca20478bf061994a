"""EHPV (Opdenbosch et al.): the paper's experiments and published numbers.

* :data:`PUBLISHED` -- Table 3 (zeta, omega_n), Table 4 (steady-state gain
  vs current, forward and reverse), the design numbers of sec. 1 and
  footnote 1 (151 L/min at 1.5 MPa, 5 Hz opening bandwidth, leakage
  < 0.5 cc/min, hysteresis < 5 %) and the section-6 step experiments.
* :func:`steady_state_kv` -- Table 4 / Fig. 9 experiment: K_v at constant
  current and pressure drop (ascending or descending current sweep).
* :func:`step_response` -- sec. 6 / Fig. 10 experiment: a current step from
  0 with the pressure drop falling from 2.5 MPa to its final value as the
  valve opens (a supply behind a fixed restriction, see :func:`step_response`).
* :func:`fit_second_order` -- the sec. 6 identification: zeta, omega_n of
  eq. 19 by least squares on a step response.
* :func:`calibrate_kvab` -- the calibration of the K_vAB(y_mp, sigma) tables
  (Fig. 6 is not in the text) so that the full model reproduces Table 4.
* :func:`report` -- the comparison rows for ``valve-emulators validate ehpv``.

All functions take SI; the published tables are kept in the paper's units
(mA, LPH/sqrt(MPa)) and converted where used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...stepper import FixedRateStepper
from .model import ATMOSPHERE, LPH_PER_SQRT_MPA, U_I, U_PA, U_PB, Y_FLOW, Y_KV, Y_YMP

MPA = 1.0e6
LPM = 1.0e-3 / 60.0

#: Table 4 (i_sol mA, Gamma~ LPH/sqrt(MPa)); the reverse rows sorted by current
#: (the paper lists 575 mA before 568 mA).
TABLE4_FORWARD = (
    (0, 0), (500, 10), (583, 16), (660, 310), (750, 330), (830, 500), (916, 1000), (1000, 1833),
    (1100, 3070), (1250, 5100), (1318, 6080), (1398, 7006), (1483, 8002), (1500, 8216),
)
TABLE4_REVERSE = (
    (0, 0), (568, 151), (575, 176), (626, 255), (850, 1051), (900, 1500), (984, 2265), (1058, 3205),
    (1133, 4244), (1207, 5099), (1282, 5980), (1357, 6602), (1431, 7120), (1500, 7731),
)

PUBLISHED: dict[str, Any] = {
    "zeta": 1.25,                      # Table 3
    "omega_n": 72.1,                   # Table 3, rad/s
    "table3_valid_dp": (0.6 * MPA, 6.5 * MPA),
    "rated_flow": 151.0 * LPM,         # footnote 1: 151 L/min (40 GPM) at 1.5 MPa
    "rated_dp": 1.5 * MPA,
    "opening_bandwidth_hz": 5.0,       # footnote 1
    "leakage": 0.5e-6 / 60.0,          # sec. 1: less than 0.5 cc/min
    "hysteresis": 0.05,                # sec. 1: less than 5 %
    "kv_dp_independent_above": 0.4 * MPA,  # sec. 6, Fig. 9
    "bulk_modulus": 689.0 * MPA,       # sec. 5
    "table4_forward": TABLE4_FORWARD,
    "table4_reverse": TABLE4_REVERSE,
    # sec. 6 forward steps: current (A), initial and final nominal dP (Pa)
    "forward_steps": ((0.994, 2.5 * MPA, 1.5 * MPA), (1.092, 2.5 * MPA, 1.1 * MPA)),
    "reverse_steps": ((1.147, 1.8 * MPA, 0.4 * MPA), (1.503, 1.8 * MPA, 0.2 * MPA)),
}


def table4(sigma: int) -> tuple[np.ndarray, np.ndarray]:
    """Table 4 as (current A, Gamma~ m^3/s/sqrt(Pa)) for sigma = +1 (forward) or -1."""
    rows = TABLE4_FORWARD if sigma > 0 else TABLE4_REVERSE
    i = np.array([r[0] for r in rows], dtype=float) * 1e-3
    g = np.array([r[1] for r in rows], dtype=float) * LPH_PER_SQRT_MPA
    return i, g


def table4_gain(current: float | np.ndarray, sigma: int) -> np.ndarray:
    """Gamma~(i, sigma) interpolated linearly in Table 4 (eq. 19)."""
    i, g = table4(sigma)
    return np.interp(current, i, g)


def port_pressures(dp: float, sigma: int, low: float = ATMOSPHERE) -> tuple[float, float]:
    """(P_A, P_B) absolute for a drop ``dp`` in direction sigma, low side at ``low``."""
    return (low + dp, low) if sigma > 0 else (low, low + dp)


def _inputs(model: Any, current: float, dp: float, sigma: int) -> np.ndarray:
    u = model.default_inputs()
    u[U_I] = current
    u[U_PA], u[U_PB] = port_pressures(dp, sigma)
    return u


def steady_state_kv(
    model: Any,
    currents: Sequence[float],
    dp: float,
    sigma: int,
    *,
    hold: float = 0.6,
    rate_hz: float | None = None,
    descending_from: float | None = None,
) -> dict[str, np.ndarray]:
    """Steady K_v (eq. 17) at each current of a monotone sweep, constant dP.

    Each current is held ``hold`` seconds and the outputs at its end are
    recorded, so ascending and descending sweeps show the hysteresis.
    ``descending_from`` first settles at that current (for a descending sweep).
    Returns ``{"current", "kv", "flow", "poppet_position", "outputs"}``.
    """
    rate = model.default_rate_hz if rate_hz is None else rate_hz
    u = _inputs(model, 0.0, dp, sigma)
    st = FixedRateStepper(model, rate, inputs=u)
    n = int(round(hold * rate))
    if descending_from is not None:
        st.u[:] = _inputs(model, descending_from, dp, sigma)
        st.run(n)
    rows = []
    for c in currents:
        st.u[:] = _inputs(model, float(c), dp, sigma)
        ys, _ = st.run(n)
        rows.append(ys[-1].copy())
    out = np.array(rows)
    return {
        "current": np.asarray(currents, dtype=float),
        "kv": out[:, Y_KV],
        "flow": out[:, Y_FLOW],
        "poppet_position": out[:, Y_YMP],
        "outputs": out,
    }


def supply_conductance(current: float, dp0: float, dp1: float, sigma: int = 1) -> float:
    """K_s of the step rig: the fixed restriction that gives the final drop ``dp1``.

    The rig is a constant-pressure supply ``dp0`` (the drop while the valve
    is closed) behind a restriction K_s in series with the valve, so in
    steady state ``dp = dp0 / (1 + (K_v / K_s)^2)``; with Table 4's K_v at
    ``current`` this gives ``dp1``.
    """
    kv = float(table4_gain(current, sigma))
    return kv * math.sqrt(dp1 / (dp0 - dp1))


def step_response(
    model: Any,
    current: float,
    dp0: float,
    dp1: float,
    *,
    sigma: int = 1,
    duration: float = 0.3,
    pre: float = 0.02,
    rate_hz: float | None = None,
    stepper: Any = None,
) -> dict[str, np.ndarray]:
    """Sec. 6 step (Fig. 10): current 0 -> ``current`` at t = ``pre``, dP from dp0 toward dp1.

    The pressure drop follows the valve as in a test rig with a supply
    ``dp0`` behind the restriction of :func:`supply_conductance`: each tick
    the port pressures are set from the previous tick's conductance,
    ``dp = dp0 / (1 + (K_v / K_s)^2)`` (the one-tick delay is 1 ms against
    the valve's 28 ms time constant). Driven tick by tick through
    ``FixedRateStepper.tick`` like a HIL node. Returns the time (s, 0 at the
    step), conductance, flow, dP and all outputs.
    """
    rate = model.default_rate_hz if rate_hz is None else rate_hz
    ks = supply_conductance(current, dp0, dp1, sigma)
    u = _inputs(model, 0.0, dp0, sigma)
    st = stepper if stepper is not None else FixedRateStepper(model, rate, inputs=u)
    n_pre = int(round(pre * rate))
    n = n_pre + int(round(duration * rate))
    t = np.zeros(n)
    dps = np.zeros(n)
    ys = np.zeros((n, len(model.outputs)))
    kv = 0.0
    for k in range(n):
        dp = dp0 / (1.0 + (kv / ks) ** 2)
        uk = _inputs(model, current if k >= n_pre else 0.0, dp, sigma)
        st.tick(uk)
        y = st.outputs()
        kv = y[Y_KV]
        t[k] = (k + 1 - n_pre) / rate
        dps[k] = dp
        ys[k] = y
    return {"time": t, "kv": ys[:, Y_KV], "flow": ys[:, Y_FLOW], "dp": dps, "outputs": ys}


def second_order_step(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """Unit step response of eq. 19's linear part ``w^2 / (s^2 + 2 zeta w s + w^2)``."""
    t = np.maximum(np.asarray(t, dtype=float), 0.0)
    if abs(zeta - 1.0) < 1e-6:
        return 1.0 - np.exp(-wn * t) * (1.0 + wn * t)
    if zeta > 1.0:
        r = math.sqrt(zeta * zeta - 1.0)
        p1 = wn * (zeta - r)
        p2 = wn * (zeta + r)
        return 1.0 - (p2 * np.exp(-p1 * t) - p1 * np.exp(-p2 * t)) / (p2 - p1)
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    return 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))


def fit_second_order(t: np.ndarray, kv: np.ndarray, final: float | None = None) -> dict[str, float]:
    """Least-squares (zeta, omega_n) of eq. 19 on a step from rest at t = 0.

    As in sec. 6 the gain is not a fit parameter: ``final`` (default: the
    mean of the last 10 % of the record) is the steady state the linear part
    goes to. Returns zeta, omega_n, the final value and the RMS residual.
    """
    from scipy.optimize import least_squares

    t = np.asarray(t, dtype=float)
    kv = np.asarray(kv, dtype=float)
    mask = t >= 0.0
    t, kv = t[mask], kv[mask]
    if final is None:
        final = float(np.mean(kv[int(0.9 * len(kv)):]))
    k0 = 0.0

    def resid(q: np.ndarray) -> np.ndarray:
        return (k0 + (final - k0) * second_order_step(t, q[0], q[1]) - kv) / final

    best = None
    for z0 in (0.7, 1.25, 2.5):
        sol = least_squares(resid, x0=[z0, 70.0], bounds=([0.2, 5.0], [10.0, 2000.0]))
        if best is None or sol.cost < best.cost:
            best = sol
    return {
        "zeta": float(best.x[0]),
        "omega_n": float(best.x[1]),
        "final": final,
        "rms": float(np.sqrt(np.mean(resid(best.x) ** 2)) * final),
    }


def reduced_step(model: Any, t: np.ndarray, current: float, sigma: int = 1) -> np.ndarray:
    """Eq. 19's step response with Table 3 and Table 4 (the paper's reduced prediction)."""
    g = float(table4_gain(current, sigma))
    return g * second_order_step(t, PUBLISHED["zeta"], PUBLISHED["omega_n"])


def calibrate_kvab(
    model: Any,
    dp: float = 1.5 * MPA,
    positions: Sequence[float] | None = None,
    currents: Sequence[float] | None = None,
) -> dict[str, list[float]]:
    """K_vAB(y_mp, sigma) tables (Fig. 6) that make the full model reproduce Table 4.

    The main flow Q_AB does not act on the valve's internal states (the ports
    are pressure sources), so the steady main poppet lift y_ss(i) does not
    depend on K_vAB. We measure y_ss(i) and the pilot part of the output
    flow on an ascending current sweep at ``dp`` (rated 1.5 MPa), then set
    ``K_vAB(y_ss(i)) = Gamma~(i) - K_pilot(i)`` (clipped at 0, made
    non-decreasing) and resample on ``positions``; beyond the largest lift
    reached at 1500 mA the table continues with the slope of its last
    segment.
    """
    if positions is None:
        # 10 um steps over the first 0.3 mm (cracking, Table 4 below 830 mA), then 50 um
        positions = np.round(np.concatenate([np.arange(0.0, 0.3e-3, 1e-5), np.arange(0.3e-3, 2.5001e-3, 5e-5)]), 9)
    positions = np.asarray(positions, dtype=float)
    if currents is None:
        currents = np.round(np.arange(0.40, 1.5001, 0.01), 3)
    currents = np.asarray(currents, dtype=float)
    from .model import output_flow

    out: dict[str, list[float]] = {"kvab_position": positions.tolist()}
    p = model.parameter_vector()
    for sigma, key in ((1, "kvab_forward"), (-1, "kvab_reverse")):
        res = steady_state_kv(model, currents, dp, sigma, hold=0.5)
        y_ss = res["poppet_position"]
        kv_pilot = np.zeros(len(currents))
        pa, pb = port_pressures(dp, sigma)
        for k, yo in enumerate(res["outputs"]):
            # pilot share of eq. 16: Q_out - Q_AB at the steady state
            q_out = yo[Y_FLOW]
            x = np.zeros(len(model.states))
            x[0] = yo[Y_YMP]
            _, q_ab = output_flow(x, np.array([currents[k], pa, pb]), p)
            kv_pilot[k] = abs(q_out - q_ab) / math.sqrt(dp)
        target = np.maximum(table4_gain(currents, sigma) - kv_pilot, 0.0)
        lifted = y_ss > 1e-6
        ys = np.concatenate([[0.0], y_ss[lifted]])
        ks = np.concatenate([[0.0], target[lifted]])
        ys, idx = np.unique(ys, return_index=True)
        ks = np.maximum.accumulate(ks[idx])
        table = np.interp(positions, ys, ks)
        beyond = positions > ys[-1]
        if np.any(beyond) and len(ys) > 2:
            slope = (ks[-1] - ks[-3]) / (ys[-1] - ys[-3])
            table[beyond] = ks[-1] + max(slope, 0.0) * (positions[beyond] - ys[-1])
        out[key] = table.tolist()
    return out


def calibrate_reduced_dp_factor(
    model: Any,
    dps: Sequence[float] = (0.0, 0.05e6, 0.1e6, 0.15e6, 0.2e6, 0.3e6, 0.4e6, 35.0e6),
    currents: Sequence[float] = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5),
    reference_dp: float = 1.5 * MPA,
) -> dict[str, list[float]]:
    """The factor Gamma(i, dP, sigma) / Gamma~(i, sigma) of eq. 18 below 0.4 MPa, from the full model.

    Fig. 9 (reverse K_v vs dP at several currents) is not in the text; sec. 6
    only says K_v depends on the current alone above 0.4 MPa. We take the
    full model's steady K_v(i, dP) / K_v(i, 1.5 MPa), averaged over
    ``currents``, as a function of dP (1 at and above 0.4 MPa, where eq. 19 holds).
    """
    out: dict[str, list[float]] = {"reduced_dp": [float(d) for d in dps]}
    for sigma, key in ((1, "reduced_dp_factor_forward"), (-1, "reduced_dp_factor_reverse")):
        ref = steady_state_kv(model, currents, reference_dp, sigma)["kv"]
        factors = []
        for d in dps:
            if d >= 0.4 * MPA:
                factors.append(1.0)
            elif d <= 0.0:
                factors.append(0.0)
            else:
                kv = steady_state_kv(model, currents, float(d), sigma)["kv"]
                factors.append(float(min(np.mean(kv / ref), 1.0)))
        out[key] = factors
    return out


def hysteresis(model: Any, dp: float = 1.5 * MPA, sigma: int = 1,
               currents: Sequence[float] | None = None) -> float:
    """Largest |K_v(up) - K_v(down)| over the sweep, as a fraction of the K_v at the top."""
    if currents is None:
        currents = np.round(np.arange(0.6, 1.5001, 0.05), 3)
    currents = np.asarray(currents, dtype=float)
    up = steady_state_kv(model, currents, dp, sigma)["kv"]
    down = steady_state_kv(model, currents[::-1], dp, sigma, descending_from=float(currents[-1]))["kv"][::-1]
    return float(np.max(np.abs(up - down)) / max(up[-1], 1e-30))


def leakage(model: Any, dp: float = 6.5 * MPA, sigma: int = 1) -> float:
    """Output flow (m^3/s) of the closed valve (current 0) at ``dp``."""
    return float(abs(steady_state_kv(model, [0.0], dp, sigma)["flow"][0]))


def report(model: Any = None) -> list[dict]:
    """Comparison rows model vs paper (full model; the reduced one is exact by construction)."""
    from .model import EHPV

    model = EHPV() if model is None else model
    rows: list[dict] = []

    def row(quantity: str, published: Any, value: float, unit: str, tolerance: str, ok: bool) -> None:
        rows.append({"quantity": quantity, "published": published, "model": value, "unit": unit,
                     "tolerance": tolerance, "ok": bool(ok)})

    for sigma, name in ((1, "forward"), (-1, "reverse")):
        i_tab, _ = table4(sigma)
        sel = i_tab[(i_tab >= 0.6) & (i_tab <= 1.5)]
        res = steady_state_kv(model, sel, 1.5 * MPA, sigma)
        pub = table4_gain(sel, sigma)
        for c, k, g in zip(sel, res["kv"], pub, strict=True):
            err = k / g - 1.0
            row(f"K_v {name} {c * 1e3:.0f} mA, 1.5 MPa (Table 4)", round(g / LPH_PER_SQRT_MPA),
                round(k / LPH_PER_SQRT_MPA), "LPH/sqrt(MPa)", "10 %", abs(err) <= 0.10)
    for c, dp0, dp1 in PUBLISHED["forward_steps"]:
        res = step_response(model, c, dp0, dp1)
        fit = fit_second_order(res["time"], res["kv"])
        row(f"zeta, step 0 -> {c * 1e3:.0f} mA (Table 3)", PUBLISHED["zeta"], round(fit["zeta"], 3), "-", "20 %",
            abs(fit["zeta"] / PUBLISHED["zeta"] - 1.0) <= 0.2)
        row(f"omega_n, step 0 -> {c * 1e3:.0f} mA (Table 3)", PUBLISHED["omega_n"], round(fit["omega_n"], 1),
            "rad/s", "20 %", abs(fit["omega_n"] / PUBLISHED["omega_n"] - 1.0) <= 0.2)
    q = steady_state_kv(model, [1.5], PUBLISHED["rated_dp"], 1)["flow"][0]
    # Table 4's own 8216 LPH/sqrt(MPa) at 1.5 MPa is 167.7 L/min, 11 % above footnote 1's
    # design rating: the model follows Table 4, hence the 15 % tolerance here.
    row("flow at 1500 mA, 1.5 MPa (footnote 1: designed for 151 L/min; Table 4 gives 167.7)", 151.0,
        round(q / LPM, 1), "L/min", "15 %", abs(q / PUBLISHED["rated_flow"] - 1.0) <= 0.15)
    leak = leakage(model)
    row("leakage at 0 mA, 6.5 MPa (sec. 1)", "< 0.5", round(leak * 60e6, 4), "cc/min", "< 0.5",
        leak < PUBLISHED["leakage"])
    h = hysteresis(model)
    row("hysteresis, 600-1500 mA sweep at 1.5 MPa (sec. 1)", "< 5", round(100 * h, 2), "%", "< 5",
        h < PUBLISHED["hysteresis"])
    return rows


def bench_scenario(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """Section-6-like current steps, forward then reverse flow, 6 s at the node rate."""
    rate = model.default_rate_hz
    t = np.arange(int(round(6.0 * rate))) / rate
    levels = [0.0, 0.994, 1.092, 0.6, 1.5, 0.0]
    current = np.array(levels)[np.minimum((t // 0.5).astype(int) % len(levels), len(levels) - 1)]
    forward = t < 3.0
    u = np.empty((len(t), 3))
    u[:, 0] = current
    u[:, 1] = np.where(forward, ATMOSPHERE + 2.5 * MPA, ATMOSPHERE)
    u[:, 2] = np.where(forward, ATMOSPHERE, ATMOSPHERE + 1.8 * MPA)
    return t, u


#: reference/baseline window of ``valve-emulators bench``: the 994 and 1092 mA steps
BENCH_WINDOW = (0.45, 1.3)
