"""The serial backend: a framed binary link over `serial.serial_for_url(url)` (a pty, a
`socket://` URL or a USB UART), registry name "serial".

Frame on the wire: `COBS(id_le32 | dlc | data[dlc] | crc16_be) 0x00`; id bit 31 = extended id.
CRC-16 is CRC-16/CCITT-FALSE (polynomial 0x1021, init 0xFFFF, no reflection, xorout 0; check
0x29B1), over id, dlc and data. A truncated frame, a bad COBS code, a bad CRC-16 or an overlong
run without a delimiter is counted in `stats` and skipped, never raised. The plant side uses the
same framing (hil.transport.stream.FramedStreamEndpoint).
"""

from __future__ import annotations

import binascii
import collections
import select
import struct
import time

import can
import serial

from eha_common.errors import TransportClosedError, TransportError
from hil import serial_urls
from hil.transport.base import ByteTransport, LinkStats

CRC16_INIT = 0xFFFF


def cobs_encode(data: bytes) -> bytes:
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode (without the 0x00 delimiter); ValueError on a bad code."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            raise ValueError(f"COBS code {code} at offset {i} runs past the end of {n} bytes")
        block = data[i + 1:end]
        if 0 in block:
            raise ValueError(f"COBS block at offset {i} holds a zero byte")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


_HEADER = struct.Struct("<IB")
SERIAL_MAX_FRAME = 2 * (_HEADER.size + 8 + 2) + 2  # longer runs without a delimiter are garbage


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (binascii.crc_hqx with init 0xFFFF)."""
    return binascii.crc_hqx(data, CRC16_INIT)


def serial_encode(msg: can.Message) -> bytes:
    ident = msg.arbitration_id | (0x8000_0000 if msg.is_extended_id else 0)
    body = _HEADER.pack(ident, msg.dlc) + bytes(msg.data)
    return cobs_encode(body + crc16(body).to_bytes(2, "big")) + b"\x00"


class SerialDecoder:
    """Incremental decoder of the serial framing; bad frames go to `stats` and are skipped."""

    def __init__(self, stats: LinkStats) -> None:
        self.stats = stats
        self._buf = bytearray()
        self.frames: collections.deque[can.Message] = collections.deque()

    def feed(self, chunk: bytes) -> None:
        buf = self._buf
        buf += chunk
        while True:
            end = buf.find(0)
            if end < 0:
                if len(buf) > SERIAL_MAX_FRAME:
                    self.stats.count_error("serial_overlong", f"{len(buf)} bytes without a delimiter discarded")
                    buf.clear()
                return
            raw = bytes(buf[:end])
            del buf[:end + 1]
            if len(raw) > SERIAL_MAX_FRAME:
                self.stats.count_error("serial_overlong", f"{len(raw)} bytes between delimiters discarded")
            elif raw:
                self._frame(raw)

    def _frame(self, raw: bytes) -> None:
        try:
            body = cobs_decode(raw)
        except ValueError as exc:
            self.stats.count_error("serial_cobs", str(exc))
            return
        if len(body) < _HEADER.size + 2:
            self.stats.count_error("serial_truncated", f"frame of {len(body)} bytes, at least {_HEADER.size + 2} "
                                                       f"expected")
            return
        payload, crc = body[:-2], int.from_bytes(body[-2:], "big")
        if crc16(payload) != crc:
            self.stats.count_error("serial_crc16", f"CRC-16 0x{crc16(payload):04X} expected, got 0x{crc:04X}")
            return
        ident, dlc = _HEADER.unpack_from(payload)
        data = payload[_HEADER.size:]
        if dlc > 8 or len(data) != dlc:
            self.stats.count_error("serial_truncated", f"DLC {dlc} with {len(data)} data bytes")
            return
        self.frames.append(can.Message(
            timestamp=time.time(), arbitration_id=ident & 0x1FFF_FFFF, is_extended_id=bool(ident & 0x8000_0000),
            dlc=dlc, data=data))


class SerialTransport(ByteTransport):
    """Framed frames over `serial.serial_for_url(url)`."""

    kind = "serial"

    def __init__(self, url: str, baudrate: int = 115200, *, buffered_socket: bool = True) -> None:
        super().__init__()
        self.url = url
        if url.startswith("socket://"):
            serial_urls.use_buffered(buffered_socket)
        try:
            # timeout 0: reads return what is there; the wait is a select on the fd below
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise TransportError(f"serial_for_url({url!r}) failed: {exc}") from exc
        self._fd = self.port.fileno()
        self._decoder = SerialDecoder(self.stats)

    def _encode(self, msg: can.Message) -> bytes:
        return serial_encode(msg)

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except serial.SerialException as exc:
            raise TransportClosedError(f"serial {self.url}: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        frames = self._decoder.frames
        if frames:
            return frames.popleft()
        port = self.port
        try:
            # a buffering handler (hil.serial_urls) may hold bytes the fd no longer shows
            ready = port.in_waiting > 0 or bool(select.select([self._fd], [], [], timeout)[0])
            if ready:
                chunk = port.read(max(4096, port.in_waiting))
                if not chunk:
                    raise TransportClosedError(f"serial {self.url}: peer closed")
                self._decoder.feed(chunk)
        except (serial.SerialException, OSError) as exc:
            raise TransportClosedError(f"serial {self.url}: {exc}") from exc
        return frames.popleft() if frames else None

    def _close(self) -> None:
        self.port.close()
