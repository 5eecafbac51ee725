"""A loopback SLCAN relay for tests: python-can's slcan client connects to it on 127.0.0.1, it
connects to an slcan peer (the plant process) and passes both byte streams on as they are,
except the client's frame lines that `drop(msg)` picks, which the peer never sees. It stands
for a rig whose software ignores a frame (one that predates HIL_HELLO, one that never acts on
a stop), with the real plant process behind it.

    relay = SlcanRelay(plant.port, drop=lambda msg: msg.arbitration_id == HELLO_ID)
    ... can.Bus(interface="slcan", channel=relay.url) ...
    relay.dropped_one.wait(10.0)         # the first dropped frame went by
    relay.close()

One client, one thread; the thread ends when either side closes the link or at `close()`,
and every wait in it is bounded."""

from __future__ import annotations

import select
import socket
import threading
from typing import Callable

import can

from hil.transport import LOOPBACK, listen_loopback

ACCEPT_TIMEOUT_S = 30.0
POLL_S = 0.2


def frame_of(line: bytes) -> can.Message | None:
    """The frame an SLCAN transmit line (`tIIILDD..`, without its CR) carries; None for any
    other line (commands) and for lines that are not well-formed frames."""
    if not line or line[:1] not in (b"t", b"T"):
        return None
    extended = line[:1] == b"T"
    n = 8 if extended else 3
    try:
        ident = int(line[1:1 + n], 16)
        dlc = int(line[1 + n:2 + n])
        data = bytes.fromhex(line[2 + n:].decode("ascii"))
    except ValueError:
        return None
    if len(data) != dlc:
        return None
    return can.Message(arbitration_id=ident, is_extended_id=extended, dlc=dlc, data=data)


class SlcanRelay:
    def __init__(self, upstream_port: int, drop: Callable[[can.Message], bool]) -> None:
        self.drop = drop
        self.dropped: list[can.Message] = []
        self.dropped_one = threading.Event()
        self._listener = listen_loopback(0)
        self.port = self._listener.getsockname()[1]
        self._upstream_port = upstream_port
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="slcan-relay", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"socket://{LOOPBACK}:{self.port}"

    def _serve(self) -> None:
        try:
            ready, _, _ = select.select([self._listener], [], [], ACCEPT_TIMEOUT_S)
            if not ready:
                return   # no client came: nothing to relay
            client, _ = self._listener.accept()
        finally:
            self._listener.close()
        upstream = socket.create_connection((LOOPBACK, self._upstream_port), timeout=5.0)
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        line = b""
        try:
            while not self._closing.is_set():
                ready, _, _ = select.select([client, upstream], [], [], POLL_S)
                if upstream in ready:
                    data = upstream.recv(65536)
                    if not data:
                        return
                    client.sendall(data)
                if client in ready:
                    data = client.recv(65536)
                    if not data:
                        return
                    *lines, line = (line + data).split(b"\r")
                    passed = []
                    for cmd in lines:
                        msg = frame_of(cmd)
                        if msg is not None and self.drop(msg):
                            self.dropped.append(msg)
                            self.dropped_one.set()
                        else:
                            passed.append(cmd + b"\r")
                    if passed:
                        upstream.sendall(b"".join(passed))
        except OSError:
            return
        finally:
            client.close()
            upstream.close()

    def close(self, timeout_s: float = 5.0) -> None:
        self._closing.set()
        self._thread.join(timeout_s)
