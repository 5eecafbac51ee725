"""`eha demo --live`: the LIVE line, the stream read with a plain HTTP client while the sessions
run, and the page in a real headless browser (Debian's chromium, over its DevTools pipe): the
traces have points, a MOSFET change and the injected fault appear, the screenshot is a real
image; the page and the stream stay up for --live-hold and end with the command. And the
flags' refusals (exit 2, one line naming the flag)."""

from __future__ import annotations

import io
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from live_checks import documented_fields, read_events

DURATION_S = 1.5
FAULT = "adc_range@300-400"

DOM_STATE = """
new Promise((resolve) => {
  const t0 = Date.now();
  const state = () => ({
    points: [...document.querySelectorAll("#plots .plot")].map((e) => Number(e.dataset.points)),
    plots: document.querySelectorAll("#plots .plot canvas").length,
    mosfet_a: document.getElementById("mosfet-a").textContent,
    mosfet_b: document.getElementById("mosfet-b").textContent,
    mosfet_log: [...document.querySelectorAll("#mosfet-log li")].map((e) => [e.dataset.mosfet, e.dataset.on,
                                                                            e.dataset.session, e.textContent]),
    fault_log: [...document.querySelectorAll("#fault-log li")].map((e) => [e.dataset.fault, e.dataset.session]),
    fault_now: document.getElementById("fault-now").textContent,
    session: document.getElementById("session").textContent,
    status: document.getElementById("status").dataset.state,
    frames_tx: Number(document.getElementById("c-frames_tx").textContent),
    samples: Number(document.getElementById("samples").textContent),
  });
  const check = () => {
    const s = state();
    // the last sample arrived and the next redraw (every 50 ms) has drawn it
    const done = s.points.length === 6 && s.points.every((n) => n === s.samples) && s.session === "passive (ended)";
    if (done || Date.now() - t0 > 30000) resolve(s); else setTimeout(check, 100);
  };
  check();
})
"""


class Lines:
    """The stdout lines of a process, read with a deadline (never a sleep)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.buf = b""
        self.seen: list[str] = []

    def wait_for(self, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        for _ in range(100_000):
            while b"\n" in self.buf:
                raw, self.buf = self.buf.split(b"\n", 1)
                line = raw.decode()
                self.seen.append(line)
                if line.startswith(prefix):
                    return line
            left = deadline - time.monotonic()
            assert left > 0, f"no {prefix!r} line within {timeout_s} s; stdout so far {self.seen[-5:]}"
            ready, _, _ = select.select([fd], [], [], left)
            if ready:
                chunk = os.read(fd, 65536)
                assert chunk, f"the command exited ({self.proc.wait()}) before a {prefix!r} line: {self.seen[-5:]}"
                self.buf += chunk
        raise AssertionError("unreachable")


def test_demo_live_streams_and_the_page_draws_it_in_a_browser(tmp_path, browser):
    from PIL import Image

    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "demo", "--out", str(out), "--duration",
                             str(DURATION_S), "--supercap-initial-v", "8.95", "--fault", FAULT,
                             "--live", "127.0.0.1:0", "--live-hold", "120",
                             # the live view shows the first seed's controlled and passive sessions; one
                             # seed and one mode keep the rest (the best passive setting) short
                             "--seeds", "1", "--modes", "balanced"],
                            stdout=subprocess.PIPE, stderr=open(tmp_path / "stderr.txt", "wb"))
    lines = Lines(proc)
    try:
        first = lines.wait_for("LIVE ", 60)
        assert lines.seen == [first], "LIVE is the first line"
        url = first.split()[1]
        assert url.startswith("http://127.0.0.1:") and url.endswith("/")
        port = int(url.rsplit(":", 1)[1].rstrip("/"))
        browser.open(url)  # the page connects while the sessions run
        events = read_events(port, timeout_s=120, until=lambda ev: ev and ev[-1]["session"] == "passive"
                             and not ev[-1]["running"])
        # the stream: the documented fields, both sessions in order, one sample per 20 ticks and the last
        assert all(sorted(e) == sorted(documented_fields()) for e in events)
        ticks = int(DURATION_S * 1000)
        for index, name in enumerate(("controlled", "passive")):
            mine = [e for e in events if e["session"] == name]
            assert [e["session_index"] for e in mine] == [index] * len(mine)
            assert [e["tick"] for e in mine] == [*range(0, ticks, 20), ticks - 1]
            assert any("adc_range" in e["fault_names"] for e in mine if 300 <= e["tick"] <= 420), name
            assert {e["gate_b"] for e in mine} == {0, 1}, name  # started at 8.95 V: the bank crossed 9 V
            for key in ("frames_tx", "frames_rx", "e2e_errors", "reply_timeouts"):
                assert all(a[key] <= b[key] for a, b in zip(mine, mine[1:])), key
            assert mine[-1]["frames_tx"] > ticks  # an EHA_CMD a tick, EHA_STATUS and EHA_ESTIMATE every 10th
        run_t = [e["run_t_s"] for e in events]
        assert run_t == sorted(run_t) and run_t[-1] == pytest.approx(2 * (ticks - 1) / 1000)

        state = browser.evaluate(DOM_STATE, timeout_s=60)
        assert state["status"] == "live" and state["session"] == "passive (ended)", state
        # 10 s of run time on screen: every sample of the 3 s run is drawn, in every plot
        assert state["samples"] == len(events)
        assert state["points"] == [len(events)] * 6 and state["plots"] == 6, state["points"]
        assert ["B", "1", "controlled"] in [m[:3] for m in state["mosfet_log"]], state["mosfet_log"]
        assert {"adc_range"} <= {f for f, _ in state["fault_log"]}
        assert {s for f, s in state["fault_log"] if f == "adc_range"} == {"controlled", "passive"}
        last = events[-1]
        assert state["mosfet_a"] == ("on" if last["gate_a"] else "off")
        assert state["mosfet_b"] == ("on" if last["gate_b"] else "off")
        assert state["fault_now"] == (", ".join(last["fault_names"]) or "none")
        assert state["frames_tx"] == last["frames_tx"]
        png = browser.screenshot()
        image = Image.open(io.BytesIO(png))
        image.verify()
        image = Image.open(io.BytesIO(png)).convert("RGB")
        assert image.size[0] >= 1000 and image.size[1] >= 800
        colors = image.getcolors(1 << 20)
        assert len(colors) > 50, "a blank screenshot"  # traces, labels, antialiasing
        assert max(c for c, _ in colors) < 0.97 * image.size[0] * image.size[1]

        # the run is over, the hold keeps the page up: a browser that comes now gets the backlog
        lines.wait_for("[demo] live view: holding ", 120)
        browser.navigate(url)
        late = browser.evaluate(DOM_STATE, timeout_s=60)
        assert late["points"] == [len(events)] * 6 and late["session"] == "passive (ended)"
        assert {f for f, _ in late["fault_log"]} == {f for f, _ in state["fault_log"]}

        # a signal ends the hold; the run was complete, so the exit code is 0
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(30) == 0, (tmp_path / "stderr.txt").read_text()[-2000:]
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=5).close()
        rep = json.loads((out / "demo_report.json").read_text())
        assert rep["controlled"]["mosfet_switches"]
        rec = json.loads((out / "controlled" / "session.json").read_text())
        assert rec["configuration"]["plant_faults"] == [FAULT]
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)  # our own child, by its pid
            proc.wait(30)


@pytest.mark.parametrize("argv,needle", [
    (["demo", "--fault", "nosuch@1"], "--fault 'nosuch@1': expected NAME@START[-END] with NAME one of frozen_sensor"),
    (["demo", "--fault", "adc_range@5-3"], "--fault 'adc_range@5-3': expected 0 <= START < END"),
    (["demo", "--duration", "1", "--fault", "overvoltage@1000"], "--fault 'overvoltage@1000': START 1000 is not "
                                                                "within the 1000 plant steps"),
    (["demo", "--live", "0.0.0.0:0"], "--live '0.0.0.0:0': 0.0.0.0 is not a loopback address"),
    (["demo", "--live", "127.0.0.1"], "--live '127.0.0.1': expected HOST:PORT"),
    (["demo", "--live-hold", "5"], "--live-hold needs --live HOST:PORT"),
    (["demo", "--live", "127.0.0.1:0", "--live-hold", "-1"], "--live-hold -1.0: expected 0..86400 s"),
    (["rig", "--interface", "virtual", "--channel", "x", "--live", "10.1.2.3:8000"],
     "--live '10.1.2.3:8000': 10.1.2.3 is not a loopback address; the live view is served to this machine only"),
])
def test_the_live_and_fault_flags_refuse_bad_input_with_one_line(argv, needle, tmp_path):
    r = subprocess.run([sys.executable, "-m", "tools.cli", *argv, "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "LIVE" not in r.stdout and not (tmp_path / "out").exists()


def _rig_live(plant, out, duration: str, stderr) -> tuple[subprocess.Popen, Lines, int]:
    """`eha rig --live 127.0.0.1:0 --live-hold 60` against `plant`: the process, its stdout
    lines and the live server's port (from its LIVE line)."""
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel", plant.url,
                             "--duration", duration, "--out", str(out), "--live", "127.0.0.1:0", "--live-hold", "60"],
                            stdout=subprocess.PIPE, stderr=stderr)
    lines = Lines(proc)
    try:
        port = int(lines.wait_for("LIVE ", 60).rsplit(":", 1)[1].rstrip("/"))
    except BaseException:
        os.kill(proc.pid, signal.SIGKILL)  # our own child, by its pid
        proc.wait(30)
        raise
    return proc, lines, port


def test_rig_live_streams_the_realtime_session(tmp_path):
    from hil.controller.spawn import PlantProcess

    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    try:
        proc, lines, port = _rig_live(plant, tmp_path / "rig", "1", subprocess.DEVNULL)
        try:
            events = read_events(port, timeout_s=60, until=lambda ev: ev and not ev[-1]["running"])
            lines.wait_for("[rig] live view: holding ", 60)  # the run is over, the hold began
            os.kill(proc.pid, signal.SIGTERM)
            assert proc.wait(60) == 0
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)  # our own child, by its pid
                proc.wait(30)
    finally:
        plant.stop(10.0)
    rec = json.loads((tmp_path / "rig" / "session.json").read_text())
    t = rec["timing"]
    assert {e["session"] for e in events} == {"rig"}
    assert [e["tick"] for e in events] == [*range(0, 1000, 20), 999]
    last = events[-1]
    assert last["overruns"] == t["overruns"] + t["skipped_releases"]
    assert last["frames_tx"] == rec["metrics"]["frames_tx"] and last["dropped"] == 0


def _child_running(parent: int, module: str) -> int:
    """The pid of `parent`'s child process that runs `python -m module` (read from /proc)."""
    for children in Path(f"/proc/{parent}/task").glob("*/children"):
        for pid in children.read_text().split():
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if module.encode() in argv:
                return int(pid)
    raise AssertionError(f"no child of {parent} runs {module}")


def test_the_session_goes_on_when_the_live_server_dies(tmp_path):
    """docs/live.md: the loop never waits for the viewer. The server process killed in the middle
    of a rig run: the run completes (every tick, the rig answering at the end, exit 0), the
    --live-hold ends with the server, and the session's files are whole."""
    from hil.controller.spawn import PlantProcess
    from hil.wire.log import read_log

    plant = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60"])
    try:
        proc, lines, port = _rig_live(plant, tmp_path / "rig", "2", subprocess.PIPE)
        try:
            server = _child_running(proc.pid, "hil.live.server")
            events = read_events(port, timeout_s=60,
                                 until=lambda ev: ev and ev[-1]["running"] and ev[-1]["tick"] >= 200)
            os.kill(server, signal.SIGKILL)      # the live server dies mid-run
            code = proc.wait(60)                 # well before the 60 s hold: the hold ends with the server
            stderr = proc.stderr.read().decode()
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)  # our own child, by its pid
                proc.wait(30)
            proc.stdout.close()
            proc.stderr.close()
    finally:
        plant.stop(10.0)
    assert code == 0, stderr
    assert "Traceback" not in stderr
    assert events[-1]["tick"] < 2000
    rec = json.loads((tmp_path / "rig" / "session.json").read_text())
    assert rec["status"] == "complete" and rec["metrics"]["ticks"] == 2000 and rec["peer_answering_at_end"]
    assert len(read_log(tmp_path / "rig" / "frames.blf")) == rec["metrics"]["frames_logged"]
    assert (tmp_path / "rig" / "report.html").is_file()
