"""One contract suite, run against every transport (python-can back2back style).

Pairs: slcan over socket:// to the plant-side SLCAN emulation (a real python-can slcan bus),
the framed serial link over a pty and over socket://, socketcan on vcan0 where it exists."""

from __future__ import annotations

import time

import can
import pytest

from hil.transport import TransportClosedError
from hil.wire.codec import FrameCodec
from hil.wire.e2e import AliveCounters

CODEC = FrameCodec()
TIMEOUT = 5.0


def _frames(n):
    return [can.Message(arbitration_id=(0x100 + i) & 0x7FF, is_extended_id=False, dlc=i % 9,
                        data=bytes((i * 7 + k) & 0xFF for k in range(i % 9))) for i in range(n)]


def _same(a: can.Message, b: can.Message) -> bool:
    return ((a.arbitration_id, a.is_extended_id, a.dlc, bytes(a.data))
            == (b.arbitration_id, b.is_extended_id, b.dlc, bytes(b.data)))


@pytest.mark.parametrize("direction", ["ctrl->peer", "peer->ctrl"])
def test_burst_arrives_complete_and_in_order(transport_pair, direction):
    _, ctrl, peer = transport_pair
    tx, rx = (ctrl, peer) if direction == "ctrl->peer" else (peer, ctrl)
    sent = _frames(200)
    for m in sent:
        tx.send(m)
    got = []
    while len(got) < len(sent):
        m = rx.recv(TIMEOUT)
        assert m is not None, f"frame {len(got)} did not arrive within {TIMEOUT} s"
        got.append(m)
    assert all(_same(a, b) for a, b in zip(sent, got))
    assert tx.stats.tx_frames == 200 and rx.stats.rx_frames == 200
    assert rx.stats.error_count == 0


def test_recv_times_out_with_none(transport_pair):
    _, ctrl, peer = transport_pair
    t0 = time.monotonic()
    assert ctrl.recv(0.05) is None
    assert peer.recv(0.05) is None
    assert time.monotonic() - t0 < 2.0


def test_protected_frames_survive_both_ways(transport_pair):
    _, ctrl, peer = transport_pair
    counters = AliveCounters()
    cmd = CODEC.encode("EHA_CMD", {"DigipotCode": 200, "GateA": 1, "GateB": 0, "EmState": 1, "TickIndex": 77},
                       counters.next("EHA_CMD"))
    ctrl.send(cmd)
    back = CODEC.decode(peer.recv(TIMEOUT), scaling=False)
    assert back.signals["DigipotCode"] == 200 and back.signals["TickIndex"] == 77
    sensor = CODEC.encode("EHA_SENSOR_A", {"CmdEcho": back.counter, "AdcSprungAcc": 2048, "AdcUnsprungAcc": 1,
                                           "AdcDeflection": 4095, "AdcGenCurrent": 0}, counters.next("EHA_SENSOR_A"))
    peer.send(sensor)
    got = CODEC.decode(ctrl.recv(TIMEOUT), scaling=False)
    assert got.signals == {"CmdEcho": 0, "AdcSprungAcc": 2048, "AdcUnsprungAcc": 1, "AdcDeflection": 4095,
                           "AdcGenCurrent": 0}


def test_peer_close_is_seen_or_times_out(transport_pair):
    name, ctrl, peer = transport_pair
    ctrl.send(_frames(3)[2])
    ctrl.close()
    # the frame sent before the close is delivered first; then the close is reported
    assert _same(peer.recv(TIMEOUT), _frames(3)[2])
    if name.startswith("socketcan-"):
        assert peer.recv(0.05) is None  # a bus has no peer to lose
        return
    with pytest.raises(TransportClosedError):
        peer.recv(TIMEOUT)
    with pytest.raises(TransportClosedError):
        ctrl.send(_frames(1)[0])


def test_plant_side_close_is_seen_by_the_controller(transport_pair):
    name, ctrl, peer = transport_pair
    if name.startswith("socketcan-"):
        pytest.skip("a CAN bus has no peer to lose")
    peer.close()
    if name.startswith("socketcand-"):
        # python-can's socketcand client treats an empty read as "no data": it cannot tell a
        # closed daemon from a quiet one, so the controller sees a timeout
        assert ctrl.recv(0.2) is None
        return
    with pytest.raises(TransportClosedError):
        ctrl.recv(TIMEOUT)


def test_registry_opens_by_name_and_refuses_what_it_must():
    from hil.transport import (
        BACKENDS,
        LOCAL_INTERFACES,
        TransportConfig,
        TransportConfigError,
        TransportError,
        accept_one,
        listen_loopback,
        open_transport,
    )

    assert set(BACKENDS) == {"can", "slcan", "socketcand", "serial"}
    with pytest.raises(TransportConfigError, match="unknown transport kind 'usb'"):
        open_transport(TransportConfig(kind="usb", channel="x"))
    # a python-can interface outside the allow-list could put frames onto the machine's network:
    # refused before any bus opens. The channel is the loopback address, where no network group
    # can be joined: were the refusal ever to break, the bus would fail to open, not send
    network = sorted(set(can.interfaces.VALID_INTERFACES) - LOCAL_INTERFACES)
    assert network, "python-can has no interface outside the allow-list: the refusal is untested"
    for name in network:
        with pytest.raises(TransportConfigError, match=f"{name} is refused: not a local CAN adapter"):
            open_transport(TransportConfig(kind="can", interface=name, channel="127.0.0.1"))
    # the in-process virtual bus is local: opened, and a frame goes from one end to the other
    with open_transport(TransportConfig(kind="can", interface="virtual", channel="eha-contract")) as a, \
            open_transport(TransportConfig(kind="can", interface="virtual", channel="eha-contract")) as b:
        a.send(_frames(3)[2])
        assert _same(b.recv(TIMEOUT), _frames(3)[2])
    with pytest.raises(TransportConfigError, match="needs an interface"):
        open_transport(TransportConfig(kind="can", channel="vcan0"))
    with pytest.raises(TransportError, match="serial_for_url"):
        open_transport(TransportConfig(kind="serial", channel="/dev/does-not-exist"))
    listener = listen_loopback(0)
    cfg = TransportConfig(kind="serial", channel=f"socket://127.0.0.1:{listener.getsockname()[1]}")
    with open_transport(cfg) as link:
        peer = accept_one(listener, TIMEOUT)
        assert link.kind == "serial" and cfg.to_dict()["channel"].startswith("socket://127.0.0.1:")
        peer.close()
    listener.close()
