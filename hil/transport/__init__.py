"""Transports of the HIL wire: the contract (`Transport`, hil.transport.base) and its backends
(python-can in canbus, the framed serial link in seriallink, the plant side's byte streams in
stream), opened by name through `open_transport(TransportConfig)` (registry)."""

from eha_common.errors import TransportClosedError, TransportError
from hil.transport.base import (
                                LOCAL_INTERFACES,
                                LOOPBACK,
                                REFUSAL,
                                ByteTransport,
                                LinkStats,
                                Transport,
                                TransportConfigError,
                                refused_interface,
)
from hil.transport.canbus import CanTransport
from hil.transport.registry import BACKENDS, TransportConfig, open_transport
from hil.transport.seriallink import (
                                SERIAL_MAX_FRAME,
                                SerialDecoder,
                                SerialTransport,
                                cobs_decode,
                                cobs_encode,
                                crc16,
                                serial_encode,
)
from hil.transport.stream import (
                                ByteStream,
                                FdStream,
                                FramedStreamEndpoint,
                                SocketStream,
                                StreamEndpoint,
                                accept_one,
                                listen_loopback,
)

__all__ = [
    "BACKENDS", "LOCAL_INTERFACES", "LOOPBACK", "REFUSAL", "SERIAL_MAX_FRAME", "ByteStream", "ByteTransport",
    "CanTransport", "FdStream", "FramedStreamEndpoint", "LinkStats", "SerialDecoder", "SerialTransport",
    "SocketStream", "StreamEndpoint", "Transport", "TransportClosedError", "TransportConfig", "TransportConfigError",
    "TransportError", "accept_one", "cobs_decode", "cobs_encode", "crc16", "listen_loopback", "open_transport",
    "refused_interface", "serial_encode",
]
