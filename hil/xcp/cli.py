"""`--xcp HOST:PORT` and `--xcp-wait S`: the flags of every command that serves XCP beside its
session (docs/xcp.md#serving-xcp), and the check of the address.

The server binds 127.0.0.1 unless the user names another address (`--xcp PORT` alone is
127.0.0.1:PORT; port 0 takes a free port). The command prints one line
`XCP tcp://HOST:PORT` once the server listens.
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


def add_xcp_arguments(parser, session: str) -> None:
    parser.add_argument("--xcp", default=None, metavar="HOST:PORT",
                        help=f"serve XCP on TCP beside the {session} (docs/xcp.md): a measurement and calibration "
                             f"master (pyxcp, CANape) records the firmware's signals on its 1 ms and 10 ms events "
                             f"and reads its calibration pages; the A2L is `eha a2l`. PORT alone binds 127.0.0.1; "
                             f"port 0 takes a free one; prints 'XCP tcp://HOST:PORT'")
    parser.add_argument("--xcp-wait", type=float, default=0.0, metavar="S",
                        help=f"with --xcp: before the {session} starts, wait up to S seconds (wall clock) for the "
                             f"master to start DAQ (default 0: start at once)")


def xcp_from_args(args):
    """A started hil.xcp.XcpEndpoint for --xcp (None without it), after the flags are checked."""
    wait = args.xcp_wait
    if not math.isfinite(wait) or not 0 <= wait <= 3600:
        raise XcpAddressError(f"--xcp-wait {wait}: expected 0..3600 s")
    if args.xcp is None:
        if wait:
            raise XcpAddressError("--xcp-wait without --xcp: there is no XCP server to wait for")
        return None
    host, port = parse_xcp_address(args.xcp)
    from hil.xcp import XcpEndpoint

    try:
        return XcpEndpoint.serve(host, port)
    except OSError as exc:
        raise XcpAddressError(f"--xcp {args.xcp!r}: cannot listen there ({exc.strerror or exc})") from None
