"""The fixed-rate stiff stepper shared by every valve.

:class:`FixedRateStepper` advances one :class:`~valve_emulators.models.base.ValveModel`
by exactly one tick per :meth:`~FixedRateStepper.tick` with bounded,
deterministic work (TR-BDF2, see :mod:`.trbdf2`). The ROS node calls it tick by
tick; ``simulate`` calls :meth:`~FixedRateStepper.run`, which loops the very
same compiled tick inside numba. Both give bit-identical results.
:func:`settle` runs a model to rest at constant inputs (what
:meth:`~valve_emulators.models.base.ValveModel.rest_state` keeps).

Inputs are held constant inside a tick. An input change that happens *inside*
a tick (a solenoid edge stamped with its receive time) is passed as an event
and the tick is split there, so edges are resolved below the tick period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import realtime as _rt
from . import trbdf2 as _t
from .kernels import kernels_for
from .receive import Receiver
from .ticks import EVENT_EPS
from .transmit import Transmitter
from .trbdf2 import FAILED, OK

if TYPE_CHECKING:
    from ..models.base import ValveModel

__all__ = ["FixedRateStepper", "TickStats", "settle"]

_NO_FRAMES = Transmitter(rows=0)  # (the loop reads its arrays, never writes them)
_NO_COMMANDS = Receiver(rows=0)  # (never armed: the loop reads its socket row only)


@dataclass
class TickStats:
    """Cumulative solver counters since the last :meth:`FixedRateStepper.reset_stats`."""

    accepted: int = 0
    rejected: int = 0
    newton_failures: int = 0
    jacobians: int = 0
    rhs_evaluations: int = 0
    forced: int = 0
    failed: int = 0
    resets: int = 0
    pattern_misses: int = 0  # sparse Jacobians that met a dependence outside the pattern (then dense)
    extra: dict = field(default_factory=dict)


class FixedRateStepper:
    """Advance a valve model at a fixed rate, one bounded tick at a time.

    Parameters
    ----------
    model:
        The valve model (its parameters are read once; call
        :meth:`set_parameters` after changing them).
    rate_hz:
        Tick rate. The tick period is the largest sub-step.
    state:
        Initial state; default: the rest state.
    rest_state:
        The state a failed tick resets to; default: the model's settled
        rest state at its fail-safe inputs.
    max_attempts:
        Hard cap on sub-step attempts per tick (then at most
        ``trbdf2.FORCED_STEPS`` forced sub-steps), so work per tick is bounded.
    """

    def __init__(
        self,
        model: ValveModel,
        rate_hz: float,
        *,
        state: np.ndarray | None = None,
        inputs: np.ndarray | None = None,
        rest_state: np.ndarray | None = None,
        rtol: float | None = None,
        max_attempts: int = 200,
        newton_maxit: int = 6,
    ) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        self.model = model
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self._k = kernels_for(type(model))
        n = len(model.states)
        self._p = model.parameter_vector()
        self.u = model.default_inputs() if inputs is None else np.array(inputs, dtype=np.float64)
        rtol = model.rtol if rtol is None else rtol
        scales = model.state_scales()
        self._xscale = scales.copy()
        self._atol = model.atol_fraction * scales
        self._ctl = np.zeros(_t.CTL_SIZE)
        self._ctl[_t.CTL_RTOL] = rtol
        self._ctl[_t.CTL_H_MIN] = self.dt * 1e-7
        self._ctl[_t.CTL_MAX_ATTEMPTS] = max_attempts
        self._ctl[_t.CTL_NEWTON_MAXIT] = newton_maxit
        self._ctl[_t.CTL_H_MAX] = min(self.dt, model.max_substep) if model.max_substep > 0 else self.dt
        self._stats = np.zeros(_t.ST_SIZE, dtype=np.int64)
        #: the solver's arrays in one (:class:`~.trbdf2.Workspace`: ``_ctl``, ``_atol``, ``_xscale``, ``_stats`` too)
        self._ws = _t.new_workspace(self._ctl, self._atol, self._xscale, self._stats)
        self._y = np.zeros(len(model.outputs))
        # the real-time loop's record of the ticks it ran last (for a replay: realtime.py); rows x, u, ctl,
        # the Jacobian, its LU factors, the pivots, the solver's work rows
        self._snap = np.zeros((_rt.REPLAY_TICKS, 4 + 2 * n + _t.WORK_ROWS, max(n, len(self.u), _t.CTL_SIZE)))
        self._snap_i = np.zeros((_rt.REPLAY_TICKS, _rt.SN_SIZE), dtype=np.int64)
        self._chunk_end: tuple[np.ndarray, np.ndarray, int, int, float] | None = None
        self._events: _rt.Inbox | None = None  # the real-time loop's own input ring, unless the caller keeps one
        self._resets = 0
        self._grouped = False
        self.time = 0.0
        self._tick_index = 0
        self._t0 = 0.0
        if rest_state is None:
            rest_state = model.rest_state(model.fail_safe_inputs(self.u))
        self._rest = np.array(rest_state, dtype=np.float64)
        self.x = self._rest.copy() if state is None else np.array(state, dtype=np.float64)
        if self.x.shape != (n,) or self._rest.shape != (n,):
            raise ValueError(f"state must have {n} elements")

    # -- state -------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        return self.x

    def reset(self, state: np.ndarray | None = None, time: float | None = None) -> None:
        """Set the state (default: the rest state) and forget solver history."""
        self.x[:] = self._rest if state is None else state
        self._ctl[_t.CTL_JAC_OK] = 0.0
        self._ctl[_t.CTL_H] = 0.0
        if time is not None:
            self.time = float(time)
            self._t0 = self.time
            self._tick_index = 0

    def set_rest_state(self, state: np.ndarray) -> None:
        self._rest = np.array(state, dtype=np.float64)

    def set_parameters(self, vector: np.ndarray) -> None:
        self._p = np.array(vector, dtype=np.float64)
        self._ctl[_t.CTL_JAC_OK] = 0.0
        if self._grouped:
            self.use_column_groups()

    def use_column_groups(self) -> int:
        """Jacobians one right-hand side per column group (:mod:`.sparsity`; the same numbers, fewer
        evaluations) from now on, for this parameter vector; returns the number of groups (0: one per column)."""
        from .sparsity import column_groups

        groups, rows = column_groups(self.model, self._k.rhs, self._p)
        self._ws.work[_t.GROUP_ROW:] = rows
        self._ctl[_t.CTL_NGROUPS] = groups
        self._ctl[_t.CTL_JAC_COUNT] = 0.0
        self._grouped = True
        return groups

    @property
    def jacobian_groups(self) -> int:
        """Right-hand sides per Jacobian now: the column groups, or the states (columns one by one)."""
        groups = int(self._ctl[_t.CTL_NGROUPS])
        return groups if groups > 0 else len(self.x)

    # -- stepping --------------------------------------------------------------
    def advance(self, t_end: float, u: np.ndarray | None = None) -> int:
        """Integrate from :attr:`time` to ``t_end`` with inputs ``u`` held.

        Returns OK, CAPPED or FAILED; on FAILED the state is reset to the rest
        state (never NaN) and :attr:`resets` counts it.
        """
        if u is not None:
            self.u[:] = u
        rc = self._k.integrate(self.x, self.u, self._p, self.time, float(t_end), *self._ws)
        if rc == FAILED:
            self.x[:] = self._rest
            self._resets += 1
        self.time = float(t_end)
        return int(rc)

    def tick(self, u: np.ndarray | None = None, events: Sequence[tuple[float, np.ndarray]] = ()) -> int:
        """Advance exactly one tick; ``events`` are (time, inputs) inside it.

        ``u`` (if given) applies from the start of the tick; each event
        replaces the inputs from its time on. Events at or before the tick
        start apply from the start, events at its end from the next tick
        (within ``EVENT_EPS`` ticks, as :meth:`run`); later ones are an error.
        """
        t_end = self._t0 + (self._tick_index + 1) * self.dt
        if u is not None:
            self.u[:] = u
        if not events:  # the node's common case: one compiled call
            rc = self._k.integrate(self.x, self.u, self._p, self.time, t_end, *self._ws)
            if rc == FAILED:
                self.x[:] = self._rest
                self._resets += 1
            self._tick_index += 1
            self.time = t_end
            return int(rc)
        worst = OK
        eps = EVENT_EPS * self.dt
        for te, ue in sorted(events, key=lambda e: e[0]):
            if te > t_end + eps:
                raise ValueError(f"event at {te} after the tick end {t_end}")
            if self.time + eps < te < t_end - eps:
                worst = max(worst, self.advance(te))
            self.u[:] = ue
        split = self.time > t_end - self.dt + eps
        h_keep = self._ctl[_t.CTL_H]
        worst = max(worst, self.advance(t_end))
        if split:
            _t.keep_step_after_split(self._ctl, h_keep)
        self._tick_index += 1
        self.time = t_end
        return worst

    def outputs(self) -> np.ndarray:
        """Output signals at the current state and inputs."""
        self._k.output(self.time, self.x, self.u, self._p, self._y)
        return self._y.copy()

    def run(
        self,
        n_ticks: int,
        event_times: np.ndarray | None = None,
        event_inputs: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run ``n_ticks`` ticks in compiled code; returns (outputs, status) per tick.

        Same kernel, same splitting of ticks at events as :meth:`tick`.
        """
        n_in = len(self.model.inputs)
        ev_t = np.zeros(0) if event_times is None else np.ascontiguousarray(event_times, dtype=np.float64)
        ev_u = (np.zeros((0, n_in)) if event_inputs is None
                else np.ascontiguousarray(event_inputs, dtype=np.float64).reshape(-1, n_in))
        ybuf = np.zeros((n_ticks, len(self.model.outputs)))
        status = np.zeros(n_ticks, dtype=np.int64)
        t0 = self._t0 + self._tick_index * self.dt
        failed_before = int(self._stats[_t.ST_FAILED])
        self._k.run_ticks(self.x, self.u, self._p, t0, self.dt, int(n_ticks), ev_t, ev_u, self._rest, self._ws,
                          ybuf, status)
        self._resets += int(self._stats[_t.ST_FAILED]) - failed_before
        self._tick_index += int(n_ticks)
        self.time = self._t0 + self._tick_index * self.dt
        return ybuf, status

    def realtime_chunk(self, clock: np.ndarray, t_base: float, inbox: _rt.Inbox, hist: np.ndarray,
                       timespec: np.ndarray, watched: np.ndarray | None = None, safe: np.ndarray | None = None,
                       outputs: _rt.OutputRing | None = None, transmitter: Transmitter | None = None,
                       kernel: Any = None, events: _rt.Inbox | None = None, receiver: Receiver | None = None) -> int:
        """Run grid ticks on the CLOCK_MONOTONIC grid in ``clock`` until ``CK_STOP`` or ``CK_K_END``, without the GIL.

        Tick ``k`` of the grid is model time ``t_base + [k, k+1] dt``; late
        ticks are caught up, very late ones jumped (the state held). Inputs come
        from ``inbox`` at their receive times; ``watched``/``safe`` are the
        watchdog's inputs and values; every tick's outputs go to ``outputs``;
        statistics to ``clock`` and ``hist``; the armed frames of ``transmitter``
        leave from the loop (:mod:`.transmit`), the command frames of an armed
        ``receiver`` are read by it (:mod:`.receive`). ``events``: the loop's own
        ring, into which it moves what ``inbox`` holds when it wakes (default:
        one this stepper keeps across calls). See
        :mod:`valve_emulators.stepper.realtime`. Afterwards :attr:`time` is
        ``t_base + clock[CK_K] dt``. ``kernel``: the compiled loop to run
        (default: on CLOCK_MONOTONIC; tests: :meth:`.kernels.Kernels.virtual_clock_chunk`).
        """
        n_in, n_out = len(self.u), len(self._y)
        if watched is None:
            watched = np.zeros(n_in, dtype=np.int64)
        if safe is None:
            safe = np.zeros(n_in)
        if outputs is None:
            outputs = _rt.OutputRing(n_out, 2)
        if transmitter is None:
            transmitter = _NO_FRAMES
        if receiver is None:
            receiver = _NO_COMMANDS
        if events is None:
            if self._events is None:
                self._events = _rt.Inbox()
            events = self._events
        snap, snap_i = self._replay_snapshot(clock, t_base)
        rc = (self._k.rt_chunk if kernel is None else kernel)(
            self.x, self.u, self._p, self._ws, clock, float(t_base), self.dt,
            events.time_ns, events.index, events.value, events.counters,
            inbox.time_ns, inbox.index, inbox.value, inbox.counters,
            self._rest, hist, timespec, watched, safe, outputs.values, outputs.time, snap, snap_i,
            transmitter.ints, transmitter.sigs, transmitter.data,
            receiver.ints, receiver.sigs, receiver.data, receiver.io, receiver.buf, receiver.delays,
        )
        self._chunk_end = (self.x.copy(), self.u.copy(), id(clock), int(clock[_rt.CK_ORIGIN]), float(t_base))
        self._t0 = float(t_base)
        self._tick_index = int(clock[_rt.CK_K])
        self.time = self._t0 + self._tick_index * self.dt
        return int(rc)

    def _replay_snapshot(self, clock: np.ndarray, t_base: float) -> tuple[np.ndarray, np.ndarray]:
        """The loop's record of the ticks it ran last (for a replay: :mod:`.realtime`), kept across chunks
        of one grid; forgotten if the state, the inputs or the grid changed since the last chunk returned."""
        end = self._chunk_end
        if (end is None or end[2] != id(clock) or end[3] != int(clock[_rt.CK_ORIGIN]) or end[4] != float(t_base)
                or not np.array_equal(end[0], self.x) or not np.array_equal(end[1], self.u)):
            self._snap_i[:, _rt.SN_VALID] = 0
        return self._snap, self._snap_i

    def warm_up(self) -> None:
        """Compile (or load from the cache) every kernel now, not in the first real-time tick."""
        from .realtime import CK_SIZE, Inbox, new_hist

        x, u, t = self.x.copy(), self.u.copy(), self.time
        self.run(0)
        t0, k = self._t0, self._tick_index
        self.realtime_chunk(np.zeros(CK_SIZE, dtype=np.int64), self.time, Inbox(1), new_hist(),
                            np.zeros(2, dtype=np.int64))  # K_END 0: compiles, runs no tick
        self._t0, self._tick_index = t0, k
        self._k.output(self.time, self.x, self.u, self._p, self._y)
        self.x[:], self.u[:], self.time = x, u, t

    # -- statistics --------------------------------------------------------------
    @property
    def resets(self) -> int:
        return self._resets

    def stats(self) -> TickStats:
        s = self._stats
        return TickStats(
            accepted=int(s[_t.ST_ACCEPTED]), rejected=int(s[_t.ST_REJECTED]),
            newton_failures=int(s[_t.ST_NEWTON_FAIL]), jacobians=int(s[_t.ST_JAC_EVALS]),
            rhs_evaluations=int(s[_t.ST_RHS_EVALS]), forced=int(s[_t.ST_FORCED]),
            failed=int(s[_t.ST_FAILED]), resets=self._resets, pattern_misses=int(s[_t.ST_PATTERN_MISSES]),
        )

    def reset_stats(self) -> None:
        self._stats[:] = 0
        self._resets = 0


def settle(model: ValveModel, u: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
    """The state after ``model.settle_time`` s at the constant inputs ``u``, from ``state``.

    ``state`` defaults to ``model.initial_guess(u)``. The model ticks at its
    ``default_rate_hz`` with :meth:`FixedRateStepper.run`; a failed tick
    falls back to the starting state. Not cached: :meth:`ValveModel.rest_state
    <valve_emulators.models.base.ValveModel.rest_state>` keeps the result per
    input vector.
    """
    u = np.asarray(u, dtype=np.float64)
    start = model.initial_guess(u) if state is None else np.asarray(state, dtype=np.float64)
    stepper = FixedRateStepper(model, model.default_rate_hz, state=start, inputs=u, rest_state=start)
    stepper.run(int(round(model.settle_time * model.default_rate_hz)))
    return stepper.state.copy()
