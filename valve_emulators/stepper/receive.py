"""Command frames read by the compiled real-time loop itself: the receive path without the GIL.

A :class:`Receiver` holds one socket -- the bus's own receive socket, with
its kernel filters (SocketCAN ``CAN_RAW``) or multicast groups
(``udp_loopback``) -- and up to :data:`ROWS` command frames. Each time the
loop wakes for a tick, :func:`receive` (called by :func:`.realtime.rt_chunk`,
no GIL) reads every datagram waiting on that socket (``recvmsg``,
``MSG_DONTWAIT``: the loop never blocks on the network) with the kernel's
receive stamp (``SO_TIMESTAMPNS``), and for a frame of one of its rows checks,
in the order and with the drop reasons of the Python decoder
(:class:`valve_emulators.can.frames.FrameDecoder`):

* a classic data frame (not remote, not CAN FD) of the DBC length;
* the CRC-8 (table driven, over the data ID and every byte but the CRC byte);
* the alive counter (:class:`valve_emulators.can.e2e.CounterCheck`: a repeat
  is dropped, a step above ``max_delta`` is a jump, the reference follows);
* every signal's raw value inside its DBC range; each value is then clipped
  to the signal's range and, like :meth:`~valve_emulators.runtime.ValveRuntime.submit_ns`,
  rejected outside the model's input bounds;

and puts one input event per signal into the loop's own ring, at the frame's
receive instant. So a command received inside a tick is applied inside that
tick, at its instant, by the tick itself: no Python thread wakes for it, and
none can make it late (the replays of :mod:`.realtime` then have nothing to
repair).

The command timeout is the loop's too (:func:`supervise`): no valid frame for
``timeout`` ns applies the fail-safe values at that instant, again every
``every`` ns while it lasts (they feed the runtime's watchdog as the Python
endpoint's fail-safe publications did), and forgets the counter reference; the
next valid frame ends it. The endpoint (:class:`valve_emulators.can.bridge.CanBridge`)
reads the counts and states from these arrays to keep its flags (Fault),
diagnostics and drop counters; what a frame means -- which signals, which
inputs, the E2E profile -- is written by :mod:`valve_emulators.can.compiled`,
and a test checks that this decoder gives what the Python one gives, frame by
frame.

Error frames (SocketCAN) are counted and the newest one kept for the bus
supervisor; a failed ``recvmsg`` (other than "nothing waiting") stops the
drain and is counted with its ``errno`` for the supervisor to handle (the
endpoint then disarms the receiver before it closes the socket).
"""

from __future__ import annotations

import time

import numpy as np
from numba import carray, types

from ..jit import njit
from .clock import data_pointer
from .transmit import TB_DATA_ID, crc8

ROWS = 4  # command frames per receiver
SIGNALS = 16  # signals per frame
PATTERNS = 16  # counter bit patterns (a counter of up to 4 bits)
PACKET = 128  # bytes of the receive buffer
DELAYS = 1024  # receive delays kept for the endpoint's statistics
DRAIN_MAX = 256  # datagrams read in one wake at most
MSG_DONTWAIT = 0x40
EAGAIN = 11
EINTR = 4
SOL_SOCKET = 1
SCM_TIMESTAMPNS = 35
NEVER = -(1 << 62)

FORMAT_UDP = 0  # a udp_loopback datagram (valve_emulators.can.udp)
FORMAT_CAN_RAW = 1  # SocketCAN CAN_RAW: struct can_frame (16 bytes) or canfd_frame (72)
UDP_HEADER = 17  # magic (2), version, flags, channel tag (4), sender (4), arbitration ID (4), dlc
UDP_EXT, UDP_RTR, UDP_ERR, UDP_FD = 1, 2, 4, 8
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_MTU, CANFD_MTU = 16, 72

# int64 ``ints[0, :]``: the socket
RS_ARMED = 0  # Python: 1 = the loop reads the socket
RS_BUSY = 1  # the loop: 1 while it reads (Python waits for 0 after disarming)
RS_FD = 2
RS_FORMAT = 3
RS_TAG = 4  # udp_loopback: the channel tag a datagram must carry
RS_ROWS = 5  # frames in use (rows 1 .. RS_ROWS)
RS_DATAGRAMS = 6  # datagrams read, cumulative
RS_FOREIGN = 7  # datagrams that are not CAN frames of this channel, cumulative
RS_OTHER_IDS = 8  # frames of an ID no row has (a shared multicast group), cumulative
RS_ERRORS = 9  # failed reads, cumulative
RS_ERRNO = 10  # errno of the newest failed read
RS_ERROR_FRAMES = 11  # CAN error frames, cumulative
RS_ERR_ID = 12  # the newest error frame: its CAN ID
RS_ERR_DATA = 13  # its 8 data bytes (little-endian)
RS_DELAY_SEQ = 14  # receive delays written to ``delays`` (slot seq % DELAYS), cumulative
RS_EV_DROPPED = 15  # input events (from Python or from frames) that found the loop's ring full, cumulative
RS_TIMESPEC = 16  # .. + 2: the loop's scratch for reading CLOCK_REALTIME
RS_SIZE = 18

# int64 ``ints[1 + row, :]``: a command frame
RI_ID = 0
RI_EXT = 1
RI_LENGTH = 2  # data bytes
RI_SIGNALS = 3
RI_CRC_INDEX = 4  # -1: none
RI_CRC_INIT = 5
RI_CRC_XOR = 6
RI_ID_LENGTH = 7  # bytes of data ID before the data in the CRC
RI_COUNTER_MASK = 8  # the counter's bits in the little-endian frame word
RI_COUNTER_VALUES = 9  # 2 ** the counter's bits (patterns in use)
RI_MODULO = 10
RI_MAX_DELTA = 11
RI_REFERENCE = 12  # the counter reference (-1: accept any next)
RI_FRAMES = 13  # frames of this ID, cumulative
RI_VALID = 14
RI_NOT_DATA = 15  # drops, cumulative, one per reason (in the Python decoder's order)
RI_WRONG_LENGTH = 16
RI_BAD_CRC = 17
RI_REPEATED = 18
RI_JUMP = 19
RI_OUT_OF_RANGE = 20
RI_REJECTED = 21  # values outside the model's input bounds (the frame itself valid), cumulative
RI_LAST_VALID = 22  # ns (CLOCK_MONOTONIC) receive instant of the newest valid frame
RI_LAST_COUNTER = 23
RI_OOR_SIGNAL = 24  # the newest out-of-range drop: the signal's index
RI_OOR_RAW = 25  # and its raw value
RI_TIMEOUT = 26  # ns without a valid frame before the fail-safe applies (0: no timeout here)
RI_EVERY = 27  # ns between fail-safe applications while timed out
RI_TIMED_OUT = 28  # 1 while timed out
RI_TIMEOUTS = 29  # cumulative
RI_LAST_FAILSAFE = 30  # ns instant of the newest fail-safe application
RI_DROP = 31  # the newest drop's reason (RI_NOT_DATA .. RI_OUT_OF_RANGE; 0: none yet)
RI_PATTERN = 32  # .. + PATTERNS: the counter's bits for each value
RI_SIZE = RI_PATTERN + PATTERNS

# float64 ``sigs[row, signal, :]``
RF_INPUT = 0  # the model input it sets
RF_START = 1  # bit
RF_LENGTH = 2  # bits
RF_SIGNED = 3
RF_SCALE = 4
RF_OFFSET = 5
RF_RAW_MIN = 6  # the DBC range in raw units (outside: the frame is dropped)
RF_RAW_MAX = 7
RF_MIN = 8  # the physical range the value is clipped to
RF_MAX = 9
RF_LOW = 10  # the model's input bounds (outside: the value is rejected)
RF_HIGH = 11
RF_FAILSAFE = 12  # the value on a command timeout (NaN: none)
RF_VALUE = 13  # the loop's scratch: the value decoded from the newest frame
RF_SIZE = 14

# uint8 ``data[row, :]``: the CRC table and data ID, laid out as a transmitter's (:func:`.transmit.crc8`)
TB_SIZE = TB_DATA_ID + 8

# uint64 ``io``: struct msghdr (7 words), struct iovec (2), the control buffer (8: one SCM_TIMESTAMPNS)
IO_CONTROLLEN = 5
IO_FLAGS = 6
IO_IOVEC = 7
IO_CONTROL = 9
IO_CONTROL_BYTES = 64
IO_SIZE = IO_CONTROL + IO_CONTROL_BYTES // 8

_recvmsg = types.ExternalFunction("recvmsg", types.intp(types.int32, types.voidptr, types.int32))
_errno_location = types.ExternalFunction("__errno_location", types.CPointer(types.int32)())


@njit
def _u32(buf, at):  # pragma: no cover - compiled
    """The little-endian 32-bit word at ``buf[at:at + 4]``."""
    return (np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8) | (np.int64(buf[at + 2]) << 16)
            | (np.int64(buf[at + 3]) << 24))


@njit
def put_event(ev_ns, ev_idx, ev_val, ev_ctr, t_ns, index, value):  # pragma: no cover - compiled
    """One event into the loop's own ring (producer and consumer: the loop); False if it is full."""
    n = ev_ns.shape[0]
    head = ev_ctr[0]
    if head - ev_ctr[1] >= n - 1:
        return False
    slot = head % n
    ev_ns[slot] = t_ns
    ev_idx[slot] = index
    ev_val[slot] = value
    ev_ctr[0] = head + 1
    return True


@njit
def sort_pending(ev_ns, ev_idx, ev_val, ev_ctr):  # pragma: no cover - compiled
    """The events not yet consumed in receive-instant order (stable: arrival order within one instant)."""
    n = ev_ns.shape[0]
    tail = ev_ctr[1]
    for a in range(tail + 1, ev_ctr[0]):
        sa = a % n
        t, i, v = ev_ns[sa], ev_idx[sa], ev_val[sa]
        b = a - 1
        while b >= tail and ev_ns[b % n] > t:
            sb, sc = b % n, (b + 1) % n
            ev_ns[sc], ev_idx[sc], ev_val[sc] = ev_ns[sb], ev_idx[sb], ev_val[sb]
            b -= 1
        sc = (b + 1) % n
        ev_ns[sc], ev_idx[sc], ev_val[sc] = t, i, v


@njit
def check_frame(ints, sigs, data, row, frame, length, not_data):  # pragma: no cover - compiled
    """The drop reason (an ``RI_`` index) of the data bytes ``frame[:length]`` of ``row``, or 0 with the
    clipped physical values in ``sigs[row, :, RF_VALUE]``; the counter reference follows as in the Python decoder."""
    r = 1 + row
    if not_data:
        return RI_NOT_DATA
    if length != ints[r, RI_LENGTH]:
        return RI_WRONG_LENGTH
    ci = ints[r, RI_CRC_INDEX]
    if ci >= 0:
        c = crc8(data, row, ints[r, RI_CRC_INIT], ints[r, RI_ID_LENGTH], frame, length, ci)
        if np.int64(frame[ci]) != ((c ^ ints[r, RI_CRC_XOR]) & 0xFF):
            return RI_BAD_CRC
    word = np.uint64(0)
    for i in range(length):
        word |= np.uint64(frame[i]) << np.uint64(8 * i)
    bits = np.int64(word & np.uint64(ints[r, RI_COUNTER_MASK]))
    counter = ints[r, RI_COUNTER_VALUES]  # (no pattern matches: beyond the modulo, a jump)
    for c in range(ints[r, RI_COUNTER_VALUES]):
        if ints[r, RI_PATTERN + c] == bits:
            counter = c
            break
    modulo = ints[r, RI_MODULO]
    if counter >= modulo:
        return RI_JUMP
    ref = ints[r, RI_REFERENCE]
    if ref >= 0:
        delta = (counter - ref) % modulo
        if delta == 0:
            return RI_REPEATED
        ints[r, RI_REFERENCE] = counter
        if delta > ints[r, RI_MAX_DELTA]:
            return RI_JUMP
    else:
        ints[r, RI_REFERENCE] = counter
    ints[r, RI_LAST_COUNTER] = counter
    for s in range(ints[r, RI_SIGNALS]):
        length_s = np.int64(sigs[row, s, RF_LENGTH])
        mask = (np.uint64(1) << np.uint64(length_s)) - np.uint64(1) if length_s < 64 else ~np.uint64(0)
        raw = np.int64((word >> np.uint64(np.int64(sigs[row, s, RF_START]))) & mask)
        if sigs[row, s, RF_SIGNED] != 0 and length_s < 64 and (raw >> (length_s - 1)) & 1:
            raw -= np.int64(1) << length_s
        if raw < sigs[row, s, RF_RAW_MIN] or raw > sigs[row, s, RF_RAW_MAX]:
            ints[r, RI_OOR_SIGNAL] = s
            ints[r, RI_OOR_RAW] = raw
            return RI_OUT_OF_RANGE
        v = sigs[row, s, RF_OFFSET] + sigs[row, s, RF_SCALE] * raw
        sigs[row, s, RF_VALUE] = min(max(v, sigs[row, s, RF_MIN]), sigs[row, s, RF_MAX])
    return 0


@njit
def _accept(ints, sigs, row, t_ns, ev_ns, ev_idx, ev_val, ev_ctr, sock):  # pragma: no cover - compiled
    """A valid frame of ``row`` received at ``t_ns``: its values into the ring, the timeout ended."""
    r = 1 + row
    ints[r, RI_VALID] += 1
    if t_ns > ints[r, RI_LAST_VALID]:
        ints[r, RI_LAST_VALID] = t_ns
    ints[r, RI_TIMED_OUT] = 0
    for s in range(ints[r, RI_SIGNALS]):
        v = sigs[row, s, RF_VALUE]
        if v < sigs[row, s, RF_LOW] or v > sigs[row, s, RF_HIGH]:
            ints[r, RI_REJECTED] += 1
        elif not put_event(ev_ns, ev_idx, ev_val, ev_ctr, t_ns, np.int64(sigs[row, s, RF_INPUT]), v):
            sock[RS_EV_DROPPED] += 1


@njit
def receive(ints, sigs, data, io, buf, delays, now_ns, real_ns, ev_ns, ev_idx, ev_val, ev_ctr):  # pragma: no cover
    """Read what waits on the socket of an armed receiver into the ring (see the module docstring).

    ``now_ns``/``real_ns``: CLOCK_MONOTONIC and CLOCK_REALTIME read together
    (a receive stamp is converted by their difference). Returns datagrams read.
    """
    sock = ints[0]
    sock[RS_BUSY] = 1
    if sock[RS_ARMED] == 0:
        sock[RS_BUSY] = 0
        return 0
    fd = np.int32(sock[RS_FD])
    udp = sock[RS_FORMAT] == FORMAT_UDP
    rows = sock[RS_ROWS]
    n_read = 0
    for _ in range(DRAIN_MAX):
        io[IO_CONTROLLEN] = IO_CONTROL_BYTES
        io[IO_FLAGS] = 0
        n = _recvmsg(fd, data_pointer(io), np.int32(MSG_DONTWAIT))
        if n < 0:
            e = carray(_errno_location(), 1)[0]
            if e != EAGAIN and e != EINTR:
                sock[RS_ERRORS] += 1
                sock[RS_ERRNO] = e
            break
        n_read += 1
        sock[RS_DATAGRAMS] += 1
        # the kernel's receive stamp (CLOCK_REALTIME) on the loop's clock; none, or implausible: now
        t_ns = now_ns
        if io[IO_CONTROLLEN] >= 32 and io[IO_CONTROL + 1] == np.uint64(SOL_SOCKET | (SCM_TIMESTAMPNS << 32)):
            age = real_ns - (np.int64(io[IO_CONTROL + 2]) * 1_000_000_000 + np.int64(io[IO_CONTROL + 3]))
            if 0 <= age < 10_000_000_000:
                t_ns = now_ns - age
            seq = sock[RS_DELAY_SEQ]
            delays[seq % delays.shape[0]] = age
            sock[RS_DELAY_SEQ] = seq + 1
        # the frame: ID, flags, data
        if udp:
            if n < UDP_HEADER or buf[0] != 0x56 or buf[1] != 0x45 or buf[2] != 1 or _u32(buf, 4) != sock[RS_TAG]:
                sock[RS_FOREIGN] += 1
                continue
            flags = np.int64(buf[3])
            can_id = _u32(buf, 12)
            ext = 1 if flags & UDP_EXT else 0
            error = flags & UDP_ERR != 0
            not_data = flags & (UDP_RTR | UDP_FD) != 0
            off = UDP_HEADER
            length = n - UDP_HEADER
        else:
            if n != CAN_MTU and n != CANFD_MTU:
                sock[RS_FOREIGN] += 1
                continue
            word = _u32(buf, 0)
            ext = 1 if word & CAN_EFF_FLAG else 0
            error = word & CAN_ERR_FLAG != 0
            can_id = word & (0x1FFFFFFF if ext else 0x7FF)
            not_data = (word & CAN_RTR_FLAG != 0) or n == CANFD_MTU
            off = 8
            length = min(np.int64(buf[4]), 64)
        if error:
            sock[RS_ERROR_FRAMES] += 1
            sock[RS_ERR_ID] = can_id
            e_data = np.int64(0)
            for i in range(min(length, 8)):
                e_data |= np.int64(buf[off + i]) << (8 * i)
            sock[RS_ERR_DATA] = e_data
            continue
        row = -1
        for q in range(rows):
            if ints[1 + q, RI_ID] == can_id and ints[1 + q, RI_EXT] == ext:
                row = q
                break
        if row < 0:
            sock[RS_OTHER_IDS] += 1
            continue
        ints[1 + row, RI_FRAMES] += 1
        reason = check_frame(ints, sigs, data, row, buf[off:], length, not_data)
        if reason != 0:
            ints[1 + row, reason] += 1
            ints[1 + row, RI_DROP] = reason
            continue
        _accept(ints, sigs, row, t_ns, ev_ns, ev_idx, ev_val, ev_ctr, sock)
    sock[RS_BUSY] = 0
    return n_read


@njit
def supervise(ints, sigs, start_ns, end_ns, ev_ns, ev_idx, ev_val, ev_ctr):  # pragma: no cover - compiled
    """Command timeouts of the tick ``[start_ns, end_ns]``: the fail-safe values at the instant each is due."""
    sock = ints[0]
    if sock[RS_ARMED] == 0:
        return
    for row in range(sock[RS_ROWS]):
        r = 1 + row
        timeout = ints[r, RI_TIMEOUT]
        if timeout <= 0:
            continue
        due = NEVER
        if ints[r, RI_TIMED_OUT] == 0:
            if end_ns - ints[r, RI_LAST_VALID] > timeout:
                ints[r, RI_TIMED_OUT] = 1
                ints[r, RI_TIMEOUTS] += 1
                ints[r, RI_REFERENCE] = -1  # accept any counter next
                due = ints[r, RI_LAST_VALID] + timeout
        elif end_ns - ints[r, RI_LAST_FAILSAFE] >= ints[r, RI_EVERY]:
            due = ints[r, RI_LAST_FAILSAFE] + ints[r, RI_EVERY]
        if due == NEVER:
            continue
        if due < start_ns:
            due = start_ns  # (a tick that was not run on time: at its start, not in a tick already run)
        ints[r, RI_LAST_FAILSAFE] = due
        for s in range(ints[r, RI_SIGNALS]):
            v = sigs[row, s, RF_FAILSAFE]
            if np.isfinite(v) and not put_event(ev_ns, ev_idx, ev_val, ev_ctr, due,
                                                np.int64(sigs[row, s, RF_INPUT]), v):
                sock[RS_EV_DROPPED] += 1


class Receiver:
    """The arrays :func:`receive` reads and writes for one runtime (rows claimed by :meth:`claim`)."""

    def __init__(self, rows: int = ROWS) -> None:
        self.ints = np.zeros((1 + rows, RI_SIZE), dtype=np.int64)
        self.sigs = np.zeros((rows, SIGNALS, RF_SIZE))
        self.data = np.zeros((rows, TB_SIZE), dtype=np.uint8)
        self.buf = np.zeros(PACKET, dtype=np.uint8)
        self.io = np.zeros(IO_SIZE, dtype=np.uint64)
        self.delays = np.zeros(DELAYS, dtype=np.int64)
        io = self.io
        io[2] = io.ctypes.data + IO_IOVEC * 8  # msg_iov
        io[3] = 1  # msg_iovlen
        io[4] = io.ctypes.data + IO_CONTROL * 8  # msg_control
        io[IO_CONTROLLEN] = IO_CONTROL_BYTES
        io[IO_IOVEC] = self.buf.ctypes.data
        io[IO_IOVEC + 1] = PACKET
        for r in range(rows):
            self.ints[1 + r, RI_REFERENCE] = -1
        self.claimed = 0

    def claim(self) -> int:
        """A free row (unused until the socket is armed); IndexError when all are taken."""
        if self.claimed >= len(self.sigs):
            raise IndexError(f"a runtime receives at most {len(self.sigs)} frames in its real-time loop")
        self.claimed += 1
        self.ints[0, RS_ROWS] = self.claimed
        return self.claimed - 1

    def row(self, row: int) -> np.ndarray:
        """The int64 fields of frame ``row`` (``RI_`` indices)."""
        return self.ints[1 + row]

    @property
    def socket(self) -> np.ndarray:
        """The int64 fields of the socket (``RS_`` indices)."""
        return self.ints[0]

    def arm(self, fd: int, fmt: int, tag: int = 0) -> None:
        """Read ``fd`` (a non-blocking read never blocks the loop) in the loop from its next wake on.

        Every row's counter reference is forgotten, its timeout restarts now.
        """
        s = self.ints[0]
        s[RS_FD], s[RS_FORMAT], s[RS_TAG] = int(fd), int(fmt), int(tag)
        now = time.monotonic_ns()
        for r in range(self.claimed):
            self.ints[1 + r, RI_REFERENCE] = -1
            self.ints[1 + r, RI_LAST_VALID] = max(int(self.ints[1 + r, RI_LAST_VALID]), now)
        s[RS_ARMED] = 1

    def disarm(self, wait_s: float = 0.005) -> bool:
        """Stop reading; True once no read is in progress (the socket may then be closed)."""
        self.ints[0, RS_ARMED] = 0
        deadline = time.monotonic() + wait_s
        time.sleep(0)  # (see Transmitter.disarm: the store above is visible before the loads below)
        while self.ints[0, RS_BUSY] != 0 and time.monotonic() < deadline:
            time.sleep(20e-6)
        return int(self.ints[0, RS_BUSY]) == 0

    @property
    def armed(self) -> bool:
        return bool(self.ints[0, RS_ARMED])
