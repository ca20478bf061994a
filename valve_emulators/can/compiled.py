"""Status frames sent by the valve's real-time loop: what to pack, and where to send it.

The Python status path (output thread -> :meth:`.bridge.CanBridge.update_outputs`
-> encoder -> ``bus.send``) hands a tick's outputs over some 0.1-0.5 ms after
the tick, later when another thread holds the GIL; a frame sent after the
*next* tick has ended carries data a tick older than the valve is (profiled
in docs/realtime.md). Here a frame is described once, as arrays
(:class:`~valve_emulators.stepper.transmit.Transmitter`), and the compiled
loop packs and sends it at the end of the tick it describes.

:func:`unsupported` says why a frame cannot go this way (it then stays on the
Python path): big-endian, float or multiplexed signals, more than
:data:`~valve_emulators.stepper.transmit.SIGNALS` signals, an E2E profile
with its own CRC. :func:`raw_endpoint` gives the socket, packet template and
addresses for a bus: ``udp_loopback`` (:meth:`.udp.LoopbackUdpBus.raw_endpoint`).
Other buses have none: python-can's virtual bus is a queue, not a socket;
on SocketCAN the kernel's broadcast manager keeps the cycle (a raw
``struct can_frame`` written by the loop lost the cycle in the one-CPU
guest under a 10x command flood: status at 0.6 of its nominal rate, where
the broadcast manager holds it, ``test_can_socketcan.py``), so there the
output thread updates the manager's frames as before.

(The stepper's transmit module, hence numba, is imported only where a row
is written: a bridge process without a runtime never loads it.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import can

from .dbc import FLAG_SIGNALS
from .e2e import E2EProfile, crc8_table
from .frames import Layout
from .mapping import FrameConfig
from .udp import LoopbackUdpBus

if TYPE_CHECKING:
    from ..stepper.receive import Receiver
    from ..stepper.transmit import Transmitter

class RawEndpoint:
    """Where the loop sends one frame: a socket, a packet with the frame bytes at ``data_offset``, addresses."""

    def __init__(self, fd: int, packet: bytes, data_offset: int, addresses: list[bytes]) -> None:
        self.fd = fd
        self.packet = packet
        self.data_offset = data_offset
        self.addresses = addresses


def unsupported(frame: FrameConfig) -> str | None:
    """Why ``frame`` cannot be sent from the loop (None: it can)."""
    from ..stepper import transmit as tx

    message = frame.message
    layout = Layout(message)
    if not layout.fast:
        return "a big-endian, float or multiplexed signal"
    if message.length > 8:
        return "more than 8 data bytes"
    if len(frame.signals) > tx.SIGNALS:
        return f"more than {tx.SIGNALS} signals"
    profile = frame.profile
    if type(profile).crc_of is not E2EProfile.crc_of:
        return f"the E2E profile {type(profile).__name__} computes its own CRC"
    if profile.counter_modulo > tx.PATTERNS or len(profile.data_id) > 8:
        return "an E2E counter or data ID longer than the loop's"
    return None


def raw_endpoint(bus: can.BusABC, frame: FrameConfig) -> RawEndpoint | None:
    """The socket the loop writes ``frame`` to on ``bus``; None where the bus is not a socket the loop can use."""
    if isinstance(bus, LoopbackUdpBus):
        fd, packet, offset, addresses = bus.raw_endpoint(frame.frame_id, frame.is_extended, frame.message.length)
        return RawEndpoint(fd, packet, offset, addresses)
    return None


def describe(transmitter: Transmitter, row: int, frame: FrameConfig, output_index: dict[str, int]) -> None:
    """Fill ``row`` with what the loop packs for ``frame``: signals, counter patterns, CRC (see :func:`unsupported`)."""
    from ..stepper import transmit as tx

    why = unsupported(frame)
    if why is not None:
        raise ValueError(f"{frame.name}: not sent from the loop: {why}")
    ints, sigs, data = transmitter.ints, transmitter.sigs, transmitter.data
    message = frame.message
    profile = frame.profile
    specs = frame.signals
    for s, spec in enumerate(specs):
        sig = message.get_signal_by_name(spec.name)
        sigs[row, s] = 0.0
        sigs[row, s, tx.TF_OUTPUT] = output_index[spec.topic]
        sigs[row, s, tx.TF_START] = sig.start
        sigs[row, s, tx.TF_LENGTH] = sig.length
        sigs[row, s, tx.TF_SCALE] = float(sig.scale)
        sigs[row, s, tx.TF_OFFSET] = float(sig.offset)
        sigs[row, s, tx.TF_MIN] = spec.minimum
        sigs[row, s, tx.TF_MAX] = spec.maximum
        sigs[row, s, tx.TF_LAST] = spec.clip(0.0)  # (the Python encoder's value before the first output)
    ints[row, tx.TI_SIGNALS] = len(specs)
    ints[row, tx.TI_LENGTH] = message.length
    ints[row, tx.TI_MODULO] = profile.counter_modulo
    ints[row, tx.TI_COUNTER_MASK] = profile.counter_mask
    for c, pattern in enumerate(profile.counter_patterns):
        ints[row, tx.TI_PATTERN + c] = pattern
    ints[row, tx.TI_CRC_INDEX] = profile.crc_index
    ints[row, tx.TI_CRC_INIT] = profile.crc_init
    ints[row, tx.TI_CRC_XOR] = profile.crc_xor
    ints[row, tx.TI_ID_LENGTH] = len(profile.data_id)
    _crc_bytes(data, row, profile)


def _crc_bytes(data: Any, row: int, profile: E2EProfile) -> None:
    """The CRC table and data ID of ``profile`` into ``data[row]`` (a transmitter's or a receiver's)."""
    from ..stepper import transmit as tx

    data[row, tx.TB_CRC_TABLE:tx.TB_CRC_TABLE + 256] = list(crc8_table(profile.poly))
    data[row, tx.TB_DATA_ID:tx.TB_DATA_ID + len(profile.data_id)] = list(profile.data_id)


def bind(transmitter: Transmitter, row: int, endpoint: RawEndpoint) -> None:
    """Point ``row`` (disarmed) at ``endpoint``'s socket, packet template and addresses."""
    from ..stepper import transmit as tx

    ints, data = transmitter.ints, transmitter.data
    if len(endpoint.packet) > tx.PACKET or not 1 <= len(endpoint.addresses) <= 2 or any(
            len(a) > tx.ADDRESS for a in endpoint.addresses):
        raise ValueError("packet or socket addresses beyond the loop's template (one or two addresses)")
    data[row, tx.TB_PACKET:tx.TB_PACKET + tx.PACKET] = 0
    data[row, tx.TB_PACKET:tx.TB_PACKET + len(endpoint.packet)] = list(endpoint.packet)
    for a, address in enumerate(endpoint.addresses):
        base = tx.TB_ADDRESS + a * tx.ADDRESS
        data[row, base:base + len(address)] = list(address)
        ints[row, tx.TI_ADDRESS_LENGTH] = len(address)
    ints[row, tx.TI_ADDRESSES] = len(endpoint.addresses)
    ints[row, tx.TI_PACKET_LENGTH] = len(endpoint.packet)
    ints[row, tx.TI_DATA_OFFSET] = endpoint.data_offset
    ints[row, tx.TI_FD] = endpoint.fd


def frame_bytes(transmitter: Transmitter, row: int, outputs: Any) -> bytes:
    """What the loop would send for ``outputs`` now (the counter advances, nothing is sent): for tests."""
    import numpy as np

    from ..stepper import transmit as tx

    n = tx.pack(transmitter.ints, transmitter.sigs, transmitter.data, row, np.asarray(outputs, dtype=np.float64))
    off = tx.TB_PACKET + int(transmitter.ints[row, tx.TI_DATA_OFFSET])
    return bytes(transmitter.data[row, off:off + n])


# -- command frames read by the loop (:mod:`valve_emulators.stepper.receive`) ------------------------------------
class RawReceive:
    """Where the loop reads command frames: the bus's own receive socket and its datagram format."""

    def __init__(self, fd: int, fmt: int, tag: int = 0) -> None:
        self.fd = fd
        self.fmt = fmt
        self.tag = tag


def command_unsupported(frame: FrameConfig) -> str | None:
    """Why the command frame ``frame`` cannot be read by the loop (None: it can)."""
    from ..stepper import receive as rx

    message = frame.message
    if not Layout(message).fast:
        return "a big-endian, float or multiplexed signal"
    if message.length > 8:
        return "more than 8 data bytes"
    if len(frame.signals) > rx.SIGNALS:
        return f"more than {rx.SIGNALS} signals"
    if any(s.name in FLAG_SIGNALS for s in message.signals):
        return "flag signals in a command frame"
    profile = frame.profile
    if type(profile).crc_of is not E2EProfile.crc_of or type(profile).check_crc is not E2EProfile.check_crc:
        return f"the E2E profile {type(profile).__name__} computes its own CRC"
    if type(profile).new_counter_check is not E2EProfile.new_counter_check:
        return f"the E2E profile {type(profile).__name__} checks its counter its own way"
    if len(profile.counter_bit_patterns) > rx.PATTERNS or len(profile.data_id) > 8:
        return "an E2E counter or data ID longer than the loop's"
    return None


def raw_receive(bus: can.BusABC) -> RawReceive | None:
    """The socket the loop reads command frames from on ``bus``; None where it cannot (python-can's virtual bus
    is a queue; other interfaces have no socket of CAN frames)."""
    from ..stepper import receive as rx

    if isinstance(bus, LoopbackUdpBus):
        fd, tag = bus.raw_receive()
        return RawReceive(fd, rx.FORMAT_UDP, tag)
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # (not Linux)
        return None
    if isinstance(bus, SocketcanBus):
        return RawReceive(bus.socket.fileno(), rx.FORMAT_CAN_RAW)
    return None


def describe_command(receiver: Receiver, row: int, frame: FrameConfig, input_index: dict[str, int],
                     bounds: dict[str, tuple[float, float]], fail_safe: dict[str, float] | None = None,
                     timeout_s: float = 0.0, fail_safe_every_s: float = 0.01) -> None:
    """Fill ``row`` with what the loop checks and decodes for the command ``frame`` (see :func:`command_unsupported`).

    ``input_index``/``bounds``: each signal's model input (by topic) and its bounds;
    ``fail_safe``: the values on a command timeout of ``timeout_s`` (0: none), applied
    again every ``fail_safe_every_s`` while it lasts.
    """
    import math

    from ..stepper import receive as rx

    why = command_unsupported(frame)
    if why is not None:
        raise ValueError(f"{frame.name}: not read by the loop: {why}")
    ints, sigs, data = receiver.row(row), receiver.sigs, receiver.data
    message = frame.message
    profile = frame.profile
    for s, spec in enumerate(frame.signals):
        sig = message.get_signal_by_name(spec.name)
        lo, hi = bounds.get(spec.topic, (-math.inf, math.inf))
        sigs[row, s] = 0.0
        sigs[row, s, rx.RF_INPUT] = input_index[spec.topic]
        sigs[row, s, rx.RF_START] = sig.start
        sigs[row, s, rx.RF_LENGTH] = sig.length
        sigs[row, s, rx.RF_SIGNED] = 1.0 if sig.is_signed else 0.0
        sigs[row, s, rx.RF_SCALE] = float(sig.scale)
        sigs[row, s, rx.RF_OFFSET] = float(sig.offset)
        sigs[row, s, rx.RF_RAW_MIN] = spec.raw_min
        sigs[row, s, rx.RF_RAW_MAX] = spec.raw_max
        sigs[row, s, rx.RF_MIN] = spec.minimum
        sigs[row, s, rx.RF_MAX] = spec.maximum
        sigs[row, s, rx.RF_LOW] = lo
        sigs[row, s, rx.RF_HIGH] = hi
        sigs[row, s, rx.RF_FAILSAFE] = float((fail_safe or {}).get(spec.topic, math.nan))
    ints[rx.RI_ID] = frame.frame_id
    ints[rx.RI_EXT] = 1 if frame.is_extended else 0
    ints[rx.RI_LENGTH] = message.length
    ints[rx.RI_SIGNALS] = len(frame.signals)
    ints[rx.RI_CRC_INDEX] = profile.crc_index
    ints[rx.RI_CRC_INIT] = profile.crc_init
    ints[rx.RI_CRC_XOR] = profile.crc_xor
    ints[rx.RI_ID_LENGTH] = len(profile.data_id)
    ints[rx.RI_COUNTER_MASK] = profile.counter_mask
    patterns = profile.counter_bit_patterns
    ints[rx.RI_COUNTER_VALUES] = len(patterns)
    for c, pattern in enumerate(patterns):
        ints[rx.RI_PATTERN + c] = pattern
    ints[rx.RI_MODULO] = profile.counter_modulo
    ints[rx.RI_MAX_DELTA] = profile.max_delta_counter
    ints[rx.RI_REFERENCE] = -1
    ints[rx.RI_TIMEOUT] = int(round(timeout_s * 1e9)) if fail_safe else 0
    ints[rx.RI_EVERY] = int(round(fail_safe_every_s * 1e9))
    ints[rx.RI_LAST_FAILSAFE] = rx.NEVER
    _crc_bytes(data, row, profile)


def drop_reasons() -> dict[int, str]:
    """The Python decoder's drop reason of each of the loop's (``RI_`` index -> reason)."""
    from ..stepper import receive as rx
    from .e2e import BAD_CRC, COUNTER_JUMP, REPEATED_COUNTER
    from .frames import NOT_DATA_FRAME, OUT_OF_RANGE, WRONG_LENGTH

    return {rx.RI_NOT_DATA: NOT_DATA_FRAME, rx.RI_WRONG_LENGTH: WRONG_LENGTH, rx.RI_BAD_CRC: BAD_CRC,
            rx.RI_REPEATED: REPEATED_COUNTER, rx.RI_JUMP: COUNTER_JUMP, rx.RI_OUT_OF_RANGE: OUT_OF_RANGE}


def check_with_loop(receiver: Receiver, row: int, data: bytes, *, not_data: bool = False) -> tuple[list[float] | None,
                                                                                                    int]:
    """What the loop makes of the data bytes ``data`` of ``row`` (the counter reference follows): ``(values, 0)``
    or ``(None, RI_ reason)``. For tests: the loop's decoder beside :class:`.frames.FrameDecoder`."""
    import numpy as np

    from ..stepper import receive as rx

    frame = np.zeros(64, dtype=np.uint8)
    frame[:len(data)] = list(data)
    reason = rx.check_frame(receiver.ints, receiver.sigs, receiver.data, row, frame, len(data), not_data)
    if reason:
        return None, int(reason)
    n = int(receiver.row(row)[rx.RI_SIGNALS])
    return [float(v) for v in receiver.sigs[row, :n, rx.RF_VALUE]], 0
