"""Waiting for a readable descriptor without paying a scheduler wake-up per frame, and without
taking a core that another process needs.

In a lockstep session each tick is one round trip: the controller sends a command and waits
until the plant answers; the plant waits until the next command. A blocking select() costs a
wake-up on each side of each round trip, tens to hundreds of microseconds on a loaded or
virtualised host, which is more than the work of the tick. `wait_readable` therefore first
polls with a zero timeout for a short, bounded window (the answer usually comes within it),
then blocks for the rest of the timeout.

Polling is only a gain while each end has a core of its own. When other work competes for the
cores, a polling end holds a core that its peer (or the other work) needs, and the round trip
waits for the scheduler's time slice instead: measured on a 2-core host with one CPU-bound
process beside a lockstep run, polling fell to 1.6x real time where blocking gave 4.1x (idle:
6.2x polling, 5.0x blocking). So the window is used only while `HOST` sees a spare core: every
SAMPLE_EVERY waits it reads the number of runnable tasks from /proc/loadavg (a 3 us pread of a
descriptor kept open) and polls while that number, less this process and its peer, leaves a
core for each end. Where /proc/loadavg cannot be read, it polls as before."""

from __future__ import annotations

import os
import select
import time

DEFAULT_SPIN_S = 1e-3
SAMPLE_EVERY = 64
# "adaptive" (the default): poll while a core is spare; "poll" / "block": always, never (the
# bench measures all three side by side; the plant process takes `--wait MODE`)
WAIT_MODES = ("adaptive", "poll", "block")


class SpareCores:
    """Whether this host has a core to spare for each end of a round trip to poll on
    (`mode` "adaptive"; "poll" and "block" decide without looking).

    The decision is refreshed every `every` calls of `allows_polling()`: the runnable count of
    /proc/loadavg (4th field, "running/total") includes this process and its peer; what is
    left is other work. Polling is allowed while other work plus the two ends fit in the
    cores."""

    def __init__(self, path: str = "/proc/loadavg", every: int = SAMPLE_EVERY, cores: int | None = None,
                 mode: str = "adaptive") -> None:
        self.mode = mode
        self.every = every
        self.cores = cores if cores is not None else (os.cpu_count() or 1)
        self.polling = True
        self.samples = 0
        self._left = 0
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:
            self._fd = None

    def runnable(self) -> int | None:
        """The host's runnable tasks now, or None when that cannot be read."""
        if self._fd is None:
            return None
        try:
            fields = os.pread(self._fd, 128, 0).split()
            return int(fields[3].split(b"/")[0])
        except (OSError, IndexError, ValueError):
            return None

    def decide(self, runnable: int | None) -> bool:
        if runnable is not None:
            # both ends count as runnable: a polling peer is, and a blocked one has just been
            # handed work (the sample is taken as a wait begins, right after a send)
            other_work = max(0, runnable - 2)
            self.polling = other_work + 2 <= self.cores
        return self.polling

    def allows_polling(self) -> bool:
        if self.mode != "adaptive":
            return self.mode == "poll"
        self._left -= 1
        if self._left > 0:
            return self.polling
        self._left = self.every
        self.samples += 1
        return self.decide(self.runnable())


HOST = SpareCores()


def wait_readable(fd: int, timeout: float | None, spin_s: float = DEFAULT_SPIN_S) -> bool:
    """True when `fd` is readable within `timeout` s (None: no limit)."""
    if spin_s > 0 and timeout != 0 and HOST.allows_polling():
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
