"""`socket://HOST:PORT` for pyserial, with a receive buffer.

pyserial's own socket handler serves `read(n)` with a select() and a recv(n) per call and
answers `in_waiting` with another select() (0 or 1, never the byte count). python-can's
slcan interface reads its adapter's lines one byte per `read(1)`, so a 22-byte SLCAN frame
cost ~45 system calls. This handler receives whatever the kernel holds (up to `CHUNK` bytes)
in one recv_into() into an `io.BufferedReader`, whose own (C) `read` is bound on the open
port: python-can's loop reads a whole line with one system call and no Python frame per
byte. `in_waiting` is the buffered count (plus one non-blocking receive when it is empty).

Same behaviour as pyserial's handler otherwise (the SerialBase interface):
* `read(size)` returns `size` bytes, or fewer when the port's `timeout` passed (None: block
  until `size` bytes, 0: what is there now); SerialException "socket disconnected" once the
  peer has closed and the buffer is empty. One difference: a read that is served in pieces
  (some bytes buffered, more asked for) may wait up to the timeout for each further piece,
  where pyserial's bounds the whole call; for python-can's one-byte reads they are the same;
* `write(data)` sends all of it, honouring `write_timeout` (None: block; 0: one
  non-blocking send, returns the count; else SerialTimeoutException when it passes);
* `reset_input_buffer()` drops the buffer and whatever the kernel holds;
* line settings, break, RTS/DTR are accepted and ignored; CTS/DSR/CD read True, RI False;
* `fileno()` is the socket's: a select() on it does not see bytes already buffered here,
  so check `in_waiting` first;
* options in the URL are refused (pyserial's `?logging=` is not supported).
Unlike pyserial's, `close()` does not sleep 0.3 s, and the socket has TCP_NODELAY (a small
command is not held back by Nagle's algorithm behind an unacknowledged one).
"""

from __future__ import annotations

import io
import select
import socket
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, SerialTimeoutException, Timeout

from hil.host.pollwait import DEFAULT_SPIN_S, wait_readable

CHUNK = 65536
CONNECT_TIMEOUT_S = 5.0


class Serial(SerialBase):
    """A TCP client socket as a serial port, buffered on receive."""

    BAUDRATES = (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800,
                 9600, 19200, 38400, 57600, 115200)

    # SerialBase.__init__ is kept (serial_for_url constructs with port None, then opens);
    # the buffer and socket are (re)made by open()
    _socket: socket.socket | None = None
    _eof = False

    # -- open / close ---------------------------------------------------------------------
    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        address = self.from_url(self.portstr)
        try:
            sock = socket.create_connection(address, timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise SerialException(f"Could not open port {self.portstr}: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)  # every wait is a select() with the port's timeout
        self._socket = sock
        self._eof = False
        self._peeking = False
        self._open_reader()
        # python-can's slcan waits for each answer through read(); polling briefly before
        # blocking saves a wake-up per lockstep round trip (hil.host.pollwait)
        self.spin_s = DEFAULT_SPIN_S
        self.is_open = True
        self.reset_input_buffer()

    def close(self) -> None:
        if self.is_open:
            sock, self._socket = self._socket, None
            self.is_open = False
            self.__dict__.pop("read", None)  # back to the checked class method
            if sock is not None:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass  # the peer has gone already: nothing to shut down
                sock.close()

    def from_url(self, url: str) -> tuple[str, int]:
        """(host, port) of `socket://HOST:PORT`; SerialException naming the URL otherwise."""
        form = '"socket://<host>:<port>"'
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "socket":
            raise SerialException(f"expected a string in the form {form}: {url!r} does not start with socket://")
        if parts.query or parts.path not in ("", "/"):
            raise SerialException(f"expected a string in the form {form} without options: got {url!r}")
        try:
            port = parts.port
        except ValueError as exc:
            raise SerialException(f"expected a string in the form {form}: {url!r}: {exc}") from exc
        if not parts.hostname or port is None:
            raise SerialException(f"expected a string in the form {form}: {url!r} lacks the host or the port")
        return parts.hostname, port

    def _reconfigure_port(self) -> None:
        if self._socket is None:
            raise SerialException("Can only operate on open ports")
        # baud rate, parity, ... mean nothing on a socket

    # -- receive --------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        self._peeking = True  # the raw read below must not wait
        try:
            return len(self._reader.peek())
        except SerialException:
            return 0  # the peer has closed and nothing is buffered: the next read() says so
        finally:
            self._peeking = False

    def read(self, size: int = 1) -> bytes:
        # An open port serves read() from an instance attribute: its io.BufferedReader's own
        # read (see _open_reader). This method is what a closed port (or a caller going through
        # the class) gets.
        if not self.is_open:
            raise PortNotOpenError()
        return self._reader.read(size)

    def _open_reader(self) -> None:
        # python-can's slcan calls port.read(1) once per byte: with the BufferedReader's read
        # bound on the instance, a byte already received costs a C call, no Python frame
        self._reader = io.BufferedReader(_SocketRaw(self), CHUNK)
        self.read = self._reader.read  # type: ignore[method-assign]

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        self._peeking = True
        try:
            while True:
                try:
                    n = len(self._reader.peek())
                except SerialException:
                    return  # the peer has closed: nothing more will come
                if not n:
                    return
                self._reader.read(n)
        finally:
            self._peeking = False

    # -- send -----------------------------------------------------------------------------
    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        sock = self._socket
        data = bytes(data)
        total = len(data)
        try:
            n = sock.send(data)  # a command line fits the socket buffer: one call, no timer
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            raise SerialException(f"write failed: {exc}") from exc
        if n == total:
            return total
        timeout = Timeout(self._write_timeout)
        if timeout.is_non_blocking:
            return n
        view = memoryview(data)[n:]
        while view:
            try:
                n = sock.send(view)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as exc:
                raise SerialException(f"write failed: {exc}") from exc
            if timeout.is_non_blocking:
                return n
            view = view[n:]
            if view:
                if timeout.expired():
                    raise SerialTimeoutException("Write timeout")
                try:
                    _, ready, _ = select.select([], [sock], [], timeout.time_left())
                except OSError as exc:
                    raise SerialException(f"write failed: {exc}") from exc
                if not ready and not timeout.is_infinite:
                    raise SerialTimeoutException("Write timeout")
        return total

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    def send_break(self, duration: float = 0.25) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    # -- modem lines (none on a socket) -----------------------------------------------------
    def _update_break_state(self) -> None:
        pass  # no break condition on a socket

    def _update_rts_state(self) -> None:
        pass  # no RTS line on a socket

    def _update_dtr_state(self) -> None:
        pass  # no DTR line on a socket

    @property
    def cts(self) -> bool:
        if not self.is_open:
            raise PortNotOpenError()
        return True

    @property
    def dsr(self) -> bool:
        if not self.is_open:
            raise PortNotOpenError()
        return True

    @property
    def ri(self) -> bool:
        if not self.is_open:
            raise PortNotOpenError()
        return False

    @property
    def cd(self) -> bool:
        if not self.is_open:
            raise PortNotOpenError()
        return True

    def fileno(self) -> int:
        if self._socket is None:
            raise PortNotOpenError()
        return self._socket.fileno()


class _SocketRaw(io.RawIOBase):
    """The socket as the raw stream under Serial's BufferedReader: one recv_into() of whatever
    the kernel holds per call, waiting (hil.host.pollwait: the port's spin window, then select)
    for up to the port's timeout when nothing is there, except while the port only peeks.
    Returns 0 for "nothing within the timeout" (the BufferedReader keeps no end-of-file
    state, so that is a short read, as pyserial's) and once at the peer's close, after which
    it raises SerialException("socket disconnected")."""

    def __init__(self, port: Serial) -> None:
        super().__init__()
        self._port = port

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        port = self._port
        sock = port._socket
        if sock is None:
            raise PortNotOpenError()
        if port._eof:
            raise SerialException("socket disconnected")
        try:
            try:
                n = sock.recv_into(buffer)
            except (BlockingIOError, InterruptedError):
                wait = 0 if port._peeking else port._timeout
                if wait == 0 or not wait_readable(sock.fileno(), wait, port.spin_s):
                    return 0
                n = sock.recv_into(buffer)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError as exc:
            raise SerialException(f"read failed: {exc}") from exc
        if n == 0:
            port._eof = True
        return n
