"""The transport contract: how `can.Message` frames travel between controller and plant.

One small abstract base in the python-can `BusABC` style: `Transport` owns the shared work
(deadline loop of `recv`, frame and error counters in `LinkStats`); each backend implements two
primitives, `_send_frame(msg)` and `_recv_internal(timeout) -> Message | None`. `ByteTransport`
is the base of the backends that write bytes (framing, corking a batch into one write).

`recv(timeout)` returns a frame, or None when `timeout` passed; `TransportClosedError` when the
peer has gone (stream transports see that; a CAN bus cannot). Errors derive from
`TransportError` (eha_common.errors). Which python-can interfaces may be opened at all is the
allow-list `LOCAL_INTERFACES` here.
"""

from __future__ import annotations

import abc
import collections
import time
from dataclasses import dataclass, field
from typing import ClassVar

import can

from eha_common.errors import InputError, TransportClosedError

LOOPBACK = "127.0.0.1"
# The python-can interfaces this harness opens: drivers of a CAN adapter on this machine (USB,
# PCI, serial), the kernel's socketcan, slcan (a serial line or a socket:// URL), socketcand (one
# TCP connection to the daemon named by HOST:PORT) and the in-process virtual bus. Any other
# python-can interface is refused: one that is not an adapter could put the frames onto the
# machine's network, and every test stays on loopback. An allow-list, so a new
# python-can interface is refused until someone has looked at it.
LOCAL_INTERFACES = frozenset({
    "canalystii", "cantact", "etas", "gs_usb", "iscan", "ixxat", "kvaser", "neousys", "neovi", "nican",
    "nixnet", "pcan", "robotell", "seeedstudio", "serial", "slcan", "socketcan", "socketcand", "systec",
    "usb2can", "vector", "virtual",
})
REFUSAL = "not a local CAN adapter, socketcan, slcan, socketcand or virtual (it could send onto the machine's network)"


def refused_interface(name: str) -> bool:
    """True for a python-can interface name outside LOCAL_INTERFACES."""
    return name not in LOCAL_INTERFACES


class TransportConfigError(InputError):
    """A transport configuration that cannot work (unknown backend, bad channel)."""


@dataclass
class LinkStats:
    """Counters of one endpoint. `errors` maps an error kind to its count; `last_errors` keeps
    the latest few details for the report."""

    tx_frames: int = 0
    rx_frames: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    last_errors: collections.deque = field(default_factory=lambda: collections.deque(maxlen=16))

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())

    def count_error(self, kind: str, detail: str) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1
        self.last_errors.append(f"{kind}: {detail}")

    def to_dict(self) -> dict:
        return {"tx_frames": self.tx_frames, "rx_frames": self.rx_frames, "errors": dict(self.errors),
                "last_errors": list(self.last_errors)}


class Transport(abc.ABC):
    """send / recv / close of `can.Message` frames. A backend implements `_send_frame(msg)`,
    `_recv_internal(timeout)` and `_close()`; the base owns the deadline loop and the counters
    in `stats` (LinkStats).
    """

    kind: ClassVar[str] = "abstract"
    detects_peer_close: ClassVar[bool] = True

    def __init__(self) -> None:
        self.stats = LinkStats()
        self._closed = False

    def send(self, msg: can.Message) -> None:
        """Send one frame.

        Parameters
        ----------
        msg : can.Message
            The frame (the codec's output).

        Returns
        -------
        None

        Raises
        ------
        TransportClosedError
            The transport was closed, or the peer has gone.
        TransportError
            The device failed.
        """
        if self._closed:
            raise TransportClosedError(f"{self.kind}: send on a closed transport")
        self._send_frame(msg)
        self.stats.tx_frames += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next received frame.

        Parameters
        ----------
        timeout : float or None
            Seconds to wait at most; None waits until a frame comes or the peer goes.

        Returns
        -------
        can.Message or None
            The frame, or None when `timeout` passed without one.

        Raises
        ------
        TransportClosedError
            The transport was closed, or the peer has gone (stream transports see that; a CAN
            bus cannot).
        TransportError
            The device failed.
        """
        if self._closed:
            raise TransportClosedError(f"{self.kind}: recv on a closed transport")
        if timeout is None:
            while True:
                msg = self._recv_internal(None)
                if msg is not None:
                    self.stats.rx_frames += 1
                    return msg
        deadline = time.monotonic() + timeout
        left = timeout
        while True:
            msg = self._recv_internal(left)
            if msg is not None:
                self.stats.rx_frames += 1
                return msg
            left = deadline - time.monotonic()
            if left <= 0:
                return None

    def close(self) -> None:
        """Close the link (idempotent).

        Returns
        -------
        None
        """
        if not self._closed:
            self._closed = True
            self._close()

    def batch(self) -> "_Batch":
        """`with transport.batch(): send(a); send(b)`: backends that can, write the frames in
        one go at the end (one wake-up of the peer instead of several); others send each at once."""
        return _Batch(self)

    def _cork(self) -> None:  # noqa: B027 (a hook: batching is optional)
        """Start holding frames back (default: nothing to hold)."""

    def _uncork(self) -> None:  # noqa: B027
        """Write what was held back."""

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def _send_frame(self, msg: can.Message) -> None: ...

    @abc.abstractmethod
    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        """One frame if one is (or becomes, within `timeout`) available, else None. May return
        None early (e.g. after consuming non-frame bytes); the base loops until the deadline."""

    @abc.abstractmethod
    def _close(self) -> None: ...


class _Batch:
    def __init__(self, transport: Transport) -> None:
        self.transport = transport

    def __enter__(self) -> Transport:
        self.transport._cork()
        return self.transport

    def __exit__(self, *exc: object) -> None:
        self.transport._uncork()


class ByteTransport(Transport):
    """A transport over a byte stream: frames are encoded into a write buffer, which goes out at
    once, or at the end of a `batch()` (one write, one wake-up of the peer, for the frames of a
    period). Subclasses give `_encode(msg) -> bytes` and `_write(data)`; anything else that must
    reach the peer (adapter replies) may be appended to `_out` and goes with the next flush."""

    def __init__(self) -> None:
        super().__init__()
        self._out = bytearray()
        self._corked = False

    @abc.abstractmethod
    def _encode(self, msg: can.Message) -> bytes: ...

    @abc.abstractmethod
    def _write(self, data: bytes) -> None:
        """All of `data` to the peer; TransportClosedError when the link is gone."""

    def _send_frame(self, msg: can.Message) -> None:
        self._out += self._encode(msg)
        if not self._corked:
            self._flush()

    def _flush(self) -> None:
        if self._out:
            data = bytes(self._out)
            self._out.clear()
            self._write(data)

    def _cork(self) -> None:  # noqa: B027 (a hook: batching is optional)
        self._corked = True

    def _uncork(self) -> None:  # noqa: B027
        self._corked = False
        self._flush()
