"""The EHPV's part of the gap diagnosis: its candidate effects, benchmark excitation and truths.

Pilot friction and the flow-force gain (Opdenbosch et al., seed 000) as catalogue candidates
(:data:`EFFECTS`; the oil temperature, shared with the servo valve, is in
:mod:`valve_emulators.gap.effects`); the gap benchmark's rig traces (:func:`ehpv_inputs`,
:data:`EXCITATION`), its truth outside the catalogue (:data:`OUTSIDE`) and the regularisation
constants a perturbed truth changes (:data:`REGULARISATION`).
"""

from __future__ import annotations

import math

import numpy as np

from ...gap.effects import EffectParameter, ParameterEffect
from ...gap.excitation import Excitation, rate_limited
from ...models.base import ValveModel


def _rig_lag(x: np.ndarray, tau: float, dt: float) -> np.ndarray:
    a = math.exp(-dt / tau)
    out = np.empty_like(x)
    y = x[0]
    for k, v in enumerate(x):
        y = a * y + (1.0 - a) * v
        out[k] = y
    return out


def ehpv_inputs(model: ValveModel, kind: str, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """EHPV rig traces (Opdenbosch et al. sec. 6): forward and reverse flow, current steps/ramps or sines/chirps.

    Four blocks of 2 s, alternately forward (P_A high) and reverse (P_B
    high), the low port at atmosphere. As in the paper's step rig the
    supply (forward 2.0-2.5 MPa, reverse 1.5-1.8 MPa while the valve is
    closed) feeds the valve through a fixed restriction, so the drop falls as
    the valve opens: ``dP = dP_0 / (1 + (K_v / K_s)^2)``, ``K_s`` sized so that
    a forward 1.0-1.1 A step ends at 1.1-1.5 MPa and a reverse 1.15-1.5 A one
    at 0.2-0.4 MPa (the paper's 994/1092 and 1147/1503 mA steps); ``K_v`` is
    Table 4's gain through Table 3's dominant 28 ms lag (the recorded port
    pressures are inputs: the valve replayed sees them as measured). Each
    block starts closed for 0.25 s while the pressures swap (smoothed over
    0.1 s). Current: training = staircases of steps in 0.6-1.5 A (some
    back to 0), then a ramp 0.3 -> 1.5 -> 0.3 A; held-out = a sine (0.5-3 Hz)
    then a chirp (0.3-8 Hz) of 0.25-0.45 A about 0.85-1.1 A; slew 40 A/s.
    """
    from .validation import MPA, supply_conductance, table4_gain

    atm = 101325.0
    block_s = 2.0
    n_blocks = 4
    nb = int(round(block_s * rate_hz))
    n = nb * n_blocks
    cur = np.zeros(n)
    pa = np.full(n, atm)
    pb = np.full(n, atm)
    dp0 = np.zeros(n)
    ks = np.ones(n)
    sig = np.ones(n)
    first = 1 if rng.uniform() < 0.5 else -1
    closed = int(0.25 * rate_hz)
    for b in range(n_blocks):
        sigma = first if b % 2 == 0 else -first
        k0, k1 = b * nb, (b + 1) * nb
        if sigma > 0:
            d0 = rng.uniform(2.0, 2.5) * MPA
            ks[k0:k1] = supply_conductance(rng.uniform(1.0, 1.1), d0, rng.uniform(1.1, 1.5) * MPA, 1)
        else:
            d0 = rng.uniform(1.5, 1.8) * MPA
            ks[k0:k1] = supply_conductance(rng.uniform(1.15, 1.5), d0, rng.uniform(0.2, 0.4) * MPA, -1)
        dp0[k0:k1] = d0
        sig[k0:k1] = sigma
        s0, s1 = k0 + closed, k1 - int(0.1 * rate_hz)
        m = s1 - s0
        tt = np.arange(m) / rate_hz
        u = np.zeros(m)
        if kind == "train":
            k = 0
            while k < int(0.65 * m):
                hold = int(rng.uniform(0.15, 0.35) * rate_hz)
                u[k:k + hold] = rng.uniform(0.6, 1.5)
                k += hold
                if rng.uniform() < 0.3:
                    off = int(0.1 * rate_hz)
                    u[k:k + off] = 0.0
                    k += off
            r0 = max(k, int(0.65 * m))
            mid = (r0 + m) // 2
            u[r0:mid] = np.linspace(0.3, 1.5, mid - r0)
            u[mid:] = np.linspace(1.5, 0.3, m - mid)
        else:
            centre, amp = rng.uniform(0.85, 1.1), rng.uniform(0.25, 0.45)
            h = m // 2
            f = rng.uniform(0.5, 3.0)
            u[:h] = centre + amp * np.minimum(tt[:h] / 0.2, 1.0) * np.sin(2 * np.pi * f * tt[:h])
            tc = tt[h:] - tt[h]
            span = max(tc[-1], 1e-9)
            u[h:] = centre + amp * np.sin(2 * np.pi * (0.3 * tc + (8.0 - 0.3) * tc ** 2 / (2 * span)))
        cur[s0:s1] = u
    cur = np.clip(rate_limited(cur, 40.0, 1.0 / rate_hz), 0.0, 1.6)
    kv = _rig_lag(np.where(sig > 0, table4_gain(cur, 1), table4_gain(cur, -1)), 1.0 / 36.0, 1.0 / rate_hz)
    dp = dp0 / (1.0 + (kv / ks) ** 2)
    high = atm + dp
    pa = np.where(sig > 0, high, atm)
    pb = np.where(sig > 0, atm, high)
    w = int(0.1 * rate_hz)
    ker = np.ones(w) / w
    pa = np.convolve(np.concatenate([np.full(w, pa[0]), pa, np.full(w, pa[-1])]), ker, "same")[w:-w]
    pb = np.convolve(np.concatenate([np.full(w, pb[0]), pb, np.full(w, pb[-1])]), ker, "same")[w:-w]
    u = np.tile(model.default_inputs(), (n, 1))
    names = model.input_names()
    u[:, names.index("solenoid_current")] = cur
    u[:, names.index("port_a_pressure")] = pa
    u[:, names.index("port_b_pressure")] = pb
    return u


class PilotFriction(ParameterEffect):
    """Coulomb friction on the EHPV's pilot (armature) stage, neglected in the paper's pilot model.

    The EHPV's ``pilot_friction`` (0 as shipped): breakaway = sliding force on
    the armature-pilot of eq. 7 (Karnopp stick band,
    :func:`valve_emulators.physics.friction.karnopp_stiction`). A stuck
    pilot holds the main stage: a current-to-flow hysteresis of about
    ``2 F / (k_p + k_b)`` of pilot travel (0.1 mm per 2 N).
    """

    id = "pilot_friction"
    title = "pilot stage friction"
    family = "friction"
    source = "Opdenbosch et al. (seed 000), Table 1: 'the friction in the pilot stage is negligible'"
    parameters = (EffectParameter("force", "N", "Coulomb friction force on the pilot", 0.05, 20.0, log=True,
                                  truth=(0.5, 5.0)),)
    targets = {"force": ("pilot_friction", "set")}


class FlowForce(ParameterEffect):
    """Flow (Bernoulli jet) force on the poppets off the model's tables by a factor."""

    id = "flow_force"
    title = "flow-force gain error"
    family = "flow"
    source = "Opdenbosch et al. (seed 000): flow forces f_flow from the Fig. 7 characterisation"
    parameters = (EffectParameter("factor", "-", "true flow force / modelled flow force", 0.2, 3.0, log=True,
                                  truth=(0.4, 2.0), neutral=1.0),)
    requires_parameters = ("flow_force_main",)
    optional_targets = {"factor": (("flow_force_main", "scale"), ("flow_force_pilot", "scale"))}


# effects outside the catalogue: the gap benchmark's honesty check (``--outside``)
class ReverseConductanceError(ParameterEffect):
    """EHPV: the reverse main-stage conductance K_vAB(y, sigma = -1) of Fig. 6 low by 10-20 %.

    Not in the catalogue: the benchmark's out-of-catalogue truth for the
    EHPV (the paper's Fig. 6 curves are "extrapolation of measured steady
    state data"). It acts only in reverse flow, which no catalogue effect
    singles out.
    """

    id = "reverse_conductance_error"
    title = "reverse main-stage conductance error (not in the catalogue)"
    family = "flow"
    source = "benchmark (Opdenbosch et al. Fig. 6, reverse K_vAB)"
    parameters = (EffectParameter("factor", "-", "true / modelled reverse K_vAB", 0.5, 1.2,
                                  truth=(0.8, 0.9), neutral=1.0),)
    targets = {"factor": ("kvab_reverse", "scale")}
    regimes = ("reverse_opening", "reverse_steady", "reverse_closing")


#: the valve's catalogue candidates (after the generic ones), in the order the report lists them
EFFECTS = (PilotFriction(), FlowForce())
#: the gap benchmark's truths outside the catalogue
OUTSIDE = (ReverseConductanceError(),)
#: regularisation constants a perturbed truth changes: ``{name: (low factor, high factor)}`` on the
#: shipped value (log-uniform); sources: the ``# chosen: regularisation`` comments of the config
REGULARISATION: dict[str, tuple[float, float]] = {
    "contact_width": (1.0 / 3.0, 3.0),
    "seat_stiffness": (1.0 / 3.0, 3.0),
    "stop_stiffness": (1.0 / 3.0, 3.0),
    "pilot_contact_stiffness": (1.0 / 3.0, 3.0),
    "laminar_dp_pilot": (1.0 / 3.0, 3.0),
    "laminar_dp_main": (1.0 / 3.0, 3.0),
    "conductance_dp_floor": (1.0 / 3.0, 3.0),
    "check_valve_open_dp": (1.0 / 3.0, 3.0),
    "friction_velocity_smoothing": (1.0 / 3.0, 3.0),
    "friction_bristle_stiffness": (1.0 / 3.0, 3.0),  # LuGre presliding: a smoothing of the stick
}

# the output flow measured (sec. 6: an orifice-type flowmeter); the port pressures are recorded
# inputs. The pilot (control chamber) pressure, also recorded in sec. 6, is not scored: the
# model's P_p at pilot lift-off moves by ~0.5 % of its range with the stepper's sub-step
# sequence (P_p atol 10 kPa), five times the benchmark's noise. A current amplifier and a
# flowmeter are faster than a pedal robot
EXCITATION = Excitation("solenoid_current", 0.0, (0.3, 1.5), 8.0, (0.15, 0.35), rate_limit=40.0,
                        sine_hz=(0.5, 3.0), chirp_hz=(0.3, 8.0), measured=("flow",),
                        inputs=ehpv_inputs,
                        truth={"input_delay": {"delay": (0.005, 0.03)}, "input_lag": {"tau": (0.005, 0.04)}})
