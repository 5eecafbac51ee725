"""`eha rig` driven against the plant process in real-time mode through
`--interface slcan --channel socket://127.0.0.1:PORT`, as it would drive a bench adapter."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import can
import cantools
import pytest
from report_checks import check_self_contained_report

from firmware_py import constants as C
from hil.controller.spawn import PlantProcess
from hil.transport.base import LOCAL_INTERFACES
from hil.wire.codec import DBC_PATH, FrameCodec
from hil.wire.log import read_log

CODEC = FrameCodec()


def _eha(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_rig_session_against_the_realtime_plant_logs_every_frame(tmp_path, json_keys_snapshot):
    proc = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    try:
        r = _eha("rig", "--interface", "slcan", "--channel", proc.url, "--bitrate", "1000000", "--duration", "0.5",
                 "--out", str(tmp_path))
        assert r.returncode == 0, r.stderr
        assert proc.stop(10.0) == 0
    finally:
        if proc.proc.returncode is None:
            proc.terminate(5.0)
    assert proc.summary["reason"] == "stop_frame" and proc.summary["e2e_errors"] == 0
    rec = json.loads((tmp_path / "session.json").read_text())
    json_keys_snapshot("rig_session", rec)
    assert rec["schema"] == "eha-hil-session" and rec["mode"] == "realtime"
    assert rec["configuration"]["transport"]["interface"] == "slcan" and rec["params_hash"]
    assert rec["firmware"]["design_hash"] == rec["design_hash"] and rec["scheduling"]["policy"] == "SCHED_OTHER"
    t = rec["timing"]
    assert t["ticks"] == 500 and set(t["period_jitter_us"]) == {"p50", "p99", "max"} and "overrun_pct" in t
    frames = read_log(tmp_path / "frames.blf")
    assert len(frames) == rec["metrics"]["frames_logged"] == rec["metrics"]["frames_tx"] + rec["metrics"]["frames_rx"]
    db = cantools.database.load_file(str(DBC_PATH))
    names = {}
    for f in frames:
        CODEC.check_frame(f)
        name = db.get_message_by_frame_id(f.arbitration_id).name
        names[(name, f.is_rx)] = names.get((name, f.is_rx), 0) + 1
    # one command a tick, then the safe state: the last command a rig gets, however the run ends
    assert names[("EHA_CMD", False)] == 500 + 1 and names[("EHA_SENSOR_A", True)] > 0
    last = [f for f in frames if not f.is_rx and f.arbitration_id == CODEC.spec("EHA_CMD").frame_id][-1]
    s = CODEC.decode(last, scaling=False).signals
    assert (s["GateA"], s["GateB"], s["DigipotCode"]) == (0, 0, C.DIGIPOT_PASSIVE_CODE)
    assert rec["status"] == "complete" and rec["stop"] == {"reason": "completed", "at_tick": 500}
    assert names[("HIL_CTRL", False)] == 3 and "jitter p50" in r.stdout
    text, alts = check_self_contained_report(tmp_path / "report.html",
                                             ("identity", "metrics", "plots", "faults", "counters"), 3)
    assert "period jitter histogram of the real-time loop" in alts and rec["firmware"]["build_id"] in text
    assert "SCHED_OTHER" in text.split('<section id="identity">')[1].split("</section>")[0]


# every python-can interface outside the harness's allow-list (today the one that sends each
# frame as a UDP datagram onto the machine's network): refused by name, before any bus opens
NETWORK_INTERFACES = sorted(set(can.interfaces.VALID_INTERFACES) - LOCAL_INTERFACES)
assert NETWORK_INTERFACES, "python-can has no interface outside the allow-list: the refusal is untested"


@pytest.mark.parametrize("interface,expect", [("carrier_pigeon", "not a python-can interface")]
                         + [(name, "refused") for name in NETWORK_INTERFACES])
def test_unknown_or_network_interface_exits_2_naming_it(tmp_path, interface, expect):
    if interface != "carrier_pigeon":
        assert interface in can.interfaces.VALID_INTERFACES  # python-can has it: the refusal is ours
    # a loopback channel: no network group can be joined there, so even a broken refusal sends nothing
    r = _eha("rig", "--interface", interface, "--channel", "127.0.0.1", "--out", str(tmp_path / "o"), timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and interface in lines[0] and expect in lines[0]
    assert not (tmp_path / "o").exists()


def test_a_local_interface_is_accepted_and_a_silent_rig_is_exit_1(tmp_path):
    """python-can's in-process virtual bus is local: the command opens it (not exit 2) and,
    with no rig on the bus to answer, ends with exit 1 (could not complete)."""
    r = _eha("rig", "--interface", "virtual", "--channel", "eha-rig-test", "--duration", "0.1",
             "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "refused" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_an_adapter_that_cannot_be_opened_is_exit_1_naming_it(tmp_path):
    """An slcan URL to a loopback port where nothing listens (bound here, never listening, so no
    other process can take it meanwhile): python-can cannot open the adapter, exit 1 with one
    line naming the channel, and no session files."""
    closed = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        closed.bind(("127.0.0.1", 0))
        channel = f"socket://127.0.0.1:{closed.getsockname()[1]}"
        r = _eha("rig", "--interface", "slcan", "--channel", channel, "--duration", "1", "--out", str(tmp_path / "o"),
                 timeout=60)
    finally:
        closed.close()
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("eha rig: ") and channel in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert not (tmp_path / "o" / "session.json").exists() and not (tmp_path / "o" / "frames.blf").exists()


def test_bad_bitrate_exits_2(tmp_path):
    r = _eha("rig", "--interface", "slcan", "--channel", "socket://127.0.0.1:9", "--bitrate", "5", timeout=60)
    assert r.returncode == 2 and "--bitrate" in r.stderr


@pytest.mark.parametrize("flags,named", [(["--rt-priority", "0"], "--rt-priority"), (["--cpu", "4096"], "--cpu")])
def test_bad_scheduling_flags_exit_2_before_anything_is_written(tmp_path, flags, named):
    r = _eha("rig", "--interface", "slcan", "--channel", "socket://127.0.0.1:9", *flags, "--out", str(tmp_path / "o"),
             timeout=60)
    assert r.returncode == 2 and named in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
