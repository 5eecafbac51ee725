"""Bus load from the DBC (worst-case stuffing) stays within the 40 % budget at 1 Mbit/s."""

from __future__ import annotations

import subprocess
import sys

import cantools
import pytest

from hil.wire.busload import BUS_LOAD_TARGET_PCT, bus_load, frame_bits_worst_case
from hil.wire.codec import DBC_PATH


def test_worst_case_frame_bits():
    # Davis et al. 2007: 8-byte standard frame 135 bits, 0-byte 55 bits, 8-byte extended 160
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    assert frame_bits_worst_case(8, extended=True) == 160


# which messages each frame set sends (docs/wire.md): the road set has the sensor frames, the
# bench set the DAQ frame instead; everything else is in both
NOT_SENT = {"road": {"EHA_DAQ"}, "bench": {"EHA_SENSOR_A", "EHA_SENSOR_B"}}


def _expected_load_pct(mode: str, bitrate: int) -> float:
    """The load read straight from the DBC with cantools: every cyclic message of the set at its
    GenMsgCycleTime, each frame at its worst-case stuffed length."""
    db = cantools.database.load_file(str(DBC_PATH))
    bits_per_s = sum(frame_bits_worst_case(m.length) * 1000.0 / m.cycle_time for m in db.messages
                     if m.cycle_time and m.name not in NOT_SENT[mode])
    return 100.0 * bits_per_s / bitrate


def test_bus_load_under_target_at_1mbit():
    load = bus_load(bitrate=1_000_000)
    names = {r.name: r for r in load.rows}
    # the two 1 kHz frames dominate: 2 x 135 bit/ms = 27 %
    assert names["EHA_CMD"].cycle_time_ms == 1 and names["EHA_SENSOR_A"].cycle_time_ms == 1
    assert load.load_pct == pytest.approx(_expected_load_pct("road", 1_000_000), rel=1e-12)
    assert 27.0 < load.load_pct <= BUS_LOAD_TARGET_PCT
    # at 500 kbit/s the same set would not fit: the figure depends on the bitrate
    assert bus_load(bitrate=500_000).load_pct == pytest.approx(_expected_load_pct("road", 500_000), rel=1e-12)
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
    assert load.load_pct == pytest.approx(_expected_load_pct("bench", 1_000_000), rel=1e-12)
    # EHA_CMD + EHA_DAQ at 1 kHz = 27 %, plus the 10 ms / 100 ms frames
    assert 27.0 < load.load_pct <= BUS_LOAD_TARGET_PCT
    assert load.load_pct < bus_load(mode="road").load_pct  # EHA_SENSOR_B (10 ms) is not sent
