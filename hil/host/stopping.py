"""Stopping a long-running loop cleanly when the user, a service manager or a CI runner's
timeout asks for it: SIGINT (Ctrl-C), SIGTERM (`kill`, systemd, a CI timeout) and SIGHUP (the
terminal went away).

`stop_on_signals()` installs handlers that only record the request; the loop looks at
`StopRequest.requested` at each period boundary, ends there, and the caller closes its log,
writes its record and returns `exit_code()`, the shell's convention for a process ended by a
signal (128 + the signal number: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP). No
exception crosses the loop, so nothing is left half written and no traceback is printed. A
second signal of the same kind while the first is being served ends the process at once with
that code (a user who presses Ctrl-C twice means it)."""

from __future__ import annotations

import os
import signal
from contextlib import contextmanager
from typing import Iterator

STOP_SIGNALS = {signal.SIGINT: "sigint", signal.SIGTERM: "sigterm", signal.SIGHUP: "sighup"}


class StopRequest:
    """A stop asked for from outside the loop, by a signal (or by `request()` in-process)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def reason(self) -> str | None:
        """"sigint", "sigterm", "sighup", or None while no stop was asked for."""
        return STOP_SIGNALS.get(self.signum) if self.signum is not None else None

    def request(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
        elif self.signum == signum:
            os._exit(128 + signum)

    def exit_code(self) -> int:
        """128 + the signal number; 0 while no stop was asked for."""
        return 128 + self.signum if self.signum is not None else 0


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """Within the block, SIGINT / SIGTERM / SIGHUP set the yielded StopRequest instead of
    ending the process; the previous handlers come back at the end of the block."""
    req = StopRequest()
    previous = {s: signal.signal(s, lambda signum, frame: req.request(signum)) for s in STOP_SIGNALS}
    try:
        yield req
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
