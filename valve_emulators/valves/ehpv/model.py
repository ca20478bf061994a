"""Electro-hydraulic poppet valve, EHPV (Opdenbosch, Sadegh, Book, Murray & Yang).

Source: ``shared/seeds/000_e01824e5404b1ba8.txt`` ("Modelling an
electro-hydraulic poppet valve"). Two models of the same valve, with the same
signals, selectable by the node parameter ``model: full | reduced``:

:class:`EHPV` -- the full nonlinear model of section 3
    * mechanics: main poppet eq. 3 (hydraulic force eq. 4), compensating
      piston and tubular spring eq. 5 (eq. 6), armature-pilot eq. 7 (eq. 8);
      every displacement constraint ``F_R`` is a one-sided spring-damper that
      acts only in contact (sec. 3, "positive spring-dampers");
    * seal friction of the main poppet ``mu_mp`` from Table 1 as a function of
      ``lambda = |P_A - P_p|``, through the stiction-capable LuGre law
      (one bristle state); friction of the pilot stage neglected (sec. 4):
      ``pilot_friction`` (0 as shipped) adds it (Karnopp stiction, for the
      gap diagnosis' ``pilot_friction`` effect);
    * hydraulics: chambers P and C with the effective bulk modulus of sec. 5
      (eq. 13) and moving-wall volumes (eqs. 14-15); one-way check-valve flows
      Q_AP, Q_BP, Q_CA, Q_CB (eq. 10), the variable pilot orifice Q_PC
      (eq. 11) and the main flow Q_AB (eq. 12), laminar below a transition
      pressure (the paper's K_v(dP) lookup, sec. 3); the output flow eq. 16
      and the conductance eq. 17;
    * the current-controlled solenoid: ``F_sol(gap, i)`` from a table (eq. 2).

    Chamber H is merged into P: sec. 4 states that P_h = P_p is assumed
    ("K_vPH is assumed to be sufficiently large"), so eq. 13's third line is
    added to the first and Q_PH cancels.

:class:`EHPVReduced` -- the reduced model of section 6
    The Hammerstein model eq. 18: ``K'' + 2 zeta w K' + w^2 K = w^2 Gamma``
    with Table 3's ``zeta, w`` and the static gain ``Gamma(i, dP, sigma)``
    interpolated in Table 4 (eq. 19 above 0.4 MPa).

Figures 4-7 (solenoid force, spring curves, internal conductances, flow
forces) are not in the text; the tables in ``config/ehpv.yaml`` are our
choices, each documented there, with the main-stage conductance
``K_vAB(y_mp, sigma)`` calibrated so that the full model reproduces Table 4
(see :func:`valve_emulators.valves.ehpv.validation.calibrate_kvab`).

Regularisation (ours; ``test/test_ehpv_regularisation.py`` shows it moves no
validation number): check valves are faded in over ``check_valve_open_dp``;
``sqrt(|dP|)`` is laminar below ``laminar_dp_*``; contacts fade in over
``contact_width``; ``|v|`` in the friction law is smoothed over
``friction_velocity_smoothing``.

Oil viscosity (ours; the paper neglects temperature effects): the laminar
transitions ``laminar_dp_*`` are sized for ``laminar_reference_viscosity``
and scale with ``(oil_viscosity / laminar_reference_viscosity)^2`` (fixed
transition Reynolds number, so the laminar conductance goes with 1/mu); both
are 32 cSt as shipped, so the transitions are exactly the parameters.

Parameters are vectors of scalars followed by lookup tables of any length
(``TableParameters``): a table's values are stored after the scalars and
located through an (offset, length) header, so the compiled code reads it
without knowing its length at compile time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...jit import njit
from ...models.base import Signal, StateVar, UncertainParameter, ValveModel
from ...params import Parameter, ParameterError, check_numeric
from ...physics.contact import engagement, one_sided_spring_damper
from ...physics.friction import karnopp_stiction, lugre_bristle_rate, lugre_force
from ...physics.orifice import check_valve_flow, signed_sqrt
from ...physics.tables import interp1, interp1_slope, interp2

LPH_PER_SQRT_MPA = 1.0e-3 / 3600.0 / 1.0e3  # m^3/s/sqrt(Pa) per LPH/sqrt(MPa) (Table 4 units)
ATMOSPHERE = 101325.0

# ---------------------------------------------------------------------------
# Parameters of the full model
# ---------------------------------------------------------------------------
SCALARS = (
    # areas (eqs. 4, 6, 8, 14)
    "area_port_a", "area_port_b", "area_poppet_top", "area_poppet_cavity",
    "area_piston_top", "area_piston_bottom", "area_pilot_low", "area_pilot_up", "area_pilot_seat",
    # masses (eqs. 3, 5, 7)
    "mass_poppet", "mass_piston", "mass_pilot",
    # springs (eqs. 3, 7; Fig. 5)
    "bias_spring_rate", "bias_spring_preload", "modulating_spring_rate", "modulating_spring_preload",
    # viscous damping (Table 2 and b_c)
    "damping_bias", "damping_pilot", "damping_poppet", "damping_tubular",
    # displacement constraints (F_R of eqs. 3, 5, 7)
    "poppet_stroke", "pilot_stroke", "piston_compression_max",
    "seat_stiffness", "seat_damping", "stop_stiffness", "stop_damping",
    "pilot_contact_stiffness", "pilot_contact_damping", "contact_width",
    # hydraulics (eqs. 9-17)
    "bulk_modulus", "volume_control", "volume_compensation",
    "kv_ap", "kv_bp", "kv_ca", "kv_cb",
    "laminar_dp_pilot", "laminar_dp_main", "check_valve_open_dp", "conductance_dp_floor",
    # main-poppet seal friction (Table 1, LuGre)
    "friction_coulomb_ratio", "friction_stribeck_velocity", "friction_bristle_stiffness",
    "friction_bristle_damping", "friction_viscous", "friction_velocity_smoothing",
    # unmodelled in the paper, off (neutral) as shipped: the gap catalogue's physics
    "pilot_friction", "pilot_stick_velocity", "oil_viscosity", "laminar_reference_viscosity",
)
TABLES = (
    "solenoid_gap", "solenoid_current", "solenoid_force",          # Fig. 4
    "tubular_spring_compression", "tubular_spring_force",          # Fig. 5
    "kvpc_gap", "kvpc",                                            # Fig. 6 (CFD)
    "kvab_position", "kvab_forward", "kvab_reverse",               # Fig. 6, calibrated to Table 4
    "flow_force_position", "flow_force_main",                      # Fig. 7
    "flow_force_pilot_gap", "flow_force_pilot",                    # Fig. 7 (CFD)
    "friction_pressure", "friction_force",                         # Table 1
)

(
    P_AA, P_AB, P_AMPUP, P_AMPLOW, P_ACUP, P_ACLOW, P_APLOW, P_APUP, P_AO,
    P_MMP, P_MC, P_MP,
    P_KB, P_FBPL, P_KP, P_FMPL,
    P_BB, P_BP, P_BMP, P_BC,
    P_YMAX, P_YPMAX, P_DCMAX,
    P_KSEAT, P_CSEAT, P_KSTOP, P_CSTOP, P_KPC, P_CPC, P_WC,
    P_BETA, P_VP0, P_VC0,
    P_KVAP, P_KVBP, P_KVCA, P_KVCB,
    P_DPT_PILOT, P_DPT_MAIN, P_DP_CHECK, P_DP_FLOOR,
    P_FR_RATIO, P_FR_VS, P_FR_S0, P_FR_S1, P_FR_S2, P_FR_VEPS,
    P_PFR, P_PFR_VSTICK, P_MU, P_MU_REF,
) = range(len(SCALARS))
N_SCALARS = len(SCALARS)
(
    T_SOL_GAP, T_SOL_I, T_SOL_F,
    T_TUB_D, T_TUB_F,
    T_PC_G, T_PC_K,
    T_AB_Y, T_AB_F, T_AB_R,
    T_FF_Y, T_FF_K,
    T_FP_G, T_FP_K,
    T_FR_DP, T_FR_F,
) = range(len(TABLES))

# States, inputs, outputs
X_YMP, X_VMP, X_YC, X_VC, X_YP, X_VP, X_PP, X_PC, X_Z = range(9)
U_I, U_PA, U_PB = range(3)
Y_FLOW, Y_KV, Y_PP, Y_YMP, Y_KV_RATE, Y_PC, Y_YP = range(7)

INPUTS = (
    Signal("solenoid_current", "A", "solenoid current (current-controlled solenoid, sec. 3)", 0.0, 0.0, 1.6),
    Signal("port_a_pressure", "Pa", "side port A pressure, absolute", ATMOSPHERE + 1.5e6, 0.0, 3.5e7),
    Signal("port_b_pressure", "Pa", "nose port B pressure, absolute", ATMOSPHERE, 0.0, 3.5e7),
)
OUTPUTS = (
    Signal("flow", "m^3/s", "output flow Q_out, + from A to B (eq. 16)"),
    Signal("conductance", "m^3/s/sqrt(Pa)", "flow conductance K_v = |Q_out| / sqrt|P_A - P_B| (eq. 17)"),
    Signal("control_pressure", "Pa", "control chamber pressure P_p, absolute"),
    Signal("poppet_position", "m", "main poppet lift y_mp from the seat"),
    Signal("conductance_rate", "m^3/s/sqrt(Pa)/s", "rate of the main-stage conductance dK_vAB/dt"),
    Signal("compensation_pressure", "Pa", "compensation (tubular spring) chamber pressure P_c, absolute"),
    Signal("pilot_position", "m", "armature-pilot position y_p (gap x = y_p,max - y_p, eq. 2)"),
)
#: regimes of the gap diagnosis: flow direction x motion of the main stage
REGIMES = (
    "forward_opening", "forward_steady", "forward_closing",
    "reverse_opening", "reverse_steady", "reverse_closing",
)
#: |dK_v/dt| below this fraction of the rated K_v per second counts as steady
STEADY_RATE_FRACTION = 0.05
RATED_KV = 8216.0 * LPH_PER_SQRT_MPA  # Table 4, 1500 mA forward


# ---------------------------------------------------------------------------
# Parameter vectors with tables
# ---------------------------------------------------------------------------
class TableParameters:
    """Mixin: pack scalars *and* lookup tables (lists of floats) into one vector.

    Layout: ``[scalars..., offset_0, length_0, offset_1, length_1, ..., data...]``
    with the scalars in ``scalar_names`` order and one (offset, length) pair
    per name of ``table_names``. Compiled code reads table ``k`` as
    ``p[int(p[n + 2k]) : int(p[n + 2k]) + int(p[n + 2k + 1])]``.
    """

    scalar_names: tuple[str, ...] = ()
    table_names: tuple[str, ...] = ()

    def _pack(self, params: Mapping[str, Parameter]) -> np.ndarray:  # overrides ValveModel._pack
        scalars = {n: check_numeric(n, params[n].value) for n in self.scalar_names}
        tables: dict[str, np.ndarray] = {}
        for n in self.table_names:
            raw = params[n].value
            if not isinstance(raw, (list, tuple)) or not raw:
                raise ParameterError(f"{self.name} parameter {n!r} must be a non-empty list of numbers")
            tables[n] = np.array([check_numeric(f"{n}[{k}]", v) for k, v in enumerate(raw)])
        values: dict[str, Any] = {**scalars, **tables}
        self.validate(values)
        n_s = len(self.scalar_names)
        header = np.zeros(2 * len(self.table_names))
        offset = n_s + header.size
        for k, n in enumerate(self.table_names):
            header[2 * k] = offset
            header[2 * k + 1] = tables[n].size
            offset += tables[n].size
        parts = [np.array([scalars[n] for n in self.scalar_names]), header]
        parts += [tables[n] for n in self.table_names]
        return np.concatenate(parts).astype(np.float64)

    def value(self, name: str) -> float:
        if name in self.table_names:
            raise ParameterError(f"{name!r} is a table; use table({name!r})")
        return float(self._vector[self.scalar_names.index(name)])

    def table(self, name: str) -> np.ndarray:
        """A lookup table's values (a copy)."""
        k = self.table_names.index(name)
        n_s = len(self.scalar_names)
        off = int(self._vector[n_s + 2 * k])
        return self._vector[off: off + int(self._vector[n_s + 2 * k + 1])].copy()


def _check_axis(values: Mapping[str, Any], axis: str, *tables: str, factor: int = 1) -> None:
    xs = np.asarray(values[axis], dtype=float)
    if xs.size < 2 or np.any(np.diff(xs) <= 0.0):
        raise ParameterError(f"ehpv table axis {axis} must have >= 2 strictly increasing values")
    for t in tables:
        if np.asarray(values[t]).size != xs.size * factor:
            raise ParameterError(f"ehpv table {t} must have {xs.size * factor} values (axis {axis})")


@njit
def _tab(p, k):
    off = int(p[N_SCALARS + 2 * k])
    return p[off: off + int(p[N_SCALARS + 2 * k + 1])]


# ---------------------------------------------------------------------------
# Constitutive laws of the full model
# ---------------------------------------------------------------------------
@njit
def solenoid_force(p, y_p, current):
    """F_sol(x, i) from the Fig. 4 table, gap ``x = y_p,max - y_p`` (eq. 2)."""
    return interp2(_tab(p, T_SOL_GAP), _tab(p, T_SOL_I), _tab(p, T_SOL_F), p[P_YPMAX] - y_p, current)


@njit
def tubular_spring_force(p, compression):
    """``k_c(y_mp - y_c) (y_mp - y_c)`` of eqs. 3/5: the Fig. 5 force table (N, compression > 0)."""
    xs = _tab(p, T_TUB_D)
    fs = _tab(p, T_TUB_F)
    if compression <= xs[0]:
        return fs[0] + interp1_slope(xs, fs, xs[0]) * (compression - xs[0])
    n = xs.shape[0]
    if compression >= xs[n - 1]:
        return fs[n - 1] + interp1_slope(xs, fs, xs[n - 1]) * (compression - xs[n - 1])
    return interp1(xs, fs, compression)


@njit
def forward_weight(dp, p):
    """Weight of the forward (sigma = +1) tables, C1 across dP = 0 over the main laminar band."""
    w = p[P_DPT_MAIN]
    return engagement(dp + w, 2.0 * w)


@njit
def kv_main(p, y_mp, dp):
    """K_vAB(y_mp, sigma) of eq. 12 (Fig. 6), blended across the flow reversal."""
    ys = _tab(p, T_AB_Y)
    wf = forward_weight(dp, p)
    kf = interp1(ys, _tab(p, T_AB_F), y_mp)
    kr = interp1(ys, _tab(p, T_AB_R), y_mp)
    return wf * kf + (1.0 - wf) * kr


@njit
def kv_main_slope(p, y_mp, dp):
    ys = _tab(p, T_AB_Y)
    wf = forward_weight(dp, p)
    return wf * interp1_slope(ys, _tab(p, T_AB_F), y_mp) + (1.0 - wf) * interp1_slope(ys, _tab(p, T_AB_R), y_mp)


@njit
def seal_friction_level(p, lam):
    """Breakaway force of the main-poppet seals vs ``lambda = |P_A - P_p|`` (Table 1), N."""
    return interp1(_tab(p, T_FR_DP), _tab(p, T_FR_F), lam)


@njit
def laminar_dp(p, k):
    """Laminar transition pressure (Pa) of the orifice law at the oil's viscosity.

    ``laminar_dp_pilot`` / ``laminar_dp_main`` (index ``k``) are sized for
    ``laminar_reference_viscosity``. At a fixed transition Reynolds number
    ``Re = rho v d / mu`` the transition flow scales with ``mu``, so the
    transition pressure of ``Q = K_v sqrt(dP)`` scales with ``mu^2`` and the
    laminar conductance below it (slope ``1.25 K_v / sqrt(dP_t)`` of the
    blend, :func:`~valve_emulators.physics.orifice.signed_sqrt`) with
    ``1 / mu`` (Hagen-Poiseuille). At the reference viscosity (as shipped)
    this is exactly the parameter.
    """
    r = p[P_MU] / p[P_MU_REF]
    return p[k] * (r * r)


@njit
def internal_flows(x, u, p):
    """(Q_AP, Q_BP, Q_CA, Q_CB, Q_PC) of eqs. 10-11, m^3/s."""
    pa = u[U_PA]
    pb = u[U_PB]
    pp = x[X_PP]
    pc = x[X_PC]
    dpt = laminar_dp(p, P_DPT_PILOT)
    dpo = p[P_DP_CHECK]
    q_ap = check_valve_flow(p[P_KVAP], pa - pp, dpt, dpo)
    q_bp = check_valve_flow(p[P_KVBP], pb - pp, dpt, dpo)
    q_ca = check_valve_flow(p[P_KVCA], pc - pa, dpt, dpo)
    q_cb = check_valve_flow(p[P_KVCB], pc - pb, dpt, dpo)
    k_pc = interp1(_tab(p, T_PC_G), _tab(p, T_PC_K), x[X_YP] - x[X_YC])
    q_pc = k_pc * signed_sqrt(pp - pc, dpt)
    return q_ap, q_bp, q_ca, q_cb, q_pc


@njit
def pilot_friction_force(v_p, applied, p):
    """Coulomb friction with stiction on the armature-pilot (eq. 7's neglected friction), N.

    The paper calls the pilot stage's friction negligible (sec. 4, Table 1
    lists the main poppet's only); ``pilot_friction`` (0 as shipped) is the
    armature's breakaway and sliding force (armature bearing, pin guide).
    Karnopp's stick band (:func:`~valve_emulators.physics.friction.karnopp_stiction`)
    with the breakaway force equal to the sliding one and no viscous part
    (``damping_pilot`` is the viscous friction): the pilot stays where it
    stopped while the other forces ``applied`` on it are below the friction,
    so a static current-to-lift hysteresis of ``2 F / (k_p + k_b)``.
    """
    f = p[P_PFR]
    return karnopp_stiction(v_p, applied, 0.0, f, f, 0.0, p[P_PFR_VSTICK])


@njit
def ehpv_rhs(t, x, u, p, dxdt) -> None:
    """State derivatives: eqs. 3-8 (mechanics), 13-15 (chambers), Table 1 friction."""
    y_mp = x[X_YMP]
    v_mp = x[X_VMP]
    y_c = x[X_YC]
    v_c = x[X_VC]
    y_p = x[X_YP]
    v_p = x[X_VP]
    pp = x[X_PP]
    pc = x[X_PC]
    z = x[X_Z]
    pa = u[U_PA]
    pb = u[U_PB]
    w = p[P_WC]
    dp_ab = pa - pb

    # -- constraint reactions F_R (one-sided spring-dampers, only in contact) --
    f_seat = one_sided_spring_damper(-y_mp, -v_mp, p[P_KSEAT], p[P_CSEAT], w)       # seat pushes poppet up
    f_top = one_sided_spring_damper(y_mp - p[P_YMAX], v_mp, p[P_KSTOP], p[P_CSTOP], w)
    comp = y_mp - y_c                                                                # tubular spring compression
    f_shoulder = one_sided_spring_damper(-comp, v_c - v_mp, p[P_KSTOP], p[P_CSTOP], w)  # piston above its seat
    f_solid = one_sided_spring_damper(comp - p[P_DCMAX], v_mp - v_c, p[P_KSTOP], p[P_CSTOP], w)
    f_pin = one_sided_spring_damper(y_c - y_p, v_c - v_p, p[P_KPC], p[P_CPC], w)     # pin seated on piston
    f_ptop = one_sided_spring_damper(y_p - p[P_YPMAX], v_p, p[P_KSTOP], p[P_CSTOP], w)

    # -- flow forces (Fig. 7, positive = closing) --
    f_flow_mp = interp1(_tab(p, T_FF_Y), _tab(p, T_FF_K), y_mp) * abs(dp_ab)
    f_flow_p = interp1(_tab(p, T_FP_G), _tab(p, T_FP_K), y_p - y_c) * max(pp - pc, 0.0)

    # -- hydraulic forces eqs. 4, 6, 8 (P_h = P_p) --
    f_h_mp = pa * p[P_AA] + pb * p[P_AB] - pp * p[P_AMPUP] - pc * p[P_AMPLOW] - f_flow_mp
    f_h_c = pc * p[P_ACLOW] - pp * p[P_ACUP]
    f_h_p = pp * p[P_APLOW] - f_flow_p - pp * p[P_APUP] + pc * p[P_AO]

    # -- main-poppet seal friction (Table 1 level, LuGre law) --
    f_s = seal_friction_level(p, abs(pa - pp))
    f_c = p[P_FR_RATIO] * f_s
    z_rate = lugre_bristle_rate(v_mp, z, f_c, f_s, p[P_FR_VS], p[P_FR_S0], p[P_FR_VEPS])
    mu_mp = lugre_force(v_mp, z, z_rate, p[P_FR_S0], p[P_FR_S1], p[P_FR_S2])

    f_tub = tubular_spring_force(p, comp)
    f_bias = p[P_FBPL] + p[P_KB] * (y_mp - y_p) + p[P_BB] * (v_mp - v_p)   # pushes poppet down, pilot up
    f_tub_d = p[P_BC] * (v_mp - v_c)

    # eq. 3: main poppet
    a_mp = (-f_bias - f_tub_d - f_tub + f_h_mp + f_seat - f_top + f_shoulder - f_solid
            - mu_mp - p[P_BMP] * v_mp) / p[P_MMP]
    # eq. 5: compensating piston (its seal friction and flow force neglected, sec. 4)
    a_c = (f_tub_d + f_tub + f_h_c - f_shoulder + f_solid - f_pin) / p[P_MC]
    # eq. 7: armature-pilot (pilot friction negligible, sec. 4: pilot_friction = 0 as shipped)
    f_sol = solenoid_force(p, y_p, u[U_I])
    f_p = -p[P_BP] * v_p - p[P_KP] * y_p - p[P_FMPL] + f_bias + f_pin - f_ptop + f_h_p + f_sol
    if p[P_PFR] > 0.0:
        f_p += pilot_friction_force(v_p, f_p, p)
    a_p = f_p / p[P_MP]

    # -- chambers, eqs. 13-15 (H merged into P) --
    q_ap, q_bp, q_ca, q_cb, q_pc = internal_flows(x, u, p)
    alpha = engagement(y_c - y_p, w)                                                  # eq. 15
    a_pin_net = p[P_APLOW] + p[P_AO] - p[P_APUP]
    v_vol_p = p[P_VP0] + a_pin_net * y_p - p[P_ACUP] * y_c - p[P_AMPUP] * y_mp
    dv_p = a_pin_net * v_p - p[P_ACUP] * v_c - p[P_AMPUP] * v_mp
    v_vol_c = p[P_VC0] - p[P_AMPLOW] * y_mp + (p[P_ACLOW] + alpha * p[P_AO]) * y_c
    dv_c = -p[P_AMPLOW] * v_mp + (p[P_ACLOW] + alpha * p[P_AO]) * v_c
    v_vol_p = max(v_vol_p, 0.05 * p[P_VP0])
    v_vol_c = max(v_vol_c, 0.05 * p[P_VC0])

    dxdt[X_YMP] = v_mp
    dxdt[X_VMP] = a_mp
    dxdt[X_YC] = v_c
    dxdt[X_VC] = a_c
    dxdt[X_YP] = v_p
    dxdt[X_VP] = a_p
    dxdt[X_PP] = p[P_BETA] / v_vol_p * (q_ap + q_bp - q_pc - dv_p)
    dxdt[X_PC] = p[P_BETA] / v_vol_c * (q_pc - q_ca - q_cb - dv_c)
    dxdt[X_Z] = z_rate


@njit
def output_flow(x, u, p):
    """Q_out of eq. 16 (+ from A to B) and the main flow Q_AB of eq. 12."""
    q_ap, q_bp, q_ca, q_cb, q_pc = internal_flows(x, u, p)
    dp = u[U_PA] - u[U_PB]
    q_ab = kv_main(p, x[X_YMP], dp) * signed_sqrt(dp, laminar_dp(p, P_DPT_MAIN))
    if dp >= 0.0:
        q_out = q_cb + q_ab - q_bp   # forward: what leaves through port B
    else:
        q_out = -q_ca + q_ab + q_ap  # reverse: minus what leaves through port A
    return q_out, q_ab


@njit
def conductance_of(q, dp, p):
    """Eq. 17, ``|Q| / sqrt|dP|``, with ``|dP|`` floored at ``conductance_dp_floor``."""
    return abs(q) / math.sqrt(max(abs(dp), p[P_DP_FLOOR]))


@njit
def ehpv_output(t, x, u, p, y) -> None:
    """Outputs: Q_out (eq. 16), K_v (eq. 17), P_p, y_mp, dK_vAB/dt, P_c, y_p."""
    q_out, q_ab = output_flow(x, u, p)
    dp = u[U_PA] - u[U_PB]
    y[Y_FLOW] = q_out
    y[Y_KV] = conductance_of(q_out, dp, p)
    y[Y_PP] = x[X_PP]
    y[Y_YMP] = x[X_YMP]
    y[Y_KV_RATE] = kv_main_slope(p, x[X_YMP], dp) * x[X_VMP]
    y[Y_PC] = x[X_PC]
    y[Y_YP] = x[X_YP]


def _regimes(outputs: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray]) -> np.ndarray:
    """Direction (sign of P_A - P_B) x motion (sign of dK_v/dt, steady below 5 %/s of rated K_v)."""
    rate = np.asarray(outputs["conductance_rate"], dtype=float)
    dp = np.asarray(inputs["port_a_pressure"], dtype=float) - np.asarray(inputs["port_b_pressure"], dtype=float)
    dp = np.broadcast_to(dp, rate.shape)
    motion = np.ones(rate.shape, dtype=np.int64)  # steady
    motion[rate > STEADY_RATE_FRACTION * RATED_KV] = 0
    motion[rate < -STEADY_RATE_FRACTION * RATED_KV] = 2
    return np.where(dp >= 0.0, motion, 3 + motion)


class EHPV(TableParameters, ValveModel):
    """EHPV full nonlinear model (sec. 3): current and port pressures in, flow and K_v out."""

    name = "ehpv"
    primary_outputs = 4
    title = "Electro-hydraulic poppet valve, full nonlinear model (Opdenbosch et al.)"
    source = "shared/seeds/000_e01824e5404b1ba8.txt"
    inputs = INPUTS
    outputs = OUTPUTS
    states = (
        StateVar("y_mp", "m", "main poppet position", 1.0e-5),
        StateVar("v_mp", "m/s", "main poppet velocity", 1.0e-3),
        StateVar("y_c", "m", "compensating piston position", 1.0e-5),
        StateVar("v_c", "m/s", "compensating piston velocity", 1.0e-3),
        StateVar("y_p", "m", "armature-pilot position", 1.0e-5),
        StateVar("v_p", "m/s", "armature-pilot velocity", 1.0e-3),
        StateVar("P_p", "Pa", "control chamber pressure (P and H)", 1.0e4),
        StateVar("P_c", "Pa", "compensation chamber pressure", 1.0e4),
        StateVar("z", "m", "seal bristle deflection (LuGre)", 1.0e-6),
    )
    scalar_names = SCALARS
    table_names = TABLES
    parameter_names = SCALARS + TABLES
    rhs = ehpv_rhs
    output = ehpv_output
    regimes = REGIMES
    variants = {
        "full": "valve_emulators.valves.ehpv.model:EHPV",
        "reduced": "valve_emulators.valves.ehpv.model:EHPVReduced",
    }
    fail_safe = {"solenoid_current": 0.0}
    rtol = 1.0e-3
    atol_fraction = 1.0
    default_rate_hz = 1000.0
    settle_time = 0.6
    #: values the paper gives no number for (config/ehpv.yaml: "chosen" / "calibrated" to Tables 3-4)
    uncertain = (
        UncertainParameter("modulating_spring_preload", "N", 20.0, 30.0,
                           "sec. 3: F_m,pl is 'manually adjustable'; calibrated so the pilot lifts at 450 mA "
                           "(Table 4)"),
        UncertainParameter("modulating_spring_rate", "N/m", 3.0e4, 5.0e4,
                           "not in the paper; calibrated with k_p / b_p (Table 2's b_p) to the sec. 6 step fits "
                           "(Table 3)"),
        UncertainParameter("bias_spring_preload", "N", 5.0, 20.0,
                           "not in the paper (chosen: holds the poppet on its seat at dP = 0); sec. 4 gives only "
                           "the bias spring rate, 'around 4000 N/m'"),
    )

    def validate(self, values: Mapping[str, Any]) -> None:
        positive = ("area_port_a", "area_port_b", "area_poppet_top", "area_poppet_cavity",
                    "area_piston_top", "area_piston_bottom", "area_pilot_seat",
                    "mass_poppet", "mass_piston", "mass_pilot", "bulk_modulus", "volume_control",
                    "volume_compensation", "poppet_stroke", "pilot_stroke", "piston_compression_max",
                    "laminar_dp_pilot", "laminar_dp_main", "conductance_dp_floor", "friction_bristle_stiffness",
                    "pilot_stick_velocity", "oil_viscosity", "laminar_reference_viscosity")
        for n in positive:
            if not values[n] > 0.0:
                raise ParameterError(f"ehpv parameter {n} must be > 0, got {values[n]}")
        for n in ("kv_ap", "kv_bp", "kv_ca", "kv_cb", "damping_bias", "damping_pilot", "damping_poppet",
                  "damping_tubular", "contact_width", "check_valve_open_dp", "friction_viscous", "pilot_friction",
                  "friction_bristle_damping", "friction_stribeck_velocity", "friction_velocity_smoothing"):
            if values[n] < 0.0:
                raise ParameterError(f"ehpv parameter {n} must be >= 0, got {values[n]}")
        if not 0.0 < values["friction_coulomb_ratio"] <= 1.0:
            raise ParameterError("ehpv friction_coulomb_ratio must be in (0, 1]")
        _check_axis(values, "solenoid_gap")
        _check_axis(values, "solenoid_current")
        if np.asarray(values["solenoid_force"]).size != len(values["solenoid_gap"]) * len(values["solenoid_current"]):
            raise ParameterError("ehpv solenoid_force must have len(solenoid_gap) * len(solenoid_current) values")
        _check_axis(values, "tubular_spring_compression", "tubular_spring_force")
        _check_axis(values, "kvpc_gap", "kvpc")
        _check_axis(values, "kvab_position", "kvab_forward", "kvab_reverse")
        _check_axis(values, "flow_force_position", "flow_force_main")
        _check_axis(values, "flow_force_pilot_gap", "flow_force_pilot")
        _check_axis(values, "friction_pressure", "friction_force")
        for n in ("kvpc", "kvab_forward", "kvab_reverse", "friction_force"):
            if np.any(np.asarray(values[n]) < 0.0):
                raise ParameterError(f"ehpv table {n} must be >= 0")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """The closed valve: P_p at the high port, P_c at the low one, springs at rest.

        The tubular spring carries the piston load ``(P_p - P_c) A_c,up``
        plus the pilot's seating force; the seat carries the main poppet.
        ``settle_time`` of integration then finds the exact rest state (and
        an open one if the current is on).
        """
        p = self.parameter_vector()
        pa, pb = float(u[U_PA]), float(u[U_PB])
        pp, pc = max(pa, pb), min(pa, pb)
        v = self.value
        f_seat_pilot = v("modulating_spring_preload") - v("bias_spring_preload") + (pp - pc) * v("area_pilot_seat")
        comp = 0.0
        for _ in range(20):  # pilot seated on the piston, springs at y_p = y_c = -comp
            f_pin = max(f_seat_pilot - (v("modulating_spring_rate") + v("bias_spring_rate")) * comp, 0.0)
            load = (pp - pc) * v("area_piston_top") + f_pin
            comp = _invert_monotone(lambda d: tubular_spring_force(p, d), load, 0.0, v("piston_compression_max"))
        x = np.zeros(len(self.states))
        x[X_YC] = -comp
        x[X_YP] = -comp
        x[X_PP] = pp
        x[X_PC] = pc
        return x

    def regime_of(self, outputs: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """forward_* for P_A >= P_B, reverse_* otherwise; opening/closing by the sign of
        dK_vAB/dt beyond 5 % of the rated K_v per second, steady in between."""
        return _regimes(outputs, inputs)


def _invert_monotone(f: Any, target: float, lo: float, hi: float) -> float:
    """x in [lo, hi] with f(x) = target for increasing f (bisection; clamps)."""
    if f(lo) >= target:
        return lo
    if f(hi) <= target:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if f(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------
# Reduced model (sec. 6, eqs. 18-19)
# ---------------------------------------------------------------------------
R_SCALARS = (
    "reduced_damping_ratio", "reduced_natural_frequency", "laminar_dp_main", "conductance_dp_floor",
    "area_port_a", "area_port_b", "area_poppet_top", "area_poppet_cavity", "area_piston_top",
    "area_piston_bottom", "bias_spring_preload",
)
R_TABLES = (
    "gain_current_forward", "gain_forward", "gain_current_reverse", "gain_reverse",   # Table 4
    "reduced_dp", "reduced_dp_factor_forward", "reduced_dp_factor_reverse",           # eq. 18 vs eq. 19
    "kvab_position", "kvab_forward", "kvab_reverse",                                   # poppet-position estimate
    "flow_force_position", "flow_force_main",
)
(
    R_ZETA, R_WN, R_DPT_MAIN, R_DP_FLOOR,
    R_AA, R_AB, R_AMPUP, R_AMPLOW, R_ACUP, R_ACLOW, R_FBPL,
) = range(len(R_SCALARS))
N_R_SCALARS = len(R_SCALARS)
(
    RT_I_F, RT_G_F, RT_I_R, RT_G_R,
    RT_DP, RT_DPF_F, RT_DPF_R,
    RT_AB_Y, RT_AB_F, RT_AB_R,
    RT_FF_Y, RT_FF_K,
) = range(len(R_TABLES))
XR_K, XR_KDOT = range(2)


@njit
def _rtab(p, k):
    off = int(p[N_R_SCALARS + 2 * k])
    return p[off: off + int(p[N_R_SCALARS + 2 * k + 1])]


@njit
def reduced_weight(dp, p):
    w = p[R_DPT_MAIN]
    return engagement(dp + w, 2.0 * w)


@njit
def reduced_gain(current, dp, p):
    """Gamma(i, dP, sigma) of eq. 18: Table 4 (eq. 19's Gamma~) times the dP factor.

    sigma = +1 (forward) for dP = P_A - P_B > 0, -1 (reverse) below, blended
    C1 across dP = 0 over the main laminar band. The dP factor is 1 above
    0.4 MPa (sec. 6, Fig. 9); below, the table ``reduced_dp_factor_*``.
    """
    wf = reduced_weight(dp, p)
    adp = abs(dp)
    gf = interp1(_rtab(p, RT_I_F), _rtab(p, RT_G_F), current) * interp1(_rtab(p, RT_DP), _rtab(p, RT_DPF_F), adp)
    gr = interp1(_rtab(p, RT_I_R), _rtab(p, RT_G_R), current) * interp1(_rtab(p, RT_DP), _rtab(p, RT_DPF_R), adp)
    return wf * gf + (1.0 - wf) * gr


@njit
def reduced_rhs(t, x, u, p, dxdt) -> None:
    """Eq. 18: ``K'' = w^2 (Gamma - K) - 2 zeta w K'``."""
    wn = p[R_WN]
    g = reduced_gain(u[U_I], u[U_PA] - u[U_PB], p)
    dxdt[XR_K] = x[XR_KDOT]
    dxdt[XR_KDOT] = wn * wn * (g - x[XR_K]) - 2.0 * p[R_ZETA] * wn * x[XR_KDOT]


@njit
def _inverse_kvab(p, kv, dp):
    """Smallest y_mp with K_vAB(y_mp, sigma) = kv (estimate of the reduced model), m."""
    ys = _rtab(p, RT_AB_Y)
    wf = reduced_weight(dp, p)
    kf = _rtab(p, RT_AB_F)
    kr = _rtab(p, RT_AB_R)
    n = ys.shape[0]
    prev = wf * kf[0] + (1.0 - wf) * kr[0]
    if kv <= prev:
        return ys[0]
    for k in range(1, n):
        cur = wf * kf[k] + (1.0 - wf) * kr[k]
        if cur >= kv:
            if cur > prev:
                return ys[k - 1] + (kv - prev) / (cur - prev) * (ys[k] - ys[k - 1])
            return ys[k]
        prev = cur
    return ys[n - 1]


@njit
def reduced_output(t, x, u, p, y) -> None:
    """Outputs of eq. 18 (K_v, Q = K_v sgn(dP) sqrt|dP| of eq. 1) and static estimates.

    The reduced model has no P_p, y_mp, P_c or y_p: ``poppet_position`` and
    ``pilot_position`` are ``K_vAB^-1(K_v)``, ``compensation_pressure`` is
    the low-side port pressure, ``control_pressure`` is the high-side port
    pressure while closed and the main poppet's static force balance (eqs. 3-6
    at rest, without friction) once open.
    """
    pa = u[U_PA]
    pb = u[U_PB]
    dp = pa - pb
    kv = max(x[XR_K], 0.0)
    q = kv * signed_sqrt(dp, p[R_DPT_MAIN])
    y_mp = _inverse_kvab(p, kv, dp)
    pc = min(pa, pb)
    if y_mp <= _rtab(p, RT_AB_Y)[0] + 1.0e-6:  # closed (within 1 um of the seat)
        pp = max(pa, pb)
    else:
        f_flow = interp1(_rtab(p, RT_FF_Y), _rtab(p, RT_FF_K), y_mp) * abs(dp)
        pp = (pa * p[R_AA] + pb * p[R_AB] - pc * (p[R_AMPLOW] - p[R_ACLOW]) - f_flow - p[R_FBPL]) / (
            p[R_AMPUP] + p[R_ACUP])
        pp = min(max(pp, pc), max(pa, pb))
    y[Y_FLOW] = q
    y[Y_KV] = conductance_of_reduced(q, dp, p)
    y[Y_PP] = pp
    y[Y_YMP] = y_mp
    y[Y_KV_RATE] = x[XR_KDOT]
    y[Y_PC] = pc
    y[Y_YP] = y_mp


@njit
def conductance_of_reduced(q, dp, p):
    return abs(q) / math.sqrt(max(abs(dp), p[R_DP_FLOOR]))


class EHPVReduced(TableParameters, ValveModel):
    """EHPV reduced (Hammerstein) model, eqs. 18-19 with Tables 3 and 4; same signals as :class:`EHPV`."""

    name = "ehpv"
    primary_outputs = 4
    title = "Electro-hydraulic poppet valve, reduced second-order model (Opdenbosch et al. eq. 18)"
    source = "shared/seeds/000_e01824e5404b1ba8.txt"
    inputs = INPUTS
    outputs = OUTPUTS
    states = (
        StateVar("K_v", "m^3/s/sqrt(Pa)", "flow conductance", 1.0e-8),
        StateVar("dK_v", "m^3/s/sqrt(Pa)/s", "rate of the flow conductance", 1.0e-6),
    )
    scalar_names = R_SCALARS
    table_names = R_TABLES
    parameter_names = R_SCALARS + R_TABLES
    rhs = reduced_rhs
    output = reduced_output
    regimes = REGIMES
    variants = EHPV.variants
    fail_safe = {"solenoid_current": 0.0}
    rtol = 1.0e-3
    atol_fraction = 1.0
    #: 200 Hz: 9x the fast pole of Table 3 (144 rad/s = 23 Hz); the stepper's
    #: error control keeps sub-steps where needed. A tick costs ~3 us of Python
    #: overhead, so 1 kHz would cap the real-time factor near 300.
    default_rate_hz = 200.0
    settle_time = 0.3

    def validate(self, values: Mapping[str, Any]) -> None:
        for n in ("reduced_damping_ratio", "reduced_natural_frequency", "laminar_dp_main", "conductance_dp_floor",
                  "area_poppet_top"):
            if not values[n] > 0.0:
                raise ParameterError(f"ehpv parameter {n} must be > 0, got {values[n]}")
        _check_axis(values, "gain_current_forward", "gain_forward")
        _check_axis(values, "gain_current_reverse", "gain_reverse")
        _check_axis(values, "reduced_dp", "reduced_dp_factor_forward", "reduced_dp_factor_reverse")
        _check_axis(values, "kvab_position", "kvab_forward", "kvab_reverse")
        _check_axis(values, "flow_force_position", "flow_force_main")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """The static gain at ``u`` (the rest state of eq. 18)."""
        p = self.parameter_vector()
        return np.array([reduced_gain(float(u[U_I]), float(u[U_PA] - u[U_PB]), p), 0.0])

    def regime_of(self, outputs: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """As :meth:`EHPV.regime_of` (dK_v/dt is the state K_v')."""
        return _regimes(outputs, inputs)
