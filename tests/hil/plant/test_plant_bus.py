"""The plant process's endpoint as a small bus (hil.plant.bus): real python-can buses over
loopback, the controller first, further nodes joining over socketcand or SLCAN.

A frame a node sends reaches the plant and every other node, never the sender; a node that
leaves or talks garbage does not end the session; the session ends with the controller's
stream; the bus holds at most --max-clients nodes."""

from __future__ import annotations

import socket
import time

import can
import pytest

from firmware_py.controller import POLICY_LQG, Controller
from hil.controller.session import LockstepSession
from hil.transport import CanTransport
from hil.wire.codec import FrameCodec

CODEC = FrameCodec()
TIMEOUT = 10.0
XCP_MASTER, XCP_SLAVE = CODEC.xcp_can_ids


def _node(port: int) -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0", tcp_tune=True)


def _recv_id(bus, ident: int, timeout: float = TIMEOUT) -> can.Message:
    """The next frame with `ident` on `bus` (others skipped), within `timeout`."""
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == ident:
            return msg
    raise AssertionError(f"no frame 0x{ident:X} within {timeout} s")


def _recv_id_or_none(bus, ident: int, timeout: float) -> can.Message | None:
    try:
        return _recv_id(bus, ident, timeout)
    except AssertionError:
        return None


def _session(plant) -> LockstepSession:
    link = CanTransport("slcan", plant.url)
    return LockstepSession(link, Controller(policy=POLICY_LQG))


def test_a_node_frame_reaches_plant_and_controller_and_never_comes_back(plants):
    plant = plants("--transport", "slcan", "--port", "0", "--duration", "5")
    session = _session(plant)
    node = _node(plant.port)
    try:
        # the node's XCP frame reaches the controller ...
        own = can.Message(arbitration_id=XCP_MASTER, is_extended_id=False, data=b"\xff\x00")
        node.send(own)
        got = _recv_id(session.transport, XCP_MASTER)
        assert bytes(got.data) == b"\xff\x00"
        # ... and a frame of no message and no XCP id reaches the plant, which counts it
        node.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))
        # an XCP frame the session has no slave for: passed by at both ends, no error
        node.send(can.Message(arbitration_id=XCP_SLAVE, is_extended_id=False, data=b"\xff"))
        session.start(seed=3)   # HIL_HELLO, reset, start: the plant has read the node's frames first
        session.run(20)
        # the node got the controller's frames and the plant's answers; the first after its own
        # frames is the controller's HIL_HELLO: none of its own came back to it
        first = node.recv(TIMEOUT)
        m = session.metrics()
        assert first is not None and first.arbitration_id == CODEC.spec("HIL_HELLO").frame_id
        _recv_id(node, CODEC.spec("HIL_HELLO_ACK").frame_id)
        _recv_id(node, CODEC.spec("EHA_CMD").frame_id)
        _recv_id(node, CODEC.spec("EHA_SENSOR_A").frame_id)
        session.stop()
    finally:
        session.transport.close()
        node.shutdown()
    assert plant.stop(TIMEOUT) == 0
    s = plant.summary
    assert s["reason"] == "stop_frame" and s["steps"] == 20
    assert s["xcp_frames"] == 2                       # passed by, not a link error
    assert s["link_errors"] == {"frame": 1}           # the 0x555 frame, from the node
    assert m["frame_errors"] == 1                     # the controller too: 0x555 counted, XCP passed
    bus = s["bus"]
    assert bus["clients_joined"] == 1 and bus["frames_from_clients"] == 3 and bus["frames_to_controller"] == 3
    assert bus["frames_dropped"] == 0 and bus["clients"][0]["kind"] == "socketcand"
    # the plant's own counters are the controller stream's, as without the node
    assert s["frames_rx"] == session.transport.stats.tx_frames
    assert s["frames_tx"] + bus["frames_to_controller"] == session.transport.stats.rx_frames


def test_a_node_that_leaves_or_talks_garbage_does_not_end_the_session(plants):
    plant = plants("--transport", "socketcand", "--port", "0", "--duration", "5")
    link = CanTransport("socketcand", plant.address, None)
    session = LockstepSession(link, Controller(policy=POLICY_LQG))
    try:
        session.start(seed=5)
        node = _node(plant.port)
        session.run(30)
        _recv_id(node, CODEC.spec("EHA_SENSOR_A").frame_id)
        node.shutdown()                                 # leaves without a word
        # an SLCAN node joins, then a node that sends garbage and vanishes
        slcan = can.Bus(interface="slcan", channel=f"socket://127.0.0.1:{plant.port}", bitrate=1_000_000,
                        sleep_after_open=0)
        # python-can's SLCAN client does not wait for an answer to its open: it is on the bus from
        # the tick the plant has read it, so run until a command reaches it
        ran, got, end = 0, None, time.monotonic() + TIMEOUT
        while got is None and time.monotonic() < end:
            session.run(5)
            ran += 5
            got = _recv_id_or_none(slcan, CODEC.spec("EHA_CMD").frame_id, 0.05)
        assert got is not None and len(got.data) == 8
        with socket.create_connection(("127.0.0.1", plant.port), timeout=TIMEOUT) as junk:
            junk.sendall(b"< open can0 >< rawmode >")
            seen = b""
            while seen.count(b">") < 3:                 # < hi >, < ok >, < ok >: it is on the bus
                chunk = junk.recv(4096)
                assert chunk, seen
                seen += chunk
            junk.sendall(b"< send 7G0 1 00 >< bogus >< send 7F0 1 AA >")
            # its one good frame reached the SLCAN node: the bad ones before it were read too
            assert bytes(_recv_id(slcan, XCP_MASTER).data) == b"\xaa"
        session.run(40)
        slcan.shutdown()
        session.run(20)
        session.stop()
        m = session.metrics()
    finally:
        link.close()
    assert plant.stop(TIMEOUT) == 0
    s = plant.summary
    assert s["reason"] == "stop_frame" and s["steps"] == 90 + ran and m["reply_timeouts"] == 0
    assert s["link_errors"] == {} and s["e2e_errors"] == 0
    bus = s["bus"]
    kinds = sorted(c["kind"] for c in bus["clients"])
    assert bus["clients_joined"] == 3 and kinds == ["slcan", "socketcand", "socketcand"]
    assert all(c["left"] for c in bus["clients"])
    junk_client = next(c for c in bus["clients"] if c["errors"])
    assert junk_client["errors"] == {"socketcand_malformed": 2}


def test_the_bus_holds_at_most_max_clients_nodes(plants):
    plant = plants("--transport", "slcan", "--port", "0", "--duration", "5", "--max-clients", "2")
    session = _session(plant)
    node = _node(plant.port)
    try:
        with pytest.raises(can.CanError, match="bus is full: 2 nodes"):
            _node(plant.port)
        session.start(seed=1)
        session.run(10)
        _recv_id(node, CODEC.spec("EHA_CMD").frame_id)
        session.stop()
    finally:
        session.transport.close()
        node.shutdown()
    assert plant.stop(TIMEOUT) == 0
    bus = plant.summary["bus"]
    assert bus["max_clients"] == 2 and bus["clients_joined"] == 1 and bus["clients_refused"] == 1


def test_max_clients_1_is_point_to_point(plants):
    plant = plants("--transport", "slcan", "--port", "0", "--duration", "5", "--max-clients", "1")
    session = _session(plant)
    try:
        # the listener is closed once the controller is in: nobody else gets a connection
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", plant.port), timeout=TIMEOUT).close()
        session.start(seed=1)
        session.run(10)
        session.stop()
    finally:
        session.transport.close()
    assert plant.stop(TIMEOUT) == 0
    assert "bus" not in plant.summary and plant.summary["steps"] == 10
