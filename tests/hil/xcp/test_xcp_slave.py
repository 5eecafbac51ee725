"""The XCP slave against a real master (pyxcp over TCP on 127.0.0.1) and its A2L through a real
A2L parser (pya2ldb), in this process: both firmware builds behind one address map.

The expectations come from outside the slave: the controller's own attributes after its tick,
the generated constants (the flash image), the XCP 1.1 error codes the calibration design
names for each refusal (docs/xcp.md#calibration), and the A2L as the parser reads it.
"""

from __future__ import annotations

import re
import struct
import threading
from array import array

import pytest
from xcp_master import DaqCollector, DaqList, XcpResponseError, error_code, master

from firmware_py import constants as g
from firmware_py.controller import MODE_NAMES, Controller
from firmware_py.hal import HAL_OK, HAL_STALE
from hil.xcp import XcpEndpoint
from tools.cli import main as eha

ERR_OUT_OF_RANGE, ERR_WRITE_PROTECTED, ERR_ACCESS_DENIED = 0x22, 0x23, 0x24
ERR_PAGE_NOT_VALID, ERR_GENERIC = 0x26, 0x31
A2L_TYPES = {"UBYTE": ("B", 1), "SBYTE": ("b", 1), "UWORD": ("H", 2), "SWORD": ("h", 2), "ULONG": ("I", 4),
             "SLONG": ("i", 4), "FLOAT32_IEEE": ("f", 4)}


class BenchHal:
    """A HAL with a deterministic, healthy input per tick (every count inside its valid band,
    changing every tick so no stuck check fires)."""

    def __init__(self) -> None:
        self.k = 0

    def read_adc(self, counts) -> int:
        k = self.k
        self.k += 1
        for i, base in enumerate((2047, 2047, 2047, 2460, 2047)):
            counts[i] = base + (k * (i + 3)) % 17 - 8
        return HAL_OK

    def read_speed(self, speed) -> int:
        speed[0] = 2000
        return HAL_OK

    def read_mode(self, mode) -> int:
        return HAL_STALE   # no vehicle frame news: the start mode stands

    def write_digipot(self, code: int) -> None:
        pass

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        pass


def _controller(build: str):
    if build == "py":
        return Controller()
    import firmware_c

    return firmware_c.Controller()


@pytest.fixture(params=["py", "c"])
def build(request):
    if request.param == "c":
        request.getfixturevalue("c_library")
    return request.param


@pytest.fixture
def endpoint():
    ep = XcpEndpoint.serve("127.0.0.1", 0)
    yield ep
    ep.close()


def _tick(ep, ctl, hal, n: int, k0: int = 0) -> None:
    for k in range(k0, k0 + n):
        ep.slave.begin_tick()
        ctl.tick(hal)
        ep.slave.end_tick(k, k * 1000)


def _a2l(tmp_path, capfd):
    """`eha a2l --out` parsed by pya2ldb: (session, the parser's console output, the file's text)."""
    from pya2l import import_a2l

    path = tmp_path / "eha.a2l"
    assert eha(["a2l", "--out", str(path)]) == 0
    session = import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    return session, capfd.readouterr(), path.read_text()


def _size(datatype: str, dims) -> int:
    n = 1
    for d in dims:
        n *= d
    return n * A2L_TYPES[datatype][1]


def _fetch(x, address: int, size: int) -> bytes:
    x.setMta(address)
    out = b""
    while len(out) < size:
        n = min(252, size - len(out))
        out += x.upload(n)[:n]
    return out


def test_a2l_parses_and_every_address_uploads_what_the_a2l_says(tmp_path, capfd, endpoint, build):
    from pya2l import model
    from pya2l.api.validate import Level, Validator

    session, console, text = _a2l(tmp_path, capfd)
    assert "[error]" not in console.out + console.err, console
    errors = [d for d in Validator(session)() if d.type >= Level.ERROR]
    assert errors == []
    meas = {m.name: m for m in session.query(model.Measurement).all()}
    chars = {c.name: c for c in session.query(model.Characteristic).all()}
    assert len(meas) >= 8 and len(chars) >= 20
    kinds = {c.type for c in chars.values()}
    assert {"VALUE", "VAL_BLK", "MAP", "CUBOID"} <= kinds
    # the memory segment of the calibration data has its two pages (IF_DATA XCP SEGMENT / PAGE)
    seg = re.search(r"/begin SEGMENT 0 2 0 0 0(.*?)/end SEGMENT", text, re.S)
    assert seg and len(re.findall(r"/begin PAGE [01] ", seg.group(1))) == 2

    ctl = _controller(build)
    hal = BenchHal()
    endpoint.slave.attach(ctl, None)
    _tick(endpoint, ctl, hal, 50)
    est = array("f", ctl.estimate)
    expected_meas = {
        "AdcSprungAcc": ctl.adc_counts[0], "AdcUnsprungAcc": ctl.adc_counts[1], "AdcDeflection": ctl.adc_counts[2],
        "AdcSupercapV": ctl.adc_counts[3], "AdcGenCurrent": ctl.adc_counts[4], "VehicleSpeedRaw": 2000,
        "DigipotCode": ctl.digipot_code, "LoadResistance": ctl.digipot_code, "GateA": int(ctl.gate_a),
        "GateB": int(ctl.gate_b), "EmState": ctl.em_state, "FaultWord": ctl.fault, "SpeedBin": ctl.speed_bin,
        "ForceCmd": array("f", [ctl.force_cmd_n])[0], "EstDeflection": est[0], "EstSprungVel": est[1],
        "EstTyreDeflection": est[2], "EstUnsprungVel": est[3], "EstRoad": est[4], "AdcClipped": ctl.adc_clipped,
        "DriveMode": ctl.drive_mode, "ModeFading": int(ctl.mode_fading), "ModeRejects": ctl.mode_rejects,
        "TickIndex": 49,
    }
    with master(endpoint.server.port) as x:
        for name, m in meas.items():
            code, size = A2L_TYPES[m.datatype]
            raw = struct.unpack("<" + code, x.shortUpload(size, m.ecu_address.address))[0]
            if name in expected_meas:
                assert raw == expected_meas[name], name
            else:  # the session's link counters: no session attached here
                assert raw == 0, name
        assert ctl.fault == 0 and expected_meas["SpeedBin"] == 7  # healthy input at 20 m/s
        assert expected_meas["DriveMode"] == MODE_NAMES.index("balanced")   # the mode at start
        for name, c in chars.items():
            dims = list(c.matrix_dim.numbers) if c.matrix_dim is not None else [1]
            if c.type in ("MAP", "CUBOID"):
                dims = [a.maxAxisPoints for a in c.axis_descr]
            datatype = session.query(model.RecordLayout).filter_by(name=c.deposit).one().fnc_values.datatype
            size = _size(datatype, dims)
            data = _fetch(x, c.address, size)
            code = A2L_TYPES[datatype][0]
            got = struct.unpack(f"<{size // A2L_TYPES[datatype][1]}{code}", data)
            value = getattr(g, name)
            want = list(value) if isinstance(value, (tuple, list)) else [value]
            if code == "f":
                want = list(array("f", want))
            assert list(got) == want, name


def test_daq_on_both_events_with_timestamps(endpoint, build):
    ctl = _controller(build)
    hal = BenchHal()
    amap = endpoint.slave.amap
    fast = DaqList(name="fast", event_num=0, stim=False, enable_timestamps=True, priority=0, prescaler=1,
                   measurements=[("TickIndex", amap.address_of("TickIndex"), 0, "U32"),
                                 ("AdcSprungAcc", amap.address_of("AdcSprungAcc"), 0, "U16"),
                                 ("DigipotCode", amap.address_of("DigipotCode"), 0, "U8"),
                                 ("ForceCmd", amap.address_of("ForceCmd"), 0, "F32")])
    slow = DaqList(name="slow", event_num=1, stim=False, enable_timestamps=True, priority=0, prescaler=1,
                   measurements=[("TickIndex", amap.address_of("TickIndex"), 0, "U32"),
                                 ("EM_DISCHARGE_AT_V", amap.address_of("EM_DISCHARGE_AT_V"), 0, "F32")])
    col = DaqCollector([fast, slow])
    endpoint.slave.attach(ctl, None, lossless=True)
    seen = []

    with master(endpoint.server.port, policy=col):
        col.setup()
        col.start()
        for k in range(200):
            endpoint.slave.begin_tick()
            ctl.tick(hal)
            seen.append((k, ctl.adc_counts[0], ctl.digipot_code, array("f", [ctl.force_cmd_n])[0]))
            endpoint.slave.end_tick(k, k * 1000)
        assert col.wait(200, 10.0, daq_list=0) and col.wait(20, 10.0, daq_list=1)
        col.stop()
    heads = {i: [h[0] for h in d.headers] for i, d in enumerate((fast, slow))}
    rows0 = [dict(zip(heads[0], s[3])) | {"ts": s[2]} for s in col.samples if s[0] == 0]
    rows1 = [dict(zip(heads[1], s[3])) | {"ts": s[2]} for s in col.samples if s[0] == 1]
    assert [r["TickIndex"] for r in rows0] == list(range(200))
    # the slave's timestamps: 1 us units, the tick's start (k ms), as pyxcp scales them to ns
    assert [r["ts"] for r in rows0] == [k * 1_000_000 for k in range(200)]
    assert [(r["TickIndex"], r["AdcSprungAcc"], r["DigipotCode"], r["ForceCmd"]) for r in rows0] == seen
    assert [r["TickIndex"] for r in rows1] == list(range(0, 200, 10))
    assert all(r["EM_DISCHARGE_AT_V"] == 9.0 for r in rows1)
    assert endpoint.slave.xcp_stats.overruns == 0


def test_a_command_waits_for_the_tick_boundary(endpoint):
    ctl = Controller()
    endpoint.slave.attach(ctl, None)
    done = threading.Event()
    result = {}
    with master(endpoint.server.port) as x:
        endpoint.slave.begin_tick()   # a tick in progress
        try:
            def upload():
                result["v"] = x.shortUpload(4, endpoint.slave.amap.address_of("TickIndex"))
                done.set()

            t = threading.Thread(target=upload)
            t.start()
            assert not done.wait(0.3)  # no answer while the tick runs
        finally:
            endpoint.slave.end_tick(41, 41_000)
        assert done.wait(5.0)
        t.join(5.0)
    assert struct.unpack("<I", result["v"])[0] == 41


def _down(x, address: int, data: bytes) -> int:
    x.setMta(address)
    try:
        x.download(data)
    except XcpResponseError as exc:
        return error_code(exc)
    return 0


def _cal_value(ctl, amap, name: str) -> float:
    """The value the firmware's tick reads (its calibration page, either build)."""
    f = amap.field(name)
    return struct.unpack_from("<f", ctl.calibration_bytes(), f.offset)[0]


def test_refused_downloads_have_their_code_and_change_nothing(endpoint, build):
    ctl = _controller(build)
    endpoint.slave.attach(ctl, None)
    amap = endpoint.slave.amap
    dis = amap.address_of("EM_DISCHARGE_AT_V")
    f85 = struct.pack("<f", 8.5)
    reference = ctl.calibration_bytes()
    with master(endpoint.server.port) as x:
        before = _fetch(x, amap.by_name["calibration"].base, amap.by_name["calibration"].size)
        assert before == reference                                             # the segment is the structure
        assert _down(x, dis, f85) == ERR_WRITE_PROTECTED                      # the reference page
        x.setCalPage(0x02, 0, 1)                                               # the master on the working page
        assert x.getCalPage(0x02, 0) == 1
        assert _down(x, amap.address_of("DigipotCode"), b"\x00") == ERR_WRITE_PROTECTED  # a measurement
        assert _down(x, 0x0100_0000, f85) == ERR_ACCESS_DENIED                # outside the map
        with pytest.raises(XcpResponseError) as exc:
            x.copyCalPage(0, 1, 0, 0)                                          # flash is never written
        assert error_code(exc.value) == ERR_WRITE_PROTECTED
        with pytest.raises(XcpResponseError) as exc:
            x.setCalPage(0x01, 0, 2)                                           # no such page
        assert error_code(exc.value) == ERR_PAGE_NOT_VALID
        assert x.identifier(0x81).startswith("ERR_PAGE_NOT_VALID")
        for page in (0, 1):
            x.setCalPage(0x02, 0, page)
            assert _fetch(x, amap.by_name["calibration"].base, amap.by_name["calibration"].size) == before
        assert x.getCalPage(0x01, 0) == 0
    assert endpoint.slave.pages.writes == 0
    assert ctl.calibration_bytes() == reference


class BankHal(BenchHal):
    """BenchHal with the supercap bank held near `volts` (its count dithered by a few LSB)."""

    def __init__(self, volts: float) -> None:
        super().__init__()
        self.sc = round(volts / g.ADC_UNIT_PER_COUNT[3] + g.ADC_ZERO_COUNT[3])

    def read_adc(self, counts) -> int:
        super().read_adc(counts)
        counts[3] = self.sc + self.k % 5 - 2
        return HAL_OK


def test_download_of_the_discharge_threshold_moves_the_energy_manager(endpoint, build):
    """9 V -> 8.5 V with the bank at 8.7 V: from the next tick the energy manager compares with
    8.5 V; B switches on after the debounce and the dead time; back on the reference page the
    firmware compares with 9 V again. Refused writes change nothing."""
    from firmware_py.controller import EM_CHARGE, EM_DISCHARGE

    ctl = _controller(build)
    ep = endpoint
    ep.slave.attach(ctl, None)
    amap = ep.slave.amap
    hal = BankHal(8.7)
    dis, charge = amap.address_of("EM_DISCHARGE_AT_V"), amap.address_of("EM_CHARGE_AT_V")
    k = 0

    def run(n: int) -> list[tuple[int, int, int]]:
        nonlocal k
        out = []
        for _ in range(n):
            ep.slave.begin_tick()
            ctl.tick(hal)
            ep.slave.end_tick(k, k * 1000)
            out.append((ctl.em_state, int(ctl.gate_a), int(ctl.gate_b)))
            k += 1
        return out

    with master(ep.server.port) as x:
        start = run(30)
        assert start[-1] == (EM_CHARGE, 1, 0) and ctl.fault == 0       # 8.7 V < 9 V: charging
        x.setCalPage(0x03, 0, 1)                                          # master and firmware on the working page
        assert x.getCalPage(0x01, 0) == 1 and x.getCalPage(0x02, 0) == 1
        assert run(20)[-1] == (EM_CHARGE, 1, 0)                           # the working page is the reference's copy
        # refused: out of its limits (above the bank's rating), and a set with discharge below charge
        assert _down(x, dis, struct.pack("<f", g.EM_OV_HARD_V + 0.5)) == ERR_OUT_OF_RANGE
        assert _down(x, dis, struct.pack("<f", g.EM_CHARGE_AT_V - 0.5)) == ERR_GENERIC
        assert "EM_CHARGE_AT_V < EM_DISCHARGE_AT_V < EM_OV_CUT_V" in x.identifier(0x81)
        assert _cal_value(ctl, amap, "EM_DISCHARGE_AT_V") == 9.0 and ep.slave.pages.writes == 0
        assert run(20)[-1] == (EM_CHARGE, 1, 0)
        # accepted: the firmware reads 8.5 V from the next tick on
        assert _down(x, dis, struct.pack("<f", 8.5)) == 0
        assert _cal_value(ctl, amap, "EM_DISCHARGE_AT_V") == 8.5
        after = run(12)
        # the design (docs/firmware.md, energy manager): the threshold held for the debounce
        # ticks, the last of them already both off, then both off for the dead time in all;
        # B on the tick after
        debounce, dead = g.EM_DEBOUNCE_TICKS, g.EM_DEAD_TICKS
        first_b = next(i for i, (_s, _a, b) in enumerate(after) if b)
        assert first_b == debounce - 1 + dead
        assert [a for _s, a, _b in after[:debounce - 1]] == [1] * (debounce - 1)       # still charging
        assert after[debounce - 1:first_b] == [(after[debounce - 1][0], 0, 0)] * dead  # the dead time
        assert all(s == EM_DISCHARGE and (a, b) == (0, 1) for s, a, b in after[first_b:])
        # back to the reference page: 9 V again (a cold start at 8.7 V charges and stays there)
        x.setCalPage(0x01, 0, 0)
        assert _cal_value(ctl, amap, "EM_DISCHARGE_AT_V") == 9.0
        ctl.reset()
        assert run(40)[-1] == (EM_CHARGE, 1, 0)
        # the working page keeps 8.5 V for the master; COPY_CAL_PAGE puts the reference back
        x.setCalPage(0x02, 0, 1)
        assert struct.unpack("<f", x.shortUpload(4, dis))[0] == 8.5
        x.copyCalPage(0, 0, 0, 1)
        assert struct.unpack("<f", x.shortUpload(4, dis))[0] == 9.0
        # the over-voltage cut stays above its recovery voltage
        assert _down(x, amap.address_of("EM_OV_CUT_V"), struct.pack("<f", g.EM_OV_RECOVER_V)) == ERR_GENERIC
        assert _down(x, charge, b"\x00\x00") == ERR_ACCESS_DENIED                # half a float
    assert ctl.fault == 0


def test_identification(endpoint, tmp_path):
    import hashlib

    path = tmp_path / "eha.a2l"
    assert eha(["a2l", "--out", str(path)]) == 0
    with master(endpoint.server.port) as x:
        assert x.identifier(1) == path.stem
        assert x.identifier(0x80) == hashlib.sha256(path.read_bytes()).hexdigest()
        epk = re.search(r'EPK "([^"]+)"\s+ADDR_EPK 0x([0-9A-F]+)', path.read_text())
        got = _fetch(x, int(epk.group(2), 16), len(epk.group(1)))
        assert got.decode() == epk.group(1)
        assert g.CALIBRATION_HASH in epk.group(1)


def test_the_a2l_if_data_is_what_the_slave_answers(tmp_path, capfd, endpoint):
    """The IF_DATA XCP, read through the file's own A2ML by pya2ldb's IF_DATA parser, against
    CONNECT, GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO and GET_DAQ_EVENT_INFO."""
    from pya2l import import_a2l, model
    from pya2l.aml.ifdata_parser import IfDataParser

    path = tmp_path / "eha.a2l"
    assert eha(["a2l", "--out", str(path), "--xcp", f"127.0.0.1:{endpoint.server.port}"]) == 0
    session = import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    parser = IfDataParser(session)
    blocks = [parser.parse(r.raw)["XCP"][0] for r in session.query(model.IfData).all()]
    top = next(b for b in blocks if "PROTOCOL_LAYER" in b)
    seg = next(b for b in blocks if "SEGMENT" in b)["SEGMENT"]
    assert "[error]" not in "".join(capfd.readouterr())
    pl, daq = top["PROTOCOL_LAYER"], top["DAQ"]
    assert top["XCP_ON_TCP_IP"][1:] == [endpoint.server.port, {"ADDRESS": "127.0.0.1"}]
    on_can = top["XCP_ON_CAN"][1]
    assert {k: on_can[k] for k in ("CAN_ID_MASTER", "CAN_ID_SLAVE", "BAUDRATE", "MAX_DLC_REQUIRED")} == {
        "CAN_ID_MASTER": 0x7F0, "CAN_ID_SLAVE": 0x7F1, "BAUDRATE": 1_000_000, "MAX_DLC_REQUIRED": True}
    # the transport's own protocol layer and DAQ (tests/hil/xcp/test_xcp_can.py checks them on CAN)
    assert set(on_can) == {"CAN_ID_MASTER", "CAN_ID_SLAVE", "BAUDRATE", "MAX_DLC_REQUIRED", "PROTOCOL_LAYER", "DAQ"}
    # the calibration segment: page 0 never written by the master, page 1 writable
    assert [(pg[0], pg[3]) for pg in seg[5]["PAGE"]] == [(0, "XCP_WRITE_ACCESS_NOT_ALLOWED"),
                                                         (1, "XCP_WRITE_ACCESS_DONT_CARE")]
    with master(endpoint.server.port) as x:
        props = x.slaveProperties
        assert (pl[8], pl[9]) == (props.maxCto, props.maxDto)
        assert pl[10] == "BYTE_ORDER_MSB_LAST" and props.byteOrder == "INTEL"
        info = x.getDaqInfo()
        assert daq[0] == info["processor"]["properties"]["configType"] == "DYNAMIC"
        assert (daq[1], daq[2]) == (x.getDaqProcessorInfo().maxDaq, x.getDaqProcessorInfo().maxEventChannel)
        assert daq[8] == info["resolution"]["maxOdtEntrySizeDaq"]
        ts = daq[10]["TIMESTAMP_SUPPORTED"]
        mode = info["resolution"]["timestampMode"]
        assert (ts[0], ts[1], ts[2]) == (info["resolution"]["timestampTicks"], "SIZE_DWORD", "UNIT_1US")
        assert (mode["size"], mode["unit"]) == ("S4", "DAQ_TIMESTAMP_UNIT_1US")
        events = daq[10]["EVENT"]
        assert len(events) == daq[2] == 2
        for name, _short, number, kind, _max, cycle, unit, priority in events:
            ev = x.getDaqEventInfo(number)
            assert x.upload(ev.eventChannelNameLength).decode() == name  # the MTA: the event's name
            assert (ev.eventChannelTimeCycle, ev.eventChannelPriority, kind) == (cycle, priority, "DAQ")
            assert unit == 6 and ev.eventChannelTimeUnit == "EVENT_CHANNEL_TIME_UNIT_1MS"


def test_the_target_image_runs_its_reference_page_only(endpoint, pil_image):
    """The Cortex-M4F image on the emulator has the structure in its RAM, but the host link does
    not write it: while it is attached, the firmware cannot be put on the working page and
    every DOWNLOAD is refused."""
    from hil.controller import pil

    target = pil.PilTarget(pil_image)
    try:
        ctl = pil.PilController(policy=0, target=target)
        endpoint.slave.attach(ctl, None)
        amap = endpoint.slave.amap
        with master(endpoint.server.port) as x:
            x.setCalPage(0x02, 0, 1)
            assert _down(x, amap.address_of("EM_DISCHARGE_AT_V"), struct.pack("<f", 8.5)) == ERR_WRITE_PROTECTED
            with pytest.raises(XcpResponseError) as exc:
                x.setCalPage(0x01, 0, 1)
            assert error_code(exc.value) == ERR_PAGE_NOT_VALID
            assert x.getCalPage(0x01, 0) == 0
        assert endpoint.slave.pages.writes == 0
    finally:
        target.close()
