"""Bad bytes on the links are counted and skipped; the frames around them still arrive."""

from __future__ import annotations

import socket

import can

from hil.plant.slcan import SlcanEndpoint
from hil.transport import (
    FramedStreamEndpoint,
    SerialTransport,
    accept_one,
    cobs_decode,
    cobs_encode,
    listen_loopback,
    serial_encode,
)

TIMEOUT = 5.0
GOOD = can.Message(arbitration_id=0x100, is_extended_id=False, dlc=2, data=b"\x12\x34")


def _raw_client_and_endpoint(endpoint_cls):
    listener = listen_loopback(0)
    client = socket.create_connection(listener.getsockname(), timeout=TIMEOUT)
    endpoint = endpoint_cls(accept_one(listener, TIMEOUT))
    listener.close()
    return client, endpoint


def _read_until(sock, n_bytes_with_terminator):
    data = b""
    while data.count(b"\r") + data.count(b"\a") < n_bytes_with_terminator:
        chunk = sock.recv(4096)
        assert chunk
        data += chunk
    return data


def test_slcan_malformed_lines_are_counted_and_answered_with_bell():
    client, ep = _raw_client_and_endpoint(SlcanEndpoint)
    try:
        # bad id, short data, DLC 9, unknown command, overlong, extended id out of range,
        # no DLC, a non-hex data digit, whitespace in the data (bytes.fromhex would skip it)
        garbage = [b"t10G2AABB", b"t1002AAB", b"t1009" + b"00" * 9, b"Q9", b"x" * 100, b"T1FFFFFFF800", b"tFFF",
                   b"t1002ABCG", b"t1002AB D", b"t1002 ABC"]
        client.sendall(b"S8\rO\r" + b"\r".join(garbage) + b"\rt1002ABCD\r")
        got = ep.recv(TIMEOUT)
        assert (got.arbitration_id, bytes(got.data)) == (0x100, b"\xab\xcd")
        errors = ep.stats.errors["slcan_malformed"]
        # the 100-char run is one error (overlong), each other garbage line one
        assert errors == len(garbage), ep.stats.last_errors
        assert ep.recv(0.05) is None  # the endpoint answers before it blocks again
        replies = _read_until(client, 2 + len(garbage) + 1)
        assert replies.count(b"\a") == len(garbage) and replies.endswith(b"z\r")
        assert ep.bitrate == 1_000_000 and ep.is_open
    finally:
        client.close()
        ep.close()


def test_slcan_frame_on_a_closed_channel_is_refused():
    client, ep = _raw_client_and_endpoint(SlcanEndpoint)
    try:
        client.sendall(b"t1002ABCD\rO\rt1001EE\r")
        got = ep.recv(TIMEOUT)
        assert bytes(got.data) == b"\xee" and ep.stats.errors["slcan_malformed"] == 1
    finally:
        client.close()
        ep.close()


def test_python_can_slcan_client_survives_a_garbage_line_from_the_adapter(slcan_pair):
    ctrl, peer = slcan_pair
    peer.send_raw(b"tXYZ2ABCD\r")
    peer.send(GOOD)
    got = ctrl.recv(TIMEOUT)
    assert (got.arbitration_id, bytes(got.data)) == (0x100, b"\x12\x34")
    assert ctrl.stats.errors == {"adapter_line": 1}


def test_serial_truncated_bad_crc_and_garbage_are_counted():
    client, ep = _raw_client_and_endpoint(FramedStreamEndpoint)
    try:
        good = serial_encode(GOOD)
        body = cobs_decode(good[:-1])
        bad_crc = cobs_encode(body[:-1] + bytes([body[-1] ^ 0x01])) + b"\x00"  # valid COBS, wrong CRC-16
        truncated = good[:4] + b"\x00"
        cobs_bad = b"\x09\x01\x02\x00"  # code 9 runs past the end of the block
        overlong = b"\x55" * 200
        client.sendall(good + bytes(bad_crc) + truncated + cobs_bad + overlong + b"\x00" + good)
        first, second = ep.recv(TIMEOUT), ep.recv(TIMEOUT)
        assert bytes(first.data) == bytes(second.data) == b"\x12\x34"
        errs = ep.stats.errors
        assert errs["serial_crc16"] == 1 and errs["serial_truncated"] >= 1 and errs["serial_cobs"] == 1
        assert errs["serial_overlong"] == 1
        assert ep.recv(0.05) is None
    finally:
        client.close()
        ep.close()


def test_serial_transport_counts_garbage_from_the_plant_side(serial_socket_pair):
    ctrl, peer = serial_socket_pair
    peer.stream.write_all(b"\x03\xff\xff\x00")  # decodes, but too short and bad CRC
    peer.send(GOOD)
    got = ctrl.recv(TIMEOUT)
    assert bytes(got.data) == b"\x12\x34"
    assert ctrl.stats.error_count == 1
    assert isinstance(ctrl, SerialTransport)
