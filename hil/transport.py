"""Transports of the HIL wire: how `can.Message` frames travel between controller and plant.

One small abstract base in the python-can `BusABC` style: the base owns the shared work
(deadline loop of `recv`, frame and error counters); each backend implements two primitives,
`_send_frame(msg)` and `_recv_internal(timeout) -> Message | None`. Backends:

* `CanTransport` (registry names "can", "slcan"): any python-can interface through
  `can.Bus(interface=..., channel=..., bitrate=...)`: `slcan` with a
  `socket://127.0.0.1:PORT` channel reaches the plant process's SLCAN emulation
  (`hil.slcan_server`) exactly as it would reach a USB-CAN adapter; `socketcan`/`vcan0`,
  `pcan`, ... are a configuration change.
  `socketcand` with channel `127.0.0.1:PORT` ("socketcand") reaches the plant's socketcand
  emulation (`hil.socketcand_server`), python-can's other stock CAN-over-TCP client.
* `SerialTransport` ("serial"): a framed binary link over `serial.serial_for_url(url)` (a pty,
  a `socket://` URL or a USB UART). Frame on the wire:
  `COBS(id_le32 | dlc | data[dlc] | crc16_be) 0x00`. id bit 31 = extended id. CRC-16 is
  CRC-16/CCITT-FALSE (polynomial 0x1021, init 0xFFFF, no reflection, xorout 0; check 0x29B1),
  over id, dlc and data. A truncated frame, a bad COBS code, a bad CRC-16 or an overlong run
  without a delimiter is counted in `stats` and skipped, never raised.
* `FramedStreamEndpoint`: the same framing on the plant side, over an accepted TCP socket
  or a pty master fd (`SocketStream`, `FdStream`).

`recv(timeout)` returns a frame, or None when `timeout` passed; `TransportClosedError` when the
peer has gone (stream transports see that; a CAN bus cannot). Errors derive from
`TransportError`.
"""

from __future__ import annotations

import abc
import binascii
import collections
import os
import select
import socket
import struct
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, ClassVar

import can
import serial

from hil import serial_urls
from hil.pollwait import wait_readable
from plant_sim.errors import InputError

LOOPBACK = "127.0.0.1"
# The python-can interfaces this harness opens: drivers of a CAN adapter on this machine (USB,
# PCI, serial), the kernel's socketcan, slcan (a serial line or a socket:// URL), socketcand (one
# TCP connection to the daemon named by HOST:PORT) and the in-process virtual bus. Any other
# python-can interface is refused: one that is not an adapter could put the frames onto the
# machine's network, and the brief keeps every test on loopback. An allow-list, so a new
# python-can interface is refused until someone has looked at it.
LOCAL_INTERFACES = frozenset({
    "canalystii", "cantact", "etas", "gs_usb", "iscan", "ixxat", "kvaser", "neousys", "neovi", "nican",
    "nixnet", "pcan", "robotell", "seeedstudio", "serial", "slcan", "socketcan", "socketcand", "systec",
    "usb2can", "vector", "virtual",
})
REFUSAL = "not a local CAN adapter, socketcan, slcan, socketcand or virtual (it could send onto the machine's network)"


def refused_interface(name: str) -> bool:
    """True for a python-can interface name outside LOCAL_INTERFACES."""
    return name not in LOCAL_INTERFACES


class TransportError(Exception):
    """Root of transport failures (link down, device error)."""


class TransportClosedError(TransportError):
    """The peer closed the link."""


class TransportConfigError(InputError):
    """A transport configuration that cannot work (unknown backend, bad channel)."""


@dataclass
class LinkStats:
    """Counters of one endpoint. `errors` maps an error kind to its count; `last_errors` keeps
    the latest few details for the report."""

    tx_frames: int = 0
    rx_frames: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    last_errors: collections.deque = field(default_factory=lambda: collections.deque(maxlen=16))

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())

    def count_error(self, kind: str, detail: str) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1
        self.last_errors.append(f"{kind}: {detail}")

    def to_dict(self) -> dict:
        return {"tx_frames": self.tx_frames, "rx_frames": self.rx_frames, "errors": dict(self.errors),
                "last_errors": list(self.last_errors)}


class Transport(abc.ABC):
    """send / recv / close of `can.Message` frames."""

    kind: ClassVar[str] = "abstract"
    detects_peer_close: ClassVar[bool] = True

    def __init__(self) -> None:
        self.stats = LinkStats()
        self._closed = False

    def send(self, msg: can.Message) -> None:
        if self._closed:
            raise TransportClosedError(f"{self.kind}: send on a closed transport")
        self._send_frame(msg)
        self.stats.tx_frames += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._closed:
            raise TransportClosedError(f"{self.kind}: recv on a closed transport")
        if timeout is None:
            while True:
                msg = self._recv_internal(None)
                if msg is not None:
                    self.stats.rx_frames += 1
                    return msg
        deadline = time.monotonic() + timeout
        left = timeout
        while True:
            msg = self._recv_internal(left)
            if msg is not None:
                self.stats.rx_frames += 1
                return msg
            left = deadline - time.monotonic()
            if left <= 0:
                return None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close()

    def batch(self) -> "_Batch":
        """`with transport.batch(): send(a); send(b)`: backends that can, write the frames in
        one go at the end (one wake-up of the peer instead of several); others send each at once."""
        return _Batch(self)

    def _cork(self) -> None:
        """Start holding frames back (default: nothing to hold)."""

    def _uncork(self) -> None:
        """Write what was held back."""

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def _send_frame(self, msg: can.Message) -> None: ...

    @abc.abstractmethod
    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        """One frame if one is (or becomes, within `timeout`) available, else None. May return
        None early (e.g. after consuming non-frame bytes); the base loops until the deadline."""

    @abc.abstractmethod
    def _close(self) -> None: ...


class _Batch:
    def __init__(self, transport: Transport) -> None:
        self.transport = transport

    def __enter__(self) -> Transport:
        self.transport._cork()
        return self.transport

    def __exit__(self, *exc: object) -> None:
        self.transport._uncork()


class ByteTransport(Transport):
    """A transport over a byte stream: frames are encoded into a write buffer, which goes out at
    once, or at the end of a `batch()` (one write, one wake-up of the peer, for the frames of a
    period). Subclasses give `_encode(msg) -> bytes` and `_write(data)`; anything else that must
    reach the peer (adapter replies) may be appended to `_out` and goes with the next flush."""

    def __init__(self) -> None:
        super().__init__()
        self._out = bytearray()
        self._corked = False

    @abc.abstractmethod
    def _encode(self, msg: can.Message) -> bytes: ...

    @abc.abstractmethod
    def _write(self, data: bytes) -> None:
        """All of `data` to the peer; TransportClosedError when the link is gone."""

    def _send_frame(self, msg: can.Message) -> None:
        self._out += self._encode(msg)
        if not self._corked:
            self._flush()

    def _flush(self) -> None:
        if self._out:
            data = bytes(self._out)
            self._out.clear()
            self._write(data)

    def _cork(self) -> None:
        self._corked = True

    def _uncork(self) -> None:
        self._corked = False
        self._flush()


# --- python-can -------------------------------------------------------------------------


def _select_socket_handler(buffered: bool) -> None:
    """Which pyserial handler the next `socket://` open gets: hil.serial_urls' buffered one
    (default: python-can's slcan reads byte by byte, and pyserial's own handler pays a
    select() + recv() per byte) or pyserial's own (`buffered_socket=False`, for comparison)."""
    if buffered:
        serial_urls.register()
    else:
        serial_urls.unregister()



class CanTransport(Transport):
    """A python-can bus."""

    kind = "can"
    detects_peer_close = False  # a bus has no peer; slcan over socket:// does see it (below)

    def __init__(self, interface: str, channel: str, bitrate: int | None = 1_000_000, *,
                 buffered_socket: bool = True) -> None:
        super().__init__()
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        if refused_interface(interface):
            raise TransportConfigError(f"interface {interface} is refused: {REFUSAL}")
        if channel.startswith("socket://"):
            _select_socket_handler(buffered_socket)
        try:
            if interface == "slcan":
                # a socket:// URL or a pty has no bootloader to wait for (python-can's default
                # sleep after open is 2 s, for Arduino-style adapters that reset on DTR)
                sleep = 0.0 if channel.startswith(("socket://", "/dev/pts/")) else 2.0
                self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate, sleep_after_open=sleep)
            elif interface == "socketcand":
                # channel "HOST:PORT" of the daemon; the daemon's own CAN channel is "can0"
                host, _, port = channel.rpartition(":")
                if not host or not port.isdigit():
                    raise TransportConfigError(f"socketcand channel must be HOST:PORT, got {channel!r}")
                self.bus = can.Bus(interface="socketcand", host=host, port=int(port), channel="can0", tcp_tune=True)
            elif bitrate is None:
                self.bus = can.Bus(interface=interface, channel=channel)
            else:
                self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, ValueError, OSError, ImportError) as exc:
            raise TransportError(f"can.Bus(interface={interface!r}, channel={channel!r}) failed: {exc}") from exc


    def _send_frame(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise self._map(exc) from exc

    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except can.CanError as exc:
            raise self._map(exc) from exc
        except ValueError as exc:
            # python-can's slcan parser raises ValueError on a malformed adapter line; the line
            # is consumed, so count it and go on
            self.stats.count_error("adapter_line", str(exc))
            return None

    def _map(self, exc: can.CanError) -> TransportError:
        if isinstance(exc.__cause__, (serial.SerialException, OSError)):  # OSError: EIO of a pty whose master closed
            return TransportClosedError(f"{self.interface} {self.channel}: {exc.__cause__}")
        return TransportError(f"{self.interface} {self.channel}: {exc}")

    def _close(self) -> None:
        try:
            self.bus.shutdown()
        except can.CanError:
            pass  # the peer may already be gone; nothing left to release


# --- serial framing ---------------------------------------------------------------------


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


CRC16_INIT = 0xFFFF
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
            self.stats.count_error("serial_truncated", f"frame of {len(body)} bytes, at least {_HEADER.size + 2} expected")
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
            _select_socket_handler(buffered_socket)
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


# --- plant-side byte streams --------------------------------------------------------------


class ByteStream(abc.ABC):
    """A connected byte stream on the plant side (accepted socket or pty master)."""

    @abc.abstractmethod
    def fileno(self) -> int: ...

    @abc.abstractmethod
    def read_some(self) -> bytes:
        """Bytes available now (call after select said readable); b"" means the peer closed."""

    @abc.abstractmethod
    def write_all(self, data: bytes) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...


_QUICKACK = getattr(socket, "TCP_QUICKACK", None)


class SocketStream(ByteStream):
    """An accepted TCP connection. The client (pyserial's socket://, python-can's slcan) does
    not set TCP_NODELAY, so when it writes two frames back to back Nagle holds the second
    until the first is acknowledged; with the kernel's delayed ACK that is a 40 ms stall. This
    side therefore acknowledges at once (TCP_QUICKACK, re-armed after every read: Linux clears
    it) and sends its own frames without delay (TCP_NODELAY)."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self._quickack()

    def _quickack(self) -> None:
        if _QUICKACK is not None:
            self.sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_some(self) -> bytes:
        try:
            data = self.sock.recv(65536)
        except ConnectionError:
            return b""
        if data:
            self._quickack()
        return data

    def write_all(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise TransportClosedError(f"socket: {exc}") from exc

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass  # already disconnected
        self.sock.close()


class FdStream(ByteStream):
    """A pty master fd (the peer opens the slave path with serial_for_url)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def read_some(self) -> bytes:
        try:
            return os.read(self.fd, 65536)
        except OSError:  # EIO: the slave side was closed
            return b""

    def write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except OSError as exc:
                raise TransportClosedError(f"pty: {exc}") from exc
            view = view[n:]

    def close(self) -> None:
        os.close(self.fd)


def listen_loopback(port: int = 0) -> socket.socket:
    """A TCP listener on 127.0.0.1 only (port 0: the kernel picks one)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((LOOPBACK, port))
    sock.listen(1)
    return sock


def accept_one(listener: socket.socket, timeout: float | None) -> SocketStream:
    """Wait for one client; TransportError if none came within `timeout`."""
    ready, _, _ = select.select([listener], [], [], timeout)
    if not ready:
        raise TransportError(f"no client connected to {listener.getsockname()} within {timeout} s")
    conn, _ = listener.accept()
    return SocketStream(conn)


class StreamEndpoint(ByteTransport):
    """Base of the plant-side endpoints over a ByteStream: owns the select/read loop."""

    def __init__(self, stream: ByteStream) -> None:
        super().__init__()
        self.stream = stream
        self._fd = stream.fileno()
        self.frames: collections.deque[can.Message] = collections.deque()
        self.peer_closed = False
        # poll window before a blocking wait (hil.pollwait); the plant server sets it for
        # lockstep, where the next command is due within a tick, and leaves it 0 otherwise
        self.spin_s = 0.0

    @abc.abstractmethod
    def _feed(self, chunk: bytes) -> None:
        """Parse bytes into self.frames; count bad input in self.stats."""

    def _write(self, data: bytes) -> None:
        self.stream.write_all(data)

    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        frames = self.frames
        if frames:
            return frames.popleft()
        if self.peer_closed:
            raise TransportClosedError(f"{self.kind}: peer closed")
        if not self._corked:
            self._flush()  # replies held back from the last chunk go out before we block
        if wait_readable(self._fd, timeout, self.spin_s):
            chunk = self.stream.read_some()
            if not chunk:
                self.peer_closed = True
                # frames parsed before the close still count; report the close after them
                raise TransportClosedError(f"{self.kind}: peer closed")
            self._feed(chunk)
        return frames.popleft() if frames else None

    def _close(self) -> None:
        self.stream.close()


class FramedStreamEndpoint(StreamEndpoint):
    """Plant side of the serial link: SerialTransport's framing over a ByteStream."""

    kind = "serial-endpoint"

    def __init__(self, stream: ByteStream) -> None:
        super().__init__(stream)
        self._decoder = SerialDecoder(self.stats)
        self.frames = self._decoder.frames

    def _feed(self, chunk: bytes) -> None:
        self._decoder.feed(chunk)

    def _encode(self, msg: can.Message) -> bytes:
        return serial_encode(msg)


# --- registry ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TransportConfig:
    """How the controller side reaches the plant. `kind` is a registry name; `channel` is the
    python-can channel ("can", "slcan") or the pyserial URL ("serial")."""

    kind: str
    channel: str
    interface: str | None = None  # python-can interface for kind "can"
    bitrate: int | None = 1_000_000
    baudrate: int = 115200  # serial line rate (ignored by ptys and sockets)
    buffered_socket: bool = True  # socket:// channels: hil.serial_urls' handler, not pyserial's

    def to_dict(self) -> dict:
        return asdict(self)


def _open_can(cfg: TransportConfig) -> Transport:
    if not cfg.interface:
        raise TransportConfigError("transport kind 'can' needs an interface (e.g. socketcan, pcan, slcan)")
    return CanTransport(cfg.interface, cfg.channel, cfg.bitrate, buffered_socket=cfg.buffered_socket)


def _open_slcan(cfg: TransportConfig) -> Transport:
    return CanTransport("slcan", cfg.channel, cfg.bitrate, buffered_socket=cfg.buffered_socket)


def _open_socketcand(cfg: TransportConfig) -> Transport:
    return CanTransport("socketcand", cfg.channel, None)


def _open_serial(cfg: TransportConfig) -> Transport:
    return SerialTransport(cfg.channel, cfg.baudrate, buffered_socket=cfg.buffered_socket)


BACKENDS: dict[str, Callable[[TransportConfig], Transport]] = {
    "can": _open_can,
    "slcan": _open_slcan,
    "socketcand": _open_socketcand,
    "serial": _open_serial,
}


def open_transport(cfg: TransportConfig) -> Transport:
    try:
        factory = BACKENDS[cfg.kind]
    except KeyError:
        raise TransportConfigError(f"unknown transport kind {cfg.kind!r}; known: {sorted(BACKENDS)}") from None
    return factory(cfg)
