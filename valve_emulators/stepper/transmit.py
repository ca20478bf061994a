"""Frames sent by the compiled real-time loop itself: a status frame leaves in the tick it describes.

A :class:`Transmitter` holds up to :data:`ROWS` cyclic frames. After a tick
ends on time, :func:`transmit` (called by :func:`.realtime.rt_chunk`, no GIL)
packs every armed frame that is due -- one each ``every`` ticks -- from that
tick's outputs and sends it on a socket with ``sendto``
(``MSG_DONTWAIT``: the loop never blocks on the network):

* signals: little-endian integer bit fields, ``raw = rint((clip(y) - offset) / scale)``
  (round half to even, like Python's ``round`` in the DBC encoder), two's
  complement for signed ones; a non-finite output keeps the signal's previous
  value (the Python encoder's rule);
* the flag bits (Fault, Stale) as a mask written by Python;
* an E2E counter from a table of bit patterns (one per counter value) and a
  table-driven CRC-8 over a data ID and every byte but the CRC byte;
* the frame bytes into a packet template at ``data_offset`` (a
  ``udp_loopback`` datagram), sent to each of one or two socket addresses.

What the frame means -- which DBC signals, which profile, which socket --
is built in Python by :mod:`valve_emulators.can.compiled`, which also checks
that these bytes equal the Python encoder's. The loop owns a frame's counter
while it is armed; Python arms, disarms (then waits for any send in
progress: :meth:`Transmitter.disarm`) and takes the counter back.
"""

from __future__ import annotations

import time

import numpy as np
from numba import types

from ..jit import njit
from .clock import data_pointer

ROWS = 4  # frames per runtime
SIGNALS = 16  # signals per frame
PATTERNS = 16  # counter values
PACKET = 64  # bytes of packet template
ADDRESS = 32  # bytes of one socket address
MSG_DONTWAIT = 0x40

# int64 ``ints[row, :]``
TI_ARMED = 0  # Python: 1 = the loop sends this frame
TI_BUSY = 1  # the loop: 1 while it packs and sends (Python waits for 0 after disarming)
TI_EVERY = 2  # ticks per frame
TI_NEXT_K = 3  # the grid index of the tick end at which the next frame is due (Python: 0 on a new grid)
TI_COUNTER = 4  # the next E2E counter value
TI_MODULO = 5  # counter values
TI_FLAGS = 6  # Python: flag bits ORed into every frame (raw word)
TI_COUNTER_MASK = 7  # the counter's bits in the raw word
TI_SENT = 8  # frames sent, cumulative
TI_ERRORS = 9  # failed sends, cumulative
TI_LAST_K = 10  # grid index of the tick end whose outputs the newest frame carried
TI_FD = 11  # the socket
TI_SIGNALS = 12  # signals in use
TI_LENGTH = 13  # data bytes (<= 8)
TI_CRC_INDEX = 14  # byte of the CRC (-1: none)
TI_CRC_INIT = 15
TI_CRC_XOR = 16
TI_ID_LENGTH = 17  # bytes of data ID before the data in the CRC
TI_PACKET_LENGTH = 18
TI_DATA_OFFSET = 19  # where the frame bytes go in the packet
TI_ADDRESSES = 20  # 1 or 2
TI_ADDRESS_LENGTH = 21
TI_PATTERN = 22  # .. + PATTERNS: the counter's bits for each value
TI_SIZE = TI_PATTERN + PATTERNS

# float64 ``sigs[row, signal, :]``
TF_OUTPUT = 0  # index into the outputs
TF_START = 1  # bit
TF_LENGTH = 2  # bits
TF_SCALE = 3
TF_OFFSET = 4
TF_MIN = 5
TF_MAX = 6
TF_LAST = 7  # the value sent last (kept for a non-finite output)
TF_SIZE = 8

# uint8 ``data[row, :]``
TB_CRC_TABLE = 0  # 256 bytes
TB_DATA_ID = 256  # up to 8 bytes
TB_PACKET = 264  # PACKET bytes
TB_ADDRESS = TB_PACKET + PACKET  # 2 x ADDRESS bytes
TB_SIZE = TB_ADDRESS + 2 * ADDRESS

_sendto = types.ExternalFunction(
    "sendto", types.intp(types.int32, types.voidptr, types.uintp, types.int32, types.voidptr, types.uint32))


@njit
def crc8(data, row, init, id_length, frame, length, skip):  # pragma: no cover - compiled
    """Table-driven CRC-8 (table and data ID in ``data[row]``, :data:`TB_CRC_TABLE`, :data:`TB_DATA_ID`) over
    the data ID and ``frame[:length]`` but its byte ``skip`` (the CRC's own), before the final XOR."""
    c = init
    for i in range(id_length):
        c = np.int64(data[row, TB_CRC_TABLE + ((c ^ np.int64(data[row, TB_DATA_ID + i])) & 0xFF)])
    for i in range(length):
        if i != skip:
            c = np.int64(data[row, TB_CRC_TABLE + ((c ^ np.int64(frame[i])) & 0xFF)])
    return c


@njit
def pack(ints, sigs, data, row, y):  # pragma: no cover - compiled
    """The frame bytes of ``row`` for outputs ``y`` into its packet template (counter advanced); the length."""
    word = np.uint64(0)
    for s in range(ints[row, TI_SIGNALS]):
        v = y[int(sigs[row, s, TF_OUTPUT])]
        if np.isfinite(v):
            v = min(max(v, sigs[row, s, TF_MIN]), sigs[row, s, TF_MAX])
            sigs[row, s, TF_LAST] = v
        else:
            v = sigs[row, s, TF_LAST]
        raw = np.int64(np.rint((v - sigs[row, s, TF_OFFSET]) / sigs[row, s, TF_SCALE]))
        length = np.int64(sigs[row, s, TF_LENGTH])
        mask = (np.uint64(1) << np.uint64(length)) - np.uint64(1) if length < 64 else ~np.uint64(0)
        word |= (np.uint64(raw) & mask) << np.uint64(np.int64(sigs[row, s, TF_START]))
    counter = ints[row, TI_COUNTER]
    word = (word & ~np.uint64(ints[row, TI_COUNTER_MASK])) | np.uint64(ints[row, TI_PATTERN + counter])
    word |= np.uint64(ints[row, TI_FLAGS])
    ints[row, TI_COUNTER] = (counter + 1) % ints[row, TI_MODULO]
    n = ints[row, TI_LENGTH]
    off = TB_PACKET + ints[row, TI_DATA_OFFSET]
    for i in range(n):
        data[row, off + i] = np.uint8((word >> np.uint64(8 * i)) & np.uint64(0xFF))
    ci = ints[row, TI_CRC_INDEX]
    if ci >= 0:
        c = crc8(data, row, ints[row, TI_CRC_INIT], ints[row, TI_ID_LENGTH], data[row, off:off + n], n, ci)
        data[row, off + ci] = np.uint8((c ^ ints[row, TI_CRC_XOR]) & 0xFF)
    return n


@njit
def transmit(ints, sigs, data, k, y, overdue_only):  # pragma: no cover - compiled
    """Send every armed frame due at grid index ``k`` (the end of the tick whose outputs are ``y``).

    ``overdue_only``: only those due before ``k`` (held back once already);
    one due at ``k`` itself waits for the next call. Returns how many waited.
    """
    waiting = 0
    for row in range(ints.shape[0]):
        ints[row, TI_BUSY] = 1
        if ints[row, TI_ARMED] != 0 and overdue_only and k == ints[row, TI_NEXT_K]:
            waiting += 1
        elif ints[row, TI_ARMED] != 0 and k >= ints[row, TI_NEXT_K]:
            every = ints[row, TI_EVERY]
            ints[row, TI_NEXT_K] = (k // every + 1) * every
            pack(ints, sigs, data, row, y)
            length = ints[row, TI_PACKET_LENGTH]
            fd = np.int32(ints[row, TI_FD])
            ok = True
            packet = data[row, TB_PACKET:TB_PACKET + PACKET]
            for a in range(ints[row, TI_ADDRESSES]):
                addr = data[row, TB_ADDRESS + a * ADDRESS:TB_ADDRESS + (a + 1) * ADDRESS]
                if _sendto(fd, data_pointer(packet), length, MSG_DONTWAIT, data_pointer(addr),
                           np.uint32(ints[row, TI_ADDRESS_LENGTH])) != length:
                    ok = False
            if ok:
                ints[row, TI_SENT] += 1
            else:
                ints[row, TI_ERRORS] += 1
            ints[row, TI_LAST_K] = k
        ints[row, TI_BUSY] = 0
    return waiting


class Transmitter:
    """The arrays :func:`transmit` reads and writes for one runtime (rows claimed by :meth:`claim`)."""

    def __init__(self, rows: int = ROWS) -> None:
        self.ints = np.zeros((rows, TI_SIZE), dtype=np.int64)
        self.sigs = np.zeros((rows, SIGNALS, TF_SIZE))
        self.data = np.zeros((rows, TB_SIZE), dtype=np.uint8)
        self.claimed = 0

    def claim(self) -> int:
        """A free row (its frame unarmed until :meth:`arm`); IndexError when all are taken."""
        if self.claimed >= len(self.ints):
            raise IndexError(f"a runtime sends at most {len(self.ints)} frames from its real-time loop")
        self.claimed += 1
        return self.claimed - 1

    def arm(self, row: int, counter: int) -> None:
        self.ints[row, TI_COUNTER] = counter % max(1, int(self.ints[row, TI_MODULO]))
        self.ints[row, TI_ARMED] = 1

    def disarm(self, row: int, wait_s: float = 0.001) -> int:
        """Stop sending ``row``; returns its next counter once no send is in progress."""
        self.ints[row, TI_ARMED] = 0
        deadline = time.monotonic() + wait_s
        # (the system call orders the store above before the loads below, and the loop's BUSY store,
        # made before it read ARMED, is visible by then: a send that saw ARMED set is waited for)
        time.sleep(0)
        while self.ints[row, TI_BUSY] != 0 and time.monotonic() < deadline:
            time.sleep(20e-6)
        return int(self.ints[row, TI_COUNTER])

    def armed(self, row: int) -> bool:
        return bool(self.ints[row, TI_ARMED])

    def set_flags(self, row: int, word: int) -> None:
        """Flag bits (a raw frame word) ORed into every frame of ``row`` from the next one on."""
        self.ints[row, TI_FLAGS] = word

    def sent(self, row: int) -> int:
        return int(self.ints[row, TI_SENT])

    def errors(self, row: int) -> int:
        return int(self.ints[row, TI_ERRORS])

    def regrid(self) -> None:
        """A new grid (index 0 again): every frame is due at its next tick end."""
        self.ints[:, TI_NEXT_K] = 0
