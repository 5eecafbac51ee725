"""The drive mode over the wire: the plant process plays the vehicle (EHA_VEHICLE, its own E2E
data ID, every 100 ms), the firmware in this process switches its regulator table on it and
echoes the mode in EHA_STATUS; a vehicle frame that names no mode, and no vehicle frame at all,
are counted and the mode kept, never a fault (docs/wire.md, docs/firmware.md#drive-modes)."""

from __future__ import annotations

from array import array

from firmware_py.controller import MODE_BALANCED, MODE_HARVEST, Controller
from firmware_py.hal import HAL_ERROR, HAL_OK
from hil.controller.replay import replay
from hil.controller.session import LockstepSession
from hil.transport import TransportConfig, open_transport
from hil.wire.codec import FrameCodec
from hil.wire.log import FrameLog, read_log

CODEC = FrameCodec()
FADE_TICKS = 100            # docs/firmware.md#drive-modes
VEHICLE_CYCLE = 100         # EHA_VEHICLE's GenMsgCycleTime in hil/eha.dbc (docs/wire.md)
VEHICLE_TIMEOUT = 3 * VEHICLE_CYCLE   # stale after three cycles (docs/wire.md)


class Recording(Controller):
    """The firmware, with what its HAL read and what it put out recorded per tick."""

    def __init__(self) -> None:
        self.inputs: list[tuple] = []
        self.forces: list[float] = []
        super().__init__()

    def tick(self, hal) -> int:
        outer = self

        class Rec:
            def read_adc(self, counts):
                self.adc = hal.read_adc(counts)
                self.counts = tuple(counts)
                return self.adc

            def read_speed(self, speed):
                self.sst = hal.read_speed(speed)
                self.speed = speed[0]
                return self.sst

            def read_mode(self, mode):
                self.mst = hal.read_mode(mode)
                self.mode = mode[0]
                return self.mst

            def write_digipot(self, code):
                hal.write_digipot(code)

            def set_gates(self, a, b):
                hal.set_gates(a, b)

        r = Rec()
        fault = super().tick(r)
        outer.inputs.append((r.adc, r.counts, r.sst, r.speed, r.mst, r.mode))
        outer.forces.append(self.force_cmd_n)
        return fault


def _session(plants, tmp_path, tag, ticks, drive_mode, seed=3):
    proc = plants("--transport", "slcan", "--port", "0", "--seed", str(seed), "--duration", "5",
                  "--drive-mode", drive_mode)
    link = open_transport(TransportConfig(kind="slcan", channel=proc.channel_for("slcan")))
    log = FrameLog(tmp_path / f"{tag}-ctrl.blf")
    ctl = Recording()
    session = LockstepSession(link, ctl, log=log)
    try:
        session.start(seed=seed)
        session.run(ticks)
        session.stop()
    finally:
        link.close()
        log.close()
    assert proc.stop(10.0) == 0
    return session, ctl, proc, log.path


def _statuses(path) -> dict[int, dict]:
    sid = CODEC.spec("EHA_STATUS").frame_id
    out = {}
    for f in read_log(path):
        if not f.is_rx and f.arbitration_id == sid:
            s = CODEC.decode(f, scaling=False).signals
            out[s["StatusTickIndex"]] = s
    return out


def _replay(inputs, mode: int | None) -> list[float]:
    """The recorded inputs through a fresh firmware; `mode`: the vehicle frame replaced by one
    that always asks for this mode (None: as recorded)."""
    c = Controller()
    out = []
    for k, (adc, counts, sst, speed, mst, mv) in enumerate(inputs):
        if mode is not None:
            mst, mv = (HAL_OK, mode) if k % VEHICLE_CYCLE == 0 else (1, 0)
        c.step(adc, array("H", counts), sst, speed, mst, mv)
        out.append(c.force_cmd_n)
    return out


def test_the_vehicle_frame_switches_the_mode_the_status_echoes_it_and_the_table_changes(plants, tmp_path):
    ticks, at = 900, 500
    session, ctl, proc, log = _session(plants, tmp_path, "sw", ticks, f"balanced,harvest@{at}")
    rec = session.record()["metrics"]["drive_mode"]
    assert rec["switches"] == [{"tick": at, "mode": MODE_HARVEST, "from": MODE_BALANCED}]
    assert rec["active"] == "harvest" and rec["rejected_ticks"] == 0 and rec["played_by"] == "peer"
    # plant steps 0..ticks (the last answers the last command), one frame every VEHICLE_CYCLE
    assert rec["vehicle_frames"] == ticks // VEHICLE_CYCLE + 1 == proc.summary["vehicle_frames"]
    assert rec["vehicle_counter_errors"] == 0 and proc.summary["e2e_errors"] == 0
    st = _statuses(log)
    assert sorted(st) == list(range(0, ticks, 10))
    for k, s in st.items():
        assert s["ActiveMode"] == (MODE_HARVEST if k >= at else MODE_BALANCED), k
        assert s["ModeFading"] == (1 if at <= k < at + FADE_TICKS - 1 else 0), k
        assert s["FaultCode"] == 0
    # the table in use: after the fade the run's force is, to the bit, what the harvest table
    # gives on the same inputs, and before the switch what the balanced one gives
    harvest, balanced = _replay(ctl.inputs, MODE_HARVEST), _replay(ctl.inputs, MODE_BALANCED)
    assert ctl.forces == _replay(ctl.inputs, None)
    assert ctl.forces[:at] == balanced[:at]
    assert ctl.forces[at + FADE_TICKS:] == harvest[at + FADE_TICKS:]
    assert harvest[at + FADE_TICKS:] != balanced[at + FADE_TICKS:]
    # the log alone replays the run, the switch included, with no difference
    res = replay(read_log(log))
    assert res.commands == ticks and res.differences == 0, res.to_dict()


def test_an_invalid_and_then_a_missing_vehicle_frame_are_counted_and_the_mode_kept(plants, tmp_path):
    ticks = 1000
    # harvest, then three frames whose DriveMode 9 names no mode (300, 400, 500), then none at all
    session, ctl, proc, _ = _session(plants, tmp_path, "bad", ticks, "harvest,9@300,none@600")
    rec = session.record()["metrics"]["drive_mode"]
    assert rec["active"] == "harvest" and [s["mode"] for s in rec["switches"]] == [MODE_HARVEST]
    # the last vehicle frame (step 500, E2E-valid) keeps the input fresh for VEHICLE_TIMEOUT ticks
    lost = ticks - (500 + VEHICLE_TIMEOUT) - 1
    assert rec["rejected_ticks"] == ctl.mode_rejects == 3 + lost
    assert [i[4] for i in ctl.inputs].count(HAL_ERROR) == lost
    assert proc.summary["vehicle_frames"] == 6
    assert not any(e.fault for e in session.fault_events) and ctl.fault == 0   # never a fault
    assert session.metrics()["reply_timeouts"] == 0


def test_a_session_that_plays_the_vehicle_sends_the_frame_and_reads_its_own(plants, tmp_path):
    """On a bench the rig sends no vehicle frame: the rig's caller plays the vehicle
    (`eha rig --drive-mode`), its own EHA_VEHICLE read back as a CAN controller receives what it
    sent; a vehicle frame of the peer's is counted and not used."""
    ticks = 450
    proc = plants("--transport", "slcan", "--port", "0", "--seed", "2", "--duration", "5", "--drive-mode", "comfort")
    link = open_transport(TransportConfig(kind="slcan", channel=proc.channel_for("slcan")))
    log = FrameLog(tmp_path / "veh-ctrl.blf")
    ctl = Controller()
    session = LockstepSession(link, ctl, log=log, vehicle_mode=MODE_HARVEST)
    try:
        session.start(seed=2)
        session.run(ticks)
        session.stop()
    finally:
        link.close()
        log.close()
    assert proc.stop(10.0) == 0
    rec = session.record()["metrics"]["drive_mode"]
    assert rec["played_by"] == "controller" and rec["switches"] == [{"tick": 0, "mode": MODE_HARVEST,
                                                                      "from": MODE_BALANCED}]
    assert rec["rejected_ticks"] == 0 and rec["peer_vehicle_frames_unused"] == proc.summary["vehicle_frames"] == 5
    vid = CODEC.spec("EHA_VEHICLE").frame_id
    sent = [CODEC.decode(f, scaling=False).signals["DriveMode"] for f in read_log(log.path)
            if not f.is_rx and f.arbitration_id == vid]
    assert sent == [MODE_HARVEST] * (1 + ticks // VEHICLE_CYCLE)   # one before the start, then every cycle
    assert proc.summary["e2e_errors"] == 0                          # the plant checked them and let them be
    res = replay(read_log(log.path))                                # its own frames replay the run
    assert res.commands == ticks and res.differences == 0, res.to_dict()
