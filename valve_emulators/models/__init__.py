"""Valve models, found by name (like python-can's interface registry).

Adding a valve touches only its module, its ``config/<name>.yaml`` and one
line here; nodes, ``simulate``, ``bench`` and ``gap`` look it up by name.
"""

from __future__ import annotations

import importlib
from typing import Any

from ..params import ParameterFile
from .base import Signal, StateVar, ValveModel

#: valve name -> "module:Class"
VALVES: dict[str, str] = {
    "brake_valve": "valve_emulators.models.brake_valve:BrakeValve",
    "servo_valve": "valve_emulators.models.servo_valve:ServoValve",
    "ehpv": "valve_emulators.models.ehpv:EHPV",
    "epva": "valve_emulators.models.epva:EPVA",
}


def load_class(target: str) -> type[ValveModel]:
    """The class a registry line names (``"package.module:Class"``), imported."""
    module, _, cls = target.partition(":")
    return getattr(importlib.import_module(module), cls)


def model_class(name: str, variant: str | None = None) -> type[ValveModel]:
    """The model class registered as ``name`` (ValueError naming the valid ones).

    ``variant`` selects one of the class's :attr:`ValveModel.variants`
    (e.g. the EHPV's ``full`` or ``reduced`` model); None is the default.
    """
    try:
        target = VALVES[name]
    except KeyError:
        raise ValueError(f"unknown valve {name!r}; valid: {', '.join(sorted(VALVES))}") from None
    cls = load_class(target)
    if variant is None or variant == "" or (not cls.variants and variant == "default"):
        return cls
    if variant not in cls.variants:
        valid = ", ".join(sorted(cls.variants)) or "default"
        raise ValueError(f"valve {name!r} has no model variant {variant!r}; valid: {valid}")
    return load_class(cls.variants[variant])


def create(name: str, variant: str | None = None, **kwargs: Any) -> ValveModel:
    """Instantiate the model registered as ``name`` (optionally a variant).

    Without ``variant``, a ``params_file`` that sets ``model`` selects it (as
    it does for the node given that file).
    """
    if variant is None and kwargs.get("params_file") is not None:
        setting = ParameterFile.load(kwargs["params_file"]).node.get("model")
        variant = setting.value if setting is not None else None
    return model_class(name, variant)(**kwargs)


__all__ = ["VALVES", "Signal", "StateVar", "ValveModel", "create", "load_class", "model_class"]
