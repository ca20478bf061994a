"""The rig file: which valves, how many of each, their parameters, the CAN bridge.

::

    rig:
      name: truck_and_excavator
      valves:
        - valve: brake_valve            # registry name
          namespace: /truck/primary     # one node process per entry
          params: brake_valve.yaml      # optional: a params file (relative to the rig file,
                                        #   then to config/); default: the shipped one
          set: {D4: 0.0762}             # optional physics overrides
          rate_hz: 1000.0               # optional node settings (rate_hz, publish_rate_hz, input_timeout_s, model)
      can:                              # optional: the rig's CAN bus
        mapping: can_bridge.yaml        # which instance uses which frames
        interface: auto                 # socketcan if the channel exists, else udp_loopback, else virtual
        channel: vcan0
        path: in_node                   # in_node (default): every valve node of the mapping is its own
                                        #   CAN endpoint (frames straight into the model: the HIL path);
                                        #   bridge: one can_bridge_node between the bus and the valves'
                                        #   ROS topics (valves on other machines, valves without CAN)
      supervisor:
        max_restarts: 3                 # per node within restart_window_s, then it stays down
        restart_window_s: 60.0
        stop_timeout_s: 10.0

``can_bridge:`` (``enabled``, ``mapping``, ``interface``, ``channel`` and
the bridge node's parameters) is ``can:`` with ``path: bridge``.

Everything is checked before anything starts (:func:`load_rig` raises
:class:`RigError` naming the entry and what is valid), including that every
valve's parameter file loads and gives a valid model.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..models import VALVES, create, model_class
from ..models.base import ValveModel
from ..params import (
    PHYSICS,
    Parameter,
    ParameterError,
    ParameterFile,
    check_bridge_setting,
    check_setting,
    config_dir,
    load_yaml,
    read_text,
)

_NAMESPACE = re.compile(r"^(/[A-Za-z][A-Za-z0-9_]*)+$")
_NODE_SETTINGS = ("rate_hz", "publish_rate_hz", "input_timeout_s", "realtime_priority")


class RigError(ValueError):
    """A rig file that cannot be started (the message says where and why)."""


@dataclass
class ValveInstance:
    valve: str
    namespace: str
    params: Path | None = None
    physics: dict[str, float] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def node_name(self) -> str:
        return f"{self.namespace}/{self.valve}"

    @property
    def executable(self) -> str:
        return f"{self.valve}_node"

    def ros_arguments(self) -> list[str]:
        """``--ros-args`` of this instance's node process."""
        args = ["--ros-args", "-r", f"__ns:={self.namespace}"]
        if self.params is not None:
            args += ["--params-file", str(self.params)]
        for key, value in self.settings.items():
            args += ["-p", f"{key}:={_ros_value(value)}"]
        for key, value in self.physics.items():
            args += ["-p", f"{PHYSICS}.{key}:={_ros_value(value)}"]
        return args


CAN_PATHS = ("in_node", "bridge")



def instance_model(inst: ValveInstance) -> tuple[ValveModel, float]:
    """The model and tick rate the node of ``inst`` runs (for the offline replay)."""
    file_params = ParameterFile.load(inst.params) if inst.params else None
    node = dict(file_params.node) if file_params else {}
    variant = inst.settings.get("model", node["model"].value if "model" in node else None)
    model = create(inst.valve, variant=None if variant is None else str(variant), overrides=inst.physics,
                   params_file=inst.params)
    rate = inst.settings.get("rate_hz")
    if rate is None:
        rate = node["rate_hz"].value if "rate_hz" in node else None
    if rate is None:
        rate = model.node_rate_hz
    return model, float(rate)


@dataclass
class BridgeSpec:
    """The rig's CAN bus and how the valves reach it (``path``: in_node or bridge)."""

    enabled: bool = False
    mapping: Path | None = None
    interface: str = "auto"
    channel: str = "vcan0"
    extra: dict[str, Any] = field(default_factory=dict)
    path: str = "bridge"

    def node_arguments(self, namespace: str, interface: str, channel: str) -> list[str]:
        """``-p`` arguments that make the valve node of ``namespace`` its own CAN endpoint (in_node)."""
        args = ["-p", f"can_interface:={interface}", "-p", f"can_channel:={channel}"]
        if self.mapping is not None:
            args += ["-p", f"can_mapping:={self.mapping}"]
        return args + ["-p", f"can_instance:={namespace}"]

    def ros_arguments(self) -> list[str]:
        args = ["--ros-args"]
        if self.mapping is not None:
            args += ["-p", f"mapping_file:={self.mapping}"]
        args += ["-p", f"interface:={self.interface}", "-p", f"channel:={self.channel}"]
        for key, value in self.extra.items():
            value = check_bridge_setting(key, value)  # an integer parameter gets an integer
            args += ["-p", f"{key}:={value}" if type(value) is int else f"{key}:={_ros_value(value)}"]
        return args


@dataclass
class SupervisorSpec:
    max_restarts: int = 3
    restart_window_s: float = 60.0
    stop_timeout_s: float = 10.0


@dataclass
class RigSpec:
    name: str
    path: Path | None
    valves: list[ValveInstance]
    can_bridge: BridgeSpec
    supervisor: SupervisorSpec
    ros_domain_id: int | None = None


def _ros_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(f"'{v}'" if isinstance(v, str) else _ros_value(v) for v in value) + "]"
    return str(value)


def _resolve(name: str, base: Path | None, what: str) -> Path:
    candidates = []
    p = Path(name)
    if p.is_absolute():
        candidates.append(p)
    else:
        if base is not None:
            candidates.append(base / p)
        candidates.append(config_dir() / p)
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise RigError(f"{what}: file {name!r} not found (looked in {', '.join(str(c.parent) for c in candidates)})")


#: supervisor settings: (lower, upper, whole number)
SUPERVISOR_SETTINGS: dict[str, tuple[float, float, bool]] = {
    "max_restarts": (0.0, 1000.0, True),
    "restart_window_s": (0.001, 86400.0, False),
    "stop_timeout_s": (0.001, 600.0, False),
}


def _supervisor_value(name: str, value: Any, where: str) -> float:
    lo, hi, whole = SUPERVISOR_SETTINGS[name]
    kind = "a whole number" if whole else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise RigError(f"{where}: supervisor: {name} must be {kind} in [{lo:g}, {hi:g}], got {value!r}")
    if not lo <= value <= hi or (whole and value != int(value)):
        raise RigError(f"{where}: supervisor: {name} = {value!r} must be {kind} in [{lo:g}, {hi:g}]")
    return float(value)


def parse_rig(doc: Any, path: Path | None = None, lines: dict[tuple[str, ...], int] | None = None) -> RigSpec:
    """Validate a parsed rig document (see the module docstring).

    ``lines`` (from :func:`valve_emulators.params.load_yaml`) adds the line of
    each key to the messages.
    """
    name = str(path) if path else "rig"
    lines = lines or {}

    def at(*keys: Any) -> str:
        line = lines.get(("rig", *map(str, keys)))
        return f"{name}:{line}" if line else name

    where = name
    if not isinstance(doc, dict) or not isinstance(doc.get("rig"), dict):
        raise RigError(f"{where}: expected a top-level 'rig:' mapping")
    rig = doc["rig"]
    unknown = set(rig) - {"name", "valves", "can", "can_bridge", "supervisor", "ros_domain_id"}
    if unknown:
        raise RigError(f"{where}: unknown rig key(s) {sorted(unknown)}; valid: name, valves, can, can_bridge, "
                       "supervisor, ros_domain_id")
    base = path.parent if path else None
    entries = rig.get("valves")
    if not isinstance(entries, list) or not entries:
        raise RigError(f"{where}: 'valves' must be a non-empty list")
    valves: list[ValveInstance] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(entries):
        label = f"{at('valves', i)}: valves[{i}]"
        if not isinstance(entry, dict):
            raise RigError(f"{label}: expected a mapping with 'valve' and 'namespace'")
        bad = set(entry) - {"valve", "namespace", "params", "set", "model", *_NODE_SETTINGS}
        if bad:
            raise RigError(f"{label}: unknown key(s) {sorted(bad)}; valid: valve, namespace, params, set, model, "
                           + ", ".join(_NODE_SETTINGS))
        valve = entry.get("valve")
        if valve not in VALVES:
            raise RigError(f"{label}: unknown valve {valve!r}; valid: {', '.join(sorted(VALVES))}")
        ns = entry.get("namespace")
        if not isinstance(ns, str) or not _NAMESPACE.match(ns):
            raise RigError(f"{label}: namespace {ns!r} must look like /truck/primary")
        inst = ValveInstance(valve, ns)
        if ns in seen:
            raise RigError(f"{label}: namespace {ns} appears twice (valves[{seen[ns]}] is there: two valves in one "
                           "namespace publish and subscribe the same topics, their data would mix)")
        seen[ns] = i
        if entry.get("params") is not None:
            if not isinstance(entry["params"], str):
                raise RigError(f"{label}: 'params' must be a file name, got {entry['params']!r}")
            inst.params = _resolve(entry["params"], base, label)
        overrides = entry.get("set") or {}
        if not isinstance(overrides, dict):
            raise RigError(f"{label}: 'set' must map physical parameter names to numbers")
        physics = {}
        for k, v in overrides.items():
            line = lines.get(("rig", "valves", str(i), "set", str(k)))
            physics[str(k)] = Parameter(str(k), v, origin=f"set.{k}" + (f" (line {line})" if line else ""))
        try:
            for key in _NODE_SETTINGS:
                if key in entry:
                    inst.settings[key] = check_setting(key, entry[key], f"{at('valves', i, key)}: valves[{i}]")
        except ParameterError as exc:
            raise RigError(str(exc)) from None
        variant = entry.get("model")
        if variant is not None:
            if not isinstance(variant, str):
                raise RigError(f"{label}: 'model' must be a variant name, got {variant!r}")
            inst.settings["model"] = variant
        # the node would fail at start-up on any of these: fail here, before anything starts
        try:
            file_params = ParameterFile.load(inst.params) if inst.params else None
            if file_params is not None and "model" in file_params.node and variant is None:
                variant = str(file_params.node["model"].value)
            model_class(valve, variant)
            model = create(valve, variant=variant, overrides=physics, params_file=inst.params)
        except (ParameterError, ValueError) as exc:
            raise RigError(f"{label} ({ns}): {exc}") from None
        inst.physics = {k: model.parameters[k].value for k in physics}
        valves.append(inst)

    if "can" in rig and "can_bridge" in rig:
        raise RigError(f"{where}: give 'can' or 'can_bridge', not both ('can_bridge' is 'can' with path: bridge)")
    key = "can" if "can" in rig else "can_bridge"
    bridge_doc = rig.get(key) or {}
    if not isinstance(bridge_doc, dict):
        raise RigError(f"{where}: '{key}' must be a mapping")
    enabled = bridge_doc.get("enabled", bool(bridge_doc))
    if not isinstance(enabled, bool):
        raise RigError(f"{at(key, 'enabled')}: {key}: enabled must be true or false, got {enabled!r}")
    bridge = BridgeSpec(enabled=enabled)
    bridge.path = str(bridge_doc.get("path", "in_node" if key == "can" else "bridge"))
    if bridge.path not in CAN_PATHS:
        raise RigError(f"{where}: {key}: path must be one of {', '.join(CAN_PATHS)}, got {bridge.path!r}")
    if bridge.enabled:
        bridge.mapping = _resolve(str(bridge_doc.get("mapping", "can_bridge.yaml")), base, f"{where}: {key}")
        bridge.interface = str(bridge_doc.get("interface", "auto"))
        bridge.channel = str(bridge_doc.get("channel", "vcan0"))
        bridge.extra = {k: v for k, v in bridge_doc.items()
                        if k not in ("enabled", "mapping", "interface", "channel", "path")}
        if bridge.path == "in_node" and bridge.extra:
            raise RigError(f"{where}: {key}: {sorted(bridge.extra)} are can_bridge_node parameters; "
                           f"with path: in_node the valve nodes are the CAN endpoints")
        for k, v in bridge.extra.items():
            try:
                check_bridge_setting(str(k), v)
            except ParameterError as exc:
                raise RigError(f"{at(key, k)}: {key}: {exc}") from None

    sup_doc = rig.get("supervisor") or {}
    if not isinstance(sup_doc, dict):
        raise RigError(f"{at('supervisor')}: 'supervisor' must be a mapping")
    unknown = sorted(map(str, set(sup_doc) - set(SUPERVISOR_SETTINGS)))
    if unknown:
        raise RigError(f"{at('supervisor', unknown[0])}: supervisor: unknown key(s) {unknown}; valid: "
                       + ", ".join(SUPERVISOR_SETTINGS))
    defaults = SupervisorSpec()
    values = {k: _supervisor_value(k, sup_doc[k], at("supervisor", k)) if k in sup_doc else getattr(defaults, k)
              for k in SUPERVISOR_SETTINGS}
    sup = SupervisorSpec(max_restarts=int(values["max_restarts"]), restart_window_s=float(values["restart_window_s"]),
                         stop_timeout_s=float(values["stop_timeout_s"]))
    domain = rig.get("ros_domain_id")
    if domain is not None and (isinstance(domain, bool) or not (isinstance(domain, int) and 0 <= domain <= 232)):
        raise RigError(f"{at('ros_domain_id')}: ros_domain_id must be an integer 0-232, got {domain!r}")
    return RigSpec(str(rig.get("name", path.stem if path else "rig")), path, valves, bridge, sup, domain)


def load_rig(path: str | Path) -> RigSpec:
    """Load and validate a rig file; nothing is started."""
    path = Path(path)
    if not path.is_file():
        try:
            path = _resolve(str(path), None, "rig")
        except RigError:
            raise RigError(f"rig file {str(path)!r} not found") from None
    try:
        doc, lines = load_yaml(read_text(path), str(path))
    except ParameterError as exc:
        raise RigError(str(exc)) from None
    return parse_rig(doc, path.resolve(), lines)
