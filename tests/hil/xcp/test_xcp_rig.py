"""pyxcp against `eha rig --xcp` in real time (the plant process on its own clock over the SLCAN
socket): the 1 ms DAQ list never makes the loop wait; every tick is either a sample the master
got or a drop the slave counted, and what it got is what the session logged at that tick."""

from __future__ import annotations

import json
import subprocess
import sys

from test_xcp_demo import _daq_list, _lines, _log_per_tick, _xcp_port
from xcp_master import DaqCollector, master

from hil.controller.spawn import PlantProcess
from hil.xcp.ecu import eha_map

TICKS = 2000
SIGNALS = ("TickIndex", "AdcSprungAcc", "AdcUnsprungAcc", "AdcDeflection", "AdcSupercapV", "AdcGenCurrent",
           "DigipotCode", "GateA", "GateB", "EmState")


def test_realtime_daq_counts_every_tick_and_matches_the_log(tmp_path):
    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "120"])
    rig = None
    try:
        rig = subprocess.Popen([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel",
                                plant.url, "--duration", str(TICKS / 1000), "--out", str(tmp_path),
                                "--xcp", "127.0.0.1:0", "--xcp-wait", "60"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        q = _lines(rig)
        seen: list[str] = []
        port = _xcp_port(q, seen)
        amap, _ = eha_map()
        fast = _daq_list(amap, "fast", 0, SIGNALS)
        col = DaqCollector([fast])
        with master(port, policy=col):
            col.setup()
            col.start()
            assert rig.wait(timeout=120) == 0
            rec = json.loads((tmp_path / "session.json").read_text())
            # the rig sent what its queue held before it closed the server: every sample is here
            assert col.wait(rec["xcp"]["samples"], 30.0)
        assert plant.stop(10.0) == 0
    finally:
        if rig is not None and rig.poll() is None:
            rig.kill()
            rig.wait(10)
        if plant.proc.returncode is None:
            plant.terminate(5.0)
    x = rec["xcp"]
    assert x["samples"] + x["overruns"] == rec["timing"]["ticks"] == TICKS
    heads = [h[0] for h in fast.headers]
    rows = [dict(zip(heads, s[3])) | {"ts_ns": s[2]} for s in col.samples]
    assert len(rows) == x["samples"]
    ks = [r["TickIndex"] for r in rows]
    assert ks == sorted(set(ks)) and ks[0] == 0
    ts = [r["ts_ns"] for r in rows]
    assert all(b > a for a, b in zip(ts, ts[1:]))
    # real time: the slave stamps each tick with its measured start after the first release, and
    # pyxcp's decoder gives them relative to the first sample (tick 0's start, itself up to its
    # lateness after that release): tick k's is at least k periods less that lateness, at most
    # (k + the releases the loop skipped) periods plus a tick's lateness
    late_ns = rec["timing"]["release_lateness_us"]["max"] * 1000 + 1000
    skipped = rec["timing"]["skipped_releases"]
    bad = [(k, t) for t, k in zip(ts, ks) if not k * 1_000_000 - late_ns <= t <= (k + skipped) * 1_000_000 + late_ns]
    assert not bad, (len(bad), bad[:5], skipped, late_ns)
    # the command each tick sent (the last one in the log is the safe state); what the firmware
    # read is compared in lockstep (test_xcp_demo): in real time a late frame leaves the HAL's
    # buffer as it was (HAL_STALE / HAL_ERROR), so the newest frame in the log is not always it
    ticks, _status, _est, _codec = _log_per_tick(tmp_path / "frames.blf")
    assert len(ticks) == TICKS + 1
    outputs = ("DigipotCode", "GateA", "GateB", "EmState")
    for r in rows:
        logged = ticks[r["TickIndex"]]
        assert {k: r[k] for k in outputs} == {k: logged[k] for k in outputs}, r["TickIndex"]
