"""The plant process's endpoint as a small CAN bus: the controller's stream and up to
`max_clients - 1` further nodes on the same TCP port, frames relayed between them.

    bus = PlantBus(controller_endpoint, listener, max_clients=4)
    bus.recv(timeout) / bus.send(msg) / bus.batch()     # what the plant server uses, as on one endpoint

The first client the plant process accepts is the controller (its SLCAN, socketcand or serial
stream, as before). While it is connected, the listener stays open and further clients join
at any time, each over socketcand (`can.Bus(interface="socketcand", host="127.0.0.1",
port=PORT, channel="can0")`) or SLCAN (`can.Bus(interface="slcan",
channel="socket://127.0.0.1:PORT")`); the first bytes a client sends tell which (socketcand's
`< open can0 >` starts with `<`, an SLCAN client's first command does not). Every joining
client is greeted with socketcand's `< hi >`, which an SLCAN client reads as a line that is no
frame and skips.

What a real bus does, the relay does:

* a frame the plant sends goes to the controller and to every client on the bus;
* a frame the controller sends goes to the plant and to every client;
* a frame a client sends goes to the plant, to the controller and to every other client;
* no node gets its own frame back (python-can's default `receive_own_messages=False`).

A client is on the bus once its adapter handshake is done (socketcand: raw mode; SLCAN: the
channel is open); until then it gets no frames. A client never stops the session: one that
leaves, sends malformed input (counted, skipped, as on the controller's stream) or fails a
write is dropped from the bus; one that does not read loses frames (each client has a
backlog of CLIENT_BACKLOG_BYTES; a frame that would exceed it is dropped for that client and
counted), as a CAN controller whose receive buffer overflows does. The session still ends when
the controller's stream ends. A client beyond `max_clients` is refused with socketcand's
`< error ... >` and closed.

The plant's own counters (`frames_rx`, `frames_tx`, `link_errors`) stay those of the
controller's stream; the bus has its own (`summary()`, the STOPPED line's "bus").
"""

from __future__ import annotations

import collections
import contextlib
import select
import socket
import time
from dataclasses import dataclass, field

import can

from eha_common.errors import TransportClosedError, TransportError
from hil.host.pollwait import HOST
from hil.plant.slcan import SlcanEndpoint
from hil.plant.socketcand import SocketcandEndpoint
from hil.transport import SocketStream, StreamEndpoint

DEFAULT_MAX_CLIENTS = 4         # the controller and three more nodes
MAX_CLIENTS_LIMIT = 16
CLIENT_BACKLOG_BYTES = 4 << 20  # per client: about 90 000 frames of socketcand text not yet read
ACCEPT_EVERY_S = 0.01           # with the controller alone: how often the listener is looked at
HISTORY = 16                    # clients that left, kept for the summary
CLOSE_DRAIN_S = 1.0             # at the end: how long the clients' backlogs may take to go out


class RelayStream(SocketStream):
    """A client's socket: writes never block; what the socket does not take now waits in
    `pending` and goes out as the socket drains."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(sock)
        self.pending = bytearray()

    def write_all(self, data: bytes) -> None:
        self.pending += data
        self.pump()

    def pump(self) -> None:
        while self.pending:
            try:
                n = self.sock.send(self.pending, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.pending.clear()
                raise TransportClosedError(f"bus client: {exc}") from exc
            del self.pending[:n]

    def close(self) -> None:
        # read what the client sent and nobody read yet: closing over unread bytes would reset
        # the connection and could cut the frames still on their way to it
        with contextlib.suppress(OSError):
            while select.select([self.sock], [], [], 0)[0] and self.sock.recv(65536, socket.MSG_DONTWAIT):
                pass
        super().close()


@dataclass
class BusClient:
    number: int
    stream: RelayStream
    endpoint: StreamEndpoint
    kind: str = "pending"   # "socketcand" or "slcan" once its first bytes came
    joined_s: float = field(default_factory=time.monotonic)
    sent: int = 0           # frames it put on the bus
    delivered: int = 0      # frames the bus gave it
    dropped: int = 0        # frames it did not get: its backlog was full
    left: str | None = None

    @property
    def fd(self) -> int:
        return self.stream.fileno()

    @property
    def on_bus(self) -> bool:
        ep = self.endpoint
        if self.kind == "socketcand":
            return ep.raw_mode  # type: ignore[attr-defined]
        if self.kind == "slcan":
            return ep.is_open  # type: ignore[attr-defined]
        return False

    def to_dict(self) -> dict:
        return {"client": self.number, "kind": self.kind, "sent": self.sent, "delivered": self.delivered,
                "dropped": self.dropped, "errors": dict(self.endpoint.stats.errors), "left": self.left}


class PlantBus:
    """The controller's endpoint plus the clients that join at the listener (see the module)."""

    kind = "plant-bus"

    def __init__(self, primary: StreamEndpoint, listener: socket.socket | None, *,
                 max_clients: int = DEFAULT_MAX_CLIENTS, ack_transmit: bool = True) -> None:
        if not 1 <= max_clients <= MAX_CLIENTS_LIMIT:
            raise ValueError(f"max_clients {max_clients}: 1..{MAX_CLIENTS_LIMIT} expected")
        self.primary = primary
        self.stats = primary.stats          # the controller's stream: the plant's counters, as before
        self.stream = primary.stream
        self.max_clients = max_clients
        self.ack_transmit = ack_transmit
        self.listener = listener if max_clients > 1 else None
        if listener is not None and self.listener is None:
            listener.close()
        if self.listener is not None:
            self.listener.setblocking(False)
        self.clients: list[BusClient] = []
        self.history: collections.deque[BusClient] = collections.deque(maxlen=HISTORY)
        self.joined = 0
        self.refused = 0
        self.to_controller = 0   # clients' frames relayed to the controller
        self._numbers = 0
        self._corked = False
        self._next_accept = 0.0
        self._rr = 0

    # -- the endpoint the plant server sees ---------------------------------------------------
    @property
    def spin_s(self) -> float:
        return self.primary.spin_s

    @spin_s.setter
    def spin_s(self, value: float) -> None:
        self.primary.spin_s = value

    @property
    def closed(self) -> bool:
        return self.primary.closed

    def send(self, msg: can.Message) -> None:
        """A frame of the plant: to the controller (counted, raising as before) and every client."""
        self.primary.send(msg)
        if self.clients:
            self._to_clients(msg, None)

    def batch(self):
        """The frames sent inside go out in one write per node at the end."""
        if not self.clients:
            return self.primary.batch()   # the controller alone: its own batch, nothing more per period
        return self._batch_all()

    @contextlib.contextmanager
    def _batch_all(self):
        self._corked = True
        self.primary._cork()
        for c in self.clients:
            c.endpoint._cork()
        try:
            yield self
        finally:
            self._corked = False
            for c in list(self.clients):
                try:
                    c.endpoint._uncork()
                except TransportError as exc:
                    self._leave(c, f"write failed: {exc}")
            self.primary._uncork()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame for the plant: the controller's or a client's (relayed on as it is
        taken); None when `timeout` passed; TransportClosedError once the controller has gone."""
        if not self.clients:
            # the controller alone: its own wait, the listener looked at every ACCEPT_EVERY_S
            listener = self.listener
            if listener is None:
                return self.primary.recv(timeout)
            now = time.monotonic()
            if now >= self._next_accept:
                self._next_accept = now + ACCEPT_EVERY_S
                if select.select([listener], [], [], 0)[0]:
                    self._accept()
            if not self.clients:
                if timeout is not None and timeout <= ACCEPT_EVERY_S:
                    return self.primary.recv(timeout)
                msg = self.primary.recv(ACCEPT_EVERY_S)
                if msg is not None:
                    return msg
                left = None if timeout is None else timeout - (time.monotonic() - now)
                if left is not None and left <= 0:
                    return None
                return self.recv(left)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._next()
            if msg is not None:
                return msg
            if self.primary.peer_closed:
                raise TransportClosedError(f"{self.primary.kind}: peer closed")
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            self._wait(left)
            if not self.clients and not self.primary.frames:
                # the last client left: back to the controller's own wait
                return self.recv(None if deadline is None else max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        """Send the clients' backlogs (bounded), close them, the listener and the controller's stream."""
        end = time.monotonic() + CLOSE_DRAIN_S
        while any(c.stream.pending for c in self.clients) and time.monotonic() < end:
            wfds = [c.fd for c in self.clients if c.stream.pending]
            _, w, _ = select.select([], wfds, [], max(0.0, end - time.monotonic()))
            for c in list(self.clients):
                if c.fd in w:
                    self._pump(c)
        for c in list(self.clients):
            self._leave(c, "plant stopped")
        if self.listener is not None:
            self.listener.close()
            self.listener = None
        self.primary.close()

    def summary(self) -> dict:
        clients = list(self.history) + self.clients
        return {"max_clients": self.max_clients, "clients_joined": self.joined,
                "clients_now": len(self.clients), "clients_refused": self.refused,
                "frames_from_clients": sum(c.sent for c in clients), "frames_to_controller": self.to_controller,
                "frames_dropped": sum(c.dropped for c in clients),
                "clients": [c.to_dict() for c in clients]}

    # -- the relay -----------------------------------------------------------------------------
    def _next(self) -> can.Message | None:
        frames = self.primary.frames
        if frames:
            msg = frames.popleft()
            self.stats.rx_frames += 1
            self._to_clients(msg, None)
            return msg
        n = len(self.clients)
        for i in range(n):
            c = self.clients[(self._rr + i) % n]
            if c.endpoint.frames:
                self._rr = (self._rr + i + 1) % n
                msg = c.endpoint.frames.popleft()
                c.sent += 1
                self.primary._send_frame(msg)   # not the plant's frame: not in its frames_tx
                self.to_controller += 1
                self._to_clients(msg, c)
                return msg
        return None

    def _to_clients(self, msg: can.Message, source: BusClient | None) -> None:
        for c in list(self.clients):
            if c is source or not c.on_bus:
                continue
            if len(c.stream.pending) > CLIENT_BACKLOG_BYTES:
                c.dropped += 1
                continue
            try:
                c.endpoint._send_frame(msg)
            except TransportError as exc:
                self._leave(c, f"write failed: {exc}")
                continue
            c.delivered += 1

    def _accept(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        conn.setblocking(True)
        if 1 + len(self.clients) >= self.max_clients:
            self.refused += 1
            with contextlib.suppress(OSError):
                conn.sendall(f"< error the plant's bus is full: {self.max_clients} nodes >".encode("ascii"))
            conn.close()
            return
        stream = RelayStream(conn)
        self._numbers += 1
        try:
            endpoint = SocketcandEndpoint(stream)   # greets with < hi >; an SLCAN client skips that line
        except TransportError:
            stream.close()
            return
        self.clients.append(BusClient(self._numbers, stream, endpoint))
        self.joined += 1

    def _pump(self, c: BusClient) -> bool:
        """Write what the socket takes of `c`'s backlog; a failed write makes it leave (False)."""
        try:
            c.stream.pump()
        except TransportError as exc:
            self._leave(c, f"write failed: {exc}")
            return False
        return True

    def _leave(self, c: BusClient, reason: str) -> None:
        if c in self.clients:
            self.clients.remove(c)
        c.left = reason
        self.history.append(c)
        with contextlib.suppress(OSError):
            c.stream.close()

    def _read_client(self, c: BusClient) -> None:
        chunk = c.stream.read_some()
        if not chunk:
            self._leave(c, "disconnected")
            return
        if c.kind == "pending":
            head = chunk.lstrip()[:1]
            if not head:
                return
            if head == b"<":
                c.kind = "socketcand"
            else:
                c.kind = "slcan"
                c.endpoint = SlcanEndpoint(c.stream, ack_transmit=self.ack_transmit)
        c.endpoint._feed(chunk)
        if not self._corked:
            try:
                c.endpoint._flush()   # its adapter's answers (< ok >, z CR)
            except TransportError as exc:
                self._leave(c, f"write failed: {exc}")

    def _wait(self, timeout: float | None) -> None:
        primary = self.primary
        if not self._corked:
            primary._flush()   # replies held back from the last chunk go out before we block
        pfd = primary._fd
        lfd = self.listener.fileno() if self.listener is not None else None
        rfds = [pfd] + [c.fd for c in self.clients] + ([lfd] if lfd is not None else [])
        wfds = [c.fd for c in self.clients if c.stream.pending]
        spin = primary.spin_s
        r: list = []
        w: list = []
        if spin > 0 and timeout != 0 and HOST.allows_polling():
            window = spin if timeout is None else min(spin, timeout)
            t_end = time.perf_counter() + window
            while True:
                r, w, _ = select.select(rfds, wfds, [], 0)
                if r or w or time.perf_counter() >= t_end:
                    break
            if not (r or w):
                rest = None if timeout is None else max(0.0, timeout - window)
                r, w, _ = select.select(rfds, wfds, [], rest)
        else:
            r, w, _ = select.select(rfds, wfds, [], timeout)
        if pfd in r:
            chunk = primary.stream.read_some()
            if not chunk:
                primary.peer_closed = True
            else:
                primary._feed(chunk)
        for c in list(self.clients):
            if c.fd in w and not self._pump(c):
                continue
            if c.fd in r:
                self._read_client(c)
        if lfd is not None and lfd in r:
            self._accept()
