"""CLOCK_MONOTONIC from compiled code: read it, and sleep to an absolute deadline.

``clock_gettime`` and ``clock_nanosleep(TIMER_ABSTIME)`` are called through
numba external functions (resolved from the C library already in the
process), so a compiled real-time loop sleeps and ticks without the GIL. The
clock is the same as Python's ``time.monotonic_ns()``.

:func:`virtual_now_ns` and :func:`virtual_sleep_until_ns` are a test clock
with the same signatures: the real-time loop compiled with them
(:func:`~valve_emulators.stepper.kernels.Kernels.virtual_clock_chunk`) runs on
a virtual instant kept in its ``timespec`` array, so a test decides when the
loop wakes and how long a tick takes.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ..jit import njit

CLOCK_REALTIME = 0
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1

_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
_clock_nanosleep = types.ExternalFunction(
    "clock_nanosleep", types.int32(types.int32, types.int32, types.voidptr, types.voidptr))


@intrinsic
def data_pointer(typingctx, array):  # noqa: ANN001, ANN202 - numba intrinsic
    """``void *`` to the first element of a contiguous array."""
    sig = types.voidptr(array)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.bitcast(ary.data, cgutils.voidptr_t)

    return sig, codegen


@njit
def monotonic_ns(timespec):
    """Nanoseconds of CLOCK_MONOTONIC; ``timespec`` is an int64[2] scratch array."""
    _clock_gettime(CLOCK_MONOTONIC, data_pointer(timespec))
    return timespec[0] * 1_000_000_000 + timespec[1]


@njit
def realtime_ns(timespec):
    """Nanoseconds of CLOCK_REALTIME (the clock of the kernel's receive stamps); ``timespec``: int64[2] scratch."""
    _clock_gettime(CLOCK_REALTIME, data_pointer(timespec))
    return timespec[0] * 1_000_000_000 + timespec[1]


@njit
def sleep_until_ns(timespec, deadline_ns):
    """Sleep to the absolute CLOCK_MONOTONIC time ``deadline_ns`` (EINTR: returns early)."""
    timespec[0] = deadline_ns // 1_000_000_000
    timespec[1] = deadline_ns % 1_000_000_000
    return _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, data_pointer(timespec), data_pointer(timespec))


@njit
def virtual_now_ns(clock):
    """The virtual instant ``clock[0]`` (ns), after advancing it by ``clock[1]`` ns (what a reading costs)."""
    clock[0] += clock[1]
    return clock[0]


@njit
def virtual_sleep_until_ns(clock, deadline_ns):
    """Sleep on the virtual clock: it jumps to ``deadline_ns`` unless it is already past it."""
    if clock[0] < deadline_ns:
        clock[0] = deadline_ns
    return 0
