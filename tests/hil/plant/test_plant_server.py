"""The plant process against scripted clients: bad bytes on the link are counted and reported
in its STOPPED line, never fatal, and every well-formed frame stays in its log; real-time mode
keeps streaming when commands stop."""

from __future__ import annotations

import socket

import can
import pytest

from hil.plant.server import DEFAULT_SUBSTEPS
from hil.transport import SerialTransport, cobs_decode, cobs_encode, serial_encode
from hil.wire.codec import FrameCodec
from hil.wire.e2e import AliveCounters
from hil.wire.log import read_log

CODEC = FrameCodec()
TIMEOUT = 10.0


def _slcan(msg: can.Message) -> bytes:
    return b"t%03X%d%s\r" % (msg.arbitration_id, msg.dlc, msg.data.hex().upper().encode())


def _script():
    ctr = AliveCounters()

    def ctrl(command, seed=0):
        return CODEC.encode("HIL_CTRL", {"Command": command, "Mode": 0, "Seed": seed}, ctr.next("HIL_CTRL"))

    def cmd(k):
        return CODEC.encode("EHA_CMD", {"DigipotCode": 40, "GateA": 1, "GateB": 0, "EmState": 1, "TickIndex": k},
                            ctr.next("EHA_CMD"))

    return ctrl, cmd


def _drain(sock: socket.socket) -> bytes:
    out = b""
    sock.settimeout(TIMEOUT)
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            return out
        out += chunk


def test_slcan_garbage_is_counted_and_the_run_goes_on(plants, tmp_path):
    log = tmp_path / "plant.blf"
    proc = plants("--transport", "slcan", "--port", "0", "--duration", "2", "--log", str(log))
    ctrl, cmd = _script()
    bad_crc = cmd(1)
    bad_crc.data[3] ^= 0x10
    garbage = [b"tZZZ8" + b"00" * 8 + b"\r", b"t1003AB\r", b"hello\r", b"q" * 80 + b"\r"]
    with socket.create_connection(("127.0.0.1", proc.port), timeout=TIMEOUT) as sock:
        sock.sendall(b"C\rS8\r\rO\r" + _slcan(ctrl(1, 99)) + _slcan(ctrl(2)) + _slcan(cmd(0)) + b"".join(garbage)
                     + _slcan(bad_crc) + b"".join(_slcan(cmd(k)) for k in range(2, 6)) + _slcan(ctrl(3)))
        replies = _drain(sock)
    assert proc.stop(TIMEOUT) == 0
    s = proc.summary
    assert s["reason"] == "stop_frame"
    assert s["substeps"] == DEFAULT_SUBSTEPS  # the plant's RK4 substeps are in the record
    assert s["link_errors"] == {"slcan_malformed": len(garbage)}
    assert s["e2e_errors"] == 1 and s["steps"] == 6  # the bad-CRC command still closed its period
    assert replies.count(b"\a") == len(garbage)
    sensor_lines = [ln for ln in replies.split(b"\r") if ln.startswith(b"t110")]
    assert len(sensor_lines) == 7  # step 0 .. 6
    frames = read_log(log)
    assert sum(f.is_rx for f in frames) == 2 + 6 + 1  # every well-formed frame received is logged
    assert sum(not f.is_rx for f in frames) == s["frames_tx"]


def test_serial_truncated_and_bad_crc16_are_counted(plants):
    proc = plants("--transport", "serial", "--port", "0", "--duration", "2")
    ctrl, cmd = _script()
    first = serial_encode(cmd(0))
    good = serial_encode(cmd(1))
    truncated = good[:5] + b"\x00"
    body = cobs_decode(good[:-1])
    bad_crc16 = cobs_encode(body[:-1] + bytes([body[-1] ^ 0xFF])) + b"\x00"
    with socket.create_connection(("127.0.0.1", proc.port), timeout=TIMEOUT) as sock:
        sock.sendall(serial_encode(ctrl(2)) + first + truncated + bad_crc16 + good
                     + serial_encode(ctrl(3)))
        _drain(sock)
    assert proc.stop(TIMEOUT) == 0
    s = proc.summary
    assert s["reason"] == "stop_frame" and s["steps"] == 2
    assert s["link_errors"].get("serial_truncated", 0) + s["link_errors"].get("serial_cobs", 0) == 1
    assert s["link_errors"]["serial_crc16"] == 1 and s["e2e_errors"] == 0


def test_realtime_plant_keeps_sending_when_commands_stop(plants):
    proc = plants("--transport", "serial", "--port", "0", "--mode", "realtime", "--duration", "5")
    ctr = AliveCounters()
    link = SerialTransport(proc.url)
    try:
        link.send(CODEC.encode("HIL_CTRL", {"Command": 2, "Mode": 1, "Seed": 0}, ctr.next("HIL_CTRL")))
        steps = []
        while len(steps) < 30:  # no command is ever sent: the plant runs on its own clock
            msg = link.recv(TIMEOUT)
            assert msg is not None
            frame = CODEC.decode(msg, scaling=False)
            if frame.name == "EHA_SENSOR_B":
                steps.append(frame.signals["PlantStep"])
        assert steps == list(range(0, 300, 10))
    finally:
        link.close()
    assert proc.stop(TIMEOUT) == 0 and proc.summary["reason"] == "peer_disconnected"
    late = proc.summary["step_lateness_us"]  # its own clock's record: how late each step started
    assert set(late) == {"p50", "p99", "max"} and 0 <= late["p50"] <= late["p99"] <= late["max"]
    assert proc.summary["steps"] >= 290


@pytest.mark.parametrize("mode_flags", [[], ["--mode", "bench"]])
def test_a_port_in_use_is_exit_2_naming_the_address(mode_flags):
    import subprocess
    import sys

    from hil.transport import listen_loopback

    taken = listen_loopback(0)  # no SO_REUSEPORT: a second bind on this port fails
    try:
        port = str(taken.getsockname()[1])
        r = subprocess.run([sys.executable, "-m", "hil.plant_server", *mode_flags, "--transport", "slcan",
                            "--port", port], capture_output=True, text=True, timeout=60)
    finally:
        taken.close()
    assert r.returncode == 2 and r.stdout == ""
    assert f"cannot bind 127.0.0.1:{port}" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("where", [["--port", "0"], ["--pty"]])
def test_no_client_within_the_accept_timeout_is_exit_1_with_its_stopped_line(where):
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", *where,
                        "--accept-timeout", "0.3"], capture_output=True, text=True, timeout=60)
    lines = r.stdout.splitlines()
    assert r.returncode == 1 and lines[0].split()[0] in ("PORT", "PTY")
    assert lines[-1].startswith("STOPPED ") and json.loads(lines[-1][8:]) == {"reason": "accept_timeout"}


@pytest.mark.parametrize("flags,named", [
    (["--log", "x.txt"], "--log"),
    (["--supercap-initial-v", "-1"], "--supercap-initial-v"),
    (["--supercap-initial-v", "99"], "--supercap-initial-v"),
    (["--speed", "-5"], "--speed"),
    (["--speed", "0"], "--speed"),
    (["--speed", "nan"], "--speed"),
    (["--speed", "fast"], "--speed"),
    (["--speed", "1000"], "--speed"),  # beyond what the VehicleSpeed signal of EHA_SENSOR_B carries
    (["--cpu", "4096"], "--cpu"),
    (["--cpu", "-1"], "--cpu"),
])
def test_a_bad_flag_is_exit_2_naming_it_before_any_port_is_opened(flags, named, tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--port", "0",
                        "--accept-timeout", "1", *flags], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, lines        # one line naming the flag, no usage text, no traceback
    assert named in lines[0] and flags[1] in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written


# --- control and command frames the plant must refuse or take in its stride ------------------

def _until(link, pred, what: str, limit: int = 100):
    """Frames received until one satisfies pred (bounded in count and by the per-frame timeout)."""
    got = []
    for _ in range(limit):
        m = link.recv(TIMEOUT)
        assert m is not None, f"no {what} within {TIMEOUT} s (got {[hex(f.arbitration_id) for f in got]})"
        got.append(m)
        if pred(m):
            return got
    raise AssertionError(f"no {what} in {limit} frames")


def _is(name):
    fid = CODEC.spec(name).frame_id
    return lambda m: m.arbitration_id == fid and not m.is_extended_id


def _ack_of(frames):
    (ack,) = [CODEC.decode(m, scaling=False).signals for m in frames if _is("HIL_ACK")(m)]
    return ack


def _raw_ctrl(counter: int, command: int, mode: int, seed: int = 0) -> can.Message:
    """HIL_CTRL packed by hand (Command bits 12..15, Mode 16..17, Seed 24..55 in the DBC) with a
    valid CRC-8, so values the codec would refuse to encode can be sent."""
    from hil.wire.e2e import e2e_crc

    word = (counter & 0x0F) << 8 | (command & 0x0F) << 12 | (mode & 0x03) << 16 | (seed & 0xFFFF_FFFF) << 24
    data = bytearray(word.to_bytes(8, "little"))
    data[0] = e2e_crc(CODEC.spec("HIL_CTRL").data_id, data)
    return can.Message(arbitration_id=CODEC.spec("HIL_CTRL").frame_id, is_extended_id=False, dlc=8, data=data)


def test_control_frames_with_a_wrong_mode_or_an_unknown_command_are_refused(plants):
    from hil.wire.protocol import ACK_DONE, ACK_REFUSED, CMD_NONE, CMD_RESET, CMD_START, CMD_STOP, MODE_REALTIME

    proc = plants("--transport", "serial", "--port", "0", "--duration", "2")
    ctr = AliveCounters()
    link = SerialTransport(proc.url)
    try:
        def ctrl(command, mode=0, seed=0):
            link.send(CODEC.encode("HIL_CTRL", {"Command": command, "Mode": mode, "Seed": seed}, ctr.next("HIL_CTRL")))
            return _ack_of(_until(link, _is("HIL_ACK"), f"HIL_ACK of command {command}"))

        # a lockstep plant asked to start in real time: refused, and it does not start
        ack = ctrl(CMD_START, mode=MODE_REALTIME)
        assert (ack["AckedCommand"], ack["AckResult"]) == (CMD_START, ACK_REFUSED)
        assert ctrl(CMD_NONE)["AckResult"] == ACK_REFUSED            # "none" is no command to do
        # a command value the DBC does not define (4 bits, 0..3 defined): no ACK, an E2E error
        link.send(_raw_ctrl(ctr.next("HIL_CTRL"), command=9, mode=0))
        # the plant goes on: reset and start are done, and start sends step 0's sensor frames
        assert ctrl(CMD_RESET, seed=5)["AckResult"] == ACK_DONE
        link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_START, "Mode": 0, "Seed": 0}, ctr.next("HIL_CTRL")))
        frames = _until(link, _is("EHA_SENSOR_A"), "step 0's EHA_SENSOR_A")
        acks = [CODEC.decode(m, scaling=False).signals for m in frames if _is("HIL_ACK")(m)]
        assert [(a["AckedCommand"], a["AckResult"]) for a in acks] == [(CMD_START, ACK_DONE)]  # none for 9
        assert ctrl(CMD_STOP)["AckResult"] == ACK_DONE
    finally:
        link.close()
    assert proc.stop(TIMEOUT) == 0
    s = proc.summary
    assert s["reason"] == "stop_frame" and s["steps"] == 0
    assert s["e2e_errors"] == 1 and "Command" in " ".join(s["last_e2e_errors"])


def _sensor_values(frames):
    """(PlantStep or sensor-A ADC values) of the sensor frames, without the alive counters."""
    out = []
    for m in frames:
        for name in ("EHA_SENSOR_A", "EHA_SENSOR_B"):
            if _is(name)(m):
                out.append((name, CODEC.decode(m, scaling=False).signals))
    return out


def _lockstep_run(link, ctr, cmd_ctr, ticks: int, first_tick: int = 0):
    frames = []
    for k in range(ticks):
        link.send(CODEC.encode("EHA_CMD", {"DigipotCode": 40 + k % 50, "GateA": 1, "GateB": 0, "EmState": 1,
                                           "TickIndex": first_tick + k}, cmd_ctr.next("EHA_CMD")))
        frames += _until(link, _is("EHA_SENSOR_A"), f"EHA_SENSOR_A of tick {k}")
    return frames


def test_reset_in_the_middle_of_a_run_starts_the_plant_again_from_its_seed(plants):
    """50 steps on seed 3, then RESET with seed 8 and START: from there the plant sends exactly
    what a fresh plant process reset with seed 8 sends for the same commands."""
    from hil.wire.protocol import ACK_DONE, CMD_RESET, CMD_START, CMD_STOP

    def session(seeds):
        proc = plants("--transport", "serial", "--port", "0", "--duration", "2")
        ctr, cmd_ctr = AliveCounters(), AliveCounters()
        link = SerialTransport(proc.url)
        runs = []
        try:
            for i, seed in enumerate(seeds):
                link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_RESET, "Mode": 0, "Seed": seed},
                                       ctr.next("HIL_CTRL")))
                assert _ack_of(_until(link, _is("HIL_ACK"), "reset ACK"))["AckResult"] == ACK_DONE
                link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_START, "Mode": 0, "Seed": 0},
                                       ctr.next("HIL_CTRL")))
                start = _until(link, _is("EHA_SENSOR_A"), "step 0")
                runs.append(_sensor_values(start) + _sensor_values(_lockstep_run(link, ctr, cmd_ctr, 60 - 10 * i)))
            link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_STOP, "Mode": 0, "Seed": 0}, ctr.next("HIL_CTRL")))
            _until(link, _is("HIL_ACK"), "stop ACK")
        finally:
            link.close()
        assert proc.stop(TIMEOUT) == 0
        return runs, proc.summary

    (before, after), s = session([3, 8])
    (fresh,), _ = session([8])
    steps_after = [v["PlantStep"] for name, v in after if name == "EHA_SENSOR_B"]
    assert steps_after[0] == 0                                  # the step index went back to 0
    assert after == fresh[:len(after)]                          # same road, plant state and noise as a fresh seed 8
    assert before[:len(after)] != after                         # ... and not a continuation of seed 3
    assert s["steps"] == 50 and s["e2e_errors"] == 0            # the index counts from the reset
    # CmdEcho aside, nothing of the first run leaks: the TickIndex restarting at 0 is not a miss
    assert s["missed_commands"] == 0


def test_a_command_frame_of_the_wrong_length_or_with_an_extended_id_is_counted_not_used(plants, tmp_path):
    """Neither frame is applied: the plant holds the last valid command (the truth file's code
    column), counts a frame error for each, no E2E error; the wrong-length frame on the command
    id still closes its period, the extended-id frame is another id and closes none."""
    from hil.wire.protocol import CMD_START, CMD_STOP

    truth = tmp_path / "truth.csv"
    proc = plants("--transport", "serial", "--port", "0", "--duration", "2", "--truth", str(truth))
    ctr, cmd_ctr = AliveCounters(), AliveCounters()
    link = SerialTransport(proc.url)
    try:
        link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_START, "Mode": 0, "Seed": 0}, ctr.next("HIL_CTRL")))
        _until(link, _is("EHA_SENSOR_A"), "step 0")
        good = CODEC.encode("EHA_CMD", {"DigipotCode": 77, "GateA": 1, "GateB": 0, "EmState": 1, "TickIndex": 0},
                            cmd_ctr.next("EHA_CMD"))
        link.send(good)
        _until(link, _is("EHA_SENSOR_A"), "step 1")
        other = CODEC.encode("EHA_CMD", {"DigipotCode": 200, "GateA": 0, "GateB": 1, "EmState": 2, "TickIndex": 1},
                             cmd_ctr.next("EHA_CMD"))
        short = can.Message(arbitration_id=other.arbitration_id, is_extended_id=False, dlc=7, data=other.data[:7])
        link.send(short)
        _until(link, _is("EHA_SENSOR_A"), "step 2 (closed by the short frame)")
        extended = can.Message(arbitration_id=other.arbitration_id, is_extended_id=True, dlc=8, data=other.data)
        link.send(extended)
        link.send(CODEC.encode("HIL_CTRL", {"Command": CMD_STOP, "Mode": 0, "Seed": 0}, ctr.next("HIL_CTRL")))
        _until(link, _is("HIL_ACK"), "stop ACK")
    finally:
        link.close()
    assert proc.stop(TIMEOUT) == 0
    s = proc.summary
    assert s["steps"] == 2 and s["e2e_errors"] == 0
    assert s["link_errors"] == {"frame": 2}, s["link_errors"]
    import csv

    rows = list(csv.DictReader(truth.open()))
    assert [int(r["digipot_code"]) for r in rows[1:]] == [77, 77]   # the short frame's 200 was not applied
    assert [(r["gate_a"], r["gate_b"]) for r in rows[1:]] == [("1", "0")] * 2
