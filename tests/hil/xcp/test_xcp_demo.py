"""pyxcp against `eha demo --xcp`: the whole chain a test engineer uses, over real processes.

`eha demo --duration 10 --xcp 127.0.0.1:0 --xcp-wait S` runs its lockstep sessions (the plant
process over the SLCAN socket, the firmware in the demo's process) with the XCP slave beside
the controlled one. pyxcp connects over TCP, learns the DAQ processor, sets up a 14-signal list
on the 1 ms event and a 10 ms list, and records the whole controlled session. Every sample is
checked against the session's own frame log (controlled/frames.blf) at the same tick: what
the firmware read (EHA_SENSOR_A/B before the tick's command) and what it sent (EHA_CMD,
EHA_STATUS and EHA_ESTIMATE of that tick).
"""

from __future__ import annotations

import json
import queue
import struct
import subprocess
import sys
import threading

from xcp_master import DaqCollector, DaqList, XcpResponseError, error_code, master

from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from hil.xcp.ecu import eha_map

TICKS = 10_000  # 10 s of simulated time
FAST = ("TickIndex", "AdcSprungAcc", "AdcUnsprungAcc", "AdcDeflection", "AdcSupercapV", "AdcGenCurrent",
        "VehicleSpeedRaw", "DigipotCode", "GateA", "GateB", "EmState", "FaultWord", "AdcClipped", "SpeedBin")
SLOW = ("TickIndex", "FaultWord", "ForceCmd", "EstDeflection", "EstSprungVel", "EstTyreDeflection", "EstUnsprungVel")
A2L_TO_PYXCP = {"UBYTE": "U8", "UWORD": "U16", "ULONG": "U32", "FLOAT32_IEEE": "F32"}


def _daq_list(amap, name: str, event: int, signals) -> DaqList:
    meas = [(s, amap.address_of(s), 0, A2L_TO_PYXCP[amap.field(s).dtype]) for s in signals]
    return DaqList(name=name, event_num=event, stim=False, enable_timestamps=True, measurements=meas, priority=0,
                   prescaler=1)


def _lines(proc) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def pump():
        for line in proc.stdout:
            q.put(line)
        q.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return q


def _xcp_port(q: queue.Queue, seen: list) -> int:
    while True:
        line = q.get(timeout=60)
        assert line is not None, "eha demo ended without an XCP line:\n" + "".join(seen)
        seen.append(line)
        if line.startswith("XCP tcp://"):
            return int(line.split()[1].rsplit(":", 1)[1])


def _log_per_tick(path):
    """Per tick of the session's log: what the firmware read and what it sent."""
    codec = FrameCodec()
    ids = {s.frame_id: s.name for s in codec.specs}
    a = b = None
    status: dict[int, dict] = {}
    estimate: dict[int, dict] = {}
    ticks: list[dict] = []
    pending_status = None
    for msg in read_log(path):
        name = ids.get(msg.arbitration_id)
        if name is None:
            continue
        if msg.is_rx:
            if name == "EHA_SENSOR_A":
                a = codec.decode(msg, scaling=False).signals
            elif name == "EHA_SENSOR_B":
                b = codec.decode(msg, scaling=False).signals
        elif name == "EHA_STATUS":
            pending_status = codec.decode(msg, scaling=True).signals
        elif name == "EHA_ESTIMATE":
            estimate[len(ticks)] = codec.decode(msg, scaling=True).signals
        elif name == "EHA_CMD":
            cmd = codec.decode(msg, scaling=False).signals
            k = len(ticks)
            assert cmd["TickIndex"] == k & 0xFFFF
            if pending_status is not None:
                assert pending_status["StatusTickIndex"] == k & 0xFFFF
                status[k] = pending_status
                pending_status = None
            ticks.append({"AdcSprungAcc": a["AdcSprungAcc"], "AdcUnsprungAcc": a["AdcUnsprungAcc"],
                          "AdcDeflection": a["AdcDeflection"], "AdcGenCurrent": a["AdcGenCurrent"],
                          "AdcSupercapV": b["AdcSupercapV"], "VehicleSpeedRaw": b["VehicleSpeed"],
                          "DigipotCode": cmd["DigipotCode"], "GateA": cmd["GateA"], "GateB": cmd["GateB"],
                          "EmState": cmd["EmState"]})
    return ticks, status, estimate, codec


def test_pyxcp_records_the_demo_session_losslessly_and_it_equals_the_log(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "demo", "--duration", str(TICKS / 1000), "--seeds", "1",
                             "--modes", "balanced", "--out", str(out), "--xcp", "127.0.0.1:0", "--xcp-wait", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        q = _lines(proc)
        port = _xcp_port(q, seen)
        amap, _pages = eha_map()
        fast, slow = _daq_list(amap, "fast", 0, FAST), _daq_list(amap, "slow", 1, SLOW)
        col = DaqCollector([fast, slow])
        with master(port, policy=col) as x:
            assert x.identifier(1) == "eha"
            col.setup()
            col.start()
            assert col.wait(TICKS, 300.0, daq_list=0), f"{col.count(0)} of {TICKS} samples"
            assert col.wait(TICKS // 10, 60.0, daq_list=1)
            col.stop()
            # the calibration of this build is reference data: a write is refused and changes nothing
            dis = amap.address_of("EM_DISCHARGE_AT_V")
            x.setMta(dis)
            try:
                x.download(struct.pack("<f", 8.5))
                refused = 0
            except XcpResponseError as exc:
                refused = error_code(exc)
            assert refused == 0x23  # ERR_WRITE_PROTECTED
            assert struct.unpack("<f", x.shortUpload(4, dis))[0] == 9.0
        rc = proc.wait(timeout=300)
        while (line := q.get(timeout=30)) is not None:
            seen.append(line)
        assert rc == 0, "".join(seen[-30:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)

    heads = [[h[0] for h in d.headers] for d in (fast, slow)]
    rows = [[dict(zip(heads[i], s[3])) | {"ts_ns": s[2]} for s in col.samples if s[0] == i] for i in (0, 1)]
    assert len(rows[0]) == TICKS
    assert [r["TickIndex"] for r in rows[0]] == list(range(TICKS))
    ts = [r["ts_ns"] for r in rows[0]]
    assert all(t1 > t0 for t0, t1 in zip(ts, ts[1:]))
    assert ts == [k * 1_000_000 for k in range(TICKS)]  # the simulated time of the tick, 1 us resolution

    record = json.loads((out / "controlled" / "session.json").read_text())
    assert record["xcp"]["overruns"] == 0 and record["xcp"]["samples"] == TICKS + TICKS // 10
    assert record["xcp"]["refusals"] == 1
    ticks, status, estimate, codec = _log_per_tick(out / "controlled" / "frames.blf")
    assert len(ticks) == TICKS
    for r, logged in zip(rows[0], ticks):
        got = {k: r[k] for k in logged}
        assert got == logged, f"tick {r['TickIndex']}"
        if r["TickIndex"] in status:
            assert r["FaultWord"] & 0xFF == status[r["TickIndex"]]["FaultCode"]
    # the 10 ms event: with EHA_STATUS and EHA_ESTIMATE, every 10th tick
    assert [r["TickIndex"] for r in rows[1]] == list(range(0, TICKS, 10))
    half = {s.name: s.scale / 2 for s in codec.spec("EHA_ESTIMATE").signals}
    f_half = {s.name: s.scale / 2 for s in codec.spec("EHA_STATUS").signals}["DesiredForce"]
    for r in rows[1]:
        k = r["TickIndex"]
        st, est = status[k], estimate[k]
        assert r["FaultWord"] & 0xFF == st["FaultCode"]
        if not st["ForceSaturated"]:
            assert abs(r["ForceCmd"] - st["DesiredForce"]) <= f_half + 1e-9
        for i, name in enumerate(("EstDeflection", "EstSprungVel", "EstTyreDeflection", "EstUnsprungVel")):
            if not est["EstSaturated"] & (1 << i):
                assert abs(r[name] - est[name]) <= half[name] + 1e-9, (k, name)
    # the run is the demo's: the energy manager switched MOSFET B on (the bank crossed 9 V)
    assert any(t["GateB"] for t in ticks)
