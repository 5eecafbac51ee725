"""hil.controller.faults: the fault-injecting Transport over a real SLCAN socket pair (python-can slcan
bus against the plant side's adapter emulation), and the plant-side fault specs."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from hil.controller.faults import FaultTransport, WireFault
from hil.plant.faults import INVALID_SPEED_COUNT, OPEN_INPUT_COUNT, PlantFaults
from hil.transport import TransportClosedError
from hil.wire.codec import FrameCodec, FrameCrcError
from hil.wire.e2e import AliveCounters
from hil.wire.protocol import FaultSpecError, parse_plant_fault
from plant_sim.sensors import load_calibration

CODEC = FrameCodec()


def _sensor_a(ctr: AliveCounters, k: int):
    return CODEC.encode("EHA_SENSOR_A", {"CmdEcho": 15, "AdcSprungAcc": 2000 + k, "AdcUnsprungAcc": 2001,
                                         "AdcDeflection": 2002, "AdcGenCurrent": 2003},
                        ctr.next("EHA_SENSOR_A"), scaling=False)


def _sensor_b(ctr: AliveCounters, k: int):
    return CODEC.encode("EHA_SENSOR_B", {"AdcSupercapV": 1700, "VehicleSpeed": 2000, "PlantStep": k},
                        ctr.next("EHA_SENSOR_B"), scaling=False)


def _collect(ft: FaultTransport, n: int, timeout_s: float = 5.0) -> list:
    got, deadline = [], time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        msg = ft.recv(0.05)
        if msg is not None:
            got.append(msg)
    return got


def test_clean_pass_through_then_drop_only_the_targeted_frames(slcan_pair):
    ctrl, peer = slcan_pair
    ft = FaultTransport(ctrl, CODEC)
    ctr = AliveCounters()
    peer.send(_sensor_a(ctr, 0))
    assert [m.arbitration_id for m in _collect(ft, 1)] == [0x110]
    ft.inject(WireFault("drop"))
    for k in range(1, 4):
        peer.send(_sensor_a(ctr, k))
        peer.send(_sensor_b(ctr, k))
    got = _collect(ft, 3)
    assert [m.arbitration_id for m in got] == [0x111] * 3 and ft.dropped == 3
    ft.clear()
    peer.send(_sensor_a(ctr, 9))
    assert CODEC.decode(_collect(ft, 1)[0], scaling=False).signals["AdcSprungAcc"] == 2009
    assert ft.stats.rx_frames == 5  # what the session saw (and would log), not what was on the wire


def test_duplicate_bad_crc_and_stale_counter(slcan_pair):
    ctrl, peer = slcan_pair
    ft = FaultTransport(ctrl, CODEC)
    ctr = AliveCounters()
    ft.inject(WireFault("duplicate"))
    peer.send(_sensor_a(ctr, 1))
    a, b = _collect(ft, 2)
    assert bytes(a.data) == bytes(b.data) and ft.duplicated == 1
    ft.inject(WireFault("bad_crc"))
    peer.send(_sensor_a(ctr, 2))
    (bad,) = _collect(ft, 1)
    with pytest.raises(FrameCrcError):
        CODEC.decode(bad)
    ft.inject(WireFault("stale_counter"))
    for k in range(3, 6):
        peer.send(_sensor_a(ctr, k))
    frames = [CODEC.decode(m, scaling=False) for m in _collect(ft, 3)]  # CRC recomputed: all decode
    assert len({f.counter for f in frames}) == 1  # ... but the alive counter is frozen
    assert [f.signals["AdcSprungAcc"] for f in frames] == [2003, 2004, 2005]


def test_delay_holds_frames_for_the_wall_clock_delay(slcan_pair):
    ctrl, peer = slcan_pair
    ft = FaultTransport(ctrl, CODEC)
    ctr = AliveCounters()
    delay = WireFault("delay").delay_s
    ft.inject(WireFault("delay", delay_s=delay))
    t0 = time.monotonic()
    peer.send(_sensor_a(ctr, 1))
    # no wait of fixed length for "not yet": every return of recv before the frame comes is
    # timed, and the frame itself must not come before the delay (measured from before the send,
    # so a stall of this process anywhere can only make it later, never make the check fail)
    got, deadline = [], t0 + delay + 5.0
    while not got and time.monotonic() < deadline:
        m = ft.recv(0.05)
        if m is not None:
            got.append((time.monotonic(), m))
    ((t_got, msg),) = got
    assert t_got - t0 >= delay and ft.delayed == 1
    assert CODEC.decode(msg, scaling=False).signals["AdcSprungAcc"] == 2001
    # frames still held when the fault clears are delivered at once, in order
    ft.inject(WireFault("delay", delay_s=30.0))
    for k in (2, 3):
        peer.send(_sensor_a(ctr, k))
    assert ft.recv(0.2) is None
    ft.clear()
    t1 = time.monotonic()
    got = _collect(ft, 2)
    assert time.monotonic() - t1 < 5.0
    assert [CODEC.decode(m, scaling=False).signals["AdcSprungAcc"] for m in got] == [2002, 2003]


def test_disconnect_closes_the_link_for_good(slcan_pair):
    ctrl, peer = slcan_pair
    ft = FaultTransport(ctrl, CODEC)
    ft.inject(WireFault("disconnect"))
    assert ctrl.closed
    with pytest.raises(TransportClosedError):
        ft.send(_sensor_a(AliveCounters(), 0))
    with pytest.raises(TransportClosedError):
        ft.recv(0.01)
    ft.clear()
    with pytest.raises(TransportClosedError):
        ft.recv(0.01)


def test_unknown_wire_fault_is_refused():
    with pytest.raises(FaultSpecError, match="wire fault 'jam'"):
        WireFault("jam")


@pytest.mark.parametrize("text,match", [("bogus@3", "NAME one of"), ("adc_range", "NAME@START"),
                                        ("adc_range@x", "integer"), ("adc_range@5-5", "START < END"),
                                        ("adc_range@-2", "integer|START")])
def test_bad_plant_fault_specs(text, match):
    with pytest.raises(FaultSpecError, match=match):
        parse_plant_fault(text)


def test_plant_faults_change_only_their_window():
    faults = PlantFaults([parse_plant_fault("frozen_sensor@2-4"), parse_plant_fault("invalid_speed@3"),
                          parse_plant_fault("adc_range@5-6"), parse_plant_fault("overvoltage@6-7"),
                          parse_plant_fault("serial_garbage@7-8")], seed=1)
    seen = [faults.sensor_filter(k, [100 + k, 200, 300, 1000, 400], 2000) for k in range(9)]
    assert seen[1] == ([101, 200, 300, 1000, 400], 2000)
    assert seen[2][0] == seen[3][0] == [101, 200, 300, 1000, 400]  # from step 2 on: step 1's conversion again
    assert seen[4][0][0] == 104
    assert [s[1] for s in seen] == [2000] * 3 + [INVALID_SPEED_COUNT] * 6
    assert seen[5][0][0] == OPEN_INPUT_COUNT and seen[6][0][3] == faults.overvoltage_count
    # the count reads above the firmware's cut through the same calibration the firmware uses
    from firmware_py import constants
    assert float(load_calibration().channel("supercap_v").value(faults.overvoltage_count)) > constants.EM_OV_CUT_V
    noise = [faults.line_noise(k) for k in range(9)]
    assert [len(n) for n in noise] == [0] * 7 + [9, 0] and 0 not in noise[7]


def test_plant_server_refuses_a_bad_fault_flag():
    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "serial", "--fault", "melt@3"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == "" and "melt@3" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
