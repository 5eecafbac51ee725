"""XCP on TCP (ASAM MCD-1 XCP V1.1 part 3, "XCP on Ethernet"): the slave's server.

    server = XcpTcpServer(slave, "127.0.0.1", 5555)   # port 0: a free one (server.port)
    server.start()                                      # accepts one master at a time
    ...
    server.close()                                      # sends what is queued (bounded), closes

Every packet on the stream has the Ethernet header: LEN (2 bytes, little-endian: the XCP
packet's length) and CTR (2 bytes: the sender's packet counter; the slave counts every
packet it sends, responses and DTOs alike). One thread reads commands and answers them (the
slave's lock: between ticks), another sends the DAQ queue's DTOs as they come, so the tick
never writes to a socket. The server binds 127.0.0.1 unless the user names another address.
"""

from __future__ import annotations

import socket
import struct
import threading

from hil.xcp.slave import XcpSlave

HEADER = struct.Struct("<HH")
POLL_S = 0.2  # how often the threads look at the stop flag (each look takes the interpreter briefly)


class XcpTcpServer:
    def __init__(self, slave: XcpSlave, host: str = "127.0.0.1", port: int = 0) -> None:
        self.slave = slave
        self._listen = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
        self._listen.settimeout(POLL_S)
        self.host, self.port = self._listen.getsockname()[:2]
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._ctr = 0
        self._conn: socket.socket | None = None
        self._pending = b""  # the unsent tail of a DTO a non-blocking send cut (inline sending)
        self._threads: list[threading.Thread] = []
        self.connections = 0
        self.sent_dtos = 0
        slave.transmit = self.send_queued

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"tcp://{host}:{self.port}"

    def start(self) -> XcpTcpServer:
        for target in (self._accept_loop, self._dto_loop):
            t = threading.Thread(target=target, name=f"xcp-{target.__name__}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    # -- sending --------------------------------------------------------------------------------
    def _send(self, conn: socket.socket, packet: bytes) -> None:
        with self._send_lock:
            if self._pending:  # a cut DTO first: packets never interleave on the stream
                conn.sendall(self._pending)
                self._pending = b""
            frame = HEADER.pack(len(packet), self._ctr) + packet
            self._ctr = (self._ctr + 1) & 0xFFFF
            conn.sendall(frame)

    def send_queued(self) -> int:
        """Send queued DTOs without blocking, as many as the socket takes now (the session's loop
        calls it in its waits: XcpSlave.send_dtos); the number of DTOs sent."""
        conn = self._conn
        q = self.slave.queue
        if conn is None or not self._send_lock.acquire(blocking=False):
            return 0
        n = 0
        try:
            while True:
                if self._pending:
                    k = conn.send(self._pending, socket.MSG_DONTWAIT)
                    self._pending = self._pending[k:]
                    if self._pending:
                        return n
                pkt = q.pop_nowait()
                if pkt is None:
                    return n
                frame = HEADER.pack(len(pkt), self._ctr) + pkt
                self._ctr = (self._ctr + 1) & 0xFFFF
                self._pending = frame
                n += 1
                self.sent_dtos += 1
        except (BlockingIOError, InterruptedError):
            return n
        except OSError:
            return n  # the master went away; its reader thread notices
        finally:
            self._send_lock.release()

    def _dto_loop(self) -> None:
        q = self.slave.queue
        while not self._stop.is_set() or len(q):
            if self.slave.inline_send:  # the session's loop sends: this thread stays out of its way
                self._stop.wait(POLL_S)
                continue
            pkt = q.pop(POLL_S)
            if pkt is None:
                if self._stop.is_set():
                    break
                continue
            conn = self._conn
            if conn is None:
                continue  # no master: the sample has nowhere to go
            try:
                self._send(conn, pkt)
                self.sent_dtos += 1
            except OSError:
                pass  # the master went away; its reader thread notices

    # -- receiving ------------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listen.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(POLL_S)
            self.connections += 1
            self._conn = conn
            try:
                self._serve(conn)
            finally:
                self._conn = None
                with self.slave.lock:
                    if self.slave.connected:  # a master that left without DISCONNECT
                        self.slave._disconnect(b"")
                conn.close()

    def _recv_exact(self, conn: socket.socket, n: int) -> bytes | None:
        buf = b""
        while len(buf) < n:
            if self._stop.is_set():
                return None
            try:
                chunk = conn.recv(n - len(buf))
            except TimeoutError:
                continue
            except OSError:
                return None
            if not chunk:
                return None
            buf += chunk
        return buf

    def _serve(self, conn: socket.socket) -> None:
        while not self._stop.is_set():
            head = self._recv_exact(conn, HEADER.size)
            if head is None:
                return
            length, _ctr = HEADER.unpack(head)
            packet = self._recv_exact(conn, length) if length else b""
            if packet is None:
                return
            response = self.slave.command(packet)
            if response is not None:
                try:
                    self._send(conn, response)
                except OSError:
                    return

    def close(self, drain_s: float = 2.0) -> None:
        """Send what the DAQ queue holds (at most `drain_s`), then stop and close."""
        self.slave.end_inline_send()
        if self._conn is not None:
            with self._send_lock:
                if self._pending:
                    try:
                        self._conn.sendall(self._pending)
                    except OSError:
                        pass
                    self._pending = b""
            self.slave.queue.wait_empty(drain_s)
        self._stop.set()
        self.slave.queue.close()
        for t in self._threads:
            t.join(timeout=2.0)
        self._listen.close()
        conn = self._conn
        if conn is not None:
            try:
                conn.close()
            except OSError:
                pass
