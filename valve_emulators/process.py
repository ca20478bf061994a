"""What the real-time runtimes of one process share: one output thread and the garbage collector.

Every :class:`~valve_emulators.runtime.ValveRuntime` of a process hands its
ticks' outputs to its sinks (topic publishers, CAN status frames) from **one
output thread** (:class:`OutputThread`): it sleeps until the soonest hand-over
of any runtime is due and serves every runtime that is due then. One thread
for six valves instead of six: in a process that hosts several valves and an
ECU emulator (the rig on python-can's virtual bus) the hand-overs no longer
queue for the GIL behind each other's wake-ups.

**The collector.** CPython's full (generation 2) collection walks every
tracked object while holding the GIL: in a rig process (rclpy, numba, six
models; ~180 000 objects after start-up) one took 33-142 ms here, i.e. every
output thread and CAN receive path of the process stood still that long, a
few times a minute (measured with ``gc.callbacks`` during ``bench can``).
While runtimes run, :func:`quiet_gc` moves what start-up built out of the
collector's reach (``gc.freeze``) and leaves the full collection to
:func:`collect_now` (the young generations, which find short-lived cycles,
keep running: ~0.2 ms each). Objects that become garbage only after they
reached the oldest generation are then kept until a runtime stops or
:func:`collect_now` runs; ``bench soak`` reports the process's RSS slope,
which is where such a leak would show.
"""

from __future__ import annotations

import ctypes
import gc
import os
import threading
import time
from typing import Protocol

#: the output thread looks at its runtimes (added, removed, sinks re-rated) at least this often
MAX_PLAN_S = 0.05
_PR_SET_TIMERSLACK = 29
_NO_FULL_COLLECTION = 1 << 30  # generation-1 collections between full ones: never, in practice


def fifo_this_thread(priority: int) -> str:
    """``SCHED_FIFO`` at ``priority`` for the calling thread only (0: left as it is); what it got, as text.

    The real-time thread of a runtime runs at the node's ``realtime_priority``;
    the threads that feed it and drain it (the CAN receive thread, the output
    thread) one and two below, so a frame is taken off the socket as soon as it
    arrives and a status frame goes out at its instant, ahead of the ROS
    executor and everything else in the machine's normal class.
    """
    if priority <= 0:
        return "SCHED_OTHER"
    try:  # pid 0 = the calling thread on Linux
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError) as exc:
        return f"SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})"


#: how far below its real-time thread the other Python threads of a real-time process run (under the CAN
#: receive thread's 1, the output thread's 2 and an ECU emulator's 5)
PYTHON_THREADS_BELOW = 10


def fifo_python_threads(priority: int) -> list[tuple[int, int, int]]:
    """``SCHED_FIFO`` at ``priority`` for every Python thread of this process still in the normal class.

    The feeders of a real-time thread (CAN receive, output) run at ``SCHED_FIFO``
    but need the GIL, and every Python thread of the process takes it: a thread
    in the normal class that holds it while the machine's real-time threads fill
    the cores is not scheduled again for milliseconds, and the feeder waits with
    it (priority inversion through the GIL; measured in docs/realtime.md,
    "Re-measured 2026-12-22 morning"). In a node process the main thread (the ROS
    executor) and the CAN supervision thread are the ones left in the normal
    class; threads they start later inherit the class. Threads of the process
    that never take the GIL (DDS, BLAS) are not touched. 0: nothing.

    Returns what it changed, ``(native id, policy, priority)`` before, for
    :func:`restore_scheduling` (a process that hosts the rig only for a while).
    """
    if priority <= 0:
        return []
    changed = []
    for thread in threading.enumerate():
        tid = thread.native_id
        if tid is None:
            continue
        try:
            policy = os.sched_getscheduler(tid)
            if policy not in (os.SCHED_OTHER, os.SCHED_BATCH):
                continue
            old = os.sched_getparam(tid).sched_priority
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):  # gone meanwhile, or not allowed (no CAP_SYS_NICE)
            continue
        changed.append((tid, policy, old))
    return changed


def restore_scheduling(changed: list[tuple[int, int, int]]) -> None:
    """Put the threads :func:`fifo_python_threads` changed back where they were."""
    for tid, policy, priority in changed:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except (OSError, AttributeError):
            pass


def feeder_priority(realtime_priority: int, below: int) -> int:
    """The priority of a thread that feeds or drains a real-time thread: ``below`` under it (0: normal class)."""
    return realtime_priority - below if realtime_priority > below else 0


def timer_slack_1us() -> None:
    """Wake-ups 1 us after the deadline instead of the default 50 us slack (the calling thread)."""
    try:
        ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, 1000, 0, 0, 0)
    except (OSError, AttributeError):
        pass


class Served(Protocol):
    """What the output thread needs of a runtime."""

    def _due_ns(self) -> int | None:
        """``time.monotonic_ns()`` of its next hand-over, or None (nothing to hand over)."""

    def _serve(self, now_ns: int) -> None:
        """Hand over what is due at ``now_ns`` (and plan the next one)."""


class OutputThread:
    """The process's output thread: started with its first runtime, ended after its last."""

    _shared: OutputThread | None = None
    _shared_lock = threading.Lock()

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._served: list[Served] = []
        self._locks: dict[int, threading.RLock] = {}
        self._thread: threading.Thread | None = None
        self.changed = threading.Event()
        #: SCHED_FIFO priority of the thread: the highest ``output_priority`` of its runtimes (0: normal)
        self.priority = 0
        self.scheduling = "SCHED_OTHER"

    @classmethod
    def shared(cls) -> OutputThread:
        with cls._shared_lock:
            if cls._shared is None:
                cls._shared = cls()
            return cls._shared

    def add(self, runtime: Served) -> None:
        with self._lock:
            if runtime not in self._served:
                self._served.append(runtime)
                self._locks[id(runtime)] = threading.RLock()
                self.priority = max(self.priority, int(getattr(runtime, "output_priority", 0)))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="valve-output", daemon=True)
                self._thread.start()
        self.changed.set()

    def remove(self, runtime: Served) -> None:
        """Stop serving ``runtime``; returns once a hand-over to it in progress has finished."""
        with self._lock:
            if runtime not in self._served:
                return
            self._served.remove(runtime)
            lock = self._locks.pop(id(runtime))
        self.changed.set()
        if threading.current_thread() is not self._thread:
            with lock:
                pass

    def serving(self, runtime: Served) -> bool:
        with self._lock:
            return runtime in self._served

    @property
    def thread(self) -> threading.Thread | None:
        return self._thread

    def _run(self) -> None:
        timer_slack_1us()
        max_plan_ns = int(MAX_PLAN_S * 1e9)
        applied = 0
        while True:
            if self.priority != applied:
                applied = self.priority
                self.scheduling = fifo_this_thread(applied)
            with self._lock:
                served = list(self._served)
                if not served:
                    self._thread = None
                    self.priority = 0  # the next runtime's priority, not the highest one ever served
                    return
            self.changed.clear()
            plan = []
            for rt in served:
                due = rt._due_ns()
                if due is not None:
                    plan.append((due, rt))
            now = time.monotonic_ns()
            if not plan:
                self.changed.wait(MAX_PLAN_S)
                continue
            soonest = min(due for due, _ in plan)
            if soonest > now:
                # a plain sleep: on this class of machine it costs ~55 us of CPU per wake, a timed
                # Event.wait ~95 us; changes are seen within MAX_PLAN_S
                wait = soonest - now
                time.sleep(min(wait, max_plan_ns) * 1e-9)
                if wait > max_plan_ns or self.changed.is_set():
                    continue  # plan again
            woke = time.monotonic_ns()
            plan.sort(key=lambda p: p[0])
            for due, rt in plan:
                if due > woke:
                    break
                with self._lock:
                    lock = self._locks.get(id(rt))
                if lock is None:  # removed meanwhile
                    continue
                with lock:
                    rt._serve(time.monotonic_ns())


class _GcPolicy:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._users = 0
        self._saved: tuple[int, int, int] | None = None
        self.frozen = 0  # objects frozen at the last freeze (gc.get_freeze_count() walks them all: ~20 ms)

    def acquire(self) -> None:
        with self._lock:
            self._users += 1
            if self._users == 1:  # no collection first: garbage frozen with the rest is freed after release
                self._saved = gc.get_threshold()
                gc.set_threshold(self._saved[0], self._saved[1], _NO_FULL_COLLECTION)
            gc.freeze()  # what exists now (this runtime's start-up included) is never walked again
            self.frozen = gc.get_freeze_count()

    def release(self) -> None:
        with self._lock:
            self._users = max(0, self._users - 1)
            if self._users == 0 and self._saved is not None:
                gc.unfreeze()
                self.frozen = 0
                gc.set_threshold(*self._saved)
                self._saved = None

    @property
    def quiet(self) -> bool:
        return self._saved is not None


_GC = _GcPolicy()


def quiet_gc() -> None:
    """A runtime starts: no full collection while any runs (see the module docstring)."""
    _GC.acquire()


def normal_gc() -> None:
    """A runtime stopped: the collector as it was once none runs."""
    _GC.release()


def collect_now() -> int:
    """A full collection now (it holds the GIL for tens of ms in a rig process); returns what it freed."""
    freed = gc.collect()
    gc.freeze()
    _GC.frozen = gc.get_freeze_count()
    return freed


def gc_status() -> dict[str, int | bool]:
    """For diagnostics (cheap: nothing here walks the objects): full collections off, objects frozen."""
    return {"gc_full_collections_off": _GC.quiet, "gc_frozen_objects": _GC.frozen}


__all__ = ["OutputThread", "feeder_priority", "fifo_this_thread", "quiet_gc", "normal_gc", "collect_now", "gc_status",
           "timer_slack_1us", "MAX_PLAN_S"]
