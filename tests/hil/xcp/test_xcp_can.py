"""XCP on CAN (hil.xcp.can): the slave's framing on the session's own bus, and pyxcp as a third
node on the plant process's bus.

The end-to-end test runs `eha demo --xcp-can --xcp-wait S` (the lockstep sessions over the
SLCAN socket, the firmware in the demo's process): the demo prints where a master joins the
controlled session's bus; pyxcp joins it over python-can's socketcand interface, CONNECTs,
UPLOADs the energy manager's thresholds (compared with the design file's), is refused a list
on the 1 ms event, and records a 10 ms list for the whole 2 s session. Every sample is
checked against the session's own frame log at the same tick. The real-time one does the same
against `eha rig --xcp-can`, where a full queue drops samples and counts them."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import tomllib
from pathlib import Path

import can
import pytest
from test_xcp_demo import _daq_list, _lines, _log_per_tick
from xcp_master import DaqCollector, XcpResponseError, can_master, error_code

from firmware_py.controller import Controller
from hil.controller.spawn import PlantProcess
from hil.xcp import XcpCanEndpoint
from hil.xcp.can import RT_FRAMES_PER_TICK
from hil.xcp.ecu import eha_map

DESIGN = tomllib.loads((Path(__file__).resolve().parents[3] / "firmware_py" / "firmware.toml").read_text())
TICKS = 2000  # 2 s of simulated time
SLOW = ("TickIndex", "DigipotCode", "GateA", "GateB", "EmState", "AdcSprungAcc", "AdcSupercapV", "FaultWord",
        "ForceCmd")
OK, ERR = 0xFF, 0xFE
ERR_OUT_OF_RANGE = 0x22


class Bus:
    """What the session gives the CAN server: the frames it sends."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def __call__(self, ident: int, data: bytes) -> None:
        self.frames.append(can.Message(arbitration_id=ident, is_extended_id=False, dlc=len(data), data=data))


def _cmd(data: bytes, ident: int = 0x7F0, **kw) -> can.Message:
    return can.Message(arbitration_id=ident, is_extended_id=False, data=data.ljust(8, b"\0"), **kw)


@pytest.fixture
def on_can():
    ep = XcpCanEndpoint.on_bus(0x7F0, 0x7F1)
    ep.slave.attach(Controller(), None, lossless=True)
    bus = Bus()
    ep.server.bind(bus)
    return ep, bus


def _ask(ep, bus, data: bytes) -> bytes:
    n = len(bus.frames)
    ep.server.on_frame(_cmd(data))
    assert len(bus.frames) == n + 1, "one response frame per command"
    r = bus.frames[-1]
    assert r.arbitration_id == 0x7F1 and not r.is_extended_id and r.dlc == len(r.data) <= 8
    return bytes(r.data)


def test_connect_on_can_gives_8_byte_packets_and_padded_commands_work(on_can):
    ep, bus = on_can
    r = _ask(ep, bus, bytes((0xFF, 0)))                           # CONNECT, padded to 8 bytes
    assert r[0] == OK and r[3] == 8 and struct.unpack_from("<H", r, 4)[0] == 8   # MAX_CTO, MAX_DTO
    res = _ask(ep, bus, bytes((0xD9,)))                           # GET_DAQ_RESOLUTION_INFO
    assert res[2] == 7                                            # an ODT entry fits one DTO after its PID
    # UPLOAD: 7 bytes fit one response, 8 do not
    amap = ep.slave.amap
    a = amap.address_of("EM_DISCHARGE_AT_V")
    assert _ask(ep, bus, bytes((0xF6, 0, 0, 0)) + struct.pack("<I", a))[0] == OK
    up = _ask(ep, bus, bytes((0xF5, 4)))
    assert up[0] == OK and struct.unpack("<f", up[1:5])[0] == DESIGN["energy"]["discharge_at_v"]
    assert _ask(ep, bus, bytes((0xF5, 8))) == bytes((ERR, ERR_OUT_OF_RANGE))
    assert ep.server.connections == 1 and ep.server.frames_rx == 5


def test_the_1ms_event_is_refused_on_can_and_the_10ms_event_runs(on_can):
    ep, bus = on_can
    _ask(ep, bus, bytes((0xFF, 0)))
    for pkt in (bytes((0xD6,)), bytes((0xD5, 0)) + struct.pack("<H", 1), bytes((0xD4, 0, 0, 0, 1)),
                bytes((0xD3, 0, 0, 0, 0, 1)), bytes((0xE2, 0, 0, 0, 0, 0))):
        assert _ask(ep, bus, pkt)[0] == OK                        # FREE, ALLOC_DAQ, _ODT, _ODT_ENTRY, SET_DAQ_PTR
    tick_addr = ep.slave.amap.address_of("DigipotCode")
    # WRITE_DAQ: 8 bytes are more than an ODT entry holds on CAN
    assert _ask(ep, bus, bytes((0xE1, 0xFF, 8, 0)) + struct.pack("<I", tick_addr)) == bytes((ERR, ERR_OUT_OF_RANGE))
    assert _ask(ep, bus, bytes((0xE1, 0xFF, 1, 0)) + struct.pack("<I", tick_addr))[0] == OK
    # SET_DAQ_LIST_MODE with timestamps on event 0 (1 ms): refused; on event 1 (10 ms): taken
    assert _ask(ep, bus, bytes((0xE0, 0x10)) + struct.pack("<HH", 0, 0) + bytes((1, 0))) == \
        bytes((ERR, ERR_OUT_OF_RANGE))
    assert _ask(ep, bus, bytes((0xE0, 0x10)) + struct.pack("<HH", 0, 1) + bytes((1, 0)))[0] == OK
    assert _ask(ep, bus, bytes((0xDE, 2)) + struct.pack("<H", 0))[0] == OK   # select
    assert _ask(ep, bus, bytes((0xDD, 1)))[0] == OK                          # START_STOP_SYNCH start
    n = len(bus.frames)
    for k in range(25):
        ep.slave.begin_tick()
        ep.slave.end_tick(k, k * 1000)
    assert ep.server.send_queued() == 3                           # ticks 0, 10, 20
    dtos = [bytes(f.data) for f in bus.frames[n:]]
    assert [struct.unpack_from("<I", d, 1)[0] for d in dtos] == [0, 10_000, 20_000]
    assert all(f.arbitration_id == 0x7F1 and len(d) == 6 for f, d in zip(bus.frames[n:], dtos))  # PID, ts, 1 byte


def test_bad_frames_and_the_real_time_budget(on_can):
    ep, bus = on_can
    ep.server.on_frame(can.Message(arbitration_id=0x7F0, is_extended_id=False, is_remote_frame=True, dlc=8))
    ep.server.on_frame(can.Message(arbitration_id=0x7F0, is_extended_id=False, data=b""))
    assert ep.server.bad_frames == 2 and not bus.frames
    assert not ep.server.handles(can.Message(arbitration_id=0x7F1, is_extended_id=False))
    assert not ep.server.handles(can.Message(arbitration_id=0x7F0, is_extended_id=True))
    # real time: the loop's waits send at most RT_FRAMES_PER_TICK DTO frames a period
    ep.server.bind(bus, limit_per_tick=RT_FRAMES_PER_TICK)
    ep.slave.queue.put_all([bytes((0, i)) for i in range(5)])
    ep.slave.xcp_stats.tick = 7
    assert ep.slave.send_dtos() == RT_FRAMES_PER_TICK and ep.slave.send_dtos() == 0
    ep.slave.xcp_stats.tick = 8
    assert ep.slave.send_dtos() == RT_FRAMES_PER_TICK
    # a bus that refuses a frame loses it, never the session
    def refuse(ident, data):
        raise can.CanError("bus off")
    ep.server.bind(refuse)
    assert ep.server.send_queued() == 0 and ep.server.send_errors == 1


def _xcp_can_line(q, seen: list) -> tuple[int, str]:
    while True:
        line = q.get(timeout=60)
        assert line is not None, "eha demo ended without an XCP line:\n" + "".join(seen)
        seen.append(line)
        if line.startswith("XCP can "):
            url, ids = line.split()[2], line.split()[4]
            assert url.startswith("socketcand://127.0.0.1:")
            return int(url.rsplit(":", 1)[1]), ids


def test_pyxcp_joins_the_demo_bus_and_records_the_10ms_event_as_logged(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "demo", "--duration", str(TICKS / 1000), "--seeds", "1",
                             "--modes", "balanced", "--out", str(out), "--xcp-can", "--xcp-wait", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        q = _lines(proc)
        port, ids = _xcp_can_line(q, seen)
        assert ids == "0x7F0,0x7F1"
        amap, _pages = eha_map()
        slow = _daq_list(amap, "slow", 1, SLOW)
        col = DaqCollector([slow])
        with can_master(port, policy=col, disconnect=False) as x:
            assert x.identifier(1) == "eha"
            # the thresholds as the design file states them (float32, as the firmware stores them)
            x.setMta(amap.address_of("EM_DISCHARGE_AT_V"))
            assert x.upload(4) == struct.pack("<f", DESIGN["energy"]["discharge_at_v"])
            assert x.shortUpload(4, amap.address_of("EM_CHARGE_AT_V")) == \
                struct.pack("<f", DESIGN["energy"]["charge_at_v"])
            # a list on the 1 ms event is refused on CAN (bus load)
            fast = DaqCollector([_daq_list(amap, "fast", 0, ("TickIndex",))])
            fast.xcp_master = x
            with pytest.raises(XcpResponseError) as refused:
                fast.setup()
            assert error_code(refused.value) == ERR_OUT_OF_RANGE
            col.setup()
            col.start()          # the session starts now (--xcp-wait), so the list covers it from tick 0
            assert col.wait(TICKS // 10, 120.0), f"{col.count(0)} of {TICKS // 10} samples"
        rc = proc.wait(timeout=300)
        while (line := q.get(timeout=30)) is not None:
            seen.append(line)
        assert rc == 0, "".join(seen[-30:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)

    heads = [h[0] for h in slow.headers]
    rows = [dict(zip(heads, s[3])) | {"ts_ns": s[2]} for s in col.samples if s[0] == 0]
    assert [r["TickIndex"] for r in rows] == list(range(0, TICKS, 10))     # 0 lost samples
    assert [r["ts_ns"] for r in rows] == [k * 1_000_000 for k in range(0, TICKS, 10)]  # increasing, simulated time
    ticks, status, _estimate, codec = _log_per_tick(out / "controlled" / "frames.blf")
    assert len(ticks) == TICKS
    f_half = {s.name: s.scale / 2 for s in codec.spec("EHA_STATUS").signals}["DesiredForce"]
    for r in rows:
        k = r["TickIndex"]
        logged = ticks[k]
        assert {n: r[n] for n in ("DigipotCode", "GateA", "GateB", "EmState", "AdcSprungAcc", "AdcSupercapV")} == \
            {n: logged[n] for n in ("DigipotCode", "GateA", "GateB", "EmState", "AdcSprungAcc", "AdcSupercapV")}, k
        assert r["FaultWord"] & 0xFF == status[k]["FaultCode"]
        if not status[k]["ForceSaturated"]:
            assert abs(r["ForceCmd"] - status[k]["DesiredForce"]) <= f_half + 1e-9, k

    record = json.loads((out / "controlled" / "session.json").read_text())
    x = record["xcp"]
    assert x["transport"] == "can" and x["url"] == f"socketcand://127.0.0.1:{port}"
    assert x["overruns"] == 0 and x["samples"] == TICKS // 10 and x["can"]["send_errors"] == 0
    assert x["refusals"] == 1                                      # the 1 ms list
    assert record["metrics"]["frame_errors"] == 0 and record["metrics"]["reply_timeouts"] == 0
    plant = record["plant"]
    assert plant["link_errors"] == {} and plant["xcp_frames"] == x["can"]["frames_rx"] + x["can"]["frames_tx"]
    assert plant["bus"]["clients_joined"] == 1 and plant["bus"]["frames_dropped"] == 0


def test_real_time_xcp_on_can_counts_every_10ms_event_and_matches_the_log(tmp_path):
    """`eha rig --xcp-can` against a real-time plant process: the master joins the plant's bus
    (the rig's peer) over socketcand; every 10 ms event is a sample it got or a drop the slave
    counted, and what it got is what the session logged at that tick."""
    ticks = 2000
    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "120"])
    rig = None
    try:
        rig = subprocess.Popen([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel",
                                plant.url, "--duration", str(ticks / 1000), "--out", str(tmp_path), "--xcp-can",
                                "--xcp-wait", "60"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        q = _lines(rig)
        seen: list[str] = []
        while not (line := q.get(timeout=60) or "").startswith("XCP can "):
            assert line, "eha rig ended without an XCP line:\n" + "".join(seen)
            seen.append(line)
        assert line.split()[2] == f"slcan:{plant.url}"   # the rig's bus: here the plant process's
        amap, _pages = eha_map()
        slow = _daq_list(amap, "slow", 1, ("TickIndex", "DigipotCode", "GateA", "GateB", "EmState"))
        col = DaqCollector([slow])
        with can_master(plant.port, policy=col, disconnect=False):
            col.setup()
            col.start()
            assert rig.wait(timeout=120) == 0
            rec = json.loads((tmp_path / "session.json").read_text())
            assert col.wait(rec["xcp"]["samples"], 30.0)
        assert plant.stop(10.0) == 0
    finally:
        if rig is not None and rig.poll() is None:
            rig.kill()
            rig.wait(10)
        if plant.proc.returncode is None:
            plant.terminate(5.0)
    x = rec["xcp"]
    assert x["transport"] == "can" and x["samples"] + x["overruns"] == ticks // 10
    assert x["can"]["send_errors"] == 0 and plant.summary["link_errors"] == {}
    heads = [h[0] for h in slow.headers]
    rows = [dict(zip(heads, s[3])) | {"ts_ns": s[2]} for s in col.samples]
    assert len(rows) == x["samples"]
    ks = [r["TickIndex"] for r in rows]
    assert ks == sorted(set(ks)) and all(k % 10 == 0 for k in ks)
    ts = [r["ts_ns"] for r in rows]
    assert all(b > a for a, b in zip(ts, ts[1:]))
    logged, _status, _est, _codec = _log_per_tick(tmp_path / "frames.blf")
    for r in rows:
        assert {k: r[k] for k in heads if k != "TickIndex"} == \
            {k: logged[r["TickIndex"]][k] for k in heads if k != "TickIndex"}, r["TickIndex"]


@pytest.mark.parametrize("command", [["demo"], ["rig", "--interface", "slcan", "--channel", "socket://127.0.0.1:9"]])
@pytest.mark.parametrize("flags,named", [
    (["--xcp-can", "--xcp", "127.0.0.1:0"], "one transport at a time"),
    (["--xcp-can-ids", "0x7F0,0x7F1"], "--xcp-can-ids without --xcp-can"),
    (["--xcp-can", "--xcp-can-ids", "0x7F0"], "--xcp-can-ids '0x7F0': expected MASTER,SLAVE"),
    (["--xcp-can", "--xcp-can-ids", "0x110,0x7F1"], "0x110 (EHA_SENSOR_A) is a message of the DBC"),
])
def test_bad_xcp_on_can_flags_exit_2_naming_them(tmp_path, capsys, command, flags, named):
    from tools.cli import main as eha

    assert eha([*command, *flags, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0], err
    assert not (tmp_path / "o").exists()


def test_the_a2l_states_the_can_transport_as_the_slave_answers_on_can(on_can, tmp_path, capfd):
    """XCP_ON_CAN's own PROTOCOL_LAYER and DAQ (read through the file's A2ML by pya2ldb's
    IF_DATA parser) against CONNECT, GET_DAQ_RESOLUTION_INFO and GET_DAQ_EVENT_INFO on CAN."""
    from pya2l import import_a2l, model
    from pya2l.aml.ifdata_parser import IfDataParser

    from tools.cli import main as eha

    path = tmp_path / "eha.a2l"
    assert eha(["a2l", "--out", str(path)]) == 0
    session = import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    parser = IfDataParser(session)
    blocks = [parser.parse(r.raw)["XCP"][0] for r in session.query(model.IfData).all()]
    can_block = next(b for b in blocks if "XCP_ON_CAN" in b)["XCP_ON_CAN"][1]
    assert "[error]" not in "".join(capfd.readouterr())
    assert (can_block["CAN_ID_MASTER"], can_block["CAN_ID_SLAVE"]) == (0x7F0, 0x7F1)
    pl, daq = can_block["PROTOCOL_LAYER"], can_block["DAQ"]
    ep, bus = on_can
    r = _ask(ep, bus, bytes((0xFF, 0)))                                  # CONNECT
    assert (pl[8], pl[9]) == (r[3], struct.unpack_from("<H", r, 4)[0]) == (8, 8)
    assert daq[8] == _ask(ep, bus, bytes((0xD9,)))[2]                     # the largest ODT entry
    for _name, _short, number, _kind, max_lists, cycle, _unit, _prio in daq[10]["EVENT"]:
        info = _ask(ep, bus, bytes((0xD7, 0)) + struct.pack("<H", number))   # GET_DAQ_EVENT_INFO
        assert info[0] == OK and (info[2], info[4]) == (max_lists, cycle)
    assert {e[2]: e[4] for e in daq[10]["EVENT"]} == {0: 0, 1: 0xFF}     # no list on the 1 ms event
