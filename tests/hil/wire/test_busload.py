"""Bus load from the DBC (worst-case stuffing) stays within the 40 % budget at 1 Mbit/s."""

from __future__ import annotations

import subprocess
import sys

from hil.wire.busload import BUS_LOAD_TARGET_PCT, bus_load, frame_bits_worst_case


def test_worst_case_frame_bits():
    # Davis et al. 2007: 8-byte standard frame 135 bits, 0-byte 55 bits, 8-byte extended 160
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    assert frame_bits_worst_case(8, extended=True) == 160


def test_bus_load_under_target_at_1mbit():
    load = bus_load(bitrate=1_000_000)
    names = {r.name: r for r in load.rows}
    # the two 1 kHz frames dominate: 2 x 135 bit/ms = 27 %
    assert names["EHA_CMD"].cycle_time_ms == 1 and names["EHA_SENSOR_A"].cycle_time_ms == 1
    expected = sum(r.bits * 1000 / r.cycle_time_ms for r in load.rows if r.cycle_time_ms) / 1e6 * 100
    assert abs(load.load_pct - expected) < 1e-9
    assert 27.0 < load.load_pct <= BUS_LOAD_TARGET_PCT
    # at 500 kbit/s the same set would not fit: the figure depends on the bitrate
    assert bus_load(bitrate=500_000).load_pct > BUS_LOAD_TARGET_PCT


def test_busload_cli_prints_the_table():
    out = subprocess.run([sys.executable, "-m", "hil.busload"], capture_output=True, text=True, timeout=60,
                         check=True).stdout
    assert "EHA_SENSOR_A" in out and "bus load at 1 Mbit/s" in out


def test_bench_frame_set_replaces_the_sensor_frames_and_fits():
    road = {r.name: r for r in bus_load(mode="road").rows}
    bench = {r.name: r for r in bus_load(mode="bench").rows}
    # the road set is unchanged by the DAQ message's presence in the DBC
    assert road["EHA_DAQ"].bits_per_s == 0.0 and road["EHA_SENSOR_A"].cycle_time_ms == 1
    assert bench["EHA_SENSOR_A"].bits_per_s == 0.0 and bench["EHA_SENSOR_B"].bits_per_s == 0.0
    assert not bench["EHA_SENSOR_A"].in_set and road["HIL_CTRL"].in_set and not road["EHA_DAQ"].in_set
    assert bench["EHA_DAQ"].cycle_time_ms == 1 and bench["EHA_DAQ"].bits == 135
    load = bus_load(mode="bench")
    expected = sum(r.bits_per_s for r in load.rows) / 1e6 * 100
    assert abs(load.load_pct - expected) < 1e-9
    # EHA_CMD + EHA_DAQ at 1 kHz = 27 %, plus the 10 ms / 100 ms frames
    assert 27.0 < load.load_pct <= BUS_LOAD_TARGET_PCT
    assert load.load_pct < bus_load(mode="road").load_pct  # EHA_SENSOR_B (10 ms) is not sent
