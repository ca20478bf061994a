"""CAN log files: record the bus to, and replay it from, candump ``-L`` (.log), Vector ``.asc`` and ``.blf``.

All formats are python-can's (:class:`can.Logger` and :class:`can.LogReader`
pick the format by the suffix; any suffix they know works, ``.gz`` appended
included): nothing here parses or writes a format itself.

* :class:`BusRecorder` logs every frame on a channel from a bus of its own
  (like ``candump -L``: what every other node sends, command and status
  frames alike), written by python-can's notifier thread, never in a
  sender's;
* :func:`replay` sends a log's frames onto a bus at their recorded spacing
  (like ``canplayer``, through :class:`can.MessageSync`), optionally only
  some IDs, e.g. the command frames of a recorded ECU without the valves'
  status frames (the valves on the bus answer those themselves);
* :func:`write_log` writes frames (:class:`can.Message`) to a log file, e.g.
  the frames an :class:`~.ecu.EcuEmulator` recorded.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Any

import can

from .bus import open_python_can_bus

#: the suffixes docs/can.md documents (python-can knows more: .csv, .trc, .db, .mf4, .txt and .gz of each)
LOG_SUFFIXES = (".log", ".asc", ".blf")


class LogFileError(ValueError):
    """A log file that cannot be written or read (the message says why)."""


def _suffix_ok(path: Path) -> None:
    suffixes = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
    known = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc", ".txt")
    if suffixes.removesuffix(".gz") not in known:
        raise LogFileError(f"{path}: unknown CAN log format {suffixes or '(no suffix)'!r}; use "
                           f"{', '.join(LOG_SUFFIXES)} (candump -L, Vector ASC, Vector BLF)")


def open_writer(path: str | Path) -> can.Listener:
    """python-can's writer for ``path``'s suffix (``.log`` candump -L, ``.asc``, ``.blf``, ...)."""
    path = Path(path)
    _suffix_ok(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return can.Logger(path)
    except (OSError, ValueError) as exc:
        raise LogFileError(f"{path}: {exc}") from exc


def write_log(path: str | Path, frames: Iterable[can.Message]) -> int:
    """Write ``frames`` (in order) to ``path``; returns how many."""
    writer = open_writer(path)
    n = 0
    try:
        for msg in frames:
            writer.on_message_received(msg)
            n += 1
    finally:
        writer.stop()
    return n


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a log file, in file order."""
    path = Path(path)
    _suffix_ok(path)
    if not path.is_file():
        raise LogFileError(f"{path}: no such file")
    try:
        with can.LogReader(path) as reader:
            return list(reader)
    except (OSError, ValueError) as exc:
        raise LogFileError(f"{path}: {exc}") from exc


class BusRecorder:
    """Log every frame on ``channel`` of ``interface`` to ``path`` until :meth:`stop`.

    It opens a bus of its own (no receive filters): on SocketCAN a raw socket
    gets every frame of the interface, the other sockets' of this machine
    included (candump's view); on python-can's virtual bus every frame the
    other buses of the channel send. Frames are written from python-can's
    notifier thread.
    """

    def __init__(self, path: str | Path, interface: str, channel: str, **bus_kwargs: Any) -> None:
        self.path = Path(path)
        self._writer = open_writer(self.path)
        try:
            self.bus = open_python_can_bus(interface, channel, **bus_kwargs)
        except Exception:
            self._writer.stop()
            raise
        self.frames = 0
        self._stopped = False
        self._counter = _Count(self)
        self._notifier = can.Notifier(self.bus, [self._writer, self._counter], timeout=0.1)

    def stop(self) -> int:
        """Flush and close the file, close the bus; returns the frames written (again on a second call)."""
        if self._stopped:
            return self.frames
        self._stopped = True
        self._notifier.stop(timeout=1.0)  # stops its listeners too: the writer flushes and closes the file
        self.bus.shutdown()
        return self.frames

    def __enter__(self) -> BusRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class _Count(can.Listener):
    def __init__(self, recorder: BusRecorder) -> None:
        self.recorder = recorder

    def on_message_received(self, msg: can.Message) -> None:
        self.recorder.frames += 1


def replay(bus: can.BusABC, path: str | Path, *, skip_ids: Collection[tuple[int, bool]] = (),
           speed: float = 1.0, stop: threading.Event | None = None,
           on_sent: Callable[[can.Message], None] | None = None) -> dict[str, int]:
    """Send the frames of log ``path`` onto ``bus`` at their recorded spacing (``speed`` x faster).

    Frames whose ``(arbitration_id, is_extended_id)`` is in ``skip_ids`` and
    error frames are left out. Timing is python-can's
    :class:`can.MessageSync` (the log's time stamps, gaps over 60 s cut short);
    ``stop`` ends the replay early. Returns counts: ``sent``, ``skipped``,
    ``send_errors``.
    """
    if not speed > 0:
        raise LogFileError(f"replay speed must be > 0, got {speed}")
    frames = read_log(path)
    skip = set(skip_ids)
    kept = [m for m in frames if not m.is_error_frame and (m.arbitration_id, m.is_extended_id) not in skip]
    counts = {"sent": 0, "skipped": len(frames) - len(kept), "send_errors": 0}
    if speed != 1.0 and kept:
        t0 = kept[0].timestamp
        for m in kept:
            m.timestamp = t0 + (m.timestamp - t0) / speed
    for msg in can.MessageSync(kept, timestamps=True, gap=0.0):
        if stop is not None and stop.is_set():
            break
        out = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                          is_remote_frame=msg.is_remote_frame, dlc=msg.dlc, data=bytes(msg.data), is_fd=msg.is_fd,
                          bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
        try:
            bus.send(out)
            counts["sent"] += 1
        except (can.CanError, OSError):
            counts["send_errors"] += 1
            continue
        if on_sent is not None:
            on_sent(out)
    return counts
