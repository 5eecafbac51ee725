"""Helpers of the live-view tests: a bounded reader of the server-sent event stream, and the
headless browser (Debian's chromium) driven over its DevTools protocol on a pipe."""

from __future__ import annotations

import base64
import fcntl
import http.client
import json
import os
import re
import select
import shutil
import signal
import subprocess
import time
from pathlib import Path

DOCS_LIVE = Path(__file__).resolve().parents[1] / "docs/live.md"
CHROMIUM = os.environ.get("EHA_CHROMIUM", "/usr/bin/chromium")
# set in CI (.ci/run): a missing browser fails the browser tests instead of skipping them
STDERR = None if os.environ.get("EHA_BROWSER_STDERR") else subprocess.DEVNULL
REQUIRE_BROWSER = os.environ.get("EHA_REQUIRE_BROWSER") == "1"
# the flags the closed network of the test machines needs (no first-run, sync or update traffic)
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1280,1600", "--hide-scrollbars", "--mute-audio")


def documented_fields() -> list[str]:
    """The field names of docs/live.md's table of stream fields."""
    text = DOCS_LIVE.read_text(encoding="utf-8").split("### Stream fields", 1)[1].split("\n## ", 1)[0]
    names = []
    for row in re.findall(r"^\| (`[^|]+`) \|", text, re.M):
        names += re.findall(r"`([a-z_0-9]+)`", row)
    return names


def read_events(port: int, *, until, timeout_s: float, path: str = "/stream", max_events: int = 100_000,
                headers: dict | None = None) -> list[dict]:
    """The JSON objects of the `data:` lines of GET `path`, read until `until(events)` is true;
    AssertionError if it is not within `timeout_s` (or the stream ends first)."""
    deadline = time.monotonic() + timeout_s
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout_s)
    try:
        conn.request("GET", path, headers=headers or {})
        resp = conn.getresponse()
        assert resp.status == 200, resp.status
        assert resp.getheader("Content-Type") == "text/event-stream"
        events: list[dict] = []
        for _ in range(20 * max_events):
            if until(events):
                return events
            assert time.monotonic() < deadline, f"stream: condition not met within {timeout_s} s ({len(events)} events)"
            line = resp.fp.readline()
            if not line:
                break
            if line.startswith(b"data: "):
                events.append(json.loads(line[6:]))
        assert until(events), f"stream ended after {len(events)} events without the condition"
        return events
    finally:
        conn.close()


def chromium_missing_reason() -> str | None:
    if Path(CHROMIUM).exists() or shutil.which(CHROMIUM):
        return None
    return (f"{CHROMIUM} is missing (Debian package chromium; CI installs it, .ci/run): the live page is "
            f"tested in a real headless browser")


class Browser:
    """Headless chromium with its DevTools protocol on a pipe (--remote-debugging-pipe: fd 3
    in, fd 4 out, NUL-terminated JSON): no websocket, no port, no download."""

    def __init__(self, user_data_dir: Path, timeout_s: float = 30.0) -> None:
        self.timeout_s = timeout_s
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        # the shell puts the two pipe ends at fds 3 and 4 of the browser, as the protocol wants them;
        # moved above 9 first, so that neither already is 3 or 4
        r, w = (fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_child_r, from_child_w))
        os.close(to_child_r)
        os.close(from_child_w)
        to_child_r, from_child_w = r, w
        self.proc = subprocess.Popen(["/bin/bash", "-c", f'exec "$@" 3<&{r} 4>&{w} {r}<&- {w}>&-', "bash", CHROMIUM,
                                      *CHROMIUM_FLAGS, f"--user-data-dir={user_data_dir}", "--remote-debugging-pipe",
                                      "about:blank"],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=STDERR,
                                     pass_fds=(r, w))
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.session: str | None = None
        self.events: list[dict] = []

    def _read(self, deadline: float, what: str) -> dict:
        """The next message from the browser (a reply or an event)."""
        for _ in range(1_000_000):
            if b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                return json.loads(raw)
            left = deadline - time.monotonic()
            assert left > 0, f"chromium: nothing for {what} in time"
            ready, _, _ = select.select([self._from_child], [], [], left)
            if ready:
                chunk = os.read(self._from_child, 1 << 20)
                assert chunk, f"chromium exited ({self.proc.poll()}) during {what}"
                self._buf += chunk
        raise AssertionError("unreachable")

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout_s: float | None = None) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        for _ in range(1_000_000):
            reply = self._read(deadline, method)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise AssertionError(f"{method}: {reply['error']}")
                return reply["result"]
            if "method" in reply:
                self.events.append(reply)
        raise AssertionError("unreachable")

    def wait_event(self, method: str, timeout_s: float | None = None) -> dict:
        """The first event `method` of the attached page not consumed yet."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        for _ in range(1_000_000):
            for i, ev in enumerate(self.events):
                if ev["method"] == method and ev.get("sessionId") == self.session:
                    return self.events.pop(i)
            self.events.append(self._read(deadline, method))
        raise AssertionError("unreachable")

    def open(self, url: str) -> None:
        """A new page, attached, navigated to `url` and loaded (its load event)."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.call("Page.enable", {}, self.session)
        self.navigate(url)

    def navigate(self, url: str) -> None:
        self.events.clear()
        self.call("Page.navigate", {"url": url}, self.session)
        self.wait_event("Page.loadEventFired")

    def evaluate(self, expression: str, timeout_s: float | None = None):
        """The value of a JavaScript expression in the page (a promise is awaited)."""
        res = self.call("Runtime.evaluate", {"expression": expression, "awaitPromise": True, "returnByValue": True},
                        self.session, timeout_s)
        assert "exceptionDetails" not in res, res["exceptionDetails"]
        return res["result"].get("value")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"}, self.session)["data"])

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=5.0)
        except (AssertionError, OSError):
            pass
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            os.kill(self.proc.pid, signal.SIGKILL)  # our own child, by its pid
            self.proc.wait(10.0)
        os.close(self._to_child)
        os.close(self._from_child)
