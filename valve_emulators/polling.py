"""Waiting on a condition by polling it: the one loop behind every ``wait_for`` (probe, ECU emulator)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    """Whether ``predicate()`` became true within ``timeout`` seconds, polled every ``interval`` seconds.

    The predicate is asked once more at the deadline, so a condition met during the last sleep counts.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
