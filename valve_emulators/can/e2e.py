"""End-to-end protection of CAN frames: an alive counter and a CRC.

Default profile (``j1850``), chosen so that any independent ECU can talk to
the bridge without our code:

* ``Counter``: 4-bit signal, +1 per frame modulo 16;
* ``Crc``: 8-bit signal on a byte boundary, CRC-8/SAE-J1850 (polynomial
  0x1D, initial value 0xFF, final XOR 0xFF, no reflection; AUTOSAR's
  ``Crc_CalculateCRC8``, check value 0x4B over ``"123456789"``) over all data
  bytes of the frame in order, the ``Crc`` byte left out.

Other ECUs use other profiles; everything is configurable per frame in
``config/can_bridge.yaml`` (``e2e:`` of a valve type or an instance):

* ``profile``: ``j1850`` (default), ``h2f`` (CRC-8/AUTOSAR, polynomial 0x2F,
  AUTOSAR's ``Crc_CalculateCRC8H2F``, check value 0xDF), or
  ``"package.module:Class"`` for a profile class of your own (subclass
  :class:`E2EProfile`);
* ``counter_signal``, ``crc_signal``: signal names (``Counter``, ``Crc``);
* ``polynomial``, ``init``, ``xor_out``: the CRC-8 parameters;
* ``data_id``, ``data_id_bytes``: a data ID fed to the CRC before the frame
  bytes, least significant byte first (0 bytes by default);
* ``counter_modulo``: counter wrap (default 2**bits of the signal; AUTOSAR
  profile 1 ECUs count 0..14, i.e. 15);
* ``max_delta_counter``: the largest accepted counter step (default 1: every
  frame must be the next one).

The receive side checks, in order, the CRC and then the counter
(:class:`CounterCheck`): a repeated counter is dropped and the reference
kept; a jump (a lost frame, a restarted sender) is dropped and the
reference moves to it, so the next frame in sequence is accepted again.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

from crccheck.crc import Crc, Crc8Autosar, Crc8SaeJ1850

REPEATED_COUNTER = "repeated_counter"
COUNTER_JUMP = "counter_jump"
BAD_CRC = "bad_crc"


class E2EConfigError(ValueError):
    """An E2E profile does not fit its frame."""


@cache
def crc8_table(poly: int) -> bytes:
    """crccheck's CRC-8 of every single byte (init 0, no final XOR): the byte-wise lookup table.

    crccheck computes bit by bit (about 12 us for a 7-byte frame against
    0.8 us with the table, on the path of every frame); the table is that
    computation done once per polynomial, so the result is crccheck's.
    """
    engine = Crc(8, poly, initvalue=0x00, xor_output=0x00)
    return bytes(engine.calc(bytes([i])) for i in range(256))


def crc8(data: bytes | bytearray, poly: int = Crc8SaeJ1850.poly(), init: int = Crc8SaeJ1850.initvalue(),
         xor_out: int = Crc8SaeJ1850.xor_output()) -> int:
    """Non-reflected CRC-8 (crccheck's, through :func:`crc8_table`); the defaults are CRC-8/SAE-J1850."""
    table = crc8_table(poly)
    c = init
    for b in data:
        c = table[c ^ b]
    return c ^ xor_out


@dataclass(frozen=True)
class ProfileSettings:
    """What ``e2e:`` in the mapping file may set (see the module docstring)."""

    profile: str = "j1850"
    counter_signal: str = "Counter"
    crc_signal: str = "Crc"
    polynomial: int | None = None
    init: int | None = None
    xor_out: int | None = None
    data_id: int = 0
    data_id_bytes: int = 0
    counter_modulo: int | None = None
    max_delta_counter: int = 1

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> ProfileSettings:
        values = dict(values or {})
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            raise E2EConfigError(f"unknown e2e setting(s) {unknown}; valid: {sorted(known)}")
        return cls(**values)

    def merged(self, values: Mapping[str, Any] | None) -> ProfileSettings:
        base = {k: getattr(self, k) for k in self.__dataclass_fields__}
        base.update(values or {})
        return ProfileSettings.from_mapping(base)


class CounterCheck:
    """Receiver-side alive-counter supervision of one frame."""

    def __init__(self, modulo: int = 16, max_delta: int = 1) -> None:
        if modulo < 2 or not 1 <= max_delta < modulo:
            raise E2EConfigError(f"counter modulo {modulo} / max delta {max_delta} make no sense")
        self.modulo = modulo
        self.max_delta = max_delta
        self.reference: int | None = None

    def reset(self) -> None:
        """Accept any counter next (start-up, after a command timeout)."""
        self.reference = None

    def check(self, counter: int) -> str | None:
        """None if ``counter`` is acceptable (and remember it), else the reason."""
        if counter >= self.modulo:
            return COUNTER_JUMP
        if self.reference is None:
            self.reference = counter
            return None
        delta = (counter - self.reference) % self.modulo
        if delta == 0:
            return REPEATED_COUNTER
        self.reference = counter
        if delta > self.max_delta:
            return COUNTER_JUMP
        return None


class E2EProfile:
    """Counter + CRC-8 over the frame's other bytes, bound to one DBC message.

    ``bind`` locates the counter and CRC signals in the frame through the DBC
    (any byte order), so :meth:`protect` and :meth:`check_crc` work on raw
    bytes without cantools in the loop.
    """

    name = "crc8"
    polynomial = Crc8SaeJ1850.poly()
    init = Crc8SaeJ1850.initvalue()
    xor_out = Crc8SaeJ1850.xor_output()

    def __init__(self, message: Any, settings: ProfileSettings | None = None) -> None:
        s = settings or ProfileSettings()
        self.settings = s
        self.message = message
        self.poly = self.polynomial if s.polynomial is None else int(s.polynomial)
        self.crc_init = self.init if s.init is None else int(s.init)
        self.crc_xor = self.xor_out if s.xor_out is None else int(s.xor_out)
        for v, what in ((self.poly, "polynomial"), (self.crc_init, "init"), (self.crc_xor, "xor_out")):
            if not 0 <= v <= 0xFF:
                raise E2EConfigError(f"{message.name}: CRC-8 {what} must be 0..255, got {v}")
        if s.data_id_bytes < 0 or s.data_id < 0 or (s.data_id >> (8 * s.data_id_bytes)) != 0:
            raise E2EConfigError(f"{message.name}: data_id {s.data_id} does not fit {s.data_id_bytes} byte(s)")
        self.data_id = int(s.data_id).to_bytes(s.data_id_bytes, "little") if s.data_id_bytes else b""
        self.length = message.length
        counter = self._signal(s.counter_signal)
        crc = self._signal(s.crc_signal)
        self.counter_signal = counter.name
        self.crc_signal = crc.name
        if crc.length != 8:
            raise E2EConfigError(f"{message.name}.{crc.name}: the CRC signal must have 8 bits, has {crc.length}")
        crc_pattern = self._pattern({crc.name: 0xFF})
        crc_bytes = [i for i, b in enumerate(crc_pattern) if b]
        if len(crc_bytes) != 1 or crc_pattern[crc_bytes[0]] != 0xFF:
            raise E2EConfigError(f"{message.name}.{crc.name}: the CRC signal must fill one byte")
        self.crc_index = crc_bytes[0]
        bits = counter.length
        self.counter_modulo = s.counter_modulo or (1 << bits)
        if not 2 <= self.counter_modulo <= (1 << bits):
            raise E2EConfigError(f"{message.name}.{counter.name}: counter modulo {self.counter_modulo} "
                                 f"does not fit {bits} bit(s)")
        self.max_delta_counter = s.max_delta_counter
        CounterCheck(self.counter_modulo, self.max_delta_counter)  # validates the pair
        self._counter_patterns = [int.from_bytes(self._pattern({counter.name: c}), "little")
                                  for c in range(1 << bits)]
        self._counter_mask = self._counter_patterns[(1 << bits) - 1]
        self._counter_of = {p: c for c, p in enumerate(self._counter_patterns)}
        if self._counter_mask & (0xFF << (8 * self.crc_index)):
            raise E2EConfigError(f"{message.name}: counter and CRC signals overlap")
        # A CRC is affine over GF(2) for a fixed length: crc(a ^ b) = crc(a) ^ crc(b) ^ crc(0). So the
        # frame with counter c has the CRC of the frame with counter 0, xor a constant per c; this
        # makes the whole counter sequence of a status frame one CRC instead of counter_modulo.
        zero = bytearray(self.length)
        crc_zero = self.crc_of(zero)
        self._crc_delta = [self.crc_of(self._counter_patterns[c].to_bytes(self.length, "little")) ^ crc_zero
                           for c in range(self.counter_modulo)]

    @property
    def counter_mask(self) -> int:
        """The counter's bits in the little-endian frame word."""
        return self._counter_mask

    @property
    def counter_bit_patterns(self) -> tuple[int, ...]:
        """The counter's bits in the frame word for every value its bits can hold (beyond the modulo too)."""
        return tuple(self._counter_patterns)

    @property
    def counter_patterns(self) -> tuple[int, ...]:
        """The counter's bits in the frame word for each value 0 .. modulo-1."""
        return tuple(self._counter_patterns[:self.counter_modulo])

    # -- layout helpers -----------------------------------------------------------
    def _signal(self, name: str) -> Any:
        try:
            return self.message.get_signal_by_name(name)
        except KeyError:
            raise E2EConfigError(f"{self.message.name} has no E2E signal {name!r} "
                                 f"(signals: {[s.name for s in self.message.signals]})") from None

    def _pattern(self, raw: Mapping[str, int]) -> bytes:
        values = {sig.name: 0 for sig in self.message.signals}
        values.update(raw)
        return bytes(self.message.encode(values, scaling=False, strict=False, padding=False))

    # -- the profile -------------------------------------------------------------
    def crc_of(self, data: bytes | bytearray) -> int:
        """CRC over the data ID and every byte except the CRC byte."""
        i = self.crc_index
        return crc8(self.data_id + bytes(data[:i]) + bytes(data[i + 1:]), self.poly, self.crc_init, self.crc_xor)

    def protect(self, data: bytearray, counter: int) -> bytearray:
        """Write ``counter`` and the CRC into ``data`` (in place, returned)."""
        n = len(data)
        value = int.from_bytes(data, "little") & ~self._counter_mask
        value |= self._counter_patterns[counter % self.counter_modulo]
        data[:] = value.to_bytes(n, "little")
        data[self.crc_index] = self.crc_of(data)
        return data

    def protect_sequence(self, data: bytes | bytearray) -> list[bytes]:
        """``data`` protected with every counter value 0 .. modulo-1 (what a cyclic sender cycles through)."""
        n = len(data)
        base = int.from_bytes(data, "little") & ~self._counter_mask
        if type(self).crc_of is not E2EProfile.crc_of or n != self.length:  # a profile with its own CRC
            return [bytes(self.protect(bytearray(data), c)) for c in range(self.counter_modulo)]
        first = bytearray(base.to_bytes(n, "little"))
        i = self.crc_index
        crc0 = self.crc_of(first)
        out = []
        for c in range(self.counter_modulo):
            frame = bytearray((base | self._counter_patterns[c]).to_bytes(n, "little"))
            frame[i] = crc0 ^ self._crc_delta[c]
            out.append(bytes(frame))
        return out

    def check_crc(self, data: bytes | bytearray) -> bool:
        return data[self.crc_index] == self.crc_of(data)

    def counter_of(self, data: bytes | bytearray) -> int:
        return self._counter_of[int.from_bytes(data, "little") & self._counter_mask]

    def new_counter_check(self) -> CounterCheck:
        return CounterCheck(self.counter_modulo, self.max_delta_counter)

    def describe(self) -> str:
        ident = f", data ID 0x{self.settings.data_id:X}" if self.data_id else ""
        return (f"{self.name}: CRC-8 poly 0x{self.poly:02X} init 0x{self.crc_init:02X} xor 0x{self.crc_xor:02X} "
                f"in byte {self.crc_index} ({self.crc_signal}){ident}, counter {self.counter_signal} "
                f"mod {self.counter_modulo}, max step {self.max_delta_counter}")


class J1850Profile(E2EProfile):
    """The default: CRC-8/SAE-J1850 (AUTOSAR ``Crc_CalculateCRC8``)."""

    name = "j1850"


class H2FProfile(E2EProfile):
    """CRC-8/AUTOSAR, polynomial 0x2F (AUTOSAR ``Crc_CalculateCRC8H2F``)."""

    name = "h2f"
    polynomial = Crc8Autosar.poly()
    init = Crc8Autosar.initvalue()
    xor_out = Crc8Autosar.xor_output()


#: profile name -> "module:Class"
PROFILES: dict[str, str] = {
    "j1850": f"{__name__}:J1850Profile",
    "h2f": f"{__name__}:H2FProfile",
}


def profile_class(name: str) -> type[E2EProfile]:
    target = PROFILES.get(name, name)
    module, sep, cls = target.partition(":")
    if not sep:
        raise E2EConfigError(f"unknown E2E profile {name!r}; valid: {', '.join(sorted(PROFILES))} "
                             f"or 'package.module:Class'")
    try:
        found = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise E2EConfigError(f"cannot load E2E profile {name!r}: {exc}") from exc
    if not (isinstance(found, type) and issubclass(found, E2EProfile)):
        raise E2EConfigError(f"E2E profile {name!r} is not an E2EProfile subclass")
    return found


def make_profile(message: Any, settings: ProfileSettings | None = None) -> E2EProfile:
    """The profile ``settings.profile`` bound to the cantools ``message``."""
    settings = settings or ProfileSettings()
    return profile_class(settings.profile)(message, settings)
