"""Transport pairs for the contract suite: (controller side, plant side), all on loopback/ptys."""

from __future__ import annotations

import os
import tty
from pathlib import Path

import pytest

from hil.controller.spawn import PlantProcess
from hil.plant.slcan import SlcanEndpoint
from hil.transport import (
    CanTransport,
    FdStream,
    FramedStreamEndpoint,
    SerialTransport,
    accept_one,
    listen_loopback,
)


def _slcan_pair():
    listener = listen_loopback(0)
    port = listener.getsockname()[1]
    ctrl = CanTransport("slcan", f"socket://127.0.0.1:{port}", 1_000_000)
    peer = SlcanEndpoint(accept_one(listener, 5.0))
    listener.close()
    return ctrl, peer


def _serial_socket_pair():
    listener = listen_loopback(0)
    port = listener.getsockname()[1]
    ctrl = SerialTransport(f"socket://127.0.0.1:{port}")
    peer = FramedStreamEndpoint(accept_one(listener, 5.0))
    listener.close()
    return ctrl, peer


def _serial_pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    ctrl = SerialTransport(os.ttyname(slave))
    os.close(slave)  # pyserial holds its own fd on the slave
    return ctrl, FramedStreamEndpoint(FdStream(master))


def _slcan_pty_pair():
    # the path of a USB-serial CAN adapter: python-can opens a tty, the plant side is its master
    master, slave = os.openpty()
    tty.setraw(slave)
    ctrl = CanTransport("slcan", os.ttyname(slave), 1_000_000)
    os.close(slave)
    return ctrl, SlcanEndpoint(FdStream(master))


def _socketcand_pair():
    from hil.throughput import loopback_pair
    return loopback_pair("socketcand")


def _socketcan_pair():
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 on this machine (kernel vcan module not loaded)")
    return CanTransport("socketcan", "vcan0", None), CanTransport("socketcan", "vcan0", None)


PAIRS = {
    "slcan-socket": _slcan_pair,
    "slcan-pty": _slcan_pty_pair,
    "socketcand-socket": _socketcand_pair,
    "serial-socket": _serial_socket_pair,
    "serial-pty": _serial_pty_pair,
    "socketcan-vcan0": _socketcan_pair,
}


@pytest.fixture(params=sorted(PAIRS))
def transport_pair(request):
    ctrl, peer = PAIRS[request.param]()
    yield request.param, ctrl, peer
    ctrl.close()
    peer.close()


@pytest.fixture
def slcan_pair():
    ctrl, peer = _slcan_pair()
    yield ctrl, peer
    ctrl.close()
    peer.close()


@pytest.fixture
def serial_socket_pair():
    ctrl, peer = _serial_socket_pair()
    yield ctrl, peer
    ctrl.close()
    peer.close()


@pytest.fixture
def plants():
    """spawn(*args) -> a PlantProcess; every one still running is terminated after the test."""
    started: list[PlantProcess] = []

    def spawn(*args: str) -> PlantProcess:
        proc = PlantProcess(list(args))
        started.append(proc)
        return proc

    yield spawn
    for proc in started:  # only the processes this test started, by their pid
        if proc.proc.returncode is None:
            proc.terminate(5.0)
