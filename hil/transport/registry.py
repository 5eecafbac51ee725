"""The registry of transport backends by name ("can", "slcan", "socketcand", "serial") and
`open_transport(TransportConfig)`, the one way the controller side opens a link."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

from hil.transport.base import Transport, TransportConfigError
from hil.transport.canbus import CanTransport
from hil.transport.seriallink import SerialTransport


@dataclass(frozen=True)
class TransportConfig:
    """How the controller side reaches the plant. `kind` is a registry name; `channel` is the
    python-can channel ("can", "slcan") or the pyserial URL ("serial")."""

    kind: str
    channel: str
    interface: str | None = None  # python-can interface for kind "can"
    bitrate: int | None = 1_000_000
    baudrate: int = 115200  # serial line rate (ignored by ptys and sockets)
    buffered_socket: bool = True  # socket:// channels: hil.serial_urls' handler, not pyserial's

    def to_dict(self) -> dict:
        return asdict(self)


def _open_can(cfg: TransportConfig) -> Transport:
    if not cfg.interface:
        raise TransportConfigError("transport kind 'can' needs an interface (e.g. socketcan, pcan, slcan)")
    return CanTransport(cfg.interface, cfg.channel, cfg.bitrate, buffered_socket=cfg.buffered_socket)


def _open_slcan(cfg: TransportConfig) -> Transport:
    return CanTransport("slcan", cfg.channel, cfg.bitrate, buffered_socket=cfg.buffered_socket)


def _open_socketcand(cfg: TransportConfig) -> Transport:
    return CanTransport("socketcand", cfg.channel, None)


def _open_serial(cfg: TransportConfig) -> Transport:
    return SerialTransport(cfg.channel, cfg.baudrate, buffered_socket=cfg.buffered_socket)


def open_transport(cfg: TransportConfig) -> Transport:
    try:
        factory = BACKENDS[cfg.kind]
    except KeyError:
        raise TransportConfigError(f"unknown transport kind {cfg.kind!r}; known: {sorted(BACKENDS)}") from None
    return factory(cfg)


BACKENDS: dict[str, Callable[[TransportConfig], Transport]] = {
    "can": _open_can,
    "slcan": _open_slcan,
    "socketcand": _open_socketcand,
    "serial": _open_serial,
}
