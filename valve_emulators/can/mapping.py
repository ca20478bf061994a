"""``config/can_bridge.yaml``: which valve instance uses which frames.

The file has three parts (see the shipped file for a commented example)::

    dbc: valve_emulators.dbc        # relative to this file
    defaults:                       # for every instance (each may override)
      command_timeout_s: 0.1
      output_timeout_s: 0.5
      e2e: {profile: j1850}
    valves:                         # one entry per valve type
      brake_valve:
        command: BrakeValveCommand  # DBC frame, ECU -> valve
        status: BrakeValveStatus    # DBC frame (or a list of frames), valve -> ECU
        fail_safe: {pedal_travel: 0.0}
    instances:                      # one entry per valve node
      - {namespace: /front_axle, valve: brake_valve, id_offset: 0}
      - {namespace: /rear_axle, valve: brake_valve, id_offset: 2}

``id_offset`` is added to every frame ID of the instance; a mapping
``{command: 0x100, status: 1}`` offsets the frames differently (J1939:
command destination address, status source address). An instance may set
``command_timeout_s``, ``output_timeout_s``, ``status_cycle_s`` (instead of
the DBC's cycle time) and ``e2e`` (one mapping for both frames, or
``{command: {...}, status: {...}}``). Adding a valve is a DBC entry plus a
``valves:`` entry; adding an instance is one ``instances:`` line.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools.j1939
import yaml

from ..params import config_dir
from .dbc import (
    FLAG_SIGNALS,
    DbcError,
    SignalSpec,
    cycle_time_s,
    is_j1939,
    j1939_describe,
    j1939_frame_id,
    load_database,
    message_by_name,
    value_signals,
)
from .e2e import E2EConfigError, E2EProfile, ProfileSettings, make_profile

MAPPING_NAME = "can_bridge.yaml"
STANDARD_MAX = 0x7FF
EXTENDED_MAX = 0x1FFFFFFF
_INSTANCE_KEYS = {"namespace", "valve", "id_offset", "command_timeout_s", "output_timeout_s", "status_cycle_s",
                  "command_cycle_s", "e2e"}
_VALVE_KEYS = {"command", "status", "fail_safe", "e2e", "bench"}
_DEFAULT_KEYS = {"command_timeout_s", "output_timeout_s", "e2e"}


class MappingError(ValueError):
    """The mapping file is unusable (the message names the entry)."""


#: the period an ECU emulator sends a frame without a cycle at
DEFAULT_SEND_PERIOD_S = 0.01


@dataclass
class FrameConfig:
    """One frame of one instance: DBC message, actual ID, E2E profile, signals."""

    message: Any
    frame_id: int
    is_extended: bool
    profile: E2EProfile
    signals: list[SignalSpec]
    cycle_s: float | None

    @property
    def name(self) -> str:
        return self.message.name

    @property
    def send_period_s(self) -> float:
        """The period a sender of this frame keeps: its cycle (DBC ``GenMsgCycleTime`` or the mapping's), else
        10 ms (a command frame without a cycle is sent when it changes; an emulated ECU still repeats it)."""
        return self.cycle_s or DEFAULT_SEND_PERIOD_S

    @property
    def label(self) -> str:
        return f"0x{self.frame_id:08X}" if self.is_extended else f"0x{self.frame_id:03X}"


@dataclass
class InstanceConfig:
    """One valve instance (a valve node in ``namespace``) on the bus."""

    namespace: str
    valve: str
    command: FrameConfig
    statuses: list[FrameConfig]
    fail_safe: dict[str, float]
    command_timeout_s: float
    output_timeout_s: float
    bench: dict[str, Any] = field(default_factory=dict)

    def topic(self, name: str) -> str:
        return f"{self.namespace.rstrip('/')}/{name}"

    @property
    def command_topics(self) -> list[str]:
        return [s.topic for s in self.command.signals]

    @property
    def status_topics(self) -> list[str]:
        return [s.topic for f in self.statuses for s in f.signals]


@dataclass
class BridgeConfig:
    path: Path | None
    dbc_path: Path
    db: Any
    instances: list[InstanceConfig]
    valves: dict[str, dict[str, Any]]

    def instance(self, namespace: str) -> InstanceConfig:
        ns = normalise_namespace(namespace)
        for inst in self.instances:
            if inst.namespace == ns:
                return inst
        raise MappingError(f"no instance {ns!r}; instances: {', '.join(i.namespace for i in self.instances)}")

    def select(self, namespaces: list[str] | None) -> BridgeConfig:
        """The same configuration with only the given instances."""
        if not namespaces:
            return self
        chosen = [self.instance(ns) for ns in namespaces]
        return BridgeConfig(self.path, self.dbc_path, self.db, chosen, self.valves)


def further_instance_offset(instance: InstanceConfig, k: int) -> int | dict[str, int]:
    """The ``id_offset`` of the ``k``-th further instance of ``instance``'s valve on its frames.

    J1939 frames (``VFrameFormat J1939PG``): the valve's own address moves
    by ``k``, the command's destination and the status's source address,
    packed by :func:`~.dbc.j1939_frame_id` (cantools.j1939); 11-bit frames:
    the next ``k``-th pair of IDs (``2 * k``).
    """
    cmd = instance.command.message
    if not is_j1939(cmd):
        return 2 * k
    status = instance.statuses[0].message
    da = cantools.j1939.frame_id_unpack(cmd.frame_id).pdu_specific
    sa = cantools.j1939.frame_id_unpack(status.frame_id).source_address
    try:
        return {"command": j1939_frame_id(cmd.frame_id, destination=da + k) - cmd.frame_id,
                "status": j1939_frame_id(status.frame_id, source=sa + k) - status.frame_id}
    except DbcError as exc:
        raise MappingError(f"{instance.namespace}: no J1939 address for instance {k} more: {exc}") from exc


def default_mapping_path() -> Path:
    return config_dir() / MAPPING_NAME


def normalise_namespace(ns: str) -> str:
    """``"front_axle/"`` -> ``"/front_axle"`` (ValueError for an invalid ROS name)."""
    text = str(ns).strip().strip("/")
    parts = text.split("/") if text else []
    for part in parts:
        if not part or not (part[0].isalpha() or part[0] == "_") or not all(c.isalnum() or c == "_" for c in part):
            raise MappingError(f"invalid ROS namespace {ns!r}")
    return "/" + "/".join(parts)


def _positive(where: str, key: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MappingError(f"{where}: {key} must be a number of seconds, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise MappingError(f"{where}: {key} must be > 0, got {value!r}")
    return v


def _offsets(where: str, value: Any) -> tuple[int, int]:
    if value is None:
        return 0, 0
    if isinstance(value, Mapping):
        unknown = set(value) - {"command", "status"}
        if unknown:
            raise MappingError(f"{where}: id_offset keys must be command/status, got {sorted(unknown)}")
        return int(value.get("command", 0)), int(value.get("status", 0))
    if isinstance(value, bool) or not isinstance(value, int):
        raise MappingError(f"{where}: id_offset must be an integer or {{command: .., status: ..}}, got {value!r}")
    return value, value


def _e2e_for(where: str, base: ProfileSettings, *layers: Any) -> tuple[ProfileSettings, ProfileSettings]:
    """(command, status) settings from the defaults, the valve and the instance."""
    cmd, st = base, base
    for layer in layers:
        if not layer:
            continue
        if not isinstance(layer, Mapping):
            raise MappingError(f"{where}: e2e must be a mapping, got {layer!r}")
        try:
            if set(layer) <= {"command", "status"}:
                cmd = cmd.merged(layer.get("command"))
                st = st.merged(layer.get("status"))
            else:
                cmd, st = cmd.merged(layer), st.merged(layer)
        except (E2EConfigError, TypeError) as exc:
            raise MappingError(f"{where}: e2e: {exc}") from exc
    return cmd, st


def _frame(db: Any, where: str, name: str, offset: int, settings: ProfileSettings,
           reserved_extra: tuple[str, ...], cycle_override: float | None) -> FrameConfig:
    try:
        message = message_by_name(db, name)
    except DbcError as exc:
        raise MappingError(f"{where}: {exc}") from exc
    try:
        profile = make_profile(message, settings)
    except E2EConfigError as exc:
        raise MappingError(f"{where}: {exc}") from exc
    reserved = (profile.counter_signal, profile.crc_signal) + reserved_extra
    try:
        signals = value_signals(message, reserved)
    except DbcError as exc:
        raise MappingError(f"{where}: {exc}") from exc
    frame_id = message.frame_id + offset
    limit = EXTENDED_MAX if message.is_extended_frame else STANDARD_MAX
    if not 0 <= frame_id <= limit:
        raise MappingError(f"{where}: {name} at offset {offset} has ID 0x{frame_id:X}, outside "
                           f"{'29' if message.is_extended_frame else '11'}-bit IDs")
    if offset and is_j1939(message) and _j1939_group(frame_id) != _j1939_group(message.frame_id):
        raise MappingError(f"{where}: {name} at offset 0x{offset:X} is another J1939 parameter group "
                           f"({j1939_describe(frame_id)} instead of {j1939_describe(message.frame_id)}): "
                           f"offset only the destination address byte (PDU1) or the source address byte")
    return FrameConfig(message, frame_id, message.is_extended_frame, profile, signals,
                       cycle_override or cycle_time_s(message))


def _j1939_group(frame_id: int) -> tuple[int, int]:
    """(priority, PGN) of a J1939 frame ID: what an address offset must leave alone."""
    return cantools.j1939.frame_id_unpack(frame_id).priority, cantools.j1939.pgn_from_frame_id(frame_id)


def parse(data: Mapping[str, Any], *, path: Path | None = None, dbc_path: str | Path | None = None) -> BridgeConfig:
    """Build and check a :class:`BridgeConfig` from the YAML contents ``data``."""
    where = str(path) if path else "mapping"
    if not isinstance(data, Mapping):
        raise MappingError(f"{where}: expected a mapping at the top level")
    unknown = set(data) - {"dbc", "defaults", "valves", "instances"}
    if unknown:
        raise MappingError(f"{where}: unknown top-level key(s) {sorted(unknown)}")
    if dbc_path is None:
        dbc_name = data.get("dbc", "valve_emulators.dbc")
        dbc_path = Path(dbc_name)
        if not dbc_path.is_absolute():
            dbc_path = (path.parent if path else config_dir()) / dbc_path
    dbc_path = Path(dbc_path)
    try:
        db = load_database(dbc_path)
    except DbcError as exc:
        raise MappingError(str(exc)) from exc
    defaults = dict(data.get("defaults") or {})
    bad = set(defaults) - _DEFAULT_KEYS
    if bad:
        raise MappingError(f"{where}: defaults: unknown key(s) {sorted(bad)}; valid: {sorted(_DEFAULT_KEYS)}")
    try:
        base_e2e = ProfileSettings.from_mapping(defaults.get("e2e"))
    except (E2EConfigError, TypeError) as exc:
        raise MappingError(f"{where}: defaults: e2e: {exc}") from exc
    default_timeout = _positive(f"{where}: defaults", "command_timeout_s", defaults.get("command_timeout_s", 0.1))
    default_output = _positive(f"{where}: defaults", "output_timeout_s", defaults.get("output_timeout_s", 0.5))
    valves = data.get("valves") or {}
    if not isinstance(valves, Mapping):
        raise MappingError(f"{where}: valves must map valve names to their frames")
    for vname, v in valves.items():
        if not isinstance(v, Mapping) or "command" not in v or "status" not in v:
            raise MappingError(f"{where}: valves.{vname} needs command and status frames")
        bad = set(v) - _VALVE_KEYS
        if bad:
            raise MappingError(f"{where}: valves.{vname}: unknown key(s) {sorted(bad)}; valid: {sorted(_VALVE_KEYS)}")
    instances: list[InstanceConfig] = []
    used: dict[tuple[int, bool], str] = {}
    for i, entry in enumerate(data.get("instances") or []):
        iw = f"{where}: instances[{i}]"
        if not isinstance(entry, Mapping):
            raise MappingError(f"{iw}: expected a mapping")
        bad = set(entry) - _INSTANCE_KEYS
        if bad:
            raise MappingError(f"{iw}: unknown key(s) {sorted(bad)}; valid: {sorted(_INSTANCE_KEYS)}")
        if "namespace" not in entry or "valve" not in entry:
            raise MappingError(f"{iw}: namespace and valve are required")
        ns = normalise_namespace(entry["namespace"])
        iw = f"{where}: instance {ns}"
        vname = str(entry["valve"])
        if vname not in valves:
            raise MappingError(f"{iw}: valve {vname!r} has no entry under valves: ({', '.join(valves)})")
        vtype = valves[vname]
        cmd_off, st_off = _offsets(iw, entry.get("id_offset"))
        cmd_e2e, st_e2e = _e2e_for(iw, base_e2e, vtype.get("e2e"), entry.get("e2e"))
        status_cycle = (_positive(iw, "status_cycle_s", entry["status_cycle_s"])
                        if entry.get("status_cycle_s") is not None else None)
        command_cycle = (_positive(iw, "command_cycle_s", entry["command_cycle_s"])
                         if entry.get("command_cycle_s") is not None else None)
        command = _frame(db, iw, str(vtype["command"]), cmd_off, cmd_e2e, (), command_cycle)
        status_names = vtype["status"] if isinstance(vtype["status"], list) else [vtype["status"]]
        statuses = [_frame(db, iw, str(n), st_off, st_e2e, FLAG_SIGNALS, status_cycle) for n in status_names]
        for f in statuses:
            if f.cycle_s is None:
                raise MappingError(f"{iw}: status frame {f.name} has no GenMsgCycleTime in the DBC "
                                   f"and no status_cycle_s")
        fail_safe = {str(k): float(v) for k, v in (vtype.get("fail_safe") or {}).items()}
        missing = sorted(set(fail_safe) - {s.topic for s in command.signals})
        if missing:
            raise MappingError(f"{iw}: fail_safe names {missing} are not signals of {command.name}")
        for name, value in fail_safe.items():
            spec = next(s for s in command.signals if s.topic == name)
            if not spec.minimum <= value <= spec.maximum:
                raise MappingError(f"{iw}: fail-safe {name}={value} outside [{spec.minimum}, {spec.maximum}]")
        for f in [command, *statuses]:
            key = (f.frame_id, f.is_extended)
            if key in used:
                raise MappingError(f"{iw}: {f.name} at ID {f.label} collides with {used[key]}")
            used[key] = f"{ns} {f.name}"
        if any(inst.namespace == ns for inst in instances):
            raise MappingError(f"{iw}: namespace used twice")
        instances.append(InstanceConfig(
            namespace=ns, valve=vname, command=command, statuses=statuses, fail_safe=fail_safe,
            command_timeout_s=_positive(iw, "command_timeout_s", entry.get("command_timeout_s", default_timeout)),
            output_timeout_s=_positive(iw, "output_timeout_s", entry.get("output_timeout_s", default_output)),
            bench=dict(vtype.get("bench") or {}),
        ))
    if not instances:
        raise MappingError(f"{where}: no instances")
    return BridgeConfig(path, dbc_path, db, instances, {k: dict(v) for k, v in valves.items()})


def _read(path: Path, depth: int = 0) -> Any:
    """The YAML of ``path``; ``extends: base.yaml`` takes every key this file leaves out
    (``dbc``, ``defaults``, ``valves``) from the base file (relative to this one), so a
    rig's mapping only lists its instances."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise MappingError(f"{path}: {exc}") from exc
    if not isinstance(data, Mapping) or "extends" not in data:
        return data
    if depth > 4:
        raise MappingError(f"{path}: extends: more than 4 levels (a loop?)")
    base_path = Path(str(data["extends"]))
    if not base_path.is_absolute():
        base_path = (path.parent / base_path).resolve()
    base = _read(base_path, depth + 1)
    if not isinstance(base, Mapping):
        raise MappingError(f"{path}: extends: {base_path} is not a mapping file")
    merged = {k: v for k, v in base.items() if k != "instances"}
    if "dbc" in merged and "dbc" not in data and not Path(str(merged["dbc"])).is_absolute():
        merged["dbc"] = str(base_path.parent / str(merged["dbc"]))
    merged.update({k: v for k, v in data.items() if k != "extends"})
    return merged


def load(path: str | Path | None = None, *, dbc_path: str | Path | None = None,
         overrides: Mapping[str, Any] | None = None) -> BridgeConfig:
    """Load the mapping file (default: the shipped ``config/can_bridge.yaml``).

    ``overrides`` is merged into every instance entry (e.g.
    ``{"status_cycle_s": 0.001}`` for a benchmark).
    """
    path = Path(path) if path else default_mapping_path()
    data = _read(path)
    if overrides and isinstance(data, Mapping):
        data = copy.deepcopy(dict(data))
        data["instances"] = [{**entry, **overrides} for entry in data.get("instances") or []]
    return parse(data, path=path, dbc_path=dbc_path)
