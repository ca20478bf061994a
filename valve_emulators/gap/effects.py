"""The catalogue of candidate unmodelled effects.

An :class:`Effect` is one physical explanation of a sim-to-real gap, written
as a parametrised augmentation of the model. It knows

* its parameters (:class:`EffectParameter`: unit, bounds, physical meaning,
  and the range the benchmark draws true values from),
* whether it applies to a model (keyed by the model's *parameter* or *signal*
  names, so an effect for a valve that is not written yet becomes active the
  day its model declares those names), and
* how it augments the model, at up to three places: the inputs before the
  model (:meth:`Effect.transform_inputs`, :meth:`Effect.input_events`), the
  model itself (:meth:`Effect.augment_model`: changed or extra physics through
  model parameters or a model variant) and the outputs after it
  (:meth:`Effect.transform_outputs`).

Effects that only transform outputs need no new simulation while they are
fitted; the fitting engine uses that. Adding an effect is one subclass (and,
if it should be a default candidate, one entry in :data:`GENERIC` or in its
valve's ``gap.EFFECTS``, ``valve_emulators/valves/<valve>/gap.py``); nothing
else changes::

    class ExhaustRestriction(ParameterEffect):
        id = "exhaust_restriction"
        title = "restricted exhaust port (muffler)"
        family = "flow"
        source = "user"
        parameters = (EffectParameter("coefficient", "-", "exhaust discharge coefficient",
                                      0.1, 1.0, truth=(0.3, 0.6)),)
        targets = {"coefficient": ("exhaust_flow_coefficient", "set")}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..jit import njit
from ..models.base import ValveModel
from ..params import merge
from .signatures import find_lattice


@dataclass(frozen=True)
class EffectParameter:
    """One fitted parameter of an effect.

    ``lower``/``upper`` bound the fit; ``truth`` is the realistic range the
    benchmark draws a true value from (magnitudes; ``signed`` draws a random
    sign). With ``relative`` = "range" the numbers are fractions of the
    measured output's range (a sensor offset of 1 % of full scale), resolved
    per data set.
    """

    name: str
    unit: str
    meaning: str
    lower: float
    upper: float
    log: bool = False
    truth: tuple[float, float] | None = None
    signed: bool = False
    relative: str = ""  # "" | "range"
    neutral: float = 0.0  # the value that switches the effect off
    #: a parameter of the measurement, not of the effect (the benchmark does not draw it)
    nuisance: bool = False

    def describe(self) -> dict:
        d = {"name": self.name, "unit": self.unit, "meaning": self.meaning,
             "bounds": [self.lower, self.upper], "log": self.log}
        if self.relative:
            d["relative_to"] = f"measured output {self.relative}"
        if self.truth is not None and not self.nuisance:
            d["benchmark_range"] = list(self.truth) + (["+/-"] if self.signed else [])
        if self.nuisance:
            d["nuisance"] = True
        return d


@dataclass
class EffectContext:
    """What an effect may look at while it augments one recording's replay."""

    model: ValveModel
    rate_hz: float
    inputs: np.ndarray  # (n, n_in) the recording's tick-grid inputs (before any transform)
    t0: float
    ranges: Mapping[str, float]  # measured output -> range (max - min)
    references: Mapping[str, float]  # output -> value at the model's rest (a gauge zero)
    signals: Sequence[str]  # measured outputs
    noise: Mapping[str, float] = field(default_factory=dict)  # measured output -> noise floor

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


class Effect:
    """Base class of every candidate effect (see the module docstring)."""

    id: ClassVar[str] = ""
    title: ClassVar[str] = ""
    #: physical family (the honest fallback when an effect outside the
    #: catalogue resembles one inside it): actuation, sensor, friction,
    #: leakage, supply, thermal, magnetic, geometry, flow
    family: ClassVar[str] = ""
    #: where the effect is named (seed paper section, or "generic")
    source: ClassVar[str] = "generic"
    parameters: ClassVar[tuple[EffectParameter, ...]] = ()
    #: False for effects whose fit objective has steps (quantisation): a grid
    #: search instead of a gradient fit
    smooth: ClassVar[bool] = True
    #: how long (s) the effect's own memory lasts: a window warmed up for this
    #: long from the baseline's state forgets the wrong start. None = the
    #: model's settle_time; math.inf = simulate from the trace start
    memory_s: ClassVar[float | None] = None
    #: application order among the output transforms of a pair
    order: ClassVar[int] = 50
    #: model parameters / inputs / outputs the effect needs (any one of a
    #: tuple-of-tuples entry suffices; see :meth:`applies_to`)
    requires_parameters: ClassVar[tuple[str, ...]] = ()
    requires_inputs: ClassVar[tuple[str, ...]] = ()
    requires_outputs: ClassVar[tuple[str, ...]] = ()
    #: where it applies is a sensor on one measured output (``signal``)
    per_output: ClassVar[bool] = False
    #: finite-difference step (in the normalised parameter space) of the
    #: uncertainty estimate of a rough (``smooth = False``) effect
    fd_step: ClassVar[float] = 0.03

    def __init__(self, signal: str | None = None) -> None:
        self.signal = signal

    # -- identity ---------------------------------------------------------------
    @property
    def label(self) -> str:
        return f"{self.id}[{self.signal}]" if self.signal else self.id

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.signal!r})" if self.signal else f"{type(self).__name__}()"

    def describe(self) -> dict:
        return {"id": self.id, "title": self.title, "family": self.family, "source": self.source,
                "augments": self.augments(), "parameters": [p.describe() for p in self.parameters],
                "requires": {"parameters": list(self.requires_parameters), "inputs": list(self.requires_inputs),
                             "outputs": list(self.requires_outputs)}}

    def augments(self) -> str:
        """'inputs', 'model' and/or 'outputs': which hooks this effect overrides."""
        parts = []
        cls = type(self)
        if cls.transform_inputs is not Effect.transform_inputs or cls.input_events is not Effect.input_events:
            parts.append("inputs")
        if cls.augment_model is not Effect.augment_model:
            parts.append("model")
        if cls.transform_outputs is not Effect.transform_outputs:
            parts.append("outputs")
        return "+".join(parts)

    # -- applicability ------------------------------------------------------------
    def applies_to(self, model: ValveModel) -> str | None:
        """None if the effect can augment ``model``, else the reason it cannot."""
        names = set(model.parameters) | _variant_parameters(model)
        missing = [p for p in self.requires_parameters if p not in names]
        if missing:
            return f"{model.name} has no parameter {', '.join(missing)}"
        missing = [s for s in self.requires_inputs if s not in model.input_names()]
        if missing:
            return f"{model.name} has no input {', '.join(missing)}"
        missing = [s for s in self.requires_outputs if s not in model.output_names()]
        if missing:
            return f"{model.name} has no output {', '.join(missing)}"
        if self.per_output and self.signal is not None and self.signal not in model.output_names():
            return f"{model.name} has no output {self.signal}"
        return None

    def for_signals(self, signals: Sequence[str]) -> list[Effect]:
        """Instances bound to each measured output (sensor effects), else [self]."""
        if not self.per_output or self.signal is not None:
            return [self]
        return [type(self)(signal=s) for s in signals]

    # -- bounds -------------------------------------------------------------------
    def bounds(self, ctx: EffectContext | None = None) -> list[tuple[float, float, bool]]:
        """``(lower, upper, log)`` per parameter in physical units for this data."""
        out = []
        for p in self.parameters:
            scale = self._relative_scale(p, ctx)
            out.append((p.lower * scale, p.upper * scale, p.log))
        return out

    def truth_range(self, ctx: EffectContext | None = None) -> list[tuple[float, float, bool, bool]]:
        """``(low, high, log, signed)`` of the benchmark's true values."""
        out = []
        for p in self.parameters:
            scale = self._relative_scale(p, ctx)
            lo, hi = p.truth if p.truth is not None else (p.lower, p.upper)
            out.append((lo * scale, hi * scale, p.log, p.signed))
        return out

    def _relative_scale(self, p: EffectParameter, ctx: EffectContext | None) -> float:
        if p.relative == "range":
            if ctx is None or self.signal is None:
                raise ValueError(f"{self.label}: parameter {p.name} is relative to the output range; need data")
            return float(ctx.ranges[self.signal])
        return 1.0

    def neutral(self) -> dict[str, float]:
        return {p.name: p.neutral for p in self.parameters}

    def data_starts(self, measured: Mapping[str, np.ndarray], ctx: EffectContext) -> list[dict[str, float]]:
        """Starting values read off the measured data (default: none)."""
        return []

    def expected_noise(self, values: Mapping[str, float], outputs: np.ndarray,
                       ctx: EffectContext) -> dict[str, np.ndarray] | None:
        """Per-tick noise variance of the readings this effect predicts, if it changes it.

        Default None: the data's noise floor. A quantiser after the noise
        turns part of the noise into flips between two steps.
        """
        return None

    # -- augmentation hooks (identity by default) --------------------------------
    def needs_simulation(self, ctx: EffectContext) -> bool:
        """True if the effect changes what the model sees (inputs or physics)."""
        return self.augments() not in ("outputs", "")

    def augment_model(self, model: ValveModel, values: Mapping[str, float]) -> ValveModel:
        """The model with this effect's physics (default: unchanged)."""
        return model

    def transform_inputs(self, values: Mapping[str, float], inputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        """Tick-grid inputs as the valve really sees them (default: unchanged)."""
        return inputs

    def input_events(self, values: Mapping[str, float], inputs: np.ndarray,
                     ctx: EffectContext) -> tuple[np.ndarray, np.ndarray] | None:
        """Sub-tick input events replacing the grid rows (default: None)."""
        return None

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        """Model outputs as the sensors report them (default: unchanged)."""
        return outputs


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def _variant_classes(model: ValveModel) -> list[type[ValveModel]]:
    from ..models import load_class

    out = []
    for target in type(model).variants.values():
        try:
            cls = load_class(target)
        except (ImportError, AttributeError):  # pragma: no cover - a broken registry line
            continue
        if cls is not type(model):
            out.append(cls)
    return out


def _variant_parameters(model: ValveModel) -> set[str]:
    names: set[str] = set()
    for cls in _variant_classes(model):
        names |= set(cls.parameter_names)
    return names


def with_model_parameters(model: ValveModel, overrides: Mapping[str, Any]) -> ValveModel:
    """``model`` with ``overrides``; switches to the model variant that reads them.

    A parameter only a variant reads (the brake valve's ``reservoir_volume``
    is read by its ``finite_reservoir`` variant) selects that variant, keeping
    every other parameter value of ``model``.
    """
    cls = type(model)
    if all(k in cls.parameter_names for k in overrides):
        return model.with_parameters(overrides)
    for vcls in _variant_classes(model):
        if all(k in vcls.parameter_names for k in overrides) and set(cls.parameter_names) <= set(vcls.parameter_names):
            clone = object.__new__(vcls)
            clone.__dict__.update(model.__dict__)
            clone.parameters = merge(model.parameters, dict(overrides), what=model.name)
            clone._vector = clone._pack(clone.parameters)
            clone._rest_cache = {}
            return clone
    unknown = [k for k in overrides if k not in cls.parameter_names]
    raise ValueError(f"{model.name}: no model variant reads {', '.join(unknown)}")


def command_input(model: ValveModel) -> str:
    """The valve's (first) command signal: its first input (pedal, coil current, ...)."""
    return command_inputs(model)[0]


def command_inputs(model: ValveModel) -> tuple[str, ...]:
    """The inputs a controller commands: the model's ``command_inputs``, else its first input.

    The EPVA's two solenoid commands come from the same controller and are
    delayed / lagged together; the supply and port pressures are boundary
    conditions, not commands.
    """
    return tuple(getattr(type(model), "command_inputs", ()) or (model.inputs[0].name,))


def _clip_to_signal(model: ValveModel, name: str, values: np.ndarray) -> np.ndarray:
    sig = next(s for s in model.inputs if s.name == name)
    return np.clip(values, sig.minimum, sig.maximum)


@njit
def _first_order_zoh_mean(u: np.ndarray, a: float, gain_mean: float, y0: float) -> np.ndarray:  # pragma: no cover
    """Tick means of a first-order lag driven by held (ZOH) samples ``u``.

    ``y[k+1] = a y[k] + (1 - a) u[k]``; the mean over tick k is
    ``u[k] + (y[k] - u[k]) gain_mean`` with ``gain_mean = tau / dt (1 - a)``.
    """
    n = u.shape[0]
    out = np.empty(n)
    y = y0
    for k in range(n):
        out[k] = u[k] + (y - u[k]) * gain_mean
        y = a * y + (1.0 - a) * u[k]
    return out


@njit
def _first_order_linear(x: np.ndarray, a: float, b0: float, b1: float) -> np.ndarray:  # pragma: no cover - compiled
    """First-order lag of a piecewise-linear signal sampled at the ticks (exact)."""
    n = x.shape[0]
    out = np.empty(n)
    y = x[0]
    out[0] = y
    for k in range(1, n):
        y = a * y + b0 * x[k] + b1 * x[k - 1]
        out[k] = y
    return out


def first_order_lag_outputs(x: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Exact first-order lag ``tau`` of ``x`` (linear between ticks), started at rest."""
    if tau <= 0.0:
        return x.copy()
    a = math.exp(-dt / tau)
    r = tau / dt * (1.0 - a)
    b0 = 1.0 - r
    b1 = r - a
    return _first_order_linear(np.ascontiguousarray(x, dtype=np.float64), a, b0, b1)


def shift_outputs(y: np.ndarray, delay: float, dt: float) -> np.ndarray:
    """``y(t - delay)`` on the tick grid (linear interpolation; held before the start)."""
    if delay <= 0.0:
        return y.copy()
    n = y.shape[0]
    pos = np.arange(n) - delay / dt
    k = np.floor(pos).astype(np.int64)
    w = pos - k
    k0 = np.clip(k, 0, n - 1)
    k1 = np.clip(k + 1, 0, n - 1)
    if y.ndim > 1:
        w = w[:, None]
    out = (1.0 - w) * y[k0] + w * y[k1]
    out[pos <= 0.0] = y[0]
    return out


# ---------------------------------------------------------------------------
# generic effects: actuation
# ---------------------------------------------------------------------------
class InputDelay(Effect):
    """Dead time between the command and the valve (bus latency, actuator dead time).

    The command inputs (the model's ``command_inputs``, else its first
    input, or ``inputs``) reach the valve ``delay`` later. Applied exactly with sub-tick input events; when
    every other input is constant over the trace, delaying the command equals
    delaying every input, which for a time-invariant model (every model here:
    the right-hand sides do not read ``t``) and a trace that starts at rest is
    the same as delaying every output: the fit then shifts the baseline's
    outputs and needs no simulation.
    """

    id = "input_delay"
    title = "command dead time"
    family = "actuation"
    parameters = (EffectParameter("delay", "s", "time from the command to the valve", 1.0e-4, 0.15, log=True,
                                  truth=(0.01, 0.06)),)
    order = 10

    def __init__(self, signal: str | None = None, inputs: Sequence[str] | None = None, *,
                 exact: bool = False) -> None:
        super().__init__(signal)
        self.inputs = tuple(inputs) if inputs else None
        self.exact = exact  # always delay the inputs themselves (the benchmark's truth)

    def _delayed(self, model: ValveModel) -> list[int]:
        names = self.inputs or command_inputs(model)
        return [model.input_names().index(n) for n in names]

    def _shortcut(self, ctx: EffectContext) -> bool:
        if self.exact:
            return False
        others = [j for j in range(ctx.inputs.shape[1]) if j not in self._delayed(ctx.model)]
        return all(np.ptp(ctx.inputs[:, j]) == 0.0 for j in others)

    def needs_simulation(self, ctx: EffectContext) -> bool:
        return not self._shortcut(ctx)

    def input_events(self, values: Mapping[str, float], inputs: np.ndarray,
                     ctx: EffectContext) -> tuple[np.ndarray, np.ndarray] | None:
        if self._shortcut(ctx):
            return None
        d = float(values["delay"])
        n = inputs.shape[0]
        grid = ctx.t0 + np.arange(n) * ctx.dt
        delayed = self._delayed(ctx.model)
        times = np.unique(np.concatenate([grid[1:], grid + d]))
        times = times[(times > ctx.t0) & (times <= grid[-1])]
        k_now = np.clip(np.searchsorted(grid, times + 1e-9 * ctx.dt, side="right") - 1, 0, n - 1)
        k_old = np.searchsorted(grid, times - d + 1e-9 * ctx.dt, side="right") - 1
        rows = inputs[k_now].copy()
        for j in delayed:
            rows[:, j] = inputs[np.clip(k_old, 0, n - 1), j]
        return times, rows

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        if not self._shortcut(ctx):
            return outputs
        return shift_outputs(outputs, float(values["delay"]), ctx.dt)


class InputLag(Effect):
    """First-order lag of the command (coil inductance, actuator/pedal-robot dynamics).

    The command inputs (as for :class:`InputDelay`) reach the valve through ``1 / (tau s + 1)``: each
    tick the valve sees the mean of the lagged signal over the tick.
    """

    id = "input_lag"
    title = "first-order lag of the command (coil / actuator)"
    family = "actuation"
    parameters = (EffectParameter("tau", "s", "time constant of the command's first-order lag", 1.0e-4, 0.3,
                                  log=True, truth=(0.01, 0.08)),)

    def __init__(self, signal: str | None = None, inputs: Sequence[str] | None = None) -> None:
        super().__init__(signal)
        self.inputs = tuple(inputs) if inputs else None

    def transform_inputs(self, values: Mapping[str, float], inputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        tau = float(values["tau"])
        if tau <= 0.0:
            return inputs
        out = inputs.copy()
        a = math.exp(-ctx.dt / tau)
        gain_mean = tau / ctx.dt * (1.0 - a)
        for name in self.inputs or command_inputs(ctx.model):
            j = ctx.model.input_names().index(name)
            col = np.ascontiguousarray(inputs[:, j])
            out[:, j] = _clip_to_signal(ctx.model, name, _first_order_zoh_mean(col, a, gain_mean, col[0]))
        return out


# ---------------------------------------------------------------------------
# generic effects: sensors (one measured output each)
# ---------------------------------------------------------------------------
class _SensorEffect(Effect):
    family = "sensor"
    per_output = True

    def _column(self, ctx: EffectContext) -> int:
        return ctx.model.output_names().index(self.signal)


class SensorLag(_SensorEffect):
    """First-order lag of a sensor (transducer dynamics, an anti-alias or CAN filter)."""

    id = "sensor_lag"
    title = "first-order lag of the sensor"
    parameters = (EffectParameter("tau", "s", "sensor time constant", 5.0e-5, 0.3, log=True,
                                  truth=(0.005, 0.05)),)
    order = 20

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        out = outputs.copy()
        j = self._column(ctx)
        out[:, j] = first_order_lag_outputs(outputs[:, j], float(values["tau"]), ctx.dt)
        return out


class SensorOffset(_SensorEffect):
    """Zero offset of a sensor (calibration, a gauge/absolute mix-up of a few kPa)."""

    id = "sensor_offset"
    title = "sensor zero offset"
    parameters = (EffectParameter("offset", "output unit", "added to the reading", -0.1, 0.1,
                                  truth=(0.005, 0.03), signed=True, relative="range"),)
    order = 40

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        out = outputs.copy()
        out[:, self._column(ctx)] += float(values["offset"])
        return out


class SensorGain(_SensorEffect):
    """Span (gain) error of a sensor about its zero (the output at the model's rest)."""

    id = "sensor_gain"
    title = "sensor span error"
    parameters = (EffectParameter("gain_error", "-", "relative span error: reading = zero + (1 + k)(true - zero)",
                                  -0.2, 0.2, truth=(0.01, 0.06), signed=True),)
    order = 30

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        out = outputs.copy()
        j = self._column(ctx)
        ref = ctx.references[self.signal]
        out[:, j] = ref + (1.0 + float(values["gain_error"])) * (outputs[:, j] - ref)
        return out


class SensorQuantization(_SensorEffect):
    """Resolution of a sensor or its bus signal (ADC / CAN scaling step), lattice at its zero.

    The noise acts before the quantiser (an ADC digitises a noisy voltage),
    so the reading's expected value is a staircase smoothed by the noise:
    ``E[Q(y + n)]``, ``n ~ N(0, s^2)``; the readings' flips between two
    steps near a step edge are noise, not a gap (the hard staircase ``Q(y)``
    would count them as one), and the effect predicts that noise
    (:meth:`expected_noise`). The noise before the quantiser is a nuisance
    parameter: the data's noise floor counts the flips and so overstates it.
    """

    id = "sensor_quantization"
    title = "sensor quantisation step"
    parameters = (
        EffectParameter("step", "output unit", "quantisation step of the reading", 5.0e-4, 5.0e-2,
                        log=True, truth=(1.0 / 150.0, 1.0 / 40.0), relative="range"),
        EffectParameter("noise", "output unit", "noise before the quantiser (standard deviation)", 1.0e-4, 2.0e-2,
                        log=True, relative="range", nuisance=True),
    )
    smooth = False
    order = 90
    fd_step = 1.0e-3  # the objective is a comb in the step

    def data_starts(self, measured: Mapping[str, np.ndarray], ctx: EffectContext) -> list[dict[str, float]]:
        """The lattice of a quantised reading: the smallest step between its distinct values.

        The fit objective is a comb in the step (a step off by half a count
        over ``k`` counts mismatches every reading above ``k``), so a grid
        cannot find it; the data can.
        """
        found = find_lattice(np.asarray(measured.get(self.signal, []), dtype=np.float64))
        if found is None:
            return []  # not a lattice: (almost) every reading distinct
        q = found[0]
        return [{"step": q}]

    def transform_outputs(self, values: Mapping[str, float], outputs: np.ndarray, ctx: EffectContext) -> np.ndarray:
        out = outputs.copy()
        j = self._column(ctx)
        q = float(values["step"])
        if q > 0.0:
            ref = ctx.references[self.signal]
            out[:, j] = ref + q * round_moments((outputs[:, j] - ref) / q, float(values.get("noise", 0.0)) / q)[0]
        return out

    def expected_noise(self, values: Mapping[str, float], outputs: np.ndarray,
                       ctx: EffectContext) -> dict[str, np.ndarray] | None:
        q = float(values["step"])
        if q <= 0.0:
            return None
        ref = ctx.references[self.signal]
        _, var = round_moments((outputs[:, self._column(ctx)] - ref) / q, float(values.get("noise", 0.0)) / q)
        return {self.signal: var * q * q}


def round_moments(s: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of ``round(s + e)``, ``e ~ N(0, sigma^2)``: a quantiser after noise, in steps."""
    s = np.asarray(s, dtype=np.float64)
    m = np.round(s)
    if sigma <= 1e-6:
        return m, np.zeros_like(s)
    if sigma >= 1.0:  # dithered: linear to < 1e-8 steps, Sheppard's variance
        return s.copy(), np.full_like(s, sigma * sigma + 1.0 / 12.0)
    from scipy.special import ndtr

    f = s - m
    mean = np.zeros_like(s)
    second = np.zeros_like(s)
    # P(round(f + e) = k) for k = -K..K, K covering 6 sigma
    big = int(math.ceil(6.0 * sigma)) + 1
    for k in range(-big, big + 1):
        pk = ndtr((k + 0.5 - f) / sigma) - ndtr((k - 0.5 - f) / sigma)
        mean += k * pk
        second += k * k * pk
    return m + mean, np.maximum(second - mean * mean, 0.0)


# ---------------------------------------------------------------------------
# physics through model parameters
# ---------------------------------------------------------------------------
class ParameterEffect(Effect):
    """An effect that is a change of model parameters (extra physics in the model).

    ``targets`` maps each effect parameter to ``(model parameter, how)``:
    ``set`` (the value), ``add`` (added to the shipped value) or ``scale``
    (multiplies the shipped value, element-wise for a table). A target that only a model variant reads
    switches to that variant (:func:`with_model_parameters`). The effect
    applies when the model (or a variant) has every ``requires_parameters``;
    ``optional_targets`` are applied only where the model has them.
    """

    targets: ClassVar[Mapping[str, tuple[str, str]]] = {}
    optional_targets: ClassVar[Mapping[str, Sequence[tuple[str, str]]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.targets and not cls.requires_parameters:
            cls.requires_parameters = tuple(dict.fromkeys(t for t, _ in cls.targets.values()))

    def overrides(self, model: ValveModel, values: Mapping[str, float]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        known = set(model.parameters)
        pairs = [(k, t) for k, t in self.targets.items()]
        for k, opts in self.optional_targets.items():
            pairs += [(k, t) for t in opts if t[0] in known]
        for key, (target, how) in pairs:
            v = float(values[key])
            base = model.parameters[target].value if target in model.parameters else None
            if how == "set":
                out[target] = v
            elif how == "add":
                out[target] = float(base) + v
            elif how == "scale":
                factor = v
                out[target] = [float(b) * factor for b in base] if isinstance(base, list) else float(base) * factor
            else:  # pragma: no cover - a catalogue typo
                raise ValueError(f"{self.id}: unknown target mode {how!r}")
        return out

    def augment_model(self, model: ValveModel, values: Mapping[str, float]) -> ValveModel:
        return with_model_parameters(model, self.overrides(model, values))


# ---------------------------------------------------------------------------
# physics several valves share through their parameter names (each valve's own: valves/<valve>/gap.py)
# ---------------------------------------------------------------------------
class OilTemperature(ParameterEffect):
    """Oil temperature away from the model's: bulk modulus and viscosity change.

    A temperature offset ``dT`` scales the bulk modulus by
    ``exp(-0.005 dT)`` (mineral oil loses about 0.5 %/K of stiffness) and every
    viscosity-proportional parameter by ``exp(-0.035 dT)`` (viscosity halves
    about every 20 K, Walther/Andrade form). Needs ``bulk_modulus``; scales
    ``oil_viscosity`` and the viscous damping coefficients where the model has
    them. The models' parameter values hold at their test oil temperature:

    * EHPV (the seed paper's 42 degC): the viscous friction of Table 2
      (``damping_*``: the armature-pilot's ``b_p`` sets the slow pole of
      Table 3, so the flow's dynamics show the temperature) and the laminar
      transitions of the orifice laws (``oil_viscosity``);
    * servo valve: the pilot inlet orifice and nozzle discharge coefficients
      (``oil_viscosity``, Lichtarowicz's Reynolds law: the pilot pressures and
      so the spool's position and speed) and the armature / spool damping.

    The bulk modulus alone moves neither valve's flow by more than 0.02 % of
    its range (their chambers' compressibility poles are far above the
    flow's bandwidth).
    """

    id = "temperature"
    title = "oil temperature (viscosity, bulk modulus)"
    family = "thermal"
    source = "Opdenbosch et al. (seed 000): 'temperature effects are neglected' (chambers, data at a nominal 42 degC)"
    parameters = (EffectParameter("delta_temperature", "K", "oil temperature above the model's", -30.0, 40.0,
                                  truth=(10.0, 30.0), signed=True),)
    requires_parameters = ("bulk_modulus",)
    VISCOUS = ("oil_viscosity", "damping_pilot", "damping_poppet", "damping_bias", "damping_tubular",
               "armature_damping", "spool_damping")

    def overrides(self, model: ValveModel, values: Mapping[str, float]) -> dict[str, Any]:
        dT = float(values["delta_temperature"])
        out: dict[str, Any] = {"bulk_modulus": float(model.parameters["bulk_modulus"].value) * math.exp(-0.005 * dT)}
        for name in self.VISCOUS:
            if name in model.parameters and name in type(model).parameter_names:
                out[name] = float(model.parameters[name].value) * math.exp(-0.035 * dT)
        return out


#: the candidates for every valve, in the order the report lists them: the generic ones (delays,
#: lags, sensors), then physics shared by several valves through their parameter names; each
#: valve's own follow (its package's ``gap.EFFECTS``, :func:`catalogue`)
GENERIC: tuple[Effect, ...] = (
    InputDelay(), InputLag(),
    SensorLag(), SensorQuantization(), SensorOffset(), SensorGain(),
    OilTemperature(),
)

_built: tuple[object, tuple[Effect, ...]] | None = None


def _catalogue() -> tuple[Effect, ...]:
    """:data:`GENERIC`, then every registered valve's ``gap.EFFECTS`` (registry order; an id once)."""
    global _built
    from ..valves import registered

    valves = registered()
    if _built is None or _built[0] is not valves:
        out = {e.id: e for e in GENERIC}
        for valve in valves.values():
            for effect in valve.gap_attribute("EFFECTS", ()):
                out.setdefault(effect.id, effect)
        _built = (valves, tuple(out.values()))
    return _built[1]


def __getattr__(name: str) -> Any:
    if name == "CATALOGUE":  # the whole catalogue (built on first use: the valves' packages hold their effects)
        return _catalogue()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def catalogue(ids: Sequence[str] | None = None) -> list[Effect]:
    """Catalogue effects by id (all by default); ValueError naming the valid ids."""
    every = _catalogue()
    if ids is None:
        return list(every)
    by_id = {e.id: e for e in every}
    unknown = [i for i in ids if i not in by_id]
    if unknown:
        raise ValueError(f"unknown effect(s) {', '.join(unknown)}; valid: {', '.join(by_id)}")
    return [by_id[i] for i in ids]
