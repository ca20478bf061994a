"""The one interface every valve model implements.

A model is plain numpy/numba: named input, output and state signals (SI,
pressures absolute Pa), a parameter set loaded from ``config/<name>.yaml``,
and two compiled functions with fixed signatures::

    rhs(t, x, u, p, dxdt)   # dx/dt of the stiff ODE, written into dxdt
    output(t, x, u, p, y)   # every output signal, written into y

``x``, ``u``, ``p`` are float64 vectors ordered as ``states``, ``inputs`` and
``parameter_names``. The stepper, the ROS node, ``simulate``, ``bench`` and
``gap`` only ever use this interface; none of them special-cases a valve.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..params import Parameter, ParameterError, ParameterFile, check_numeric, config_dir, merge


@dataclass(frozen=True)
class Signal:
    """A named input or output (topic name, SI unit).

    ``difference``: the signal is a signed difference of two quantities
    (``p2 - p1``), not an absolute level; a pressure difference goes out as
    ``std_msgs/Float64``, never as ``sensor_msgs/FluidPressure`` (which holds
    an absolute pressure), see :func:`valve_emulators.nodes.messages.message_type`.
    """

    name: str
    unit: str
    description: str
    default: float = 0.0
    minimum: float = -np.inf  # inputs outside [minimum, maximum] are rejected
    maximum: float = np.inf
    difference: bool = False


@dataclass(frozen=True)
class UncertainParameter:
    """A nominal parameter whose shipped value the paper does not pin down.

    The gap diagnosis calibrates these (bounded least squares on training
    data) before it looks for missing physics, so a gap that is only a wrong
    nominal value is reported as parameter error, not as an effect.
    ``lower``/``upper`` bound the fit in the parameter's SI unit (``log``:
    searched on a log scale); ``source`` says why the value is uncertain
    (the paper's words or the config's reason).
    """

    name: str
    unit: str
    lower: float
    upper: float
    source: str
    log: bool = False

    def describe(self) -> dict:
        return {"name": self.name, "unit": self.unit, "bounds": [self.lower, self.upper], "log": self.log,
                "source": self.source}


@dataclass(frozen=True)
class StateVar:
    """One state of the ODE; ``scale`` is its typical magnitude (sets atol)."""

    name: str
    unit: str
    description: str
    scale: float


def shipped_params_path(name: str) -> Path:
    """The shipped parameter file of valve ``name``.

    Its :class:`~valve_emulators.valves.Valve`'s ``params_file``, else ``config/<name>.yaml``.
    """
    from ..valves import registered

    valve = registered().get(name)
    return valve.config_path() if valve is not None else config_dir() / f"{name}.yaml"


class ValveModel:
    """Base class: signals, parameters and the compiled right-hand side.

    Subclasses set the class attributes and implement :meth:`initial_guess`.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    source: ClassVar[str]  # the seed paper
    inputs: ClassVar[tuple[Signal, ...]]
    outputs: ClassVar[tuple[Signal, ...]]
    states: ClassVar[tuple[StateVar, ...]]
    parameter_names: ClassVar[tuple[str, ...]]
    rhs: ClassVar[Any]
    output: ClassVar[Any]
    #: how many leading ``outputs`` form the valve's interface (published at
    #: ``publish_rate_hz``); the rest are internal signals (published at
    #: ``internal_publish_rate_hz``). None: all of them.
    primary_outputs: ClassVar[int | None] = None
    regimes: ClassVar[tuple[str, ...]] = ("all",)
    #: the inputs a controller commands (the gap diagnosis delays / lags these
    #: as "the command"); empty: the first input. The others are boundary
    #: conditions (supply, port pressures).
    command_inputs: ClassVar[tuple[str, ...]] = ()
    #: alternative models of the same valve selectable by name in the same node
    #: (e.g. ``{"full": "...:EHPV", "reduced": "...:EHPVReduced"}``); the
    #: registered class is the default variant.
    variants: ClassVar[Mapping[str, str]] = {}
    #: input values the watchdog falls back to (others keep their last value)
    fail_safe: ClassVar[Mapping[str, float]] = {}
    #: stepper settings: relative tolerance, largest sub-step (0: the tick)
    rtol: ClassVar[float] = 1e-5
    atol_fraction: ClassVar[float] = 1e-6  # atol_i = atol_fraction * scale_i
    max_substep: ClassVar[float] = 0.0
    default_rate_hz: ClassVar[float] = 1000.0
    #: overrides that remove this package's regularisations (the paper's
    #: equations as printed), for benchmarks and the regularisation tests
    literal: ClassVar[Mapping[str, float]] = {}
    #: simulated seconds at constant inputs to reach the rest state
    settle_time: ClassVar[float] = 0.5
    #: nominal parameters the paper leaves uncertain (calibrated by the gap
    #: diagnosis before it fits missing physics); none of them is a parameter a
    #: catalogue effect sets, so calibration cannot absorb an effect by name
    uncertain: ClassVar[tuple[UncertainParameter, ...]] = ()
    #: which parameters the gap diagnosis calibrates by default (``Diagnosis(calibration_set="auto")``):
    #: ``"declared"`` (only ``uncertain``) or ``"prior"`` (every physical parameter, each with a prior around
    #: its nominal value); a valve sets it from the perturbed benchmark (docs/gap.md, "Which calibration")
    calibration_set: ClassVar[str] = "declared"

    def __init__(
        self,
        overrides: Mapping[str, Any] | None = None,
        *,
        config: str | Path | None = None,
        params_file: str | Path | None = None,
    ) -> None:
        path = Path(config) if config else shipped_params_path(self.name)
        shipped = ParameterFile.load(path)
        params = shipped.model
        missing = [n for n in self.parameter_names if n not in params]
        if missing:
            raise ParameterError(f"{path}: missing model parameters {missing}")
        #: the node settings of ``params_file`` (checked; ``simulate`` takes its ``rate_hz``)
        self.file_settings: dict[str, Parameter] = {}
        if params_file is not None:
            extra = ParameterFile.load(params_file)
            params = merge(params, extra.model, what=self.name)
            self.file_settings = extra.node
        if overrides:
            params = merge(params, dict(overrides), what=self.name)
        self.node_defaults: dict[str, Parameter] = shipped.node
        self.parameters: dict[str, Parameter] = params
        self._vector = self._pack(params)
        self._rest_cache: dict[bytes, np.ndarray] = {}

    # -- parameters ------------------------------------------------------

    @property
    def node_rate_hz(self) -> float:
        """The node's default tick rate: ``rate_hz`` of the shipped parameter file, else :attr:`default_rate_hz`."""
        nd = self.node_defaults
        return float(nd["rate_hz"].value) if "rate_hz" in nd else float(self.default_rate_hz)

    def _pack(self, params: Mapping[str, Parameter]) -> np.ndarray:
        values = {n: check_numeric(n, params[n].value, params[n].origin) for n in self.parameter_names}
        try:
            self.validate(values)
        except ParameterError as exc:  # name where the values it names came from
            text = str(exc)
            origins = sorted({params[n].origin for n in params if params[n].origin
                              and "[overridden]" in params[n].source and re.search(rf"\b{n}\b", text)})
            if origins:
                raise ParameterError(f"{', '.join(origins)}: {text}") from None
            raise
        return np.array([values[n] for n in self.parameter_names], dtype=np.float64)

    def validate(self, values: Mapping[str, float]) -> None:
        """Raise :class:`ParameterError` for physically impossible values."""

    def parameter_vector(self) -> np.ndarray:
        """Packed parameters in ``parameter_names`` order (a copy)."""
        return self._vector.copy()

    def with_parameters(self, overrides: Mapping[str, Any]) -> ValveModel:
        """A new model of the same valve with some parameters changed."""
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__)
        clone.parameters = merge(self.parameters, dict(overrides), what=self.name)
        clone._vector = clone._pack(clone.parameters)
        clone._rest_cache = {}
        return clone

    def value(self, name: str) -> float:
        return float(self._vector[self.parameter_names.index(name)])

    # -- signals -----------------------------------------------------------
    @classmethod
    def input_names(cls) -> list[str]:
        return [s.name for s in cls.inputs]

    @classmethod
    def output_names(cls) -> list[str]:
        return [s.name for s in cls.outputs]

    @classmethod
    def state_names(cls) -> list[str]:
        return [s.name for s in cls.states]

    @classmethod
    def default_inputs(cls) -> np.ndarray:
        return np.array([s.default for s in cls.inputs], dtype=np.float64)

    @classmethod
    def fail_safe_inputs(cls, current: Sequence[float]) -> np.ndarray:
        u = np.array(current, dtype=np.float64)
        for i, sig in enumerate(cls.inputs):
            if sig.name in cls.fail_safe:
                u[i] = cls.fail_safe[sig.name]
        return u

    @classmethod
    def check_input(cls, name: str, value: float) -> str | None:
        """Reason to reject ``value`` for input ``name``, or None if usable."""
        sig = next((s for s in cls.inputs if s.name == name), None)
        if sig is None:
            return f"unknown input {name!r}"
        if not np.isfinite(value):
            return f"{name} is not finite ({value!r})"
        if value < sig.minimum or value > sig.maximum:
            return f"{name}={value:g} {sig.unit} outside [{sig.minimum:g}, {sig.maximum:g}]"
        return None

    @classmethod
    def first_refused_input(cls, name: str, values: np.ndarray) -> int | None:
        """Index of the first value :meth:`check_input` refuses for input ``name``, or None: one numpy pass.

        The same rule as :meth:`check_input` (finite and within ``[minimum,
        maximum]``) over a whole column; the reason is ``check_input`` of that value.
        """
        sig = next((s for s in cls.inputs if s.name == name), None)
        values = np.asarray(values, dtype=np.float64)
        if sig is None:
            return 0 if len(values) else None
        bad = ~np.isfinite(values) | (values < sig.minimum) | (values > sig.maximum)
        return int(np.argmax(bad)) if bad.any() else None

    def state_scales(self) -> np.ndarray:
        return np.array([s.scale for s in self.states], dtype=np.float64)

    # -- initial state -------------------------------------------------------
    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """First estimate of the rest state for inputs ``u`` (before settling)."""
        raise NotImplementedError

    def rest_state(self, u: np.ndarray | None = None) -> np.ndarray:
        """State after ``settle_time`` at constant inputs ``u`` (default: the defaults) from the guess.

        The stepper layer settles it (:func:`valve_emulators.stepper.settle`);
        kept here once per input vector.
        """
        from ..stepper.fixed_rate import settle

        u = self.default_inputs() if u is None else np.asarray(u, dtype=np.float64)
        key = u.tobytes()
        if key not in self._rest_cache:
            self._rest_cache[key] = settle(self, u)
        return self._rest_cache[key].copy()

    # -- operating regimes (used by the gap diagnosis) ------------------------
    def regime_of(self, outputs: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Index into :attr:`regimes` for every sample of a simulated trace."""
        n = len(next(iter(outputs.values())))
        return np.zeros(n, dtype=np.int64)
