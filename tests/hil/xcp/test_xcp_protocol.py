"""The protocol layer's answers to what a master may get wrong, packet by packet (ASAM MCD-1 XCP
V1.1 part 2: the command layouts of its section 1.6, the error codes of its section 1.7.3).

pyxcp (test_xcp_slave.py) shows the slave works with a real master; a master does not send
these wrong packets on purpose, so they are sent here as the standard lays them out."""

from __future__ import annotations

import struct

import pytest

from firmware_py.controller import Controller
from hil.xcp.ecu import eha_map
from hil.xcp.slave import MAX_DAQ, XcpSlave

OK, ERR = 0xFF, 0xFE


@pytest.fixture
def slave():
    amap, pages = eha_map()
    s = XcpSlave(amap, pages)
    s.attach(Controller(), None)
    assert s.command(bytes((0xFF, 0)))[0] == OK  # CONNECT
    return s


def err(slave, packet: bytes) -> int | None:
    r = slave.command(packet)
    assert r is not None
    return r[1] if r[0] == ERR else None


def test_only_connect_is_answered_while_disconnected():
    amap, pages = eha_map()
    s = XcpSlave(amap, pages)
    assert s.command(bytes((0xFD,))) is None                     # GET_STATUS: silence
    r = s.command(bytes((0xFF, 0)))
    assert r[0] == OK and r[1] == 0x05 and r[3] == 255 and struct.unpack_from("<H", r, 4)[0] == 256
    assert s.command(bytes((0xFE,))) == bytes((OK,))            # DISCONNECT
    assert s.command(bytes((0xFD,))) is None


def test_unknown_command_and_short_packets(slave):
    assert err(slave, bytes((0xC9,))) == 0x20                   # PROGRAM_MAX: ERR_CMD_UNKNOWN
    assert err(slave, bytes((0xF6, 0, 0))) == 0x21              # SET_MTA without its address: ERR_CMD_SYNTAX
    assert err(slave, bytes((0xFC,))) == 0x00                   # SYNCH answers ERR_CMD_SYNCH


def test_uploads_outside_the_map_or_too_long(slave):
    assert err(slave, bytes((0xF4, 4, 0, 0)) + struct.pack("<I", 0x0200_0000)) == 0x24
    assert err(slave, bytes((0xF4, 4, 0, 1)) + struct.pack("<I", 0x0001_0000)) == 0x22  # extension 1
    base = slave.amap.by_name["controller"]
    # across the end of a region: not within one region of the map
    assert err(slave, bytes((0xF4, 8, 0, 0)) + struct.pack("<I", base.end - 4)) == 0x24
    assert err(slave, bytes((0xF6, 0, 0, 0)) + struct.pack("<I", 0x0008_0000)) is None
    assert err(slave, bytes((0xF5, 255))) == 0x22                # more than MAX_CTO - 1


def test_measurements_need_a_firmware():
    amap, pages = eha_map()
    s = XcpSlave(amap, pages)
    s.command(bytes((0xFF, 0)))
    assert err(s, bytes((0xF4, 1, 0, 0)) + struct.pack("<I", 0x0001_000C)) == 0x33
    assert err(s, bytes((0xF4, 4, 0, 0)) + struct.pack("<I", 0x0008_0004)) is None  # calibration data: static


def _alloc(slave, lists: int, odts: int, entries: int) -> None:
    assert err(slave, bytes((0xD6,))) is None
    assert err(slave, bytes((0xD5, 0)) + struct.pack("<H", lists)) is None
    for d in range(lists):
        assert err(slave, bytes((0xD4, 0)) + struct.pack("<HB", d, odts)) is None
    for d in range(lists):
        for o in range(odts):
            assert err(slave, bytes((0xD3, 0)) + struct.pack("<HBB", d, o, entries)) is None


def test_daq_allocation_order_and_limits(slave):
    assert err(slave, bytes((0xD4, 0)) + struct.pack("<HB", 0, 1)) == 0x29            # ALLOC_ODT before ALLOC_DAQ
    assert err(slave, bytes((0xD5, 0)) + struct.pack("<H", MAX_DAQ + 1)) == 0x30      # beyond the DAQ memory
    _alloc(slave, 2, 1, 2)
    assert err(slave, bytes((0xD5, 0)) + struct.pack("<H", 1)) == 0x29                # ALLOC_DAQ after ALLOC_ODT
    assert err(slave, bytes((0xD4, 0)) + struct.pack("<HB", 2, 1)) == 0x29            # ODTs after entries
    assert err(slave, bytes((0xE2, 0)) + struct.pack("<HBB", 0, 0, 2)) == 0x22        # entry 2 of 2
    assert err(slave, bytes((0xE1, 0xFF, 4, 0)) + struct.pack("<I", 0x0001_0000)) == 0x29  # no DAQ pointer yet
    assert err(slave, bytes((0xE2, 0)) + struct.pack("<HBB", 0, 0, 0)) is None
    assert err(slave, bytes((0xE1, 0, 4, 0)) + struct.pack("<I", 0x0001_0014)) == 0x22     # a bit offset
    assert err(slave, bytes((0xE1, 0xFF, 4, 0)) + struct.pack("<I", 0x0300_0000)) == 0x24  # outside the map
    assert err(slave, bytes((0xE1, 0xFF, 4, 0)) + struct.pack("<I", 0x0001_0014)) is None
    # STIM and PID_OFF are not offered; an event beyond the two
    assert err(slave, bytes((0xE0, 0x02)) + struct.pack("<HHBB", 0, 0, 1, 0)) == 0x27
    assert err(slave, bytes((0xE0, 0x20)) + struct.pack("<HHBB", 0, 0, 1, 0)) == 0x27
    assert err(slave, bytes((0xE0, 0x10)) + struct.pack("<HHBB", 0, 2, 1, 0)) == 0x22
    assert err(slave, bytes((0xE0, 0x10)) + struct.pack("<HHBB", 0, 0, 0, 0)) == 0x22   # prescaler 0
    assert err(slave, bytes((0xE0, 0x10)) + struct.pack("<HHBB", 0, 0, 1, 0)) is None


def test_an_odt_larger_than_a_dto_is_refused_at_start(slave):
    _alloc(slave, 1, 1, 2)
    assert err(slave, bytes((0xE2, 0)) + struct.pack("<HBB", 0, 0, 0)) is None
    cal = 0x0008_0000
    for _ in range(2):  # 2 x 200 bytes of calibration data in one ODT: more than MAX_DTO 256
        assert err(slave, bytes((0xE1, 0xFF, 200, 0)) + struct.pack("<I", cal)) is None
        cal += 200
    assert err(slave, bytes((0xE0, 0x10)) + struct.pack("<HHBB", 0, 0, 1, 0)) is None
    assert err(slave, bytes((0xDE, 1)) + struct.pack("<H", 0)) == 0x2A                 # ERR_DAQ_CONFIG


def test_prescaler_and_a_dropped_sample_when_the_queue_is_full():
    amap, pages = eha_map()
    s = XcpSlave(amap, pages, queue_dtos=3)
    ctl = Controller()
    s.attach(ctl, None, lossless=False)
    s.command(bytes((0xFF, 0)))
    _alloc(s, 1, 1, 1)
    s.command(bytes((0xE2, 0)) + struct.pack("<HBB", 0, 0, 0))
    s.command(bytes((0xE1, 0xFF, 4, 0)) + struct.pack("<I", amap.address_of("TickIndex")))
    s.command(bytes((0xE0, 0x10)) + struct.pack("<HHBB", 0, 0, 2, 0))                  # every 2nd tick
    assert s.command(bytes((0xDE, 2)) + struct.pack("<H", 0)) == bytes((OK, 0))        # select: first PID 0
    assert s.command(bytes((0xDD, 1))) == bytes((OK,))
    for k in range(10):
        s.begin_tick()
        s.end_tick(k, 1000 * k)
    got = [s.queue.pop_nowait() for _ in range(4)]
    assert got[3] is None
    # PID 0, timestamp (us), the tick index: ticks 0, 2, 4 queued, 6 and 8 dropped and counted
    assert [struct.unpack("<BII", p) for p in got[:3]] == [(0, 0, 0), (0, 2000, 2), (0, 4000, 4)]
    assert s.xcp_stats.samples == 3 and s.xcp_stats.overruns == 2
    assert s.command(bytes((0xFD,)))[1] & 0x40                                        # DAQ running
    assert s.command(bytes((0xFE,))) == bytes((OK,))                                  # DISCONNECT stops DAQ
    s.command(bytes((0xFF, 0)))
    assert not s.command(bytes((0xFD,)))[1] & 0x40
