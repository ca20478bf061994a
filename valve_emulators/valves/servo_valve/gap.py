"""The servo valve's part of the gap diagnosis: its candidate effects, benchmark excitation and truths.

Magnetic hysteresis, lap error and line losses (Sadooghi et al., seed 001) as catalogue
candidates (:data:`EFFECTS`; the oil temperature, shared with the EHPV, is in
:mod:`valve_emulators.gap.effects`); the gap benchmark's excitation (:data:`EXCITATION`), its
truth outside the catalogue (:data:`OUTSIDE`) and the regularisation constants a perturbed truth
changes (:data:`REGULARISATION`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ...gap.effects import Effect, EffectContext, EffectParameter, ParameterEffect
from ...gap.excitation import Excitation
from ...jit import njit


@njit
def _play(u: np.ndarray, half_width: float, y0: float) -> np.ndarray:  # pragma: no cover - compiled
    """Play (backlash) operator of half-width ``half_width`` (a hysteron)."""
    n = u.shape[0]
    out = np.empty(n)
    y = y0
    for k in range(n):
        if u[k] > y + half_width:
            y = u[k] - half_width
        elif u[k] < y - half_width:
            y = u[k] + half_width
        out[k] = y
    return out


class MagneticHysteresis(Effect):
    """Torque-motor magnetic hysteresis as a play operator on the coil current.

    The armature's torque follows the current with a hysteresis of
    ``2 half_width`` (a single hysteron, the simplest Preisach model); the
    paper's torque motor (eq. 20) is hysteresis-free.
    """

    id = "magnetic_hysteresis"
    title = "torque-motor magnetic hysteresis"
    family = "magnetic"
    source = "Sadooghi et al. (seed 001): torque motor eqs. 1-20 without hysteresis"
    parameters = (EffectParameter("half_width", "A", "half-width of the current hysteresis loop", 1.0e-5, 5.0e-3,
                                  log=True, truth=(2.0e-4, 1.5e-3)),)
    requires_inputs = ("current",)

    def transform_inputs(self, values: Mapping[str, float], inputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        j = ctx.model.input_names().index("current")
        out = inputs.copy()
        col = np.ascontiguousarray(inputs[:, j])
        out[:, j] = _play(col, float(values["half_width"]), col[0])
        return out


class LapError(ParameterEffect):
    """Spool lap different from the drawing (over-/underlap from manufacture or wear)."""

    id = "lap_error"
    title = "spool lap error"
    family = "geometry"
    source = "Sadooghi et al. (seed 001) eq. 30: the lap as designed"
    parameters = (EffectParameter("delta_lap", "m", "lap minus the model's (+ = more overlap)", -2.0e-5, 2.0e-5,
                                  truth=(2.0e-6, 6.0e-6), signed=True),)
    targets = {"delta_lap": ("lap", "add")}


class LineLosses(ParameterEffect):
    """Pressure loss in the lines between the valve's ports and the load.

    The servo valve's ``line_loss_coefficient`` (0 as shipped): ``dp = k Q_L
    |Q_L|`` in each service line, taken off the metering edges' drops. At the
    rated 5 L/min, k = 1e13 Pa s^2/m^6 is a 0.7 bar loss per line (1.5 m of
    6 mm hose and fittings); the flow loss grows with the opening (largest in
    saturation), unlike a sensor's span error.
    """

    id = "line_losses"
    title = "port line pressure losses"
    family = "flow"
    source = "Sadooghi et al. (seed 001): 'pressure drop due to these elements as well as the friction in pipes'"
    parameters = (EffectParameter("coefficient", "Pa s^2/m^6", "line loss dp = k Q |Q| per service line",
                                  1.0e11, 3.0e14, log=True, truth=(1.0e13, 8.0e13)),)
    targets = {"coefficient": ("line_loss_coefficient", "set")}


# effects outside the catalogue: the gap benchmark's honesty check (``--outside``)
class NullBias(Effect):
    """Servo valve: a torque-motor null bias, the coil current that centres the spool is not 0.

    Not in the catalogue: the benchmark's out-of-catalogue truth for the servo
    valve (magnet or flexure asymmetry; datasheets give +-2-3 % of rated
    current). The flow curve shifts along the current axis: the dead zone is
    no longer centred, the linear zone and saturation shift by as much.
    """

    id = "null_bias"
    title = "torque-motor null bias (not in the catalogue)"
    family = "magnetic"
    source = "benchmark (Sadooghi et al. eq. 20 is symmetric)"
    parameters = (EffectParameter("bias", "A", "current offset that centres the spool", -3.0e-3, 3.0e-3,
                                  truth=(5.0e-4, 1.5e-3), signed=True),)
    requires_inputs = ("current",)
    regimes = ("dead_zone", "linear")

    def transform_inputs(self, values: Mapping[str, float], inputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        j = ctx.model.input_names().index("current")
        out = inputs.copy()
        out[:, j] = inputs[:, j] - float(values["bias"])
        return out


#: the valve's catalogue candidates (after the generic ones), in the order the report lists them
EFFECTS = (MagneticHysteresis(), LapError(), LineLosses())
#: the gap benchmark's truths outside the catalogue
OUTSIDE = (NullBias(),)
#: regularisation constants a perturbed truth changes: ``{name: (low factor, high factor)}`` on the
#: shipped value (log-uniform); sources: the ``# chosen: regularisation`` comments of the config
REGULARISATION: dict[str, tuple[float, float]] = {
    "orifice_dp_transition": (1.0 / 3.0, 3.0),
    "contact_width": (1.0 / 3.0, 3.0),
    "flapper_stop_stiffness": (1.0 / 3.0, 3.0),
    "spool_stop_stiffness": (1.0 / 3.0, 3.0),
}

# +-20 mA spans dead zone, linear zone and saturation (Table 1)
EXCITATION = Excitation("current", 0.0, (-0.03, 0.03), 1.6, (0.04, 0.12), rate_limit=2.0,
                        sine_hz=(3.0, 15.0), chirp_hz=(2.0, 40.0), measured=("load_flow",))
