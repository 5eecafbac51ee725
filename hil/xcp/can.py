"""XCP on CAN (ASAM MCD-1 XCP V1.1 part 3, "XCP on CAN") on the session's own bus.

    server = XcpCanServer(slave, master_id=0x7F0, slave_id=0x7F1)
    server.bind(send)                 # send(identifier, data): the session's frame sender
    server.handles(msg)               # a command frame for this slave? (a python-can Message)
    server.on_frame(msg)              # its response goes out through `send` at once
    server.send_queued(limit)         # DTOs as frames, between ticks

One XCP packet per classic CAN frame: no header, no counter, no checksum; the packet is the
frame's data (up to 8 bytes, so MAX_CTO = MAX_DTO = 8). A command may come padded to 8 bytes
(the A2L's MAX_DLC_REQUIRED: the master pads); the slave answers with frames of the packet's
own length. The slave's command handling is hil.xcp.slave's, the same as on TCP; only the
framing is here.

There is no thread: the session that owns the bus hands every frame with the master's
identifier to `on_frame` as it receives it, which is always between two ticks (it receives
only while it waits for the plant, or before the first tick), and it sends the queued DTOs
itself between ticks (`send_queued`): in lockstep all of them after the tick's commands, in
real time in the loop's waits, at most `RT_FRAMES_PER_TICK` a period (what the queue does not
get out in time it drops and counts, as on TCP).
"""

from __future__ import annotations

from typing import Callable

from hil.xcp.slave import XcpSlave

DEFAULT_CAN_IDS = (0x7F0, 0x7F1)  # master -> slave, slave -> master: the DBC's and the A2L's defaults

MAX_CTO_CAN = 8
MAX_DTO_CAN = 8
# the events a DAQ list may use on CAN: the 10 ms event only. An 8-signal list on the 1 ms
# event needs 2..6 frames a millisecond, 26..78 % of a 1 Mbit/s bus beside the wire's own 31 %
# (docs/xcp.md#xcp-on-can); SET_DAQ_LIST_MODE on event 0 is refused with ERR_OUT_OF_RANGE.
CAN_DAQ_EVENTS = frozenset({1})
# real time: the DTO frames the loop sends in one period at most (about 27 % of a 1 Mbit/s bus
# for 8-byte frames); a 10 ms list of 8 FLOAT32 signals needs 6 frames every 10 periods
RT_FRAMES_PER_TICK = 2


class XcpCanServer:
    """The slave's CAN framing on a bus it does not own."""

    def __init__(self, slave: XcpSlave, master_id: int, slave_id: int) -> None:
        self.slave = slave
        self.master_id = int(master_id)
        self.slave_id = int(slave_id)
        self._send: Callable[[int, bytes], None] | None = None
        self.frames_rx = 0        # command frames from the master
        self.frames_tx = 0        # response and DTO frames to the master
        self.sent_dtos = 0
        self.bad_frames = 0       # master frames that carry no packet (remote, extended, FD, empty)
        self.send_errors = 0      # frames the bus did not take (the response or DTO is lost)
        self.connections = 0      # CONNECT commands answered
        self.limit_per_tick: int | None = None  # None: send everything queued (lockstep)
        self._budget_tick = -1
        self._budget = 0
        slave.transmit = self._send_in_wait

    def bind(self, send: Callable[[int, bytes], None] | None, *, limit_per_tick: int | None = None) -> None:
        """Frames go out through `send(identifier, data)`, a classic 11-bit frame of len(data)
        bytes (None: the bus is gone, nothing is sent); in real time `limit_per_tick` bounds
        the DTO frames of one period."""
        self._send = send
        self.limit_per_tick = limit_per_tick

    def handles(self, msg) -> bool:
        return msg.arbitration_id == self.master_id and not msg.is_extended_id

    def _out(self, packet: bytes) -> bool:
        send = self._send
        if send is None:
            return False
        try:
            send(self.slave_id, packet)
        except Exception:  # noqa: BLE001 - a bus error loses this frame, never the session
            self.send_errors += 1
            return False
        self.frames_tx += 1
        return True

    def on_frame(self, msg) -> None:
        """One frame with the master's identifier: the command it carries, answered at once."""
        if msg.is_remote_frame or msg.is_extended_id or getattr(msg, "is_fd", False) or not msg.data:
            self.bad_frames += 1
            return
        self.frames_rx += 1
        packet = bytes(msg.data[:MAX_CTO_CAN])
        response = self.slave.command(packet)
        if response is None:
            return
        if packet[0] == 0xFF and response[0] == 0xFF:
            self.connections += 1
        self._out(response)

    def send_queued(self, limit: int | None = None) -> int:
        """Queued DTOs as frames, at most `limit` (None: all); the number sent."""
        q = self.slave.queue
        n = 0
        while limit is None or n < limit:
            pkt = q.pop_nowait()
            if pkt is None:
                break
            if not self._out(pkt):
                break  # the bus refused it: the sample is lost (counted in send_errors)
            n += 1
            self.sent_dtos += 1
        return n

    def _send_in_wait(self) -> int:
        """XcpSlave.send_dtos in a real-time loop's wait: this period's budget of frames."""
        tick = self.slave.xcp_stats.tick
        if tick != self._budget_tick:
            self._budget_tick = tick
            self._budget = self.limit_per_tick if self.limit_per_tick is not None else 1 << 30
        if self._budget <= 0:
            return 0
        n = self.send_queued(self._budget)
        self._budget -= n
        return n

    def record(self) -> dict:
        return {"can_id_master": self.master_id, "can_id_slave": self.slave_id, "frames_rx": self.frames_rx,
                "frames_tx": self.frames_tx, "bad_frames": self.bad_frames, "send_errors": self.send_errors}
