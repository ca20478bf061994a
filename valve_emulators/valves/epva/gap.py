"""The EPVA's part of the gap diagnosis: its candidate effects, benchmark excitation and truths.

Solenoid delay, cylinder heat loss and latch compliance (Ma, Zhu, Schock 2010, seed 002) as
catalogue candidates (:data:`EFFECTS`); the gap benchmark's pulse trains (:func:`epva_inputs`,
:data:`EXCITATION`), its truth outside the catalogue (:data:`OUTSIDE`) and the regularisation
constants a perturbed truth changes (:data:`REGULARISATION`).
"""

from __future__ import annotations

import numpy as np

from ...gap.effects import EffectParameter, ParameterEffect
from ...gap.excitation import Excitation
from ...models.base import ValveModel


def epva_inputs(model: ValveModel, kind: str, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """EPVA pulse trains (Ma, Zhu, Schock Table 1): both solenoids, supply 30-40 psig.

    Four tests back to back, each from rest (5 ms lead-in, 20 ms after):
    training = four Table 1 tests drawn without repetition (period 100/40/24
    ms, duty 30/25 %, solenoid 2 delayed 3/5 ms, supply 30/40 psig; 2 cycles
    at 1200 rpm, 4 above); held-out = four pulse trains with period, duty,
    delay and supply drawn uniformly inside Table 1's ranges (24-100 ms,
    25-30 %, 3-5 ms, 30-40 psig): the same valve, excitations it was not
    fitted on. About 0.6 s each at 2 kHz. Edges on the tick grid (held).
    """
    from . import validation as ev

    tests = []
    if kind == "train":
        for number in rng.permutation(sorted(ev.TABLE1))[:4]:
            ex = ev.Experiment.of(int(number))
            tests.append((ex, 2 if ex.period > 0.05 else 4))
    else:
        for _ in range(4):
            ex = ev.Experiment(0, ev.P_ATM + rng.uniform(30.0, 40.0) * ev.PSI, rng.uniform(0.024, 0.1),
                               rng.uniform(0.25, 0.30), rng.uniform(3.0e-3, 5.0e-3))
            tests.append((ex, 2 if ex.period > 0.05 else 4))
    times: list[float] = []
    rows: list[np.ndarray] = []
    t0 = 0.0
    for ex, cycles in tests:
        et, eu = ev.solenoid_events(ex, cycles, t0=t0 + ev.LEAD_IN)
        times.append(t0)
        rows.append(np.array([0.0, 0.0, ex.supply_pressure]))
        times.extend(et.tolist())
        rows.extend(list(eu))
        t0 += ev.LEAD_IN + cycles * ex.period + 0.02
    t = np.arange(int(round(t0 * rate_hz))) / rate_hz
    idx = np.maximum(np.searchsorted(np.array(times), t + 1e-12, side="right") - 1, 0)
    grid = np.array(rows)[idx]
    u = np.tile(model.default_inputs(), (len(t), 1))
    for j, name in enumerate(("solenoid_1", "solenoid_2", "supply_pressure")):
        u[:, model.input_names().index(name)] = grid[:, j]
    return u


class SolenoidDelay(ParameterEffect):
    """Slower solenoid build-up than the RL model (eddy currents, higher inductance)."""

    id = "solenoid_delay"
    title = "solenoid current build-up delay"
    family = "actuation"
    source = "Ma, Zhu, Schock 2010 (seed 002) eq. 52: the solenoid as an RL circuit"
    parameters = (EffectParameter("inductance_factor", "-", "true / modelled coil inductance", 0.5, 5.0, log=True,
                                  truth=(1.5, 3.0), neutral=1.0),)
    targets = {"inductance_factor": ("coil_inductance", "scale")}


class HeatLoss(ParameterEffect):
    """Heat lost from the actuator cylinder's air while it does work.

    The paper's eq. 18 multiplies the expansion work by a heat-loss factor
    ``alpha_p`` "between 0 and 1" and gives no value; the model chose one.
    This effect fits the real one (1 = adiabatic, smaller = more heat lost).
    """

    id = "heat_loss"
    title = "cylinder heat loss (eq. 18 factor)"
    family = "thermal"
    source = "Ma, Zhu, Schock 2010 (seed 002) eq. 18: heat-loss factor between 0 and 1, value not given"
    parameters = (EffectParameter("heat_loss_factor", "-", "eq. 18 alpha_p of the real cylinder", 0.2, 1.0,
                                  truth=(0.5, 0.8), neutral=0.9),)
    targets = {"heat_loss_factor": ("alpha_p", "set")}


class LatchCompliance(ParameterEffect):
    """Air entrained in the latch oil: a softer hydraulic latch.

    The latch oil's stiffness is eq. 27's exponent ``c`` (bulk modulus
    ``c P``); entrained air lowers it by a factor.
    """

    id = "latch_compliance"
    title = "latch compliance (air in the oil)"
    family = "compliance"
    source = "Ma, Zhu, Schock 2010 (seed 002) eq. 27: latch oil P V^c = const, c 'large enough'"
    parameters = (EffectParameter("stiffness_factor", "-", "effective / modelled oil stiffness (eq. 27 c)", 0.02, 1.0,
                                  log=True, truth=(0.05, 0.5), neutral=1.0),)
    targets = {"stiffness_factor": ("oil_exponent", "scale")}


# effects outside the catalogue: the gap benchmark's honesty check (``--outside``)
class InletRestriction(ParameterEffect):
    """EPVA: a restricted supply path (clogged filter, long line): inlet C_d 40-60 % of the model's.

    Not in the catalogue: the benchmark's out-of-catalogue truth for the
    EPVA. It slows the charge only.
    """

    id = "inlet_restriction"
    title = "restricted supply inlet (not in the catalogue)"
    family = "flow"
    source = "benchmark (Ma, Zhu, Schock eq. 18 C_din)"
    parameters = (EffectParameter("factor", "-", "true / modelled inlet discharge coefficient", 0.2, 1.0,
                                  truth=(0.4, 0.6), neutral=1.0),)
    targets = {"factor": ("cd_inlet", "scale")}
    #: a slower charge gives a lower, later lift: the residual is in the charge and in the
    #: dwell and discharge that follow it (not in the seating)
    regimes = ("charging", "dwell", "discharge")


#: the valve's catalogue candidates (after the generic ones), in the order the report lists them
EFFECTS = (SolenoidDelay(), HeatLoss(), LatchCompliance())
#: the gap benchmark's truths outside the catalogue
OUTSIDE = (InletRestriction(),)
#: regularisation constants a perturbed truth changes: ``{name: (low factor, high factor)}`` on the
#: shipped value (log-uniform); sources: the ``# chosen: regularisation`` comments of the config
REGULARISATION: dict[str, tuple[float, float]] = {
    "contact_width": (1.0 / 3.0, 3.0),
    "gas_dp_transition": (1.0 / 3.0, 3.0),
    "oil_dp_transition": (1.0 / 3.0, 3.0),
    "check_valve_dp": (1.0 / 3.0, 3.0),
    "inlet_area_width": (1.0 / 3.0, 3.0),
    "damper_blend_width": (1.0 / 3.0, 3.0),
    "clamp_current": (1.0 / 3.0, 3.0),
    "spool_switch_width": (1.0 / 3.0, 3.0),
    "seat_stiffness": (1.0 / 3.0, 3.0),
    "port_stop_stiffness": (1.0 / 3.0, 3.0),
    "spool_stop_stiffness": (1.0 / 3.0, 3.0),
}

# lift measured (Figs. 8-13); an engine controller's command latency and driver slew are sub-ms,
# a lift sensor (LVDT / laser) has a bandwidth of a few kHz
EXCITATION = Excitation("solenoid_1", 0.0, (0.0, 1.0), 0.6, (0.01, 0.04), binary=True, measured=("valve_lift",),
                        inputs=epva_inputs,
                        truth={"input_delay": {"delay": (5.0e-4, 3.0e-3)}, "input_lag": {"tau": (2.0e-4, 1.5e-3)},
                               "sensor_lag": {"tau": (1.0e-4, 1.0e-3)}})
