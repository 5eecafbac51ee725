"""Spawn and stop the plant process (`python -m hil.plant_server`) from the controller side.

`PlantProcess` starts the server as a real subprocess, waits (with a timeout, never a sleep)
for its `PORT`/`PTY` line, gives the channel to open, and on `stop()` waits for the process
to exit by itself, then SIGTERMs and finally kills *its own pid* if it does not. The
`STOPPED <json>` line is parsed into `summary`. stderr goes to a temporary file (`stderr_text`).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from hil.transport import LOOPBACK, TransportError
from hil.wire.protocol import CONTROL_PERIOD_S


def plant_args(transport: str, *, ticks: int, seed: int, params: str | None = None, road: str | None = None,
               speed_m_s: float | None = None, supercap_initial_v: float | None = None, truth: Path | None = None,
               faults: Sequence[str] = (), accept_timeout_s: float | None = None,
               plant_fmu: str | None = None, fmu_map: str | None = None, drive_mode: str | None = None,
               xcp_can_ids: tuple[int, int] | None = None) -> list[str]:
    """The plant process's command line for a lockstep session of `ticks` control periods on
    an ephemeral loopback port (docs/wire.md#the-plant-process); what is None is left at the
    plant process's default. `faults`: NAME@START[-END] each (hil.wire.protocol.PlantFaultSpec);
    `drive_mode`: the vehicle's schedule MODE[@STEP][,...] (hil.wire.protocol.parse_drive_modes).
    `plant_fmu`, `fmu_map`: an FMU as the plant and its mapping file (docs/fmi.md);
    `xcp_can_ids`: the XCP on CAN identifiers the plant lets pass (docs/xcp.md#xcp-on-can)."""
    args = ["--transport", transport, "--port", "0", "--seed", str(seed),
            "--duration", f"{ticks * CONTROL_PERIOD_S + 1.0:g}"]
    for flag, value in (("--params", params), ("--road", road), ("--plant-fmu", plant_fmu), ("--fmu-map", fmu_map),
                        ("--drive-mode", drive_mode)):
        if value is not None:
            args += [flag, value]
    for flag, number in (("--speed", speed_m_s), ("--supercap-initial-v", supercap_initial_v),
                         ("--accept-timeout", accept_timeout_s)):
        if number is not None:
            args += [flag, repr(number)]
    if truth is not None:
        args += ["--truth", str(truth)]
    for fault in faults:
        args += ["--fault", fault]
    if xcp_can_ids is not None:
        args += ["--xcp-can-ids", ",".join(f"0x{i:X}" for i in xcp_can_ids)]
    return args


class PlantProcessError(TransportError):
    pass


class PlantProcess:
    def __init__(self, args: list[str], *, startup_timeout_s: float = 30.0) -> None:
        self.argv = [sys.executable, "-m", "hil.plant.server", *args]
        self._stderr = tempfile.TemporaryFile()
        self._stderr_kept = ""
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=self._stderr, stdin=subprocess.DEVNULL)
        self._buf = b""
        self.lines: list[str] = []
        self.summary: dict | None = None
        self.port: int | None = None
        self.pty: str | None = None
        try:
            first = self.wait_line(("PORT ", "PTY "), startup_timeout_s)
        except PlantProcessError:
            self._finish(0.0 if self.proc.poll() is not None else 2.0)  # our own child, by pid
            self._stderr.close()
            self.proc.stdout.close()
            raise
        if first.startswith("PORT "):
            self.port = int(first.split()[1])
        else:
            self.pty = first.split(maxsplit=1)[1]

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def url(self) -> str:
        """The pyserial URL / python-can slcan channel of the server."""
        return f"socket://{LOOPBACK}:{self.port}" if self.port is not None else str(self.pty)

    @property
    def address(self) -> str:
        """HOST:PORT (the socketcand transport's channel)."""
        return f"{LOOPBACK}:{self.port}"

    def channel_for(self, kind: str) -> str:
        """The TransportConfig channel of this server for transport `kind`."""
        return self.address if kind == "socketcand" else self.url

    def wait_line(self, prefixes: tuple[str, ...], timeout_s: float) -> str:
        """The next stdout line starting with one of `prefixes` (earlier lines are kept)."""
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while True:
            while b"\n" in self._buf:
                raw, self._buf = self._buf.split(b"\n", 1)
                line = raw.decode("utf-8", "replace").rstrip("\r")
                self.lines.append(line)
                if line.startswith("STOPPED "):
                    self.summary = json.loads(line[len("STOPPED "):])
                if line.startswith(prefixes):
                    return line
            left = deadline - time.monotonic()
            if left <= 0:
                raise PlantProcessError(f"plant process: no {prefixes} line within {timeout_s} s; "
                                        f"stdout {self.lines}, stderr {self.stderr_text()[-400:]!r}")
            ready, _, _ = select.select([fd], [], [], left)
            if ready:
                chunk = os.read(fd, 4096)
                if not chunk:
                    raise PlantProcessError(f"plant process exited ({self.proc.wait()}) before a {prefixes} line; "
                                            f"stderr {self.stderr_text()[-400:]!r}")
                self._buf += chunk

    def stderr_text(self) -> str:
        """What the process wrote on stderr (kept after stop())."""
        if self._stderr.closed:
            return self._stderr_kept
        self._stderr.seek(0)
        return self._stderr.read().decode("utf-8", "replace")

    def stop(self, timeout_s: float = 10.0) -> int:
        """Wait for exit (the session sent stop or closed the link); SIGTERM, then kill, this pid."""
        if self.summary is None and not self.proc.stdout.closed:
            try:
                self.wait_line(("STOPPED ",), timeout_s)
            except PlantProcessError:
                pass
        try:
            return self._finish(timeout_s)
        finally:
            if not self._stderr.closed:
                self._stderr_kept = self.stderr_text()
            self._stderr.close()
            self.proc.stdout.close()

    def terminate(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
        return self.stop(timeout_s)

    def _finish(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(max(timeout_s, 0.01))
        except subprocess.TimeoutExpired:
            os.kill(self.proc.pid, signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(self.proc.pid, signal.SIGKILL)
            return self.proc.wait(timeout_s)

    def __enter__(self) -> "PlantProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.returncode is None:
            self.stop(2.0)
