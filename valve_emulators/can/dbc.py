"""The DBC: frames, signal naming, value ranges (no ROS, no bus).

Every valve has a command frame (ECU to valve) and a status frame (valve to
ECU) in ``config/valve_emulators.dbc``. A signal is a topic of the valve
node: its DBC name is the CamelCase form of the topic name
(``pedal_travel`` <-> ``PedalTravel``, ``solenoid_1`` <-> ``Solenoid1``),
its unit the topic's SI unit (``Pa`` topics are ``sensor_msgs/FluidPressure``,
absolute; a ``Pa`` signal whose range goes below zero is a signed difference,
``std_msgs/Float64``), its ``[minimum|maximum]`` the valid range (commands outside it
are dropped; status values saturate at it). Signals that are not topics:
the E2E signals (``Counter``, ``Crc``, see :mod:`.e2e`) and the status
flags :data:`FLAG_SIGNALS`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import cantools.j1939

from ..params import config_dir

DBC_NAME = "valve_emulators.dbc"
#: status-frame flags the bridge sets itself (not valve topics)
FAULT = "Fault"  # no valid command for command_timeout_s: fail-safe command applied
STALE = "Stale"  # no valve output for output_timeout_s
FLAG_SIGNALS = (FAULT, STALE)

_SNAKE_SPLIT = re.compile(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Za-z])(?=[0-9])|(?<=[A-Z])(?=[A-Z][a-z])")


class DbcError(ValueError):
    """The DBC does not describe a frame the bridge can use."""


def camel(topic: str) -> str:
    """``port_a_pressure`` -> ``PortAPressure``, ``solenoid_1`` -> ``Solenoid1``."""
    return "".join(part[:1].upper() + part[1:] for part in topic.split("_") if part)


def snake(signal: str) -> str:
    """``PortAPressure`` -> ``port_a_pressure``, ``Solenoid1`` -> ``solenoid_1``."""
    return _SNAKE_SPLIT.sub("_", signal).lower()


def is_pressure(unit: str | None) -> bool:
    """A pressure unit; absolute pressures in it are sensor_msgs/FluidPressure (the valve node's rule)."""
    return unit == "Pa"


def default_dbc_path() -> Path:
    return config_dir() / DBC_NAME


def load_database(path: str | Path | None = None) -> Any:
    """The cantools database (strict: overlapping signals are an error)."""
    path = Path(path) if path else default_dbc_path()
    try:
        return cantools.database.load_file(str(path), strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        raise DbcError(f"{path}: {exc}") from exc


def cycle_time_s(message: Any) -> float | None:
    """``GenMsgCycleTime`` of the frame in seconds (None if the DBC gives none)."""
    ms = message.cycle_time
    return float(ms) / 1000.0 if ms else None


@dataclass(frozen=True)
class SignalSpec:
    """One value signal of a frame: the topic it carries and its raw range."""

    name: str  # DBC name
    topic: str
    unit: str
    minimum: float
    maximum: float
    scale: float
    offset: float
    raw_min: int
    raw_max: int

    @property
    def difference(self) -> bool:
        """A pressure whose range goes below zero: a signed difference (no absolute pressure is negative)."""
        return is_pressure(self.unit) and self.minimum < 0.0

    @property
    def pressure(self) -> bool:
        """An absolute pressure (its topic is ``sensor_msgs/FluidPressure``)."""
        return is_pressure(self.unit) and not self.difference

    def clip(self, value: float) -> float:
        return min(max(value, self.minimum), self.maximum)


def _raw_bounds(sig: Any) -> tuple[int, int]:
    """Raw integers whose physical value lies in [minimum, maximum]."""
    bits = sig.length
    lo_raw, hi_raw = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if sig.is_signed else (0, (1 << bits) - 1)
    lo = sig.minimum if sig.minimum is not None else sig.offset + sig.scale * lo_raw
    hi = sig.maximum if sig.maximum is not None else sig.offset + sig.scale * hi_raw
    a = (lo - sig.offset) / sig.scale
    b = (hi - sig.offset) / sig.scale
    a, b = min(a, b), max(a, b)
    raw_min = max(lo_raw, math.ceil(a - 1e-9))
    raw_max = min(hi_raw, math.floor(b + 1e-9))
    return raw_min, raw_max


def value_signals(message: Any, reserved: tuple[str, ...]) -> list[SignalSpec]:
    """The topic signals of ``message`` (all but the ``reserved`` ones), DBC order."""
    out = []
    for sig in message.signals:
        if sig.name in reserved:
            continue
        if sig.is_float:
            raise DbcError(f"{message.name}.{sig.name}: float signals are not supported (use a scaled integer)")
        topic = snake(sig.name)
        if camel(topic) != sig.name:
            raise DbcError(f"{message.name}.{sig.name} is not the CamelCase form of a topic name "
                           f"(it would map to {topic!r}, whose CamelCase form is {camel(topic)!r})")
        if not sig.unit:
            raise DbcError(f"{message.name}.{sig.name} has no unit (SI units are required)")
        raw_min, raw_max = _raw_bounds(sig)
        if raw_min > raw_max:
            raise DbcError(f"{message.name}.{sig.name}: range [{sig.minimum}, {sig.maximum}] holds no raw value")
        lo = sig.minimum if sig.minimum is not None else sig.offset + sig.scale * raw_min
        hi = sig.maximum if sig.maximum is not None else sig.offset + sig.scale * raw_max
        out.append(SignalSpec(sig.name, topic, sig.unit, float(lo), float(hi), float(sig.scale),
                              float(sig.offset), raw_min, raw_max))
    return out


def is_j1939(message: Any) -> bool:
    """A frame the DBC marks ``VFrameFormat J1939PG`` (cantools: ``protocol == "j1939"``)."""
    return getattr(message, "protocol", None) == "j1939"


def j1939_frame_id(frame_id: int, *, destination: int | None = None, source: int | None = None) -> int:
    """``frame_id`` with its destination address (PDU1 only) and/or source address replaced.

    Packed and unpacked by :mod:`cantools.j1939`; an address outside 0..255
    or a destination on a PDU2 (broadcast) frame is a :class:`DbcError`.
    """
    try:
        f = cantools.j1939.frame_id_unpack(frame_id)
        specific = f.pdu_specific
        if destination is not None:
            if not cantools.j1939.is_pdu_format_1(f.pdu_format):
                raise DbcError(f"0x{frame_id:08X}: PGN 0x{cantools.j1939.pgn_from_frame_id(frame_id):04X} is a "
                               f"PDU2 (broadcast) group: it has no destination address")
            specific = destination
        return cantools.j1939.frame_id_pack(f.priority, f.reserved, f.data_page, f.pdu_format, specific,
                                            f.source_address if source is None else source)
    except cantools.j1939.Error as exc:
        raise DbcError(f"0x{frame_id:08X}: {exc}") from exc


def j1939_describe(frame_id: int) -> str:
    """``priority 3, PGN 0xEF00, DA 0x90, SA 0x00`` (DA only for PDU1 groups)."""
    f = cantools.j1939.frame_id_unpack(frame_id)
    da = f", DA 0x{f.pdu_specific:02X}" if cantools.j1939.is_pdu_format_1(f.pdu_format) else ""
    return (f"priority {f.priority}, PGN 0x{cantools.j1939.pgn_from_frame_id(frame_id):04X}{da}, "
            f"SA 0x{f.source_address:02X}")


def message_by_name(db: Any, name: str) -> Any:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        raise DbcError(f"the DBC has no frame {name!r}; frames: {', '.join(m.name for m in db.messages)}") from None
