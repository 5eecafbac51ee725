"""The bounded queue of DAQ packets between the tick and the transport (docs/xcp.md#daq).

The session puts a whole sample (all ODTs of one DAQ list at one event) or nothing; the
transport's sender thread pops and sends between ticks. In lockstep the session may wait for
room (`put_all(..., wait_s)`), in real time it never waits: a full queue drops the sample.
"""

from __future__ import annotations

import threading
import time
from collections import deque


class DtoQueue:
    """DTOs from the tick to the transport; bounded. `put_all` is the session's side, `pop`
    the transport's."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._q: deque[bytes] = deque()
        self._cv = threading.Condition()
        self.closed = False

    def __len__(self) -> int:
        return len(self._q)

    def put_all(self, packets: list[bytes], wait_s: float = 0.0) -> bool:
        """All of `packets`, or none (False) when there is no room within `wait_s`."""
        with self._cv:
            if len(self._q) + len(packets) > self.capacity and wait_s > 0:
                deadline = time.monotonic() + wait_s
                while len(self._q) + len(packets) > self.capacity and not self.closed:
                    left = deadline - time.monotonic()
                    if left <= 0 or not self._cv.wait(left):
                        break
            if len(self._q) + len(packets) > self.capacity or self.closed:
                return False
            self._q.extend(packets)
            self._cv.notify_all()
            return True

    def pop(self, timeout: float) -> bytes | None:
        with self._cv:
            if not self._q and not self.closed:
                self._cv.wait(timeout)
            if not self._q:
                return None
            pkt = self._q.popleft()
            self._cv.notify_all()
            return pkt

    def pop_nowait(self) -> bytes | None:
        with self._cv:
            if not self._q:
                return None
            pkt = self._q.popleft()
            self._cv.notify_all()
            return pkt

    def push_front(self, pkt: bytes) -> None:
        """Put back a DTO the transport could not send (it goes out first next time)."""
        with self._cv:
            self._q.appendleft(pkt)

    def wake(self) -> None:
        with self._cv:
            self._cv.notify_all()

    def clear(self) -> None:
        with self._cv:
            self._q.clear()
            self._cv.notify_all()

    def wait_empty(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while self._q and not self.closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
            return not self._q

    def close(self) -> None:
        with self._cv:
            self.closed = True
            self._cv.notify_all()
