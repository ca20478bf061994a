"""The compiled real-time loop: model time locked to the wall clock, without the GIL.

:func:`rt_chunk` (a template, bound per model like ``run_ticks``) advances the
model on a fixed grid of CLOCK_MONOTONIC instants: tick ``k`` covers model
time ``t_base + [k, k+1] dt`` and the wall interval
``origin + [k, k+1] period``; it runs as soon as its end has passed (inputs up
to that instant are known), so **model time is wall time**, one tick behind
at most while the loop keeps up. It runs until Python asks it to return
(``CK_STOP``) or until ``CK_K_END`` ticks (tests, the bench), and needs
nothing from Python in between: the watchdog and the outputs are in here, so
no other thread of the process can delay a tick by holding the GIL.

* On time: sleep to the tick's end (absolute deadline), move what Python
  threads queued in a lock-free ring (:class:`Inbox`) into the loop's own
  ring, read the command frames waiting on an armed
  :class:`~.receive.Receiver`'s socket into it too (checked and decoded here,
  each at the kernel's receive stamp: :mod:`.receive`, which also applies the
  command timeout's fail-safe), take the input
  events received inside the tick, place each at its receive instant inside the tick (the
  tick is split there), integrate with the same ``integrate`` as every other
  path, write the outputs into the output ring, and record the compute time
  and the lag (wall time at the end of the tick minus the wall instant its
  model time stands for). An event that reached the ring only after its
  tick had run is counted (``CK_EV_LATE``, ``CK_EV_LATE_MAX``). If its
  stamp lies in one of the last :data:`REPLAY_TICKS` ticks, the ticks from
  that one on are **run again** from the state it started from (kept in
  ``snap``), with the event at its receive instant among the ones they had
  (``CK_EV_REPLAYED``, ``CK_REPLAYED_TICKS``): a command that needed up to
  that long to reach the ring (the receive thread woke late) acts where it
  would have acted on time. Only those ticks' outputs, already handed over,
  carried the old inputs. Older ones are applied at the start of the
  oldest tick on record (or of the current tick).
* Late (the thread woke after the end of the *next* tick too): the missed
  ticks are run back to back without sleeping -- a catch-up -- each exactly as
  it would have run on time (same span, same inputs at their receive
  instants). A catch-up is counted (``CK_CATCHUPS``, ``CK_LATE`` ticks,
  ``CK_MAX_CATCHUP`` longest), never skipped.
* Very late (more than ``CK_MAX_LATE`` ticks behind, e.g. the process was
  stopped): the work is bounded; model time jumps forward to the newest due
  tick with the state held (``CK_JUMPS``, ``CK_JUMPED`` ticks), so the lag is
  back within one tick at once.
* Frames: after a tick that ended on time, the armed frames of a
  :class:`~.transmit.Transmitter` that are due are packed from its outputs and
  sent from here (:func:`~.transmit.transmit`): a status frame leaves within
  microseconds of the end of the tick it describes, whatever holds the GIL.
* Watchdog: with ``CK_WD_TIMEOUT`` > 0, no event on a ``watched`` input for
  that long applies the ``safe`` inputs at the start of a tick (``CK_WD_TRIPPED``,
  ``CK_WD_TRIPS``); the next watched event clears it. An event feeds it with
  the instant it arrived (its tick's start if its receive stamp is older: a
  command relayed late is still a command arriving).

Statistics go to ``hist`` (compute time per tick in microseconds, lag per tick
in 1/:data:`LAG_BINS_PER_TICK` ticks; cumulative) and ``clock``; the
per-report maxima are zeroed by the loop when Python sets ``CK_RESET``.

Ring protocol (single consumer): a producer fills slot ``head % N`` then
advances ``head`` (Python producers of the :class:`Inbox` take its lock among
themselves); the loop consumes from ``tail``. The loop's own ring (``ev_*``;
the runtime's ``events``) has the loop as its only producer and consumer: it
keeps the events not yet due in receive order (:func:`~.receive.sort_pending`)
and what the replays below need. The output ring the other
way round: the loop fills slot ``seq % N`` then advances ``CK_OUT_SEQ``.
Plain stores are not reordered with each other on the machines this runs on
(x86-64 TSO; on weakly ordered machines the 64-bit counter update still
follows the slot stores in program order through the GIL-holding producer).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..jit import FreeName, njit, template
from .clock import realtime_ns
from .receive import RS_ARMED, RS_EV_DROPPED, RS_TIMESPEC, put_event, receive, sort_pending, supervise
from .ticks import EVENT_EPS
from .transmit import transmit
from .trbdf2 import CTL_H, FAILED, OK, WORK_ROWS, keep_step_after_split

# int64 ``clock`` vector shared with Python
CK_ORIGIN = 0  # ns (CLOCK_MONOTONIC) of grid instant 0, the wall instant of model time t_base
CK_PERIOD = 1  # ns per tick
CK_K = 2  # grid index of the next tick to run (model time = t_base + K dt)
CK_K_END = 3  # the loop returns when K reaches this (-1: only on CK_STOP)
CK_MAX_LATE = 4  # catch up at most this many ticks; further behind: a time jump
CK_TICKS = 5  # ticks integrated, cumulative
CK_LATE = 6  # ticks run after the end of the following tick (catch-up ticks), cumulative
CK_CATCHUPS = 7  # catch-ups (runs of late ticks), cumulative
CK_MAX_CATCHUP = 8  # longest catch-up in ticks since the last CK_RESET
CK_RUN = 9  # late ticks in the current run (internal)
CK_JUMPS = 10  # time jumps, cumulative
CK_JUMPED = 11  # ticks skipped by time jumps, cumulative
CK_FAILED = 12  # failed ticks (reset to rest), cumulative
CK_LAST_EVENT = 13  # ns receive time of the newest event consumed
CK_LAG_NOW = 14  # ns: lag at the end of the newest tick
CK_LAG_MAX = 15  # ns: largest lag since the last CK_RESET
CK_STEP_SUM = 16  # ns of compute, cumulative
CK_STEP_MAX = 17  # ns: longest tick compute since the last CK_RESET
CK_LAST_END = 18  # ns (CLOCK_MONOTONIC) when the newest tick finished
CK_EVENTS = 19  # input events consumed, cumulative
CK_STOP = 20  # Python sets 1: return after the current tick
CK_RESET = 21  # Python sets 1: zero the per-report maxima (the loop clears it)
CK_WD_TIMEOUT = 22  # ns without a watched event before the safe inputs apply (0: no watchdog)
CK_WD_LAST = 23  # ns receive time of the newest watched event
CK_WD_TRIPPED = 24  # 1 while the safe inputs are applied
CK_WD_TRIPS = 25  # watchdog trips, cumulative
CK_OUT_SEQ = 26  # outputs written to the output ring, cumulative
CK_EV_LATE = 27  # events that reached the ring after their tick had run, cumulative
CK_EV_LATE_MAX = 28  # ns: the latest of those since the last CK_RESET
CK_EV_REPLAYED = 29  # of the late events, those whose tick was run again with them, cumulative
CK_REPLAYED_TICKS = 30  # ticks run again for late events, cumulative
CK_TX_HELD = 31  # status frames held back a tick (they would have left after the next tick's end), cumulative
CK_SIZE = 32

#: a frame leaves this long after the loop reads its clock at the latest (measured: 5-20 us to the kernel's
#: stamp inside sendto); one that would then leave after the next tick has ended waits for that tick
TX_MARGIN_NS = 20_000

#: a late event is replayed if its tick is one of the last this many (the work of a replay is bounded by it)
REPLAY_TICKS = 4
# int64 ``snap_i[k % REPLAY_TICKS]``: the state tick k started from, kept for a replay
# (``snap[k % REPLAY_TICKS]``: rows x, u, ctl, the n_x rows of the Jacobian, of its LU factors, the pivots,
# the solver's work rows)
SN_VALID = 0  # 1 while the slot holds the start of tick SN_K
SN_K = 1  # the grid index of that tick
SN_FIRST = 2  # ring index of the first event that tick consumed
SN_SIZE = 3

# rows of the int64 ``hist`` array (cumulative)
H_STEP = 0  # compute time per tick, bin = 1 us, the last bin holds the rest
H_LAG = 1  # lag per tick, bin = 1 / LAG_BINS_PER_TICK tick, the last bin holds the rest
HIST_BINS = 4096
LAG_BINS_PER_TICK = 64

RING = 4096
OUT_RING = 256

#: bound per model by ``kernels_for``: its ``integrate`` (``trbdf2``) and its ``output``; and the clock the
#: loop reads and sleeps on: CLOCK_MONOTONIC (:mod:`.clock`), or a virtual one in tests (:func:`.clock.virtual_clock`)
integrate = FreeName("integrate")
output = FreeName("output")
monotonic_ns = FreeName("monotonic_ns")
sleep_until_ns = FreeName("sleep_until_ns")


@njit
def take_inbox(in_ns, in_idx, in_val, in_ctr, ev_ns, ev_idx, ev_val, ev_ctr, rx_ints):  # pragma: no cover
    """Move what Python threads queued in the :class:`Inbox` into the loop's own ring (full: counted)."""
    n_in = in_ns.shape[0]
    tail = in_ctr[1]
    head = in_ctr[0]
    while tail < head:
        slot = tail % n_in
        if not put_event(ev_ns, ev_idx, ev_val, ev_ctr, in_ns[slot], in_idx[slot], in_val[slot]):
            rx_ints[0, RS_EV_DROPPED] += 1
        tail += 1
    in_ctr[1] = tail


@njit
def _account(rc, worst, x, x_rest, clock):  # pragma: no cover - compiled
    """A piece's solver status: a failed piece resets the state to rest (counted); returns the worse status."""
    if rc == FAILED:
        x[:] = x_rest
        clock[CK_FAILED] += 1
    return rc if rc > worst else worst


@template("integrate", "output", "monotonic_ns", "sleep_until_ns")
def rt_chunk(x, u, p, ws, clock, t_base, dt,
             ev_ns, ev_idx, ev_val, ev_ctr, in_ns, in_idx, in_val, in_ctr, x_rest, hist, ts, watched, safe,
             obuf, otime, snap, snap_i, tx_ints, tx_sigs, tx_data,
             rx_ints, rx_sigs, rx_data, rx_io, rx_buf, rx_delays):  # pragma: no cover
    """Run grid ticks until ``CK_STOP`` or ``clock[CK_K]`` reaching ``CK_K_END``; returns the worst status.

    ``ws``: the solver's :class:`~.trbdf2.Workspace` (its matrices are part of a replay's snapshot), taken
    apart here once: ``integrate`` takes its arrays one by one (a tuple passed on in every call cost this
    loop ~0.1 us a tick, measured; docs/stepper.md).
    """
    ctl, atol, xscale, jac, lu, piv, work, stats = ws
    period = clock[CK_PERIOD]
    origin = clock[CK_ORIGIN]
    n_ring = ev_ns.shape[0]
    n_out = obuf.shape[0]
    n_in = u.shape[0]
    n_x = x.shape[0]
    n_ctl = ctl.shape[0]
    nbins = hist.shape[1]
    n_snap = snap.shape[0]
    n_work = WORK_ROWS  # the solver's rows (the sparse Jacobian's after them do not change in a tick)
    worst = OK
    eps = EVENT_EPS * dt
    while clock[CK_STOP] == 0 and (clock[CK_K_END] < 0 or clock[CK_K] < clock[CK_K_END]):
        if clock[CK_RESET] != 0:
            clock[CK_LAG_MAX] = 0
            clock[CK_STEP_MAX] = 0
            clock[CK_MAX_CATCHUP] = 0
            clock[CK_EV_LATE_MAX] = 0
            clock[CK_RESET] = 0
        k = clock[CK_K]
        end = origin + (k + 1) * period
        now = monotonic_ns(ts)
        if now < end:
            while now < end:
                sleep_until_ns(ts, end)
                now = monotonic_ns(ts)
            behind = 0
        else:
            behind = (now - end) // period  # ticks after this one that are also due
            if behind > clock[CK_MAX_LATE]:
                clock[CK_JUMPS] += 1
                clock[CK_JUMPED] += behind
                k += behind
                end = origin + (k + 1) * period
                if clock[CK_K_END] >= 0 and clock[CK_K_END] <= k:
                    clock[CK_K_END] = k + 1
                behind = 0
        if behind > 0:
            clock[CK_LATE] += 1
            clock[CK_RUN] += 1
        elif clock[CK_RUN] > 0:
            clock[CK_CATCHUPS] += 1
            if clock[CK_RUN] > clock[CK_MAX_CATCHUP]:
                clock[CK_MAX_CATCHUP] = clock[CK_RUN]
            clock[CK_RUN] = 0
        start = end - period
        ta = t_base + k * dt
        tb = t_base + (k + 1) * dt
        # this tick's inputs into the loop's own ring, in receive order: what Python threads queued, the
        # command frames waiting on the socket, the command timeouts' fail-safe values
        before = ev_ctr[0]
        take_inbox(in_ns, in_idx, in_val, in_ctr, ev_ns, ev_idx, ev_val, ev_ctr, rx_ints)
        if rx_ints[0, RS_ARMED] != 0:
            receive(rx_ints, rx_sigs, rx_data, rx_io, rx_buf, rx_delays, monotonic_ns(ts),
                    realtime_ns(rx_ints[0, RS_TIMESPEC:RS_TIMESPEC + 2]), ev_ns, ev_idx, ev_val, ev_ctr)
            supervise(rx_ints, rx_sigs, start, end, ev_ns, ev_idx, ev_val, ev_ctr)
        if ev_ctr[0] > before and ev_ctr[0] - ev_ctr[1] > 1:
            sort_pending(ev_ns, ev_idx, ev_val, ev_ctr)
        head = ev_ctr[0]
        tail = ev_ctr[1]
        # events stamped in one of the last REPLAY_TICKS ticks that reached the ring after it ran: run the
        # ticks from that one again with them (from the state it started from)
        j = tail
        oldest = start
        while j < head and ev_ns[j % n_ring] < start:
            if ev_ns[j % n_ring] < oldest:
                oldest = ev_ns[j % n_ring]
            j += 1
        kk = k
        if j > tail:
            kk = (oldest - origin) // period  # the tick the oldest late event belongs to
            if kk < k - n_snap:
                kk = k - n_snap
            while kk < k and not (snap_i[kk % n_snap, SN_VALID] != 0 and snap_i[kk % n_snap, SN_K] == kk
                                  and head - snap_i[kk % n_snap, SN_FIRST] < n_ring - 1):
                kk += 1  # (no record of that tick's start, or its events' slots overwritten: a later one)
        if kk < k:
            r = kk % n_snap
            first = snap_i[r, SN_FIRST]
            for i in range(n_x):
                x[i] = snap[r, 0, i]
            for i in range(n_in):
                u[i] = snap[r, 1, i]
            for i in range(n_ctl):
                ctl[i] = snap[r, 2, i]
            for a in range(n_x):  # what the solver carries: the Jacobian and LU it may re-use, its work rows
                piv[a] = np.int64(snap[r, 3 + 2 * n_x, a])
                for b in range(n_x):
                    jac[a, b] = snap[r, 3 + a, b]
                    lu[a, b] = snap[r, 3 + n_x + a, b]
                for b in range(n_work):
                    work[b, a] = snap[r, 4 + 2 * n_x + b, a]
            stamps = np.empty(j - first, dtype=np.int64)
            for q in range(j - first):
                stamps[q] = ev_ns[(first + q) % n_ring]
            order = np.argsort(stamps, kind="mergesort")  # by receive instant, arrival order within one
            q = 0
            for kr in range(kk, k):  # tick by tick, as they ran (and as offline)
                pa = t_base + kr * dt
                pb = pa + dt
                pstart = origin + kr * period
                t = pa
                while q < j - first:
                    slot = (first + order[q]) % n_ring
                    if ev_ns[slot] > pstart + period:
                        break  # belongs to a later tick
                    te = pa + ((ev_ns[slot] - pstart) / period) * dt
                    if te > t + eps and te < pb - eps:
                        rc = integrate(x, u, p, t, te, ctl, atol, xscale, jac, lu, piv, work, stats)
                        worst = _account(rc, worst, x, x_rest, clock)
                        t = te
                    u[ev_idx[slot]] = ev_val[slot]
                    q += 1
                h_keep = ctl[CTL_H]
                rc = integrate(x, u, p, t, pb, ctl, atol, xscale, jac, lu, piv, work, stats)
                if t > pa:
                    keep_step_after_split(ctl, h_keep)
                worst = _account(rc, worst, x, x_rest, clock)
            for q in range(kk + 1, k):  # their records are of the trajectory without these events
                snap_i[q % n_snap, SN_VALID] = 0
            clock[CK_REPLAYED_TICKS] += k - kk
        if j > tail:
            for q in range(tail, j):  # the late events, consumed
                slot = q % n_ring
                t_recv = ev_ns[slot]
                clock[CK_EV_LATE] += 1
                if kk < k:  # in the replay: at its receive instant, or at the replay's start if older
                    if t_recv >= origin + kk * period:
                        clock[CK_EV_REPLAYED] += 1
                else:  # no tick of it on record: at this tick's start
                    u[ev_idx[slot]] = ev_val[slot]
                if start - t_recv > clock[CK_EV_LATE_MAX]:
                    clock[CK_EV_LATE_MAX] = start - t_recv
                if watched[ev_idx[slot]] != 0:  # arrived now: the watchdog is fed with this tick's start
                    if start > clock[CK_WD_LAST]:
                        clock[CK_WD_LAST] = start
                    clock[CK_WD_TRIPPED] = 0
                clock[CK_LAST_EVENT] = t_recv
                clock[CK_EVENTS] += 1
            tail = j
            ev_ctr[1] = tail
        # the watchdog, at the tick start
        timeout = clock[CK_WD_TIMEOUT]
        if timeout > 0 and clock[CK_WD_TRIPPED] == 0 and start - clock[CK_WD_LAST] > timeout:
            clock[CK_WD_TRIPPED] = 1
            clock[CK_WD_TRIPS] += 1
            for i in range(n_in):
                if watched[i] != 0:
                    u[i] = safe[i]
        # the state this tick starts from, for a replay (above) in one of the next REPLAY_TICKS
        r = k % n_snap
        for i in range(n_x):
            snap[r, 0, i] = x[i]
        for i in range(n_in):
            snap[r, 1, i] = u[i]
        for i in range(n_ctl):
            snap[r, 2, i] = ctl[i]
        for a in range(n_x):
            snap[r, 3 + 2 * n_x, a] = piv[a]
            for b in range(n_x):
                snap[r, 3 + a, b] = jac[a, b]
                snap[r, 3 + n_x + a, b] = lu[a, b]
            for b in range(n_work):
                snap[r, 4 + 2 * n_x + b, a] = work[b, a]
        snap_i[r, SN_K] = k
        snap_i[r, SN_FIRST] = tail
        snap_i[r, SN_VALID] = 1
        t = ta
        while tail < head:
            slot = tail % n_ring
            t_recv = ev_ns[slot]
            if t_recv > end:
                break  # belongs to a later tick
            if t_recv < start:  # its own tick ran before it reached the ring
                clock[CK_EV_LATE] += 1
                if start - t_recv > clock[CK_EV_LATE_MAX]:
                    clock[CK_EV_LATE_MAX] = start - t_recv
            te = ta + ((t_recv - start) / period) * dt
            if te > t + eps and te < tb - eps:
                rc = integrate(x, u, p, t, te, ctl, atol, xscale, jac, lu, piv, work, stats)
                worst = _account(rc, worst, x, x_rest, clock)
                t = te
            idx = ev_idx[slot]
            u[idx] = ev_val[slot]
            if watched[idx] != 0:  # commands are arriving: fed by when it arrived, however old its stamp
                arrived = t_recv if t_recv > start else start
                if arrived > clock[CK_WD_LAST]:
                    clock[CK_WD_LAST] = arrived
                clock[CK_WD_TRIPPED] = 0
            clock[CK_LAST_EVENT] = t_recv
            clock[CK_EVENTS] += 1
            tail += 1
        ev_ctr[1] = tail
        h_keep = ctl[CTL_H]
        rc = integrate(x, u, p, t, tb, ctl, atol, xscale, jac, lu, piv, work, stats)
        if t > ta:
            keep_step_after_split(ctl, h_keep)
        worst = _account(rc, worst, x, x_rest, clock)
        seq = clock[CK_OUT_SEQ]
        oslot = seq % n_out
        output(tb, x, u, p, obuf[oslot])
        otime[oslot] = tb
        clock[CK_OUT_SEQ] = seq + 1
        if behind == 0 and tx_ints.shape[0] > 0:  # frames due at this tick end leave now (a catch-up: at its last)
            # unless they would arrive after the next tick's end: then that tick's fresher outputs go, once
            held = monotonic_ns(ts) + TX_MARGIN_NS > end + period
            clock[CK_TX_HELD] += transmit(tx_ints, tx_sigs, tx_data, k + 1, obuf[oslot], held)
        clock[CK_K] = k + 1
        clock[CK_TICKS] += 1
        done = monotonic_ns(ts)
        step = done - now
        lag = done - end
        clock[CK_LAST_END] = done
        clock[CK_LAG_NOW] = lag
        if lag > clock[CK_LAG_MAX]:
            clock[CK_LAG_MAX] = lag
        clock[CK_STEP_SUM] += step
        if step > clock[CK_STEP_MAX]:
            clock[CK_STEP_MAX] = step
        b = step // 1000
        hist[H_STEP, b if b < nbins else nbins - 1] += 1
        b = (lag * LAG_BINS_PER_TICK) // period
        hist[H_LAG, b if b < nbins else nbins - 1] += 1
    return worst


def new_clock(period_ns: int, origin_ns: int, max_late_ticks: int) -> np.ndarray:
    """A ``clock`` vector for a grid starting at ``origin_ns`` (no watchdog, runs until ``CK_STOP``)."""
    clock = np.zeros(CK_SIZE, dtype=np.int64)
    clock[CK_PERIOD] = period_ns
    clock[CK_ORIGIN] = origin_ns
    clock[CK_MAX_LATE] = max_late_ticks
    clock[CK_K_END] = -1
    return clock


class OutputRing:
    """The outputs the compiled loop writes after every tick: the newest :data:`OUT_RING` of them."""

    def __init__(self, n_outputs: int, size: int = OUT_RING) -> None:
        self.values = np.zeros((size, n_outputs))
        self.time = np.zeros(size)

    def newest(self, clock: np.ndarray) -> tuple[int, float, np.ndarray] | None:
        """``(seq, model_time, outputs copy)`` of the newest tick, or None before the first."""
        n = len(self.time)
        for _ in range(3):  # the loop may overwrite the slot while we copy: then read again
            seq = int(clock[CK_OUT_SEQ])
            if seq == 0:
                return None
            slot = (seq - 1) % n
            t = float(self.time[slot])
            y = self.values[slot].copy()
            if int(clock[CK_OUT_SEQ]) - seq < n - 1:
                return seq, t, y
        return seq, t, y


def new_hist() -> np.ndarray:
    return np.zeros((2, HIST_BINS), dtype=np.int64)


def hist_percentile(counts: np.ndarray, q: float) -> float:
    """The bin index below which ``q`` (0..1) of the counts lie (upper edge); 0 for none."""
    total = int(counts.sum())
    if total == 0:
        return 0.0
    cum = np.cumsum(counts)
    return float(np.searchsorted(cum, q * total, side="left") + 1)


class Inbox:
    """The event ring that Python threads write and the compiled loop reads."""

    def __init__(self, size: int = RING) -> None:
        self.time_ns = np.zeros(size, dtype=np.int64)
        self.index = np.zeros(size, dtype=np.int64)
        self.value = np.zeros(size, dtype=np.float64)
        self.counters = np.zeros(2, dtype=np.int64)  # head, tail
        self._lock = threading.Lock()
        self.dropped = 0

    def put(self, index: int, value: float, t_ns: int | None = None) -> bool:
        """Queue one input change; False (and counted) if the ring is full."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        with self._lock:
            head = int(self.counters[0])
            if head - int(self.counters[1]) >= len(self.time_ns):
                self.dropped += 1
                return False
            slot = head % len(self.time_ns)
            self.time_ns[slot] = t
            self.index[slot] = index
            self.value[slot] = value
            self.counters[0] = head + 1
        return True

    def pending(self) -> int:
        return int(self.counters[0] - self.counters[1])
