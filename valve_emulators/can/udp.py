"""CAN between the processes of one host without kernel CAN: the ``udp_loopback`` interface.

python-can's ``virtual`` bus exists in one process only, so on a host without
vcan (a laptop, a container, macOS) the valve nodes and the ECU had to share
one interpreter. This bus carries CAN frames as UDP multicast datagrams on the
loopback interface instead, so every valve node can be a process of its own,
as on SocketCAN, and an ECU written with python-can can be anywhere on the
host (``can.Bus(interface="udp_loopback", channel="vcan0")``: the interface
is registered with python-can through the ``can.interface`` entry point).

How it keeps SocketCAN's properties:

* **Broadcast**: a frame reaches every bus on the channel that accepts it
  (the sender's own socket only with ``receive_own_messages``).
* **Filters act before a thread wakes**: every CAN ID has its own multicast
  group (``239.x.y.z``, RFC 2365 administratively scoped), and a bus joins
  only the groups of the IDs its ``can_filters`` name exactly; the IP stack
  drops the rest, as SocketCAN's kernel filters do (``IP_MULTICAST_ALL`` off,
  so a socket gets only its own groups). A bus without filters, or with a
  masked filter, joins the channel's *all* group, to which every frame is also
  sent; python-can then applies the filters exactly.
* **Receive timestamps from the kernel** (``SO_TIMESTAMPNS``, wall clock, as
  SocketCAN's), not from the reading thread; **one instant per frame**: its
  two datagrams (its ID's group, the all group) leave in one ``sendmmsg``
  call made with the GIL held, so a bus with exact filters and one without
  (``candump``'s view) stamp the same frame alike. (Two ``sendto`` calls
  release the GIL between them; a busy Python thread in the sender's process
  then held the second datagram back by the interpreter's 5 ms switch
  interval.)
* **The sender can know when its frame was on the bus** (``stamp_sent``):
  ``last_timestamp`` is then the kernel's receive stamp of the frame just
  sent, the instant every receiver stamps, read back from a socket of the
  sender's own; the instant before the send is off by however long the
  sending thread was preempted (p99 0.3 ms, at most 1 ms in the six-valve
  rig on two cores).
* **It never leaves the machine**: loopback interface, TTL 0.

The channel is a name (``vcan0`` by default, as the rig files say): it picks
the UDP port and is carried in every datagram, so two channels never mix.
Unlike a CAN controller it has no arbitration, error frames or bus-off; a
datagram that finds a full socket buffer is lost, which the E2E counters of
the frames then report.
"""

from __future__ import annotations

import ctypes
import errno
import os
import select
import socket
import struct
import threading
import time
import zlib
from typing import Any

import can

IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux: only the groups this socket joined
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux: kernel receive time, struct timespec
LOOPBACK = "127.0.0.1"
PORT_BASE = 43200
PORT_SPAN = 600
MAX_GROUPS = 16  # per socket (net.ipv4.igmp_max_memberships is 20 by default); more filters: the all group
RCVBUF_BYTES = 1 << 21

_HEADER = struct.Struct("<2sBBIIIB")  # magic, version, flags, channel tag, sender tag, arbitration id, dlc
_MAGIC = b"VE"
_VERSION = 1
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_ALL_KEY = 0xFFFFFF
_TIMESPEC = struct.Struct("@ll")
STANDARD_MASK = 0x7FF
EXTENDED_MASK = 0x1FFFFFFF


def channel_port(channel: str) -> int:
    """The UDP port of a channel name (several names may share one; the tag in each datagram separates them)."""
    return PORT_BASE + zlib.crc32(channel.encode()) % PORT_SPAN


def channel_tag(channel: str) -> int:
    return zlib.crc32(b"valve_emulators/" + channel.encode())


def group_key(arbitration_id: int, extended: bool) -> int:
    """The 24-bit group key of a CAN ID: the 11-bit ID itself, or a fold of the 29-bit ID with bit 23 set."""
    if not extended:
        return arbitration_id & STANDARD_MASK
    key = 0x800000 | ((arbitration_id ^ (arbitration_id >> 23)) & 0x7FFFFF)
    return 0xFFFFFE if key == _ALL_KEY else key


def group_address(key: int) -> str:
    return f"239.{(key >> 16) & 0xFF}.{(key >> 8) & 0xFF}.{key & 0xFF}"


def exact_ids(filters: can.typechecking.CanFilters | None) -> list[tuple[int, bool]] | None:
    """The (ID, extended) of every filter that names one ID exactly; None if any filter is wider (or none given)."""
    if not filters:
        return None
    out = []
    for f in filters:
        can_id, mask = int(f["can_id"]), int(f["can_mask"])
        extended = f.get("extended")
        if extended is None:
            extended = can_id > STANDARD_MASK
        full = EXTENDED_MASK if extended else STANDARD_MASK
        if mask & full != full:
            return None
        out.append((can_id & full, bool(extended)))
    return out


def _sockaddr_in(address: str, port: int) -> bytes:
    """``struct sockaddr_in`` (Linux: family in host order, port and address in network order)."""
    return struct.pack("=H", socket.AF_INET) + struct.pack("!H", port) + socket.inet_aton(address) + bytes(8)


def _receive_socket(port: int, rcvbuf: int = 0) -> tuple[socket.socket, bool]:
    """A non-blocking UDP socket bound to ``port`` that gets only the groups it joins; (it, kernel-stamped)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        try:
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError:  # not Linux: the channel tag and python-can's filters still separate the traffic
            pass
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            stamped = True
        except OSError:
            stamped = False
        if rcvbuf:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            except OSError:
                pass
        sock.bind(("", port))
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock, stamped


def _membership(sock: socket.socket, option: int, key: int) -> None:
    """Join (``IP_ADD_MEMBERSHIP``) or leave the group of ``key`` on the loopback interface."""
    sock.setsockopt(socket.IPPROTO_IP, option, socket.inet_aton(group_address(key)) + socket.inet_aton(LOOPBACK))


MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0x40)
_PACKET_MAX = 128  # bytes of a datagram buffer (header and up to 64 data bytes)
_CONTROL = 64  # bytes of ancillary data (one SCM_TIMESTAMPNS)
_CMSG = struct.Struct("@Nii")  # struct cmsghdr: length, level, type (the data follows, aligned)


class _Iovec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("length", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):
    _fields_ = [("name", ctypes.c_void_p), ("namelen", ctypes.c_uint32), ("iov", ctypes.POINTER(_Iovec)),
                ("iovlen", ctypes.c_size_t), ("control", ctypes.c_void_p), ("controllen", ctypes.c_size_t),
                ("flags", ctypes.c_int)]


class _Mmsghdr(ctypes.Structure):
    _fields_ = [("hdr", _Msghdr), ("length", ctypes.c_uint)]


def _libc() -> Any:
    """libc's ``sendmmsg`` and ``recvmsg`` called *with the GIL held* (``PyDLL``), or None where there are none.

    A non-blocking call of a few microseconds needs no GIL release; releasing
    it costs the caller up to the switch interval to get it back when
    another thread of its process is busy in Python.
    """
    try:
        lib = ctypes.PyDLL(None, use_errno=True)
        send, recv = lib.sendmmsg, lib.recvmsg
    except (OSError, AttributeError):
        return None
    send.argtypes = [ctypes.c_int, ctypes.POINTER(_Mmsghdr), ctypes.c_uint, ctypes.c_int]
    send.restype = ctypes.c_int
    recv.argtypes = [ctypes.c_int, ctypes.POINTER(_Msghdr), ctypes.c_int]
    recv.restype = ctypes.c_ssize_t
    return lib


_LIBC = _libc() if os.name == "posix" else None


class _FrameSender:
    """Both datagrams of a frame (its ID's group, the all group) in one non-blocking ``sendmmsg``, GIL held.

    :meth:`send` returns how many of the two it sent: fewer where it cannot
    (no ``sendmmsg``, a full socket buffer), and the caller sends the rest
    the slow way.
    """

    def __init__(self, fd: int, port: int) -> None:
        self._fd = fd
        self._port = port
        self._buffer = ctypes.create_string_buffer(_PACKET_MAX)
        self._iov = _Iovec(ctypes.addressof(self._buffer), 0)
        self._msgs = (_Mmsghdr * 2)()
        self._all = ctypes.create_string_buffer(_sockaddr_in(group_address(_ALL_KEY), port), 16)
        self._names: dict[int, Any] = {}
        self._lock = threading.Lock()
        for m in self._msgs:
            m.hdr.iov = ctypes.pointer(self._iov)
            m.hdr.iovlen = 1
            m.hdr.namelen = 16
        self._msgs[1].hdr.name = ctypes.addressof(self._all)

    def send(self, packet: bytes, key: int) -> int:
        if _LIBC is None or len(packet) > _PACKET_MAX:
            return 0
        name = self._names.get(key)
        if name is None:
            name = self._names[key] = ctypes.create_string_buffer(_sockaddr_in(group_address(key), self._port), 16)
        with self._lock:
            ctypes.memmove(self._buffer, packet, len(packet))
            self._iov.length = len(packet)
            self._msgs[0].hdr.name = ctypes.addressof(name)
            sent = _LIBC.sendmmsg(self._fd, self._msgs, 2, MSG_DONTWAIT)
        if sent >= 0:
            return sent
        code = ctypes.get_errno()
        if code not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS):
            raise OSError(code, os.strerror(code))
        return 0


class _SentStamps:
    """The kernel's receive stamp of each frame a bus sends, read back from a socket of its own.

    The socket joins the group of every ID the bus sends (on its first send)
    and gets its datagrams as every receiver does, stamped alike; on
    loopback they are queued before ``sendmmsg`` returns, so one
    non-blocking ``recvmsg`` (GIL held) right after the send finds them.
    """

    def __init__(self, port: int) -> None:
        self.sock, _stamped = _receive_socket(port)  # (unstamped: stamp() finds no stamp, the send's instant)
        self._joined: set[int] = set()
        self._buffer = ctypes.create_string_buffer(_PACKET_MAX)
        self._control = ctypes.create_string_buffer(_CONTROL)
        self._iov = _Iovec(ctypes.addressof(self._buffer), _PACKET_MAX)
        self._msg = _Msghdr()
        self._msg.iov = ctypes.pointer(self._iov)
        self._msg.iovlen = 1

    def join(self, key: int) -> None:
        if key not in self._joined:
            _membership(self.sock, socket.IP_ADD_MEMBERSHIP, key)
            self._joined.add(key)

    def stamp(self, packet: bytes) -> float | None:
        """The receive stamp of ``packet`` (this bus's datagram just sent), None if it is not (yet) there.

        Datagrams before it (of frames whose stamp nobody read, or of another
        sender on the same ID) are dropped on the way.
        """
        if _LIBC is None:
            return None
        fd, msg = self.sock.fileno(), self._msg
        for _ in range(256):
            msg.control = ctypes.addressof(self._control)
            msg.controllen = _CONTROL
            msg.flags = 0
            n = _LIBC.recvmsg(fd, ctypes.byref(msg), MSG_DONTWAIT)
            if n < 0:
                return None
            if n != len(packet) or self._buffer.raw[:n] != packet:
                continue
            if msg.controllen >= _CMSG.size + _TIMESPEC.size:
                _length, level, kind = _CMSG.unpack_from(self._control.raw)
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    seconds, nanoseconds = _TIMESPEC.unpack_from(self._control.raw, _CMSG.size)
                    return seconds + nanoseconds * 1e-9
            return None
        return None

    def close(self) -> None:
        self.sock.close()


_works: bool | None = None


def loopback_works(timeout: float = 0.5) -> bool:
    """Whether this host carries the bus: a frame sent on a probe channel comes back (asked once per process).

    (A host whose loopback interface drops multicast, or whose firewall
    does, gets False; ``auto`` then falls back to python-can's virtual bus.)
    """
    global _works
    if _works is None:
        name = f"probe-{os.getpid()}-{os.urandom(4).hex()}"
        bus = None
        try:
            bus = LoopbackUdpBus(name, receive_own_messages=True,
                                 can_filters=[{"can_id": 0x7FF, "can_mask": STANDARD_MASK, "extended": False}])
            bus.send(can.Message(arbitration_id=0x7FF, data=b"probe", is_extended_id=False))
            msg = bus.recv(timeout)
            _works = msg is not None and bytes(msg.data) == b"probe"
        except (can.CanError, OSError):
            _works = False
        finally:
            if bus is not None:
                bus.shutdown()
    return _works


class LoopbackUdpBus(can.BusABC):
    """A python-can bus whose frames are UDP multicast datagrams on this host (see the module docstring).

    ``channel``: the bus name (``vcan0``); ``can_filters``: as for any
    python-can bus (exact IDs act in the IP stack); ``receive_own_messages``:
    as on SocketCAN; ``stamp_sent`` (also settable later, :attr:`stamp_sent`):
    :attr:`last_timestamp` is the kernel's receive stamp of the frame just sent.
    """

    def __init__(self, channel: Any = "vcan0", can_filters: can.typechecking.CanFilters | None = None,
                 receive_own_messages: bool = False, fd: bool = False, stamp_sent: bool = False,
                 **kwargs: Any) -> None:
        self.channel_info = f"udp_loopback {channel} (multicast on {LOOPBACK}, port {channel_port(str(channel))})"
        self._name = str(channel)
        self._port = channel_port(self._name)
        self._tag = channel_tag(self._name)
        self._me = int.from_bytes(os.urandom(4), "little")
        self.receive_own_messages = receive_own_messages
        self._fd = fd
        self._joined: set[int] = set()
        self.last_timestamp = 0.0  # of the newest frame this bus sent
        self._stamps: _SentStamps | None = None
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
            self._rx, self._stamped = _receive_socket(self._port, RCVBUF_BYTES)
        except OSError as exc:
            self._tx.close()
            raise can.CanInitializationError(f"udp_loopback {channel}: {exc}") from exc
        self._ancillary = socket.CMSG_SPACE(_TIMESPEC.size) if self._stamped else 0
        self._sender = _FrameSender(self._tx.fileno(), self._port)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.stamp_sent = stamp_sent

    @property
    def stamp_sent(self) -> bool:
        """Whether :attr:`last_timestamp` is the kernel's receive stamp of the frame just sent.

        (Else, and where the stamp cannot be read back, the wall-clock instant
        just before the send.) It costs a socket and one ``recvmsg`` per send.
        """
        return self._stamps is not None

    @stamp_sent.setter
    def stamp_sent(self, on: bool) -> None:
        if on and self._stamps is None and _LIBC is not None:
            try:
                self._stamps = _SentStamps(self._port)
            except OSError as exc:
                raise can.CanOperationError(f"udp_loopback {self._name}: stamp_sent: {exc}") from exc
        elif not on and self._stamps is not None:
            self._stamps.close()
            self._stamps = None

    # -- filters: group membership ----------------------------------------------------------
    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        ids = exact_ids(filters)
        wanted = ({_ALL_KEY} if ids is None or len(ids) > MAX_GROUPS
                  else {group_key(i, ext) for i, ext in ids})
        for key in self._joined - wanted:
            self._membership(socket.IP_DROP_MEMBERSHIP, key)
        for key in wanted - self._joined:
            self._membership(socket.IP_ADD_MEMBERSHIP, key)
        self._joined = wanted

    def _membership(self, option: int, key: int) -> None:
        try:
            _membership(self._rx, option, key)
        except OSError as exc:
            raise can.CanOperationError(f"udp_loopback {self._name}: group {group_address(key)}: {exc}") from exc

    @property
    def groups(self) -> list[str]:
        """The multicast groups this bus receives (what the IP stack filters by)."""
        return sorted(group_address(k) for k in self._joined)

    # -- send / receive ---------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = bytes(msg.data)
        flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
                 | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
                 | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
        packet = _HEADER.pack(_MAGIC, _VERSION, flags, self._tag, self._me, msg.arbitration_id, msg.dlc) + data
        key = group_key(msg.arbitration_id, msg.is_extended_id)
        stamps = self._stamps
        if stamps is not None:
            stamps.join(key)
        t = time.time()
        try:
            sent = self._sender.send(packet, key)
            if sent < 1:
                self._tx.sendto(packet, (group_address(key), self._port))
            if sent < 2:
                self._tx.sendto(packet, (group_address(_ALL_KEY), self._port))
        except OSError as exc:
            raise can.CanOperationError(f"udp_loopback {self._name}: send: {exc}") from exc
        self.last_timestamp = (stamps.stamp(packet) if stamps is not None else None) or t

    def raw_endpoint(self, arbitration_id: int, extended: bool, dlc: int) -> tuple[int, bytes, int, list[bytes]]:
        """``(socket, packet, data offset, addresses)``: how compiled code sends one classic data frame as
        :meth:`send` does (the packet with zero data; ``struct sockaddr_in`` of the ID's group and the all-group)."""
        packet = _HEADER.pack(_MAGIC, _VERSION, _EXT if extended else 0, self._tag, self._me, arbitration_id,
                              dlc) + bytes(dlc)
        addresses = [_sockaddr_in(group_address(key), self._port)
                     for key in (group_key(arbitration_id, extended), _ALL_KEY)]
        return self._tx.fileno(), packet, _HEADER.size, addresses

    def raw_receive(self) -> tuple[int, int]:
        """``(socket, channel tag)``: how compiled code reads this bus's frames itself (:mod:`..stepper.receive`):
        the receive socket (non-blocking, kernel-stamped, joined to the groups of the filters) and the tag a
        datagram of this channel carries. Whoever reads it must be the socket's only reader."""
        return self._rx.fileno(), self._tag

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                packet, ancdata, _, _ = self._rx.recvmsg(_HEADER.size + 64, self._ancillary)
            except BlockingIOError:
                wait = None if deadline is None else max(0.0, deadline - time.monotonic())
                try:
                    ready, _, _ = select.select([self._rx], [], [], wait)
                except (OSError, ValueError) as exc:
                    raise can.CanOperationError(f"udp_loopback {self._name}: receive: {exc}") from exc
                if not ready:
                    return None, False
                continue
            except OSError as exc:
                raise can.CanOperationError(f"udp_loopback {self._name}: receive: {exc}") from exc
            msg = self._decode(packet, ancdata)
            if msg is not None:
                return msg, False  # python-can applies the filters exactly (a fold may share a group)

    def _decode(self, packet: bytes, ancdata: list[tuple[int, int, bytes]]) -> can.Message | None:
        if len(packet) < _HEADER.size:
            return None
        magic, version, flags, tag, sender, arbitration_id, dlc = _HEADER.unpack_from(packet)
        if magic != _MAGIC or version != _VERSION or tag != self._tag:
            return None
        own = sender == self._me
        if own and not self.receive_own_messages:
            return None
        stamp = None
        for level, kind, value in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
                seconds, nanoseconds = _TIMESPEC.unpack_from(value)
                stamp = seconds + nanoseconds * 1e-9
        return can.Message(timestamp=time.time() if stamp is None else stamp, arbitration_id=arbitration_id,
                           is_extended_id=bool(flags & _EXT), is_remote_frame=bool(flags & _RTR),
                           is_error_frame=bool(flags & _ERR), is_fd=bool(flags & _FD),
                           bitrate_switch=bool(flags & _BRS), error_state_indicator=bool(flags & _ESI),
                           dlc=dlc, data=packet[_HEADER.size:], channel=self._name, is_rx=not own)

    def fileno(self) -> int:
        return self._rx.fileno()

    @property
    def state(self) -> can.BusState:
        return can.BusState.ACTIVE

    def shutdown(self) -> None:
        super().shutdown()
        self.stamp_sent = False
        for sock in (self._tx, self._rx):
            try:
                sock.close()
            except OSError:
                pass
