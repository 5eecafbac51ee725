"""Byte streams of the plant side: an accepted loopback TCP socket or a pty master fd
(`SocketStream`, `FdStream`), and the endpoints that speak frames over them
(`StreamEndpoint`; `FramedStreamEndpoint` with the serial link's framing). The plant's adapter
emulations (hil.plant.slcan, hil.plant.socketcand) build on `StreamEndpoint`.
"""

from __future__ import annotations

import abc
import collections
import os
import select
import socket

import can

from eha_common.errors import TransportClosedError, TransportError
from hil.host.pollwait import wait_readable
from hil.transport.base import LOOPBACK, ByteTransport
from hil.transport.seriallink import SerialDecoder, serial_encode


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
    sock.listen(4)  # the controller, and the plant bus's further clients (hil.plant.bus)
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
        # poll window before a blocking wait (hil.host.pollwait); the plant server sets it for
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
