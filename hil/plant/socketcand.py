"""The plant side's emulation of a socketcand daemon (CAN over TCP, ASCII, raw mode).

A second stock python-can path to the plant process, next to SLCAN:
`can.Bus(interface="socketcand", host="127.0.0.1", port=PORT, channel="can0", tcp_tune=True)`.
python-can's socketcand client reads the socket in bulk, where its slcan client reads one byte
per call, so this path costs far less CPU per frame (hil.throughput measures both).

What python-can 4.6's `SocketCanDaemonBus` does, and what this emulation answers:

| step | client | server |
| --- | --- | --- |
| connect | | `< hi >` (sent at once; the client compares the whole first read with it) |
| open | `< open CHANNEL >` | `< ok >` |
| raw mode | `< rawmode >` | `< ok >` |
| transmit | `< send ID LEN B0 B1 .. >` (ID 3 or 8 hex digits, LEN and bytes hex) | |
| | | nothing; the frame goes to the plant |
| receive | | `< frame ID SECONDS.MICROS DATAHEX >` |

Anything else (an unknown command, bad hex, a length that does not match the bytes, a send
before raw mode, a message longer than 200 characters) is counted in
`stats.errors["socketcand_malformed"]` and skipped, without an answer: python-can's client
would turn a `< error ... >` message into an exception of its receive call.
"""

from __future__ import annotations

import time

import can

from hil.transport import ByteStream, StreamEndpoint

MAX_MESSAGE = 200  # python-can's own limit for an unterminated message
_HEX = frozenset("0123456789ABCDEFabcdef")


class SocketcandEndpoint(StreamEndpoint):
    kind = "socketcand-endpoint"

    def __init__(self, stream: ByteStream) -> None:
        super().__init__(stream)
        self.channel: str | None = None
        self.raw_mode = False
        self._text = ""
        self._out += b"< hi >"
        self._flush()

    def wait_raw_mode(self, timeout_s: float) -> bool:
        """Serve the handshake (open, rawmode) until raw mode or the timeout. The plant server
        does not need this (its receive loop answers as it goes); a peer that must be ready
        before the client's constructor returns does."""
        deadline = time.monotonic() + timeout_s
        while not self.raw_mode:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = self.recv(min(left, 0.05))
            if msg is not None:
                self.frames.appendleft(msg)  # not expected before raw mode; keep it anyway
                break
        self._flush()  # the last < ok > must not wait for this side's next recv
        return self.raw_mode

    def _feed(self, chunk: bytes) -> None:
        text = self._text + chunk.decode("ascii", "replace")
        while True:
            start = text.find("<")
            if start < 0:
                if text.strip():
                    self._malformed(text, "text outside < >")
                text = ""
                break
            end = text.find(">", start)
            if end < 0:
                if len(text) - start > MAX_MESSAGE:
                    self._malformed(text[start:start + 40], "unterminated message")
                    text = ""
                else:
                    text = text[start:]
                break
            if text[:start].strip():
                self._malformed(text[:start], "text outside < >")
            self._message(text[start + 1:end].split())
            text = text[end + 1:]
        self._text = text

    def _malformed(self, what: str, why: str) -> None:
        self.stats.count_error("socketcand_malformed", f"{what[:40]!r}: {why}")

    def _message(self, words: list[str]) -> None:
        if not words:
            self._malformed("< >", "empty message")
        elif words[0] == "send" and self.raw_mode:
            self._send_command(words)
        elif words[0] == "open" and len(words) == 2 and self.channel is None:
            self.channel = words[1]
            self._out += b"< ok >"
        elif words[0] == "rawmode" and len(words) == 1 and self.channel is not None:
            self.raw_mode = True
            self._out += b"< ok >"
        else:
            self._malformed("< " + " ".join(words) + " >", "unknown command or wrong state")

    def _send_command(self, words: list[str]) -> None:
        text = "< " + " ".join(words) + " >"
        if len(words) < 3 or len(words[1]) not in (3, 8) or not set(words[1]) <= _HEX or not set(words[2]) <= _HEX:
            self._malformed(text, "send needs ID (3 or 8 hex digits) and LEN")
            return
        dlc = int(words[2], 16)
        data = words[3:]
        if dlc > 8 or len(data) != dlc or not all(1 <= len(b) <= 2 and set(b) <= _HEX for b in data):
            self._malformed(text, f"LEN {dlc} needs {dlc} hex bytes, got {len(data)}")
            return
        ident = int(words[1], 16)
        extended = len(words[1]) == 8
        if ident > (0x1FFF_FFFF if extended else 0x7FF):
            self._malformed(text, f"id 0x{ident:X} out of range")
            return
        self.frames.append(can.Message(timestamp=time.time(), arbitration_id=ident, is_extended_id=extended,
                                       dlc=dlc, data=bytes(int(b, 16) for b in data)))

    def _encode(self, msg: can.Message) -> bytes:
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        now = time.time()
        return f"< frame {ident} {int(now)}.{int(now * 1e6) % 1_000_000:06d} {msg.data.hex().upper()} >".encode("ascii")
