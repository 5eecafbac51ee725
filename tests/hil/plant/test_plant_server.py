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
    (["--cpu", "4096"], "--cpu"),
    (["--cpu", "-1"], "--cpu"),
])
def test_a_bad_flag_is_exit_2_naming_it_before_any_port_is_opened(flags, named, tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--port", "0",
                        "--accept-timeout", "1", *flags], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    last = r.stderr.strip().splitlines()[-1]
    assert named in last and flags[1] in last, last
    assert list(tmp_path.iterdir()) == []  # nothing written
