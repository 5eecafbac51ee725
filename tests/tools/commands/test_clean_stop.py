"""Nothing lost: `eha rig`, `eha demo` and `eha faults` stopped by SIGINT, SIGTERM or SIGHUP mid-run end at
a period boundary with a complete, readable log, a record that says why and where, one line on
stderr, the shell's exit code and no traceback; a SIGKILLed session leaves a log readable up to
its last sync and a record that says it never finished."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest
from slcan_relay import SlcanRelay

from firmware_py import constants as C
from hil.controller.spawn import PlantProcess
from hil.wire.codec import FrameCodec
from hil.wire.log import SYNC_EVERY_S, read_log
from hil.wire.protocol import CMD_STOP

CODEC = FrameCodec()
CMD_ID = CODEC.spec("EHA_CMD").frame_id
# docs/architecture.md#stopping-a-run: the three signals a run stops cleanly on, and their reasons
REASONS = {signal.SIGINT: "sigint", signal.SIGTERM: "sigterm", signal.SIGHUP: "sighup"}
SIGNALS = list(REASONS)


class Lines:
    """The lines a child writes on one pipe, readable with a timeout (a reader thread)."""

    def __init__(self, pipe) -> None:
        self.q: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(pipe,), daemon=True).start()

    def _pump(self, pipe) -> None:
        for line in pipe:
            self.q.put(line)
        self.q.put(None)

    def _read(self, timeout_s: float, until: str | None = None) -> str | None:
        """Lines into `seen` until one holds `until` (returned), the pipe ends or the time is up."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if until is not None and until in line:
                return line
        return None

    def wait_for(self, text: str, timeout_s: float) -> str:
        line = self._read(timeout_s, text)
        if line is None:
            raise AssertionError(f"no line with {text!r} within {timeout_s} s; saw: {self.seen[-5:]}")
        return line

    def rest(self, timeout_s: float = 10.0) -> str:
        self._read(timeout_s)
        return "".join(self.seen)


def eha(*args: str) -> tuple[subprocess.Popen, Lines, Lines]:
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    return p, Lines(p.stdout), Lines(p.stderr)


def cmd_frames(frames):
    return [CODEC.decode(f, scaling=False).signals for f in frames if not f.is_rx and f.arbitration_id == CMD_ID]


@pytest.mark.parametrize("sig", SIGNALS, ids=REASONS.values())
def test_rig_stopped_by_a_signal_keeps_everything_and_leaves_the_rig_safe(tmp_path, sig):
    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    try:
        p, out, err = eha("rig", "--interface", "slcan", "--channel", plant.url, "--duration", "20",
                          "--out", str(tmp_path))
        err.wait_for("[rig] 1.0 / 20.0 s", 30.0)
        os.kill(p.pid, sig)
        assert p.wait(30.0) == 128 + sig
        stderr = err.rest()
        assert plant.stop(10.0) == 0 and plant.summary["reason"] == "stop_frame"
    finally:
        if plant.proc.returncode is None:
            plant.terminate(5.0)
    assert "Traceback" not in stderr
    stop_lines = [ln for ln in stderr.splitlines() if ln.startswith("eha rig: stopped by")]
    assert len(stop_lines) == 1 and str(tmp_path / "frames.blf") in stop_lines[0]
    rec = json.loads((tmp_path / "session.json").read_text())
    assert rec["status"] == "stopped" and rec["stop"]["reason"] == REASONS[sig]
    k = rec["stop"]["at_tick"]
    assert 1000 <= k < 20000 and rec["metrics"]["ticks"] == k
    frames = read_log(tmp_path / "frames.blf")   # closed and complete
    assert len(frames) == rec["metrics"]["frames_logged"]
    for f in frames:
        CODEC.check_frame(f)
    cmds = cmd_frames(frames)
    assert len(cmds) == k + 1      # one a tick, then the safe state
    assert (cmds[-1]["GateA"], cmds[-1]["GateB"], cmds[-1]["DigipotCode"]) == (0, 0, C.DIGIPOT_PASSIVE_CODE)


# docs/architecture.md#output-files: every frame logged more than SYNC_EVERY_S (0.25 s) + 50 ms
# (the period in which the sync falls due and the sync's own time) before a kill is in the log
SYNC_PROMISE_S = 0.25 + 0.05


def _burner() -> subprocess.Popen:
    """A competing process that takes a whole core for as long as it runs (stopped by its pid)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def test_a_killed_rig_session_on_a_busy_machine_keeps_every_frame_older_than_the_sync_promise(tmp_path):
    """The rig spins 0.8 ms of each period (no wait has the 0.4 ms a slack drain needs) beside a
    process that burns a core; killed outright, its log still holds every command older than the
    promise. The witness is the plant's own log of what it received (closed cleanly), matched
    by TickIndex."""
    assert SYNC_EVERY_S == 0.25    # the interval the promise above is written for
    burner = None
    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60",
                          "--log", str(tmp_path / "plant.blf")])
    try:
        p, out, err = eha("rig", "--interface", "slcan", "--channel", plant.url, "--duration", "20",
                          "--spin-us", "800", "--out", str(tmp_path))
        err.wait_for("[rig] 1.0 / 20.0 s", 30.0)
        burner = _burner()         # the machine gets busy for the last second before the kill
        err.wait_for("[rig] 2.0 / 20.0 s", 30.0)
        t_kill = time.time()
        os.kill(p.pid, signal.SIGKILL)
        assert p.wait(30.0) == -signal.SIGKILL
    finally:
        if burner is not None:
            os.kill(burner.pid, signal.SIGKILL)
            burner.wait(10.0)
        plant.terminate(10.0)
    rec = json.loads((tmp_path / "session.json").read_text())
    assert rec["status"] == "running" and "metrics" not in rec     # the record says it never finished
    log = tmp_path / "frames.blf"
    assert log.exists() and not list(tmp_path.glob(".*.part"))      # in place, under its own name
    fixed = tmp_path / "recovered.blf"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "log-recover", str(log), "--out", str(fixed)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    frames = read_log(fixed)
    n = int(r.stdout.split()[1])
    assert r.stdout.startswith("recovered ") and n == len(frames)
    for f in frames:
        CODEC.check_frame(f)
    on_disk = {c["TickIndex"] for c in cmd_frames(frames)}
    # what the plant received (stamped on arrival, so after the rig logged it)
    received = [(f.timestamp, CODEC.decode(f, scaling=False).signals["TickIndex"])
                for f in read_log(tmp_path / "plant.blf") if f.is_rx and f.arbitration_id == CMD_ID]
    promised = [k for t, k in received if t < t_kill - SYNC_PROMISE_S]
    assert len(promised) >= 1000           # 2 s ran: the promise covers most of them
    missing = [k for k in promised if k not in on_disk]
    assert not missing, (len(missing), missing[:5])
    # python-can's own reader reads the killed log as far as it goes, too
    assert len(read_log(log)) >= n - 1


def test_a_second_signal_while_the_first_is_served_ends_the_rig_at_once(tmp_path):
    """hil/host/stopping.py: the first SIGINT ends the loop and the rig is stopped (safe state,
    then HIL_CTRL stop, whose HIL_ACK it waits for); a rig that never acts on the stop keeps it
    waiting, and a second SIGINT then ends the process at once with 130: no stop line, and the
    record still says "running" (it was never written again)."""
    ctrl_id = CODEC.spec("HIL_CTRL").frame_id

    def is_stop(msg) -> bool:
        return msg.arbitration_id == ctrl_id and CODEC.decode(msg, scaling=False).signals["Command"] == CMD_STOP

    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    relay = SlcanRelay(plant.port, drop=is_stop)
    try:
        p, out, err = eha("rig", "--interface", "slcan", "--channel", relay.url, "--duration", "20",
                          "--out", str(tmp_path))
        err.wait_for("[rig] 1.0 / 20.0 s", 30.0)
        os.kill(p.pid, signal.SIGINT)
        assert relay.dropped_one.wait(30.0)     # the first signal is being served: the rig waits for its HIL_ACK
        os.kill(p.pid, signal.SIGINT)
        assert p.wait(30.0) == 130
        stderr = err.rest()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10.0)
        relay.close()
        plant.terminate(10.0)
    assert "Traceback" not in stderr and "stopped by" not in stderr
    assert json.loads((tmp_path / "session.json").read_text())["status"] == "running"


def test_log_recover_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "x.blf"
    bad.write_bytes(b"not a log at all")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "log-recover", str(bad), "--out", str(tmp_path / "y.blf")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr and not (tmp_path / "y.blf").exists()


@pytest.mark.parametrize("sig", SIGNALS, ids=REASONS.values())
def test_demo_stopped_by_a_signal(tmp_path, sig):
    p, out, err = eha("demo", "--duration", "30", "--out", str(tmp_path))
    out.wait_for("[demo] controlled: 1.0 / 30.0 s", 60.0)
    os.kill(p.pid, sig)
    assert p.wait(30.0) == 128 + sig
    stderr = err.rest()
    assert "Traceback" not in stderr and "eha demo: stopped by" in stderr
    rec = json.loads((tmp_path / "controlled" / "session.json").read_text())
    assert rec["status"] == "stopped" and rec["stop"] == {"reason": REASONS[sig], "at_tick": rec["stop"]["at_tick"]}
    assert rec["stop"]["at_tick"] >= 1000
    frames = read_log(tmp_path / "controlled" / "frames.blf")
    assert len(frames) == rec["metrics"]["frames_logged"] and len(cmd_frames(frames)) == rec["stop"]["at_tick"]
    assert not (tmp_path / "passive").exists() and not (tmp_path / "demo_report.json").exists()


@pytest.mark.parametrize("sig", SIGNALS, ids=REASONS.values())
def test_faults_stopped_by_a_signal_writes_what_ran(tmp_path, sig):
    out_json = tmp_path / "m.json"
    only = ["frame_duplicate", "bad_crc", "stale_alive_counter"]   # three short cases (no reply timeouts)
    p, out, err = eha("faults", "--json", str(out_json), "--pre", "200", "--window", "10", "--post", "100",
                      *(a for f in only for a in ("--only", f)))
    err.wait_for("[faults] ", 120.0)       # the first case is done
    os.kill(p.pid, sig)
    assert p.wait(60.0) == 128 + sig
    stderr = err.rest()
    reason = REASONS[sig]
    assert "Traceback" not in stderr and f"eha faults: stopped by {reason.upper()}" in stderr
    m = json.loads(out_json.read_text())
    assert m["stop"]["reason"] == reason and 1 <= len(m["faults"]) < len(only)
    assert m["faults"][0]["completed"] and m["faults"][0]["detected"]
    for r in m["faults"]:
        assert len(read_log(r["log"])) == r["frames_logged"]


def test_rig_that_stops_answering_is_exit_1_with_its_files(tmp_path):
    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    try:
        p, out, err = eha("rig", "--interface", "slcan", "--channel", plant.url, "--duration", "3",
                          "--out", str(tmp_path))
        err.wait_for("[rig] 1.0 / 3.0 s", 30.0)
        os.kill(plant.pid, signal.SIGKILL)      # the rig's power goes: the process this test started
        assert p.wait(60.0) == 1
        stderr = err.rest()
    finally:
        plant.terminate(5.0)
    assert "Traceback" not in stderr and "stopped answering" in stderr
    rec = json.loads((tmp_path / "session.json").read_text())
    assert rec["status"] == "complete" and rec["peer_answering_at_end"] is False
    assert len(read_log(tmp_path / "frames.blf")) == rec["metrics"]["frames_logged"]
