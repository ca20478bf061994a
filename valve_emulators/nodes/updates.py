"""What a valve node's parameter callback decides, without ROS.

A parameter update (``ros2 param set``, ``set_parameters``) is checked here
in full before anything of it is applied: physical parameters through the
model's own loader (:func:`valve_emulators.params.merge`: type, finiteness,
plausible range, then the model's checks), node settings through
:func:`valve_emulators.params.check_setting`, the same functions the params
files, ``--set`` and the rig check use. A refused update raises
:class:`ParameterError` with the reason the node returns
(``successful=False``); nothing of it is applied.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..models import create
from ..models.base import ValveModel
from ..params import NODE_SETTINGS, PHYSICS, Parameter, ParameterError, check_setting

#: settings that a running node can change (the others are read at start)
RUNTIME_SETTINGS = ("rate_hz", "publish_rate_hz", "internal_publish_rate_hz", "input_timeout_s")
#: the node's text parameters read at start only
START_ONLY = ("realtime_priority", "max_catch_up_s", "can_interface", "can_channel", "can_mapping", "can_instance")


def refuse_sim_time(value: Any, where: str) -> None:
    """Raise ParameterError if ``use_sim_time`` is set: the emulators run on the wall clock by design."""
    if value:
        raise ParameterError(f"{where}: use_sim_time is refused: the emulator runs in real time, its "
                             f"model time is wall-clock time (a simulated /clock would desynchronise it from the "
                             f"ECU); for offline runs at any speed use `valve-emulators simulate`")


@dataclass
class UpdatePlan:
    """A checked update: the model to stage (None: unchanged) and the node settings to apply."""

    model: ValveModel | None
    overrides: dict[str, Any]
    variant: str | None
    settings: dict[str, float] = field(default_factory=dict)


class ParameterUpdater:
    """The state a node's parameter callback checks updates against."""

    def __init__(self, valve: str, variant: str | None, overrides: Mapping[str, Any],
                 variants: Iterable[str] = ()) -> None:
        self.valve = valve
        self.variant = variant
        self.overrides = dict(overrides)
        self.variants = sorted(variants)

    def plan(self, changes: Iterable[tuple[str, Any]]) -> UpdatePlan:
        """Check every ``(name, value)`` of one update; raise ParameterError for the first bad one."""
        physics: dict[str, Parameter] = {}
        variant = self.variant
        settings: dict[str, float] = {}
        for name, value in changes:
            where = f"parameter update {name}"
            if name.startswith(PHYSICS + "."):
                pname = name[len(PHYSICS) + 1:]
                if pname not in self.overrides:
                    raise ParameterError(f"{where}: unknown {self.valve} parameter {pname!r}; valid: "
                                         + ", ".join(sorted(self.overrides)))
                if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
                    value = list(value)
                physics[pname] = Parameter(pname, value, origin=where)
            elif name == "model":
                if value not in self.variants:
                    raise ParameterError(f"{where}: model must be one of {self.variants}, got {value!r}")
                variant = value
            elif name in START_ONLY:
                raise ParameterError(f"{where}: {name} is set at start only")
            elif name in NODE_SETTINGS:
                settings[name] = check_setting(name, value, where)
            elif name == "use_sim_time":
                refuse_sim_time(value, where)
            # any other name is ROS's own (the qos_overrides are read-only): not ours to refuse
        model = None
        overrides = self.overrides
        if physics or variant != self.variant:
            overrides = {**self.overrides, **physics}
            model = create(self.valve, variant=variant, overrides=overrides)
            overrides = {k: model.parameters[k].value for k in overrides}  # as checked (floats)
        return UpdatePlan(model, dict(overrides), variant, settings)

    def commit(self, plan: UpdatePlan) -> None:
        """Make a plan the state the next update is checked against."""
        self.overrides = dict(plan.overrides)
        self.variant = plan.variant
