"""The valves, one package each, found through one entry-point group.

A valve is a package (``valve_emulators/valves/<name>/`` for the shipped
ones, any importable package for a valve of your own) whose ``__init__``
defines a :class:`Valve` named ``VALVE``; beside it, by convention:

``model.py``
    the model class(es) (:class:`valve_emulators.models.base.ValveModel`), the
    equations cited in their docstrings
``validation.py`` (optional)
    the seed paper's experiments and published numbers: ``validate(model)``
    returns the comparison rows ``valve-emulators validate`` prints, and
    ``bench_scenario`` / ``BENCH_WINDOW`` feed ``valve-emulators bench``
``gap.py`` (optional)
    the valve's candidate unmodelled effects (``EFFECTS``), the benchmark's
    excitation (``EXCITATION``), its out-of-catalogue truths (``OUTSIDE``) and
    the regularisation constants a perturbed truth changes (``REGULARISATION``)
``demo.py`` (optional)
    the ``demo`` / ``bench soak`` command script (``SCRIPT``)

and its parameter file, ``config/<name>.yaml`` (or :attr:`Valve.params_file`),
and, for CAN, its frames in a DBC and a mapping. The package is registered in
the entry-point group ``valve_emulators.valves`` (``name = package:VALVE``);
the shipped valves are registered the same way in ``setup.py``, whose node
console scripts (``<name>_node``) are generated from the same list.
docs/adding-a-valve.md walks through a fifth valve.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from ..models.base import ValveModel

#: the entry-point group a valve package registers its :class:`Valve` in
GROUP = "valve_emulators.valves"
#: the valves this distribution ships, in the order commands list them
#: (setup.py registers the same names; a source tree without an install finds them here)
SHIPPED: tuple[str, ...] = ("brake_valve", "servo_valve", "ehpv", "epva")


@dataclass(frozen=True)
class Valve:
    """One valve: its name, its model and the package that holds the rest.

    ``model`` is ``"module:Class"`` of the default model (its variants are the
    class's :attr:`~valve_emulators.models.base.ValveModel.variants`);
    ``package`` the importable package whose ``validation``, ``gap`` and
    ``demo`` modules (each optional) belong to this valve; ``params_file`` the
    shipped parameter file when it is not ``config/<name>.yaml`` of this
    distribution (a valve of your own ships its YAML in its package).
    """

    name: str
    model: str
    package: str
    params_file: str | None = None
    summary: str = ""

    # -- the parts --------------------------------------------------------------------
    def model_class(self) -> type[ValveModel]:
        from ..models import load_class

        return load_class(self.model)

    def part(self, name: str) -> ModuleType | None:
        """The valve's ``<package>.<name>`` module, None if it has none (its own import errors raise)."""
        module = f"{self.package}.{name}"
        try:
            return importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is not None and (module == exc.name or module.startswith(exc.name + ".")):
                return None  # the valve has no such part (or its package is a plain module)
            raise

    def validation(self) -> ModuleType | None:
        return self.part("validation")

    def gap(self) -> ModuleType | None:
        return self.part("gap")

    def gap_attribute(self, attribute: str, default: Any) -> Any:
        """``<package>.gap.<attribute>``, ``default`` where the valve has no gap module or no such name."""
        module = self.gap()
        return getattr(module, attribute, default) if module is not None else default

    def demo_script(self) -> Any:
        """The valve's ``demo`` command script (:class:`valve_emulators.demo.Script`), None if it has none."""
        module = self.part("demo")
        return getattr(module, "SCRIPT", None) if module is not None else None

    def config_path(self) -> Path:
        """The shipped parameter file."""
        if self.params_file:
            return Path(self.params_file)
        from ..params import config_dir

        return config_dir() / f"{self.name}.yaml"

    # -- the node ------------------------------------------------------------------------
    def node_main(self, argv: list[str] | None = None) -> int:
        """Console-script body of the valve's node."""
        from ..nodes.valve_node import main

        return main(self.name, argv)


_cache: dict[str, Valve] | None = None


def _load(entry: importlib.metadata.EntryPoint) -> Valve | None:
    try:
        found = entry.load()
    except Exception as exc:  # a broken third-party valve must not take the shipped ones down
        warnings.warn(f"valve {entry.name!r} ({entry.value}) cannot be loaded: {exc}", stacklevel=3)
        return None
    if not isinstance(found, Valve) or found.name != entry.name:
        warnings.warn(f"entry point {entry.name} = {entry.value} is not a Valve named {entry.name!r}", stacklevel=3)
        return None
    return found


def registered() -> dict[str, Valve]:
    """Every valve: the shipped ones first (in :data:`SHIPPED` order), then the entry-point group's."""
    global _cache
    if _cache is None:
        out: dict[str, Valve] = {}
        for name in SHIPPED:
            out[name] = importlib.import_module(f"{__name__}.{name}").VALVE
        for entry in sorted(importlib.metadata.entry_points(group=GROUP), key=lambda e: e.name):
            if entry.name in out and entry.value == f"{__name__}.{entry.name}:VALVE":
                continue  # a shipped valve, registered by this distribution's setup.py
            valve = _load(entry)
            if valve is None:
                continue
            if valve.name in out:
                warnings.warn(f"valve {valve.name!r} is registered twice ({entry.value}); the first one is used",
                              stacklevel=2)
                continue
            out[valve.name] = valve
        _cache = out
    return _cache


def refresh() -> dict[str, Valve]:
    """Read the entry-point group again (after a distribution was installed into a running process)."""
    global _cache
    _cache = None
    importlib.invalidate_caches()
    return registered()


def register(valve: Valve) -> None:
    """Add (or replace) ``valve`` in this process's registry, without an entry point (tests, notebooks)."""
    global _cache
    _cache = {**registered(), valve.name: valve}


def unregister(name: str) -> None:
    """Remove valve ``name`` from this process's registry (undo :func:`register`)."""
    global _cache
    _cache = {k: v for k, v in registered().items() if k != name}


def names() -> list[str]:
    return list(registered())


def get(name: str) -> Valve:
    """The valve registered as ``name`` (ValueError naming the valid ones)."""
    valves = registered()
    try:
        return valves[name]
    except KeyError:
        raise ValueError(f"unknown valve {name!r}; valid: {', '.join(sorted(valves))}") from None


def gap_attribute(name: str, attribute: str, default: Any) -> Any:
    """Valve ``name``'s ``gap.<attribute>`` (:meth:`Valve.gap_attribute`); ``default`` for an unregistered name."""
    valve = registered().get(name)
    return valve.gap_attribute(attribute, default) if valve is not None else default


__all__ = ["GROUP", "SHIPPED", "Valve", "gap_attribute", "get", "names", "refresh", "register",
           "registered", "unregister"]
