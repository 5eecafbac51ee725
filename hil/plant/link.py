"""The plant process's side of the link, shared by its modes (hil.plant.server's road modes
and hil.plant.bench_mode's force test): the common flags, the listener on 127.0.0.1 or a pty pair,
the stdout protocol (`PORT` / `PTY`, `CONNECTED`, `STOPPED {json}`), the endpoint for a
transport kind (on a TCP port: the small bus of hil.plant.bus, the controller first, further
clients joining) and the serve loop with its log, and the exit-2 line of a failed start."""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import sys
import tty

from eha_common.errors import InputError
from hil.host.pollwait import HOST, WAIT_MODES
from hil.host.stopping import STOP_SIGNALS
from hil.plant.bus import DEFAULT_MAX_CLIENTS, MAX_CLIENTS_LIMIT, PlantBus
from hil.plant.slcan import SlcanEndpoint
from hil.plant.socketcand import SocketcandEndpoint
from hil.transport import (
    LOOPBACK,
    ByteStream,
    FdStream,
    FramedStreamEndpoint,
    StreamEndpoint,
    TransportError,
    accept_one,
    listen_loopback,
)
from hil.wire.codec import parse_can_ids
from hil.wire.log import FrameLog, LogFormatError, log_format_of


class OneLineParser(argparse.ArgumentParser):
    """argparse exits 2 on a bad flag already; this keeps its message to the one line that
    names the flag (the plant process's start-up errors are read by its spawner)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_number(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def add_link_arguments(ap: argparse.ArgumentParser) -> None:
    """The flags every mode of the plant process takes (check them with check_link_arguments)."""
    ap.add_argument("--transport", choices=("slcan", "socketcand", "serial"), required=True)
    ap.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: any free port)")
    ap.add_argument("--params", default="paper_table1", help="parameter set name or TOML path")
    ap.add_argument("--log", default=None, help="plant-side frame log (.blf or .asc)")
    ap.add_argument("--dbc", default=None,
                    help="the DBC this plant speaks (default hil/eha.dbc): a rig of another DBC revision")
    ap.add_argument("--accept-timeout", type=positive_number, default=30.0, help="s to wait for the client")
    ap.add_argument("--wait", choices=WAIT_MODES, default="adaptive",
                    help="waiting for a command: poll while a core is spare (adaptive), always poll, or block")
    ap.add_argument("--no-slcan-ack", action="store_true",
                    help="answer SLCAN transmits with a bare CR (LAWICEL auto poll off) instead of z CR")
    ap.add_argument("--max-clients", type=int, default=DEFAULT_MAX_CLIENTS, metavar="N",
                    help=f"nodes on the plant's bus at the TCP port, the controller (the first client) included "
                         f"(default {DEFAULT_MAX_CLIENTS}, at most {MAX_CLIENTS_LIMIT}; 1: the controller alone, "
                         f"point to point): later clients join over socketcand or SLCAN and get every frame")
    ap.add_argument("--xcp-can-ids", default=None, metavar="MASTER,SLAVE",
                    help="the XCP on CAN identifiers this plant lets pass (default: the DBC's XcpCanIdMaster, "
                         "XcpCanIdSlave, else 0x7F0,0x7F1)")


def check_link_arguments(args: argparse.Namespace) -> None:
    """InputError naming the flag for a port or seed out of range, or a log file of no known format."""
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port: 0..65535 expected, got {args.port}")
    if not 0 <= args.seed <= 0xFFFF_FFFF:
        raise InputError(f"--seed: 0..4294967295 expected, got {args.seed}")
    if not 1 <= args.max_clients <= MAX_CLIENTS_LIMIT:
        raise InputError(f"--max-clients: 1..{MAX_CLIENTS_LIMIT} expected, got {args.max_clients}")
    if args.xcp_can_ids is not None:
        args.xcp_can_ids = parse_can_ids(args.xcp_can_ids, "--xcp-can-ids")
    if args.log is not None:
        try:
            log_format_of(args.log)
        except LogFormatError as exc:
            raise LogFormatError(f"--log {exc}") from None
    HOST.mode = args.wait


def out(line: str) -> None:
    """One line of the stdout protocol, flushed at once (the spawner waits on it)."""
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def open_endpoint(kind: str, stream: ByteStream, *, ack_transmit: bool) -> StreamEndpoint:
    """The plant side of a transport kind on an accepted stream (the road and bench modes share it)."""
    if kind == "slcan":
        return SlcanEndpoint(stream, ack_transmit=ack_transmit)
    if kind == "socketcand":
        return SocketcandEndpoint(stream)
    return FramedStreamEndpoint(stream)


def serve(server, endpoint: StreamEndpoint, log_path: str | None, *, log_container_bytes: int | None = None) -> dict:
    """Announce CONNECTED, run `server` (a PlantServer or a bench_mode.BenchServer) on `endpoint`
    with every frame to `log_path`, and return its summary, with the log's path, however the run
    ends; the endpoint is closed and the log kept."""
    out("CONNECTED")
    log = FrameLog(log_path, container_bytes=log_container_bytes) if log_path else None
    server.attach(endpoint, log)
    try:
        server.run()
    finally:
        summary = server.summary()
        if log is not None:
            summary["log"] = str(log.close())
        endpoint.close()
        if isinstance(endpoint, PlantBus):
            summary["bus"] = endpoint.summary()
    return summary


def open_link(kind: str, link: LinkListener, stream: ByteStream, args: argparse.Namespace):
    """The endpoint the plant serves: on a TCP port with --max-clients above 1 the bus of
    hil.plant.bus (the listener stays open for further clients), else the controller's
    endpoint alone."""
    endpoint = open_endpoint(kind, stream, ack_transmit=not args.no_slcan_ack)
    if link.listener is None:
        return endpoint
    return PlantBus(endpoint, link.listener, max_clients=args.max_clients, ack_transmit=not args.no_slcan_ack)


class LinkListener:
    """Where the controller connects: a TCP listener on 127.0.0.1 (`PORT <n>` on stdout) or a
    pty pair (`PTY <slave path>`). Shared by every mode of the plant process."""

    def __init__(self, port: int, *, pty: bool = False) -> None:
        self.listener = None
        if pty:
            self.master, self.slave = os.openpty()
            tty.setraw(self.slave)
            out(f"PTY {os.ttyname(self.slave)}")
        else:
            self.listener = listen_loopback(port)
            out(f"PORT {self.listener.getsockname()[1]}")

    def accept(self, timeout_s: float, *, keep_listening: bool = False) -> ByteStream | None:
        """The connected stream, or None after `STOPPED {"reason": "accept_timeout"}`. With
        `keep_listening` the listener stays open (`self.listener`) for the bus's further
        clients; otherwise it is closed."""
        if self.listener is not None:
            stream = None
            try:
                stream = accept_one(self.listener, timeout_s)
                return stream
            except TransportError as exc:
                print(f"plant_server: {exc}", file=sys.stderr)
                out("STOPPED " + json.dumps({"reason": "accept_timeout"}))
                return None
            finally:
                if stream is None or not keep_listening:
                    self.listener.close()
                    self.listener = None
        # our slave fd keeps the pty alive until the client has it open; once its first bytes
        # arrive it is closed, so the client closing the slave reads as EIO: peer disconnected
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        os.close(self.slave)
        if not ready:
            out("STOPPED " + json.dumps({"reason": "accept_timeout"}))
            return None
        return FdStream(self.master)


def stop_server_on_signals(server) -> list[int]:
    """SIGINT, SIGTERM and SIGHUP ask `server` to stop at its next step (its log closed); the
    list returned collects the signal numbers, for the 128 + N exit code."""
    stopped_by: list[int] = []

    def on_signal(signum: int, frame) -> None:
        stopped_by.append(signum)
        server.request_stop(STOP_SIGNALS[signum])

    for s in STOP_SIGNALS:
        signal.signal(s, on_signal)
    return stopped_by


def startup_failed(exc: Exception, port: int | None = None) -> int:
    """Exit code 2 with one line on stderr: bad input, or (`port` given) a failed bind."""
    if port is None:
        print(f"plant_server: {exc}", file=sys.stderr)
    else:
        print(f"plant_server: cannot bind {LOOPBACK}:{port}: {exc}", file=sys.stderr)
    return 2
