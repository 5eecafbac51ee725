"""The live-view server: its own process (`python -m hil.live.server`, started by LiveServer),
fed through the shared-memory ring (hil.live.ring), serving the page and the stream with the
standard library's ThreadingHTTPServer.

    live = LiveServer(parse_live_address("127.0.0.1:0"))   # starts the process, binds the port
    print("LIVE", live.url)
    channel = live.session("controlled")                   # one per session, in order
    ...                                                    # the loop: channel.put(...) (hil.controller.livefeed)
    channel.ended()
    live.hold(5.0, stop)                                   # keep it up 5 s after the last session ended
    live.close()                                           # stops the process (by its pid) and frees the ring

Why its own process: a thread of the loop's process would take the interpreter lock from the
loop whenever it encodes JSON or writes a socket; a process takes nothing from it but CPU
time, which a real-time loop at SCHED_FIFO has first call on (the server also lowers its own
priority by `nice` SERVER_NICE). The loop's side is one non-blocking `put` per display sample.

In the server process (`serve`): a reader thread takes the ring every READ_EVERY_S into the
backlog (the last BACKLOG_SAMPLES samples, each encoded to JSON once), and every HTTP client
gets its own thread:

* `GET /` the page (static/index.html with static/live.js, static/live.css and the vendored
  uPlot under static/vendor/, whose VENDOR.txt records where it came from), `GET /static/NAME`
  those files;
* `GET /stream` server-sent events: one sample per event, `id: N` (its place in the backlog,
  so a reconnecting EventSource resumes after Last-Event-ID) and one `data:` line holding one
  JSON object (fields: docs/live.md#stream-fields). A new client first gets the backlog, then
  each batch the reader takes, in one write (20 updates a second while the loop runs).
  `?every=N` (1..50) thins the stream on the server side: one event per N samples, the fault
  word OR-ed over them, the last sample of a session always sent. A client that falls so far
  behind that the backlog has moved past it skips ahead (a `: skipped N` comment says how
  many); it never holds up the reader or another client.

The process says `READY <port>` (or `ERROR <reason>`) on stdout, and ends when the command
writes `stop` to its stdin or when that pipe closes (the command died): a viewer never outlives
its run. The command removes the ring.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from eha_common.errors import TransportError
from firmware_py.controller import (
    EM_CHARGE,
    EM_DEAD_TO_CHARGE,
    EM_DEAD_TO_DISCHARGE,
    EM_DISCHARGE,
    EM_OFF,
    FAULT_BITS,
    FAULT_NAMES,
)
from hil.live.address import LiveAddress, LiveAddressError, live_address_from_args
from hil.live.ring import DEFAULT_CAPACITY, SampleRing, label_bytes

STATIC = Path(__file__).resolve().parent / "static"
STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8", ".md": "text/plain; charset=utf-8",
                ".txt": "text/plain; charset=utf-8",
                ".json": "application/json"}
BACKLOG_SAMPLES = 15000  # 5 min of 50 Hz display samples for a browser that connects late
READ_EVERY_S = 0.05  # the reader wakes 20 times a second: as often as a client gets a batch
KEEPALIVE_S = 2.0
MAX_EVERY = 50
SERVER_NICE = 10
STARTUP_TIMEOUT_S = 30.0
EM_STATE_NAMES = {EM_OFF: "off", EM_CHARGE: "charge", EM_DEAD_TO_DISCHARGE: "dead_to_discharge",
                  EM_DISCHARGE: "discharge", EM_DEAD_TO_CHARGE: "dead_to_charge"}


class LiveServerError(TransportError):
    """The live-view server process did not come up (an address it cannot bind is a
    LiveAddressError: bad input)."""


def fault_names(word: int) -> list[str]:
    return [FAULT_NAMES[i] for i in range(FAULT_BITS) if word >> i & 1]


class Stream:
    """The samples of the run as the stream sends them: JSON per sample, in order, the last
    `maxlen` kept (absolute positions, so a client's place survives the trimming)."""

    def __init__(self, maxlen: int = BACKLOG_SAMPLES) -> None:
        self.maxlen = maxlen
        self.items: list[tuple[dict, str]] = []
        self.first = 0  # absolute position of items[0]
        self.cond = threading.Condition()
        self.closing = False
        self._offset = 0.0  # run_t_s of the end of the sessions before the current one
        self._last_run_t = 0.0
        self._session = -1

    @property
    def end(self) -> int:
        return self.first + len(self.items)

    def to_json(self, s, dropped: int) -> dict:
        if s.session_index != self._session:
            if self._session >= 0:
                self._offset = self._last_run_t
            self._session = s.session_index
        t = round(s.tick * 1e-3, 6)
        self._last_run_t = self._offset + t
        return {
            "seq": s.seq, "session": s.label.rstrip(b"\0").decode("ascii", "replace"),
            "session_index": s.session_index, "tick": s.tick, "t_s": t, "run_t_s": round(self._last_run_t, 6),
            "sprung_acc_m_s2": s.sprung_acc_m_s2, "unsprung_acc_m_s2": s.unsprung_acc_m_s2,
            "deflection_m": s.deflection_m, "force_cmd_n": s.force_cmd_n, "digipot_code": s.digipot_code,
            "supercap_v": s.supercap_v, "gate_a": s.gate_a, "gate_b": s.gate_b, "em_state": s.em_state,
            "em_state_name": EM_STATE_NAMES.get(s.em_state, str(s.em_state)),
            "fault": s.fault, "fault_names": fault_names(s.fault), "fault_now": s.fault_now,
            "frames_tx": s.frames_tx, "frames_rx": s.frames_rx, "e2e_errors": s.e2e_errors,
            "reply_timeouts": s.reply_timeouts, "overruns": s.overruns, "frame_errors": s.frame_errors,
            "running": bool(s.running), "dropped": dropped,
        }

    def extend(self, samples, dropped: int) -> None:
        if not samples:
            return
        new = []
        for s in samples:
            d = _nulled(self.to_json(s, dropped))
            new.append((d, json.dumps(d, separators=(",", ":"))))
        with self.cond:
            self.items.extend(new)
            if len(self.items) > 2 * self.maxlen:
                cut = len(self.items) - self.maxlen
                del self.items[:cut]
                self.first += cut
            self.cond.notify_all()

    def since(self, pos: int, timeout: float) -> tuple[int, list[tuple[dict, str]], int]:
        """(new position, items from `pos` on, how many were skipped because trimmed); waits up
        to `timeout` for new items when there are none."""
        with self.cond:
            if pos >= self.end and not self.closing:
                self.cond.wait(timeout)
            start = max(pos, self.first, self.end - self.maxlen)
            return self.end, self.items[start - self.first:], max(0, start - pos)

    def close(self) -> None:
        with self.cond:
            self.closing = True
            self.cond.notify_all()


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _nulled(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not _finite(v) else v) for k, v in d.items()}


def thin(items, first: int, every: int, state: dict):
    """(position, JSON text) of every `every`-th of `items` (whose first is at position
    `first`), with the fault word and its names OR-ed over the samples it stands for; a
    session's last sample and the first of a new session always go out. `state` carries the
    count and the pending fault bits from one call to the next."""
    for i, (d, text) in enumerate(items):
        if every <= 1:
            yield first + i, text
            continue
        state["fault"] = state.get("fault", 0) | d["fault"]
        state["n"] = state.get("n", 0) + 1
        new_session = d["session_index"] != state.get("session")
        state["session"] = d["session_index"]
        if state["n"] >= every or not d["running"] or new_session:
            if state["fault"] != d["fault"]:
                text = json.dumps({**d, "fault": state["fault"], "fault_names": fault_names(state["fault"])},
                                  separators=(",", ":"))
            state["n"] = 0
            state["fault"] = 0
            yield first + i, text


class _Handler(BaseHTTPRequestHandler):
    server_version = "eha-live/1"
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        pass  # no access log on the command's terminal

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urlsplit(self.path)
        if url.path == "/stream":
            self._stream(parse_qs(url.query))
        elif url.path in ("/", "/index.html"):
            self._file("index.html")
        elif url.path.startswith("/static/"):
            self._file(url.path[len("/static/"):])
        else:
            self._plain(HTTPStatus.NOT_FOUND, f"no {url.path} here: / (the page) and /stream (the events)\n")

    def _plain(self, status: HTTPStatus, text: str) -> None:
        body = text.encode()
        self.send_response(status)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def _file(self, name: str) -> None:
        files = self.server.files
        if name not in files:
            self._plain(HTTPStatus.NOT_FOUND, f"no static file {name!r}\n")
            return
        body, ctype = files[name]
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        self.wfile.write(body)

    def _stream(self, query: dict) -> None:
        try:
            every = int(query.get("every", ["1"])[0])
        except ValueError:
            every = 0
        if not 1 <= every <= MAX_EVERY:
            self._plain(HTTPStatus.BAD_REQUEST, f"every={query.get('every')}: expected an integer 1..{MAX_EVERY}\n")
            return
        stream: Stream = self.server.stream
        pos = stream.first
        last_id = self.headers.get("Last-Event-ID")
        if last_id is not None and last_id.isdigit():
            pos = int(last_id) + 1
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-cache")
        self.send_header("Connection", "close")  # the stream ends with the connection
        self.end_headers()
        self.close_connection = True
        state: dict = {}
        out = self.wfile
        last_write = time.monotonic()
        try:
            out.write(b"retry: 1000\n\n")
            out.flush()
            while True:
                end, items, skipped = stream.since(pos, KEEPALIVE_S)
                chunks = [f": skipped {skipped}\n\n"] if skipped else []
                chunks.extend(f"id: {i}\ndata: {text}\n\n" for i, text in thin(items, end - len(items), every, state))
                pos = end
                now = time.monotonic()
                if chunks:
                    out.write("".join(chunks).encode())
                    out.flush()
                    last_write = now
                elif now - last_write >= KEEPALIVE_S:
                    out.write(b": keepalive\n\n")  # finds a client that went away
                    out.flush()
                    last_write = now
                if stream.closing and pos >= stream.end:
                    return
        except (BrokenPipeError, ConnectionResetError, TimeoutError, OSError):
            return


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 16

    def __init__(self, address: LiveAddress, stream: Stream, files: dict) -> None:
        if ":" in address.host:
            self.address_family = socket.AF_INET6
        self.stream = stream
        self.files = files
        super().__init__((address.host, address.port), _Handler)


def static_files() -> dict[str, tuple[bytes, str]]:
    """The page and its scripts and styles, read once (name -> bytes, content type)."""
    out = {}
    for path in sorted(STATIC.rglob("*")):
        kind = STATIC_TYPES.get(path.suffix, STATIC_TYPES[".txt"] if path.name == "LICENSE" else None)
        if path.is_file() and kind is not None:
            out[path.relative_to(STATIC).as_posix()] = (path.read_bytes(), kind)
    return out


def _reader(ring: SampleRing, stream: Stream, done: threading.Event) -> None:
    while not done.is_set():
        stream.extend(ring.take(), ring.dropped)
        done.wait(READ_EVERY_S)
    stream.extend(ring.take(), ring.dropped)
    stream.close()


def serve(ring_name: str, host: str, port: int, backlog: int = BACKLOG_SAMPLES) -> int:
    """The server process: bind, say `READY <port>` (or `ERROR <text>`, exit 2) on stdout, and
    serve until a `stop` line or the end of stdin (the command ended, however it ended)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the command, which stops us
    try:
        os.nice(SERVER_NICE)
    except OSError:
        pass
    try:
        ring = SampleRing.attach(ring_name)
        stream = Stream(backlog)
        httpd = _Server(LiveAddress(host, port), stream, static_files())
    except (OSError, ValueError) as exc:
        print(f"ERROR {getattr(exc, 'strerror', None) or exc}", flush=True)
        return 2
    done = threading.Event()
    reader = threading.Thread(target=_reader, args=(ring, stream, done), name="ring-reader", daemon=True)
    reader.start()
    web = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="http", daemon=True)
    web.start()
    print(f"READY {httpd.server_address[1]}", flush=True)
    try:
        for line in sys.stdin:
            if line.strip() == "stop":
                break
    finally:
        done.set()
        reader.join(5.0)
        httpd.shutdown()
        httpd.server_close()
        ring.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.live.server",
                                 description="the live-view server process (started by LiveServer)")
    ap.add_argument("--ring", required=True, help="name of the shared-memory ring (hil.live.ring)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--backlog", type=int, default=BACKLOG_SAMPLES)
    args = ap.parse_args(argv)
    return serve(args.ring, args.host, args.port, args.backlog)


class LiveChannel:
    """One session's way into the ring: its index and name go with every sample."""

    def __init__(self, server: "LiveServer", index: int, label: str) -> None:
        self.ring = server.ring
        self.index = index
        self.label = label
        self.label_bytes = label_bytes(label)
        self._server = server

    def ended(self) -> None:
        self._server.last_end = time.monotonic()


class LiveServer:
    """The command's handle on the server process (see the module docstring)."""

    def __init__(self, address: LiveAddress, *, capacity: int = DEFAULT_CAPACITY, backlog: int = BACKLOG_SAMPLES,
                 startup_timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        self.address = address
        self.ring: SampleRing | None = SampleRing.create(capacity)
        self.sessions: list[LiveChannel] = []
        self.last_end: float | None = None
        self.proc: subprocess.Popen | None = None
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "hil.live.server", "--ring", self.ring.name, "--host", address.host,
                 "--port", str(address.port), "--backlog", str(backlog)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            line = self._first_line(startup_timeout_s)
            if line.startswith("ERROR "):
                raise LiveAddressError(f"--live {self._where()}: cannot serve there: {line.removeprefix('ERROR ')}")
            if not line.startswith("READY "):
                raise LiveServerError(f"--live {self._where()}: the server process exited at start "
                                      f"({self.proc.wait(5.0)})")
        except BaseException:
            self.close()
            raise
        self.port = int(line.split()[1])
        host = f"[{address.host}]" if ":" in address.host else address.host
        self.url = f"http://{host}:{self.port}/"

    def _first_line(self, timeout_s: float) -> str:
        fd = self.proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], timeout_s)
        if not ready:
            raise LiveServerError(f"--live {self._where()}: the server process did not start within {timeout_s:g} s")
        return self.proc.stdout.readline().strip()

    def _where(self) -> str:
        return f"{self.address.host}:{self.address.port}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def session(self, label: str) -> LiveChannel:
        channel = LiveChannel(self, len(self.sessions), label)
        self.sessions.append(channel)
        return channel

    def hold(self, seconds: float, stop=None) -> None:
        """Keep serving until `seconds` after the last session ended (from now, if none did),
        or until `stop` (a hil.host.stopping.StopRequest) is requested."""
        start = self.last_end if self.last_end is not None else time.monotonic()
        deadline = start + seconds
        while (left := deadline - time.monotonic()) > 0 and not (stop is not None and stop.requested):
            if self.proc is None or self.proc.poll() is not None:
                return
            time.sleep(min(left, 0.1))

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the server process (a `stop` line, then SIGTERM and SIGKILL to its pid) and
        remove the ring. Idempotent."""
        proc, self.proc = self.proc, None
        if proc is not None:
            try:
                proc.stdin.write("stop\n")
                proc.stdin.close()
            except (OSError, ValueError):
                pass
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout_s)
            proc.stdout.close()
        if self.ring is not None:
            self.ring.close()
            self.ring = None

    def __enter__(self) -> "LiveServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def live_from_args(args) -> LiveServer | None:
    """The live view a command's --live flags ask for (hil.live.address.add_live_arguments),
    started, with its one `LIVE <url>` line on stdout; None without --live."""
    address = live_address_from_args(args)
    if address is None:
        return None
    live = LiveServer(address)
    print(f"LIVE {live.url}", flush=True)
    return live


def run_with_live(args, tag: str, body) -> int:
    """A command's run under its --live flags: the server started first (so the flags are
    checked before anything runs), `body(live)` (live None without --live), then on a complete
    run (exit 0) the --live-hold, which a signal ends, and the server stopped in every case."""
    from hil.host.stopping import stop_on_signals

    live = live_from_args(args)
    try:
        code = body(live)
        if live is not None and code == 0:
            with stop_on_signals() as stop:
                if args.live_hold > 0:
                    print(f"[{tag}] live view: holding {live.url} for {args.live_hold:g} s (a signal ends it)",
                          flush=True)
                live.hold(args.live_hold, stop)  # a signal ends the hold; the run is complete
        return code
    finally:
        if live is not None:
            live.close()


if __name__ == "__main__":
    sys.exit(main())
