"""Encoding and checking one frame: values <-> protected bytes.

:class:`FrameDecoder` turns received bytes into topic values or a drop
reason; :class:`FrameEncoder` turns the newest values into the sequence of
frames (one per counter value) that a cyclic sender cycles through. The
bridge decodes commands and encodes statuses; the ECU emulator the reverse.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .dbc import FLAG_SIGNALS
from .e2e import BAD_CRC, COUNTER_JUMP, REPEATED_COUNTER
from .mapping import FrameConfig

UNKNOWN_ID = "unknown_id"
NOT_DATA_FRAME = "not_data_frame"  # remote or CAN FD frame where a classic data frame is expected
WRONG_LENGTH = "wrong_length"
OUT_OF_RANGE = "out_of_range"
ID_CONFLICT = "id_conflict"  # a frame with one of our status IDs from another node
#: every reason a received frame is dropped, in the order they are checked
DROP_REASONS = (UNKNOWN_ID, NOT_DATA_FRAME, WRONG_LENGTH, BAD_CRC, REPEATED_COUNTER, COUNTER_JUMP, OUT_OF_RANGE,
                ID_CONFLICT)


class Layout:
    """Raw integer packing of a frame's signals without cantools in the loop.

    For frames whose signals are all little-endian integers (every frame of
    the shipped DBC) this packs and unpacks with one ``int`` of the frame
    bytes, without cantools' per-signal work (it reproduces cantools bit for
    bit, rounding included: ``test_can_dbc``); other frames go through cantools.
    """

    def __init__(self, message: Any) -> None:
        self.length = message.length
        self.fields: list[tuple[str, int, int, bool, float, float]] = []
        self.fast = not getattr(message, "is_multiplexed", lambda: False)()
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_float or sig.multiplexer_ids:
                self.fast = False
            self.fields.append((sig.name, sig.start, sig.length, sig.is_signed, float(sig.scale), float(sig.offset)))
        self._message = message

    def encode(self, physical: Mapping[str, float], raw: Mapping[str, int]) -> bytes:
        """Frame bytes: ``physical`` values scaled (cantools' rounding), ``raw`` ones as they are."""
        if not self.fast:
            values: dict[str, Any] = dict(physical)
            scaled = self._message.encode({**values, **{k: 0 for k in raw}}, scaling=True, strict=False,
                                          padding=False)
            return self._merge_raw(bytes(scaled), raw)
        word = 0
        for name, start, length, _signed, scale, offset in self.fields:
            if name in raw:
                r = int(raw[name])
            else:
                r = round((physical.get(name, 0.0) - offset) / scale)
            word |= (r & ((1 << length) - 1)) << start
        return word.to_bytes(self.length, "little")

    def _merge_raw(self, data: bytes, raw: Mapping[str, int]) -> bytes:
        word = int.from_bytes(data, "little")
        for name, start, length, _signed, _scale, _offset in self.fields:
            if name in raw:
                mask = ((1 << length) - 1) << start
                word = (word & ~mask) | ((int(raw[name]) << start) & mask)
        return word.to_bytes(self.length, "little")

    def decode_raw(self, data: bytes | bytearray) -> dict[str, int]:
        if not self.fast:
            return dict(self._message.decode(bytes(data), decode_choices=False, scaling=False))
        word = int.from_bytes(data, "little")
        out = {}
        for name, start, length, signed, _scale, _offset in self.fields:
            r = (word >> start) & ((1 << length) - 1)
            if signed and r >> (length - 1):
                r -= 1 << length
            out[name] = r
        return out


class FrameDecoder:
    """Check length, CRC, counter and ranges; decode to ``{topic: value}``."""

    def __init__(self, frame: FrameConfig) -> None:
        self.frame = frame
        self.profile = frame.profile
        self.counter = frame.profile.new_counter_check()
        self._message = frame.message
        self._layout = Layout(frame.message)
        self._specs = frame.signals
        self._flags = [s.name for s in frame.message.signals if s.name in FLAG_SIGNALS]
        self.last_counter: int | None = None
        self.last_out_of_range = ""

    def reset(self) -> None:
        """Forget the counter reference (accept any counter next)."""
        self.counter.reset()

    def decode(self, data: bytes | bytearray, *, is_fd: bool = False,
               is_remote: bool = False) -> tuple[dict[str, float] | None, str | None]:
        """``(values, None)`` for a valid frame, ``(None, reason)`` otherwise."""
        if is_remote or is_fd:
            return None, NOT_DATA_FRAME
        if len(data) != self._message.length:
            return None, WRONG_LENGTH
        if not self.profile.check_crc(data):
            return None, BAD_CRC
        counter = self.profile.counter_of(data)
        reason = self.counter.check(counter)
        if reason is not None:
            return None, reason
        self.last_counter = counter
        raw = self._layout.decode_raw(data)
        values: dict[str, float] = {}
        for spec in self._specs:
            r = raw[spec.name]
            if not spec.raw_min <= r <= spec.raw_max:
                self.last_out_of_range = (f"{spec.name}={spec.offset + spec.scale * r:g} {spec.unit} outside "
                                          f"[{spec.minimum:g}, {spec.maximum:g}]")
                return None, OUT_OF_RANGE
            values[spec.topic] = spec.clip(spec.offset + spec.scale * r)
        for name in self._flags:
            values[name] = float(raw[name])
        return values, None


class FrameEncoder:
    """The newest values of one frame as ``counter_modulo`` protected frames.

    Frame ``k`` of :meth:`frames` carries counter ``k``: a cyclic sender that
    steps through them (the kernel's broadcast manager with ``nframes`` > 1,
    python-can's threaded task) increments the counter every frame, and an
    update replaces the data of all of them without restarting the cycle.
    Values outside a signal's range saturate at it (counted per signal).
    """

    def __init__(self, frame: FrameConfig, initial: Mapping[str, float] | None = None) -> None:
        self.frame = frame
        self.profile = frame.profile
        self._message = frame.message
        self._layout = Layout(frame.message)
        self._specs = {s.topic: s for s in frame.signals}
        self.values: dict[str, float] = {t: s.clip(0.0) for t, s in self._specs.items()}
        if initial:
            for k, v in initial.items():
                self.set(k, v)
        self.flags: dict[str, int] = {s.name: 0 for s in frame.message.signals if s.name in FLAG_SIGNALS}
        self.saturated: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self._zero_e2e = {frame.profile.counter_signal: 0, frame.profile.crc_signal: 0}
        #: the counter of the next single frame (:meth:`next_frame`; a sender that takes over sets it)
        self.next_counter = 0
        self._payload: bytes | None = None  # cached until a value or flag changes
        self._frames: list[bytes] | None = None
        self._frames_of = b""

    @property
    def topics(self) -> list[str]:
        return list(self._specs)

    def set(self, topic: str, value: float) -> bool:
        """Store one value (saturated to the signal range); False if not finite."""
        spec = self._specs[topic]
        value = float(value)
        if not math.isfinite(value):
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            return False
        clipped = spec.clip(value)
        if clipped != value:
            self.saturated[topic] = self.saturated.get(topic, 0) + 1
        if self.values[topic] != clipped:
            self.values[topic] = clipped
            self._payload = None
        return True

    def set_flag(self, name: str, on: bool) -> None:
        if name in self.flags and self.flags[name] != (1 if on else 0):
            self.flags[name] = 1 if on else 0
            self._payload = None

    def flag_word(self) -> int:
        """The raw bits of the flags (Fault, Stale) in the little-endian frame word."""
        word = 0
        for name, start, length, _signed, _scale, _offset in self._layout.fields:
            if name in self.flags:
                word |= (self.flags[name] & ((1 << length) - 1)) << start
        return word

    def payload(self) -> bytearray:
        """The frame bytes with counter 0 and no CRC yet."""
        if self._payload is None:
            physical = {spec.name: self.values[t] for t, spec in self._specs.items()}
            payload = self._layout.encode(physical, {**self.flags, **self._zero_e2e})
            if self._frames is not None and payload != self._frames_of:
                self._frames = None  # the values changed on the wire (not only below one bit)
            self._payload = payload
        return bytearray(self._payload)

    def frames(self) -> list[bytes]:
        """One protected frame per counter value 0 .. modulo-1 (cached while the payload is the same)."""
        payload = bytes(self.payload())
        if self._frames is None:
            self._frames = self.profile.protect_sequence(payload)
            self._frames_of = payload
        return self._frames

    def frames_changed(self, since: list[bytes] | None) -> bool:
        """True if :meth:`frames` differs from ``since`` (an earlier result of it)."""
        return self.frames() is not since

    def next_frame(self) -> bytes:
        """A single protected frame with the next counter (for senders that send each frame themselves)."""
        data = bytes(self.profile.protect(self.payload(), self.next_counter))
        self.next_counter = (self.next_counter + 1) % self.profile.counter_modulo
        return data
