"""Fault injection on the controller's side of the HIL wire: what can go wrong between the
firmware and the plant.

* `FaultTransport(inner)`: a `Transport` wrapper on the controller side. The session sends
  and receives through it; `inject(WireFault(...))` switches a fault on, `clear()` off, so the
  driver decides the ticks. Wire faults act on received frames whose message name is in
  `WireFault.frames` (default: EHA_SENSOR_A, the 1 kHz sensor frame):

  | kind | what the wrapper does to each targeted frame |
  | --- | --- |
  | `drop` | never delivers it |
  | `delay` | delivers it `delay_s` (wall clock) later than it came |
  | `duplicate` | delivers it twice |
  | `bad_crc` | flips one payload bit (the E2E CRC-8 no longer matches) |
  | `stale_counter` | rewrites the alive counter to the first one seen under the fault and |
  | | recomputes the CRC (a frozen sender: the frame is intact but not new) |
  | `disconnect` | closes the inner transport at once (an unplugged adapter): every later |
  | | send/recv raises `TransportClosedError` |

  What the wrapper delivers is what the session logs: its `stats` count exactly the frames
  that went through (so "frames lost from the log" = stats tx + rx minus the frames in the
  BLF), and `dropped`, `delayed`, `duplicated`, `corrupted` count what it did.

The plant process's own faults (`--fault NAME@START[-END]`) are hil.plant.faults.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass

import can

from hil.transport import Transport, TransportClosedError
from hil.wire.codec import FrameCodec
from hil.wire.e2e import COUNTER_MODULO, e2e_crc
from hil.wire.protocol import FaultSpecError

WIRE_FAULTS = ("drop", "delay", "duplicate", "bad_crc", "stale_counter", "disconnect")


@dataclass(frozen=True)
class WireFault:
    kind: str
    frames: tuple[str, ...] = ("EHA_SENSOR_A",)
    delay_s: float = 0.3

    def __post_init__(self) -> None:
        if self.kind not in WIRE_FAULTS:
            raise FaultSpecError(f"wire fault {self.kind!r}: expected one of {', '.join(WIRE_FAULTS)}")
        if not self.delay_s > 0:
            raise FaultSpecError(f"wire fault delay_s {self.delay_s!r}: expected > 0 s")


class FaultTransport(Transport):
    """A Transport that passes frames to and from `inner`, with the active WireFault applied
    to the received frames it targets."""

    kind = "fault-injector"

    def __init__(self, inner: Transport, codec: FrameCodec | None = None) -> None:
        super().__init__()
        self.inner = inner
        self.codec = codec or FrameCodec()
        self.fault: WireFault | None = None
        self._target_ids: frozenset[int] = frozenset()
        self._pending: collections.deque[can.Message] = collections.deque()  # ready to deliver
        self._delayed: collections.deque[tuple[float, can.Message]] = collections.deque()
        self._frozen_counter: dict[int, int] = {}
        self.detects_peer_close = inner.detects_peer_close
        self.dropped = 0
        self.delayed = 0
        self.duplicated = 0
        self.corrupted = 0
        self.disconnected = False

    # -- control --------------------------------------------------------------------------
    def inject(self, fault: WireFault) -> None:
        self.fault = fault
        self._target_ids = frozenset(self.codec.spec(n).frame_id for n in fault.frames)
        self._frozen_counter.clear()
        if fault.kind == "disconnect":
            self.disconnected = True
            self.inner.close()

    def clear(self) -> None:
        """End the fault. Frames still held by a delay are delivered at once (the link lets
        go of what it held: the receiver sees them as the late, out-of-sequence frames they
        are, in one burst, so the end of the fault does not depend on the wall clock). A
        disconnect stays: the link is gone."""
        self.fault = None
        self._target_ids = frozenset()
        while self._delayed:
            self._pending.append(self._delayed.popleft()[1])

    def counts(self) -> dict:
        return {"dropped": self.dropped, "delayed": self.delayed, "duplicated": self.duplicated,
                "corrupted": self.corrupted, "disconnected": self.disconnected}

    # -- Transport primitives ----------------------------------------------------------------
    def _check_link(self) -> None:
        if self.disconnected:
            raise TransportClosedError("fault injector: transport disconnected")

    def _send_frame(self, msg: can.Message) -> None:
        self._check_link()
        self.inner.send(msg)

    def batch(self):
        return self.inner.batch() if not self.disconnected else super().batch()

    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        self._check_link()
        if self._pending:
            return self._pending.popleft()
        now = time.monotonic()
        if self._delayed and self._delayed[0][0] <= now:
            return self._delayed.popleft()[1]
        if self._delayed:
            wait = self._delayed[0][0] - now
            timeout = wait if timeout is None else min(timeout, wait)
        msg = self.inner.recv(timeout)
        if msg is None:
            return None
        fault = self.fault
        if fault is None or msg.is_extended_id or msg.arbitration_id not in self._target_ids:
            return msg
        return self._apply(fault, msg)

    def _apply(self, fault: WireFault, msg: can.Message) -> can.Message | None:
        kind = fault.kind
        if kind == "drop":
            self.dropped += 1
            return None
        if kind == "delay":
            self.delayed += 1
            self._delayed.append((time.monotonic() + fault.delay_s, msg))
            return None
        if kind == "duplicate":
            self.duplicated += 1
            self._pending.append(_copy(msg))
            return msg
        data = bytearray(msg.data)
        if kind == "bad_crc":
            data[len(data) - 1] ^= 0x01  # one bit of the last payload byte; the CRC-8 catches any single bit
        else:  # stale_counter
            spec = self.codec.spec_by_id(msg.arbitration_id)
            frozen = self._frozen_counter.setdefault(msg.arbitration_id, data[1] & 0x0F)
            data[1] = (data[1] & 0xF0) | (frozen % COUNTER_MODULO)
            data[0] = e2e_crc(spec.data_id, data)
        self.corrupted += 1
        out = _copy(msg)
        out.data = data
        return out

    def _close(self) -> None:
        self.inner.close()


def _copy(msg: can.Message) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, dlc=msg.dlc, data=bytes(msg.data), channel=msg.channel)


# --- plant side -------------------------------------------------------------------------


