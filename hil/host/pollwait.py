"""Waiting for a readable descriptor without paying a scheduler wake-up per frame.

In a lockstep session each tick is one round trip: the controller sends a command and blocks
until the plant answers; the plant blocks until the next command. A blocking select() costs a
wake-up on each side of each round trip, tens to hundreds of microseconds on a loaded or
virtualised host, which is more than the work of the tick. `wait_readable` first polls with a
zero timeout for a short, bounded window (the answer usually comes within it), then blocks for
the rest of the timeout as before. The window bounds the extra CPU; waits that are long anyway
(an idle peer, a real-time period) lose at most one window to polling."""

from __future__ import annotations

import select
import time

DEFAULT_SPIN_S = 1e-3


def wait_readable(fd: int, timeout: float | None, spin_s: float = DEFAULT_SPIN_S) -> bool:
    """True when `fd` is readable within `timeout` s (None: no limit)."""
    if spin_s > 0 and timeout != 0:
        window = spin_s if timeout is None else min(spin_s, timeout)
        clock = time.perf_counter
        t_end = clock() + window
        poll = select.select
        while True:
            if poll([fd], [], [], 0)[0]:
                return True
            if clock() >= t_end:
                break
        if timeout is not None:
            timeout = max(0.0, timeout - window)
    return bool(select.select([fd], [], [], timeout)[0])
