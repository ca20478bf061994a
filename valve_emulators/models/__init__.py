"""Valve models, found by name (like python-can's interface registry).

The valves are packages registered in the entry-point group
``valve_emulators.valves`` (:mod:`valve_emulators.valves`); this module is
the model side of that registry: the model class of a name (and variant).
Nodes, ``simulate``, ``bench`` and ``gap`` look a model up by name here.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Any

from ..params import ParameterFile
from ..valves import get as _valve
from ..valves import names as _names
from .base import Signal, StateVar, ValveModel


class _Models(Mapping[str, str]):
    """valve name -> ``"module:Class"`` of its default model, read from the registry each time."""

    def __getitem__(self, name: str) -> str:
        try:
            return _valve(name).model
        except ValueError:
            raise KeyError(name) from None

    def __iter__(self) -> Iterator[str]:
        return iter(_names())

    def __len__(self) -> int:
        return len(_names())

    def __repr__(self) -> str:
        return repr(dict(self))


#: valve name -> "module:Class" (every registered valve, :mod:`valve_emulators.valves`)
VALVES: Mapping[str, str] = _Models()


def load_class(target: str) -> type[ValveModel]:
    """The class a registry line names (``"package.module:Class"``), imported."""
    module, _, cls = target.partition(":")
    return getattr(importlib.import_module(module), cls)


def model_class(name: str, variant: str | None = None) -> type[ValveModel]:
    """The model class registered as ``name`` (ValueError naming the valid ones).

    ``variant`` selects one of the class's :attr:`ValveModel.variants`
    (e.g. the EHPV's ``full`` or ``reduced`` model); None is the default.
    """
    target = _valve(name).model  # ValueError naming the valid ones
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
