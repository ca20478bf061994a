"""Truths that are not the diagnosed model: perturbed parameters, other regularisations, a finer stepper.

The blind benchmark's default truth is the shipped model plus one effect,
replayed by the same stepper the diagnosis uses: the diagnosis is graded by
the model it diagnoses with (the "inverse crime", Kaipio & Somersalo,
*Statistical and Computational Inverse Problems*, 2005, sec. 1.2: data
simulated with the very model used for the inversion make any method look
better than it is). A measured valve differs from its model in many small
ways at once. A :class:`Perturbation` makes a truth that differs the same way:

* every physical parameter of the valve is drawn independently,
  log-normal around its shipped value, ``value x exp(N(0, sigma))`` (one
  ``sigma`` per case, uniform in :data:`SIGMA`; clipped at 2.5 sigma and to
  the parameter's plausible range, :class:`~valve_emulators.params.Parameter`);
  a table's values move by one factor (its shape is the measurement), a
  table's axis (gap, current, position) does not move;
* the package's regularisation constants (each valve's ``gap.REGULARISATION``: friction
  sharpness, laminar blends, contact widths and stiffnesses, the model's
  ``literal`` overrides) are drawn log-uniformly in their range: they are
  numerical choices of this package, not properties of the valve;
* parameters that are not uncertain properties of one valve stay
  (:data:`FIXED`: constants of nature, reference values, a switch that is off);
  parameters whose shipped value is 0 (an effect switched off) stay 0;
* the truth is stepped :data:`SUBSTEPS` times finer than the node rate
  (inputs held, outputs sampled at the node ticks).

A drawn parameter set the model's own ``validate`` refuses (e.g. an inner
radius above an outer one) is redrawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..models.base import ValveModel
from ..params import ParameterError
from ..valves import gap_attribute

#: range of the per-case log-normal sigma of the physical parameters (issue 12: 5-15 %)
SIGMA = (0.05, 0.15)
#: a factor is clipped at this many sigma
CLIP_SIGMA = 2.5
#: the truth is stepped this many times finer than the node rate (drawn per case, inclusive)
SUBSTEPS = (5, 10)
#: draws of a parameter set before giving up (the model's validate refuses it)
MAX_DRAWS = 20

#: a model's ``literal`` overrides are regularisations too (any valve, registered later or not)
DEFAULT_REGULARISATION_RANGE = (1.0 / 3.0, 3.0)

#: never perturbed: constants of nature and of air, reference values other parameters are
#: defined against, switches whose shipped value means "off", integer counts
FIXED: frozenset[str] = frozenset({
    "atmospheric_pressure", "gas_constant", "heat_capacity_ratio", "critical_pressure_ratio", "speed_of_sound",
    "gas_temperature", "supply_temperature",
    "discharge_reference_viscosity", "laminar_reference_viscosity",  # the viscosity the laminar laws are sized for
    "orifice_reynolds_constant", "nozzle_reynolds_constant",  # Lichtarowicz's constants (literature)
    "relative_permeability",  # any mu_r >> 1 gives the same torque (servo config)
    "coil_turns",  # a count
    "exhaust_flow_coefficient",  # 1 = eq. 3.26 as printed (< 1 is the benchmark's out-of-catalogue truth)
    "latch_valve_solenoid",
    "pilot_supply_pressure", "pilot_drain_pressure",  # the rig's supply settings (known, like the inputs)
    "q2_initial",
})
#: table axes (the coordinates a table is given at) are never scaled
TABLE_AXES: frozenset[str] = frozenset({
    "solenoid_gap", "solenoid_current", "tubular_spring_compression", "kvpc_gap", "kvab_position",
    "flow_force_position", "flow_force_pilot_gap", "friction_pressure",
})


@dataclass
class Perturbation:
    """How a perturbed truth differs from the shipped model (hidden from the diagnosis)."""

    sigma: float
    substeps: int
    factors: dict[str, float] = field(default_factory=dict)  # physical parameter -> value / shipped
    regularisation: dict[str, float] = field(default_factory=dict)  # regularisation constant -> factor

    def overrides(self, model: ValveModel) -> dict[str, Any]:
        """The parameter values of the perturbed truth (model parameter name -> value)."""
        out: dict[str, Any] = {}
        for name, f in {**self.factors, **self.regularisation}.items():
            value = model.parameters[name].value
            out[name] = [float(v) * f for v in value] if isinstance(value, list) else float(value) * f
        return out

    def apply(self, model: ValveModel) -> ValveModel:
        return model.with_parameters(self.overrides(model))

    def describe(self) -> dict[str, Any]:
        spread = [abs(math.log(f)) for f in self.factors.values()]
        return {"sigma": round(self.sigma, 4), "substeps": self.substeps, "n_parameters": len(self.factors),
                "median_abs_log_factor": round(float(np.median(spread)), 4) if spread else 0.0,
                "regularisation": {k: round(v, 4) for k, v in sorted(self.regularisation.items())}}


def regularisation_of(model: ValveModel) -> dict[str, tuple[float, float]]:
    """The regularisation constants of ``model`` that are non-zero, with their factor ranges."""
    table = dict(gap_attribute(model.name, "REGULARISATION", {}))
    for name in type(model).literal:
        table.setdefault(name, DEFAULT_REGULARISATION_RANGE)
    names = type(model).parameter_names
    return {k: r for k, r in table.items() if k in names and _nonzero(model.parameters[k].value)}


def _nonzero(value: Any) -> bool:
    if isinstance(value, list):
        return any(isinstance(v, (int, float)) and v != 0 for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value != 0 and math.isfinite(value)


def physical_parameters(model: ValveModel) -> list[str]:
    """The parameters a perturbed truth draws: numeric, non-zero, not fixed, not a table axis or a regularisation."""
    reg = regularisation_of(model)
    out = []
    for name in type(model).parameter_names:
        if name in FIXED or name in TABLE_AXES or name in reg:
            continue
        value = model.parameters[name].value
        if isinstance(value, list) and not all(isinstance(v, (int, float)) for v in value):
            continue
        if _nonzero(value):
            out.append(name)
    return out


def _within(model: ValveModel, name: str, factor: float) -> float:
    """``factor`` pulled back so that the scaled value stays in the parameter's plausible range."""
    p = model.parameters[name]
    if p.plausible is None or isinstance(p.value, list):
        return factor
    lo, hi = p.plausible
    v = float(p.value)
    scaled = min(max(v * factor, lo), hi)
    return scaled / v


def draw(model: ValveModel, rng: np.random.Generator, *, sigma: tuple[float, float] = SIGMA,
         substeps: tuple[int, int] = SUBSTEPS) -> tuple[Perturbation, ValveModel]:
    """A perturbation of ``model`` and the perturbed model (redrawn while the model refuses it)."""
    names = physical_parameters(model)
    reg = regularisation_of(model)
    last: Exception | None = None
    for _ in range(MAX_DRAWS):
        s = float(rng.uniform(*sigma))
        m = int(rng.integers(substeps[0], substeps[1] + 1))
        z = np.clip(rng.normal(0.0, 1.0, len(names)), -CLIP_SIGMA, CLIP_SIGMA)
        factors = {n: _within(model, n, math.exp(s * float(zi))) for n, zi in zip(names, z)}
        regs = {n: _within(model, n, math.exp(rng.uniform(math.log(lo), math.log(hi)))) for n, (lo, hi) in reg.items()}
        pert = Perturbation(s, m, factors, regs)
        try:
            return pert, pert.apply(model)
        except (ParameterError, ValueError) as exc:
            last = exc
    raise RuntimeError(f"{model.name}: no valid perturbed parameter set in {MAX_DRAWS} draws ({last})")


def finer(inputs: np.ndarray, substeps: int) -> np.ndarray:
    """Tick-grid inputs on a grid ``substeps`` times finer (each row held for ``substeps`` fine ticks)."""
    return np.repeat(np.asarray(inputs, dtype=np.float64), substeps, axis=0)


def at_node_rate(fine_outputs: np.ndarray, substeps: int, n: int) -> np.ndarray:
    """Outputs of a fine replay at the node ticks: row ``k`` = fine row ``k * substeps``."""
    return np.asarray(fine_outputs)[: (n - 1) * substeps + 1: substeps]

