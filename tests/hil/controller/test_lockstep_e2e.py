"""End to end: the plant process spawned as a real subprocess, the firmware in this process,
a lockstep session between them over the SLCAN socket (python-can slcan bus) and over serial."""

from __future__ import annotations

import hashlib
import os
import signal
import struct

import can
import cantools
import pytest
from lockstep_runs import run_lockstep

from firmware_py.controller import FAULT_ADC_STALE, FAULT_SPEED_STALE, Controller
from hil.controller.session import LockstepSession, firmware_build_id
from hil.controller.spawn import PlantProcess
from hil.transport import CanTransport, SerialTransport
from hil.wire.codec import DBC_PATH, FrameCodec
from hil.wire.log import read_log, write_session_record

CODEC = FrameCodec()


def _run_session(plants, tmp_path, tag, *, seed, ticks, transport="slcan", extra=()):
    return run_lockstep(plants, tmp_path, tag, seed=seed, ticks=ticks, transport=transport,
                        plant_args=("--duration", "5", *extra))


def test_lockstep_over_slcan_runs_end_to_end(plants, tmp_path):
    ticks = 600
    session, proc, ctrl_log, plant_log = _run_session(plants, tmp_path, "a", seed=7, ticks=ticks)
    m = session.metrics()
    assert m["ticks"] == ticks and m["reply_timeouts"] == 0 and m["e2e_errors"] == 0 and m["frame_errors"] == 0
    s = proc.summary
    assert s["reason"] == "stop_frame" and s["steps"] == ticks
    assert s["e2e_errors"] == 0 and s["missed_commands"] == 0 and s["link_errors"] == {}
    # the wire kept the firmware's inputs fresh: no stale fault at any tick
    for ev in session.fault_events:
        assert not ev.fault & (FAULT_ADC_STALE | FAULT_SPEED_STALE), ev
    # both logs hold every frame: controller sent ticks CMD, plant answered ticks + 1 SENSOR_A
    ctrl = read_log(ctrl_log)
    assert len(ctrl) == m["frames_logged"] == m["frames_tx"] + m["frames_rx"]
    ids = [f.arbitration_id for f in ctrl]
    frame_id = {name: CODEC.spec(name).frame_id for name in ("EHA_CMD", "EHA_SENSOR_A", "EHA_SENSOR_B")}
    assert ids.count(frame_id["EHA_CMD"]) == ticks and ids.count(frame_id["EHA_SENSOR_A"]) == ticks + 1
    assert ids.count(frame_id["EHA_SENSOR_B"]) == ticks // CODEC.spec("EHA_SENSOR_B").cycle_time_ms + 1
    assert len(read_log(plant_log)) == len(ctrl)
    rec = tmp_path / "a-session.json"
    write_session_record(rec, {**session.record(), "plant": s})
    assert rec.read_text().count('"lockstep_realtime_factor"') == 1


def _frames(path):
    # everything but the wall-clock timestamp
    return [(f.arbitration_id, f.is_rx, f.dlc, bytes(f.data)) for f in read_log(path)]


def frames_sha256(frames) -> str:
    h = hashlib.sha256()
    for arb, is_rx, dlc, data in frames:
        h.update(struct.pack("<I?B", arb, is_rx, dlc) + data)
    return h.hexdigest()


# The controller's log of seed 11, 300 ticks, as recorded: a change of the physics, the
# firmware, the frame layout or the session that moves one bit of one frame changes it.
# Regenerate only on purpose, and say in the commit which change moved it. The HIL_HELLO
# exchange moved it: without its two frames the log hashes to the value it had before,
# SEED11_LOG_WITHOUT_HELLO_SHA256. The design file's hash, which HIL_HELLO carries, moved it again
# when firmware.toml gained the regulator's design inputs (the frames without HELLO did not move).
# The clipped-reading measurement chain (sensor ranges inside the valid band, the end stops, the
# firmware that rides a clip, EHA_STATUS.AdcClipped) moved both, and so did the shipped table
# becoming the tuning study's balanced design on the inertia model (docs/tuning.md). The drive
# modes moved both: the plant's EHA_VEHICLE frame every 100 steps, EHA_STATUS's ActiveMode and
# ModeFading, and the design file's hash (mode_fade_ticks). The DBC's XCP on CAN identifiers (its
# network attributes XcpCanIdMaster, XcpCanIdSlave) moved the DBC hash HIL_HELLO carries, and the
# calibration structure the firmware build id it carries (it hashes the firmware's sources,
# calibration.py among them): both moved the HELLO frame only, as does any edit of those sources.
SEED11_LOG_SHA256 = "7b0e0c39a5ee0e0c5141869f59bb6306d19cde52db79a2f95b4f474fa32ea6de"
SEED11_LOG_WITHOUT_HELLO_SHA256 = "12998620c3176178443646e54116d75046963216f8cf1952fb818bd6430d0a5d"
HELLO_IDS = (CODEC.spec("HIL_HELLO").frame_id, CODEC.spec("HIL_HELLO_ACK").frame_id)


def test_same_seed_gives_bit_identical_logs(plants, tmp_path):
    _, _, a, pa = _run_session(plants, tmp_path, "s1", seed=11, ticks=300)
    assert frames_sha256(_frames(a)) == SEED11_LOG_SHA256
    assert frames_sha256([f for f in _frames(a) if f[0] not in HELLO_IDS]) == SEED11_LOG_WITHOUT_HELLO_SHA256
    _, _, b, pb = _run_session(plants, tmp_path, "s2", seed=11, ticks=300)
    _, _, c, _ = _run_session(plants, tmp_path, "s3", seed=12, ticks=300)
    fa, fb = _frames(a), _frames(b)
    assert len(fa) > 600 and fa == fb
    assert _frames(pa) == _frames(pb)
    assert _frames(c) != fa  # the seed reaches road and sensor noise


def test_blf_reads_back_and_every_frame_decodes_with_cantools(plants, tmp_path):
    _, _, ctrl_log, _ = _run_session(plants, tmp_path, "d", seed=3, ticks=200)
    db = cantools.database.load_file(str(DBC_PATH))
    reader = can.BLFReader(str(ctrl_log))
    names = {}
    try:
        for frame in reader:
            decoded = db.decode_message(frame.arbitration_id, bytes(frame.data))
            name = db.get_message_by_frame_id(frame.arbitration_id).name
            assert f"{name}_Counter" in decoded
            CODEC.check_frame(frame)  # and the E2E CRC of every logged frame holds
            names[(name, frame.is_rx)] = names.get((name, frame.is_rx), 0) + 1
    finally:
        reader.stop()
    assert names[("EHA_CMD", False)] == 200 and names[("EHA_SENSOR_A", True)] == 201
    for name in ("EHA_STATUS", "EHA_ESTIMATE"):  # sent on the ticks that are multiples of their cycle
        assert names[(name, False)] == 200 // CODEC.spec(name).cycle_time_ms, name
    assert names[("HIL_CTRL", False)] == 3 and names[("HIL_ACK", True)] == 3


@pytest.mark.parametrize("extra", [(), ("--pty",)], ids=["socket", "pty"])
def test_lockstep_over_serial(plants, tmp_path, extra):
    session, proc, _, _ = _run_session(plants, tmp_path, "ser", seed=5, ticks=200, transport="serial", extra=extra)
    assert session.metrics()["reply_timeouts"] == 0 and proc.summary["steps"] == 200


def test_lockstep_over_socketcand(plants, tmp_path):
    session, proc, ctrl_log, _ = _run_session(plants, tmp_path, "scd", seed=5, ticks=200, transport="socketcand")
    assert session.metrics()["reply_timeouts"] == 0 and proc.summary["steps"] == 200
    assert proc.summary["link_errors"] == {}
    assert sum(f.arbitration_id == 0x110 for f in read_log(ctrl_log)) == 201


def test_peer_disconnect_and_sigterm_stop_cleanly(plants, tmp_path):
    proc = plants("--transport", "slcan", "--port", "0", "--duration", "5", "--log", str(tmp_path / "p.blf"))
    link = CanTransport("slcan", proc.url, 1_000_000)
    session = LockstepSession(link, Controller())
    session.start(seed=1)
    session.run(20)
    link.close()  # no stop frame: the plant sees the socket close
    assert proc.stop(10.0) == 0 and proc.summary["reason"] == "peer_disconnected"
    assert proc.summary["steps"] == 20
    assert len(read_log(tmp_path / "p.blf")) > 40

    # SIGINT, SIGTERM, SIGHUP: the plant ends at its next step, closes its log, says why in its
    # STOPPED summary and exits 128 + N, the shell's convention, with no traceback
    for sig, reason in ((signal.SIGTERM, "sigterm"), (signal.SIGINT, "sigint"), (signal.SIGHUP, "sighup")):
        log = tmp_path / f"q-{reason}.blf"
        proc = plants("--transport", "serial", "--port", "0", "--duration", "5", "--log", str(log))
        link = SerialTransport(proc.url)
        session = LockstepSession(link, Controller())
        session.start(seed=1)
        session.run(10)
        os.kill(proc.pid, sig)
        assert proc.stop(10.0) == 128 + sig and proc.summary["reason"] == reason
        assert "Traceback" not in proc.stderr_text()
        link.close()
        assert len(read_log(log)) >= 20


def test_bad_flags_exit_2_with_one_line(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--road", "Q"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and "Q" in r.stderr


def test_run_lockstep_writes_log_record_and_truth(tmp_path):
    import csv
    import json

    from hil.controller.runner import LockstepRun, run_lockstep

    out = run_lockstep(LockstepRun(out_dir=str(tmp_path / "run"), ticks=250, seed=4, transport="serial"))
    rec = json.loads(out.record_path.read_text())
    assert rec["schema"] == "eha-hil-session" and rec["params_hash"] and rec["versions"]["python-can"]
    assert rec["metrics"]["ticks"] == 250 and rec["plant"]["steps"] == 250
    assert rec["configuration"]["transport_config"]["kind"] == "serial"
    from firmware_py import constants

    assert rec["firmware"] == {"build": "py", "build_id": firmware_build_id(), "params_hash": constants.PARAM_HASH,
                               "calibration_hash": constants.CALIBRATION_HASH, "design_hash": constants.DESIGN_HASH}
    assert 0 < rec["bus_load_pct"] <= 40
    rows = list(csv.DictReader(out.truth_path.open()))
    assert [int(r["step"]) for r in rows] == list(range(251))
    # the digipot code the plant applied is the one the controller logged in EHA_CMD
    cmds = [CODEC.decode(f).signals["DigipotCode"] for f in read_log(out.log_path) if f.arbitration_id == 0x100]
    assert [int(r["digipot_code"]) for r in rows[1:]] == cmds


def test_spawn_reports_a_plant_that_exits_at_once():
    from hil.controller.spawn import PlantProcessError
    with pytest.raises(PlantProcessError, match="exited \\(2\\)"):
        PlantProcess(["--transport", "slcan", "--road", "Q"])
