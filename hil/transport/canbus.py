"""The python-can backend: any python-can interface, through `can.Bus(interface=...,
channel=..., bitrate=...)` (registry names "can", "slcan", "socketcand").

`slcan` with a `socket://127.0.0.1:PORT` channel reaches the plant process's SLCAN emulation
(hil.plant.slcan) exactly as it would reach a USB-CAN adapter; `socketcand` with channel
`127.0.0.1:PORT` reaches the plant's socketcand emulation (hil.plant.socketcand), python-can's
other stock CAN-over-TCP client; `socketcan`/`vcan0`, `pcan`, ... are a configuration change.
"""

from __future__ import annotations

import can
import serial

from eha_common.errors import TransportClosedError, TransportError
from hil import serial_urls
from hil.transport.base import REFUSAL, Transport, TransportConfigError, refused_interface


class CanTransport(Transport):
    """A python-can bus."""

    kind = "can"
    detects_peer_close = False  # a bus has no peer; slcan over socket:// does see it (below)

    def __init__(self, interface: str, channel: str, bitrate: int | None = 1_000_000, *,
                 buffered_socket: bool = True) -> None:
        super().__init__()
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        if refused_interface(interface):
            raise TransportConfigError(f"interface {interface} is refused: {REFUSAL}")
        if channel.startswith("socket://"):
            serial_urls.use_buffered(buffered_socket)
        try:
            if interface == "slcan":
                # a socket:// URL or a pty has no bootloader to wait for (python-can's default
                # sleep after open is 2 s, for Arduino-style adapters that reset on DTR)
                sleep = 0.0 if channel.startswith(("socket://", "/dev/pts/")) else 2.0
                self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate, sleep_after_open=sleep)
            elif interface == "socketcand":
                # channel "HOST:PORT" of the daemon; the daemon's own CAN channel is "can0"
                host, _, port = channel.rpartition(":")
                if not host or not port.isdigit():
                    raise TransportConfigError(f"socketcand channel must be HOST:PORT, got {channel!r}")
                self.bus = can.Bus(interface="socketcand", host=host, port=int(port), channel="can0", tcp_tune=True)
            elif bitrate is None:
                self.bus = can.Bus(interface=interface, channel=channel)
            else:
                self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, ValueError, OSError, ImportError) as exc:
            raise TransportError(f"can.Bus(interface={interface!r}, channel={channel!r}) failed: {exc}") from exc


    def _send_frame(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise self._map(exc) from exc

    def _recv_internal(self, timeout: float | None) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except can.CanError as exc:
            raise self._map(exc) from exc
        except ValueError as exc:
            # python-can's slcan parser raises ValueError on a malformed adapter line; the line
            # is consumed, so count it and go on
            self.stats.count_error("adapter_line", str(exc))
            return None

    def _map(self, exc: can.CanError) -> TransportError:
        if isinstance(exc.__cause__, (serial.SerialException, OSError)):  # OSError: EIO of a pty whose master closed
            return TransportClosedError(f"{self.interface} {self.channel}: {exc.__cause__}")
        return TransportError(f"{self.interface} {self.channel}: {exc}")

    def _close(self) -> None:
        try:
            self.bus.shutdown()
        except can.CanError:
            pass  # the peer may already be gone; nothing left to release
