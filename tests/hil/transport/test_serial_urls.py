"""hil.serial_urls: the buffered socket:// handler behaves like pyserial's own (same bytes,
timeouts, disconnect, write) and is what python-can's slcan bus gets once registered."""

from __future__ import annotations

import socket
import time

import can
import pytest
import serial
import serial.urlhandler.protocol_socket as stock_socket

from hil import serial_urls
from hil.serial_urls import protocol_socket as buffered_socket
from hil.transport import accept_one, listen_loopback


@pytest.fixture(params=["stock", "buffered"])
def pair(request):
    """(pyserial port opened through serial_for_url, the server's socket) for both handlers."""
    was = serial_urls.registered()
    if request.param == "buffered":
        serial_urls.register()
    else:
        serial_urls.unregister()
    listener = listen_loopback(0)
    url = f"socket://127.0.0.1:{listener.getsockname()[1]}"
    try:
        port = serial.serial_for_url(url, timeout=0.2)
        peer = accept_one(listener, 5.0).sock
    finally:
        listener.close()
        if was:
            serial_urls.register()
        else:
            serial_urls.unregister()
    expected = buffered_socket.Serial if request.param == "buffered" else stock_socket.Serial
    assert type(port) is expected
    yield port, peer
    port.close()
    peer.close()


def _wait_in_waiting(port, n: int, timeout_s: float = 5.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = port.in_waiting
        if got >= n:
            return got
    return port.in_waiting


def test_bytes_in_order_and_byte_wise_reads(pair):
    port, peer = pair
    payload = bytes(range(256)) * 40  # more than one recv chunk of either handler's first read
    peer.sendall(payload)
    got = bytearray(port.read(1))
    got += port.read(99)
    while len(got) < len(payload):
        chunk = port.read(len(payload) - len(got))
        assert chunk, "timed out with bytes outstanding"
        got += chunk
    assert bytes(got) == payload


def test_read_returns_short_after_the_timeout(pair):
    port, peer = pair
    peer.sendall(b"abc")
    assert _wait_in_waiting(port, 1) >= 1
    t0 = time.monotonic()
    assert port.read(10) == b"abc"
    assert time.monotonic() - t0 >= 0.15  # the port's 0.2 s timeout, not an early return
    port.timeout = 0
    assert port.read(5) == b""


def test_in_waiting_counts_buffered_bytes(pair):
    port, peer = pair
    assert port.in_waiting == 0
    peer.sendall(b"t12381122334455667788\r")
    assert _wait_in_waiting(port, 1) >= 1
    if isinstance(port, buffered_socket.Serial):
        assert port.in_waiting == 22  # pyserial's own only says 0 or 1
    assert port.read(22) == b"t12381122334455667788\r"


def test_write_reaches_the_peer(pair):
    port, peer = pair
    data = b"x" * 200_000  # more than the socket buffers: the write must wait for the reader
    peer.setblocking(True)
    got = bytearray()
    import threading

    def reader() -> None:
        while len(got) < len(data):
            chunk = peer.recv(65536)
            if not chunk:
                return
            got.extend(chunk)

    t = threading.Thread(target=reader)
    t.start()
    assert port.write(data) == len(data)
    t.join(10.0)
    assert bytes(got) == data


def test_peer_close_is_a_serial_exception(pair):
    port, peer = pair
    peer.sendall(b"last")
    peer.shutdown(socket.SHUT_RDWR)
    peer.close()
    got = bytearray()
    with pytest.raises(serial.SerialException):
        for _ in range(100):
            got += port.read(4)
    assert bytes(got) == b"last"


def test_reset_input_buffer_drops_pending_bytes(pair):
    port, peer = pair
    peer.sendall(b"stale")
    assert _wait_in_waiting(port, 1) >= 1
    port.reset_input_buffer()
    peer.sendall(b"new")
    assert port.read(3) == b"new"


def test_bad_urls_name_the_url():
    for url in ("socket://127.0.0.1", "socket://127.0.0.1:99999", "socket://127.0.0.1:5?logging=debug"):
        with pytest.raises(serial.SerialException, match="socket://"):
            buffered_socket.Serial().from_url(url)


def test_python_can_slcan_uses_it_after_register():
    listener = listen_loopback(0)
    url = f"socket://127.0.0.1:{listener.getsockname()[1]}"
    was = serial_urls.registered()
    serial_urls.register()
    try:
        bus = can.Bus(interface="slcan", channel=url, bitrate=1_000_000, sleep_after_open=0.0)
        peer = accept_one(listener, 5.0)
    finally:
        listener.close()
        if not was:
            serial_urls.unregister()
    try:
        assert type(bus.serialPortOrig) is buffered_socket.Serial
        peer.write_all(b"t12381122334455667788\rt4562ABCD\r")
        a, b = bus.recv(5.0), bus.recv(5.0)
        assert (a.arbitration_id, bytes(a.data)) == (0x123, bytes.fromhex("1122334455667788"))
        assert (b.arbitration_id, bytes(b.data)) == (0x456, b"\xab\xcd")
    finally:
        bus.shutdown()
        peer.close()
