"""`--xcp HOST:PORT`, `--xcp-can [--xcp-can-ids MASTER,SLAVE]` and `--xcp-wait S`: the flags
of every command that serves XCP beside its session (docs/xcp.md#serving-xcp), and their checks.

The TCP server binds 127.0.0.1 unless the user names another address (`--xcp PORT` alone is
127.0.0.1:PORT; port 0 takes a free port). The command prints one line
`XCP tcp://HOST:PORT` once the server listens. XCP on CAN (docs/xcp.md#xcp-on-can) is served on
the session's own bus, with the DBC's identifiers unless --xcp-can-ids names others; the
command prints `XCP can BUS ids MASTER,SLAVE` once the bus is up (BUS: where a master joins
it). One transport at a time: a slave has one master.
"""

from __future__ import annotations

import ipaddress
import math

from eha_common.errors import InputError

DEFAULT_HOST = "127.0.0.1"


class XcpAddressError(InputError):
    """A --xcp that is not HOST:PORT or PORT, or a bad --xcp-wait."""


def parse_xcp_address(text: str) -> tuple[str, int]:
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, text
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if host == "localhost":
        host = DEFAULT_HOST
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise XcpAddressError(f"--xcp {text!r}: expected HOST:PORT with an IP address (e.g. 127.0.0.1:5555) or a "
                              f"PORT alone (served on 127.0.0.1)") from None
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise XcpAddressError(f"--xcp {text!r}: the port must be an integer 0..65535 (0: a free port)")
    return host, port


def announce_line(xcp, what: str) -> str:
    """The line a command prints for its XCP slave: where the master connects or joins."""
    if getattr(xcp, "transport", "tcp") == "can":
        master, slave = xcp.ids
        return f"XCP can {xcp.url} ids 0x{master:X},0x{slave:X} ({what}; A2L: eha a2l --out FILE)"
    return f"XCP {xcp.url} ({what}; A2L: eha a2l --out FILE)"


def add_xcp_arguments(parser, session: str) -> None:
    parser.add_argument("--xcp", default=None, metavar="HOST:PORT",
                        help=f"serve XCP on TCP beside the {session} (docs/xcp.md): a measurement and calibration "
                             f"master (pyxcp, CANape) records the firmware's signals on its 1 ms and 10 ms events "
                             f"and reads its calibration pages; the A2L is `eha a2l`. PORT alone binds 127.0.0.1; "
                             f"port 0 takes a free one; prints 'XCP tcp://HOST:PORT'")
    parser.add_argument("--xcp-can", action="store_true",
                        help=f"serve XCP on CAN on the {session}'s own bus instead (docs/xcp.md#xcp-on-can): the "
                             f"master joins that bus as another node; calibration and the 10 ms event (a 1 ms DAQ "
                             f"list is refused on CAN: bus load); prints 'XCP can BUS ids MASTER,SLAVE'")
    parser.add_argument("--xcp-can-ids", default=None, metavar="MASTER,SLAVE",
                        help="with --xcp-can: the CAN identifiers of the master's commands and the slave's "
                             "responses and DAQ (default the DBC's XcpCanIdMaster,XcpCanIdSlave: 0x7F0,0x7F1)")
    parser.add_argument("--xcp-wait", type=float, default=0.0, metavar="S",
                        help=f"with --xcp or --xcp-can: before the {session} starts, wait up to S seconds (wall "
                             f"clock) for the master to start DAQ (default 0: start at once)")


def xcp_from_args(args, check_can_ids=None):
    """A started hil.xcp.XcpEndpoint for --xcp, a hil.xcp.XcpCanEndpoint for --xcp-can (None
    without either), after the flags are checked. `check_can_ids(ids or None)`: the identifiers
    to use, checked against the DBC (the command's; this package knows no DBC), raising
    InputError; without it --xcp-can-ids or 0x7F0,0x7F1."""
    wait = args.xcp_wait
    if not math.isfinite(wait) or not 0 <= wait <= 3600:
        raise XcpAddressError(f"--xcp-wait {wait}: expected 0..3600 s")
    on_can = getattr(args, "xcp_can", False)
    ids_text = getattr(args, "xcp_can_ids", None)
    if on_can and args.xcp is not None:
        raise XcpAddressError("--xcp and --xcp-can: one transport at a time (the slave has one master)")
    if ids_text is not None and not on_can:
        raise XcpAddressError("--xcp-can-ids without --xcp-can")
    if on_can:
        from eha_common.canids import parse_can_ids
        from hil.xcp import XcpCanEndpoint
        from hil.xcp.can import DEFAULT_CAN_IDS

        ids = parse_can_ids(ids_text, "--xcp-can-ids") if ids_text is not None else None
        if check_can_ids is not None:
            try:
                ids = check_can_ids(ids)
            except InputError as exc:
                raise XcpAddressError(f"--xcp-can-ids: {exc}") from None
        return XcpCanEndpoint.on_bus(*(ids or DEFAULT_CAN_IDS))
    if args.xcp is None:
        if wait:
            raise XcpAddressError("--xcp-wait without --xcp or --xcp-can: there is no XCP slave to wait for")
        return None
    host, port = parse_xcp_address(args.xcp)
    from hil.xcp import XcpEndpoint

    try:
        return XcpEndpoint.serve(host, port)
    except OSError as exc:
        raise XcpAddressError(f"--xcp {args.xcp!r}: cannot listen there ({exc.strerror or exc})") from None
