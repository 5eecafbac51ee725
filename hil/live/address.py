"""`--live HOST:PORT`, `--live-allow-remote` and `--live-hold S`: the flags of every command that
can show its sessions live (docs/live.md), and the check of the address.

The server binds 127.0.0.1 (or ::1, or `localhost`, which it binds as 127.0.0.1) unless
`--live-allow-remote` is given: the stream carries the loop's state and the server has no
authentication, so another host sees it only when the user says so. Port 0 takes a free port.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass

from eha_common.errors import InputError


class LiveAddressError(InputError):
    """A --live address that is not HOST:PORT, or a non-loopback host without
    --live-allow-remote, or a bad --live-hold."""


@dataclass(frozen=True)
class LiveAddress:
    host: str  # what the server binds
    port: int  # 0: a free port

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: only `localhost` is taken as loopback (parse_live_address)


def parse_live_address(text: str, allow_remote: bool = False) -> LiveAddress:
    """HOST:PORT or [IPv6]:PORT; `localhost` becomes 127.0.0.1. A host that is not a loopback
    address is refused unless `allow_remote`."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise LiveAddressError(f"--live {text!r}: expected HOST:PORT, e.g. 127.0.0.1:0 (port 0: a free port)")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise LiveAddressError(f"--live {text!r}: write an IPv6 address in brackets, e.g. [::1]:8000")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise LiveAddressError(f"--live {text!r}: the port must be an integer 0..65535 (0: a free port)")
    if host == "localhost":
        host = "127.0.0.1"
    if not is_loopback(host) and not allow_remote:
        raise LiveAddressError(f"--live {text!r}: {host} is not a loopback address; the live view is served to "
                               f"this machine only (127.0.0.1) unless --live-allow-remote is given")
    return LiveAddress(host, port)


def add_live_arguments(parser) -> None:
    """The live-view flags, as every command that runs sessions takes them."""
    parser.add_argument("--live", default=None, metavar="HOST:PORT",
                        help="serve a live view of the running sessions (docs/live.md): a page and a server-sent "
                             "event stream at http://HOST:PORT/ (127.0.0.1:0 takes a free port; the command prints "
                             "one line 'LIVE <url>')")
    parser.add_argument("--live-allow-remote", action="store_true",
                        help="let --live bind an address other than loopback (the stream has no authentication)")
    parser.add_argument("--live-hold", type=float, default=0.0, metavar="S",
                        help="keep the live page and stream up S seconds after the last session ends (default 0)")


def live_address_from_args(args) -> LiveAddress | None:
    """The checked --live address, or None without --live (a --live-hold or --live-allow-remote
    without it is refused: it would do nothing)."""
    hold = args.live_hold
    if not math.isfinite(hold) or not 0 <= hold <= 86400:
        raise LiveAddressError(f"--live-hold {hold}: expected 0..86400 s")
    if args.live is None:
        if hold > 0 or args.live_allow_remote:
            flag = "--live-hold" if hold > 0 else "--live-allow-remote"
            raise LiveAddressError(f"{flag} needs --live HOST:PORT")
        return None
    return parse_live_address(args.live, args.live_allow_remote)
