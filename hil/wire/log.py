"""Logs of a HIL session: every frame in both directions, and the session record.

* `FrameLog`: a BLF (default) or ASC log through python-can's writers (`can.BLFWriter`,
  `can.ASCWriter`). Transmitted frames are logged with `is_rx=False` (the BLF direction flag),
  received ones with `is_rx=True`; the timestamp is the wall clock at send/receive.
  The frame log is the one output that is not written atomically: it grows in place under its
  own name, where the user looks for it, and is made durable (python-can's current container
  written out, the file flushed) at least every SYNC_EVERY_S of wall time and at every
  `drain()`, so a session that is killed (SIGKILL, power loss) leaves a log that python-can's
  readers read up to its last sync; `eha log-recover` writes a clean copy of what is there.
  A real-time loop cannot afford the writer's own pauses: python-can's BLF writer deflates a
  whole container (128 KiB by default, 2-3 ms here) inside the `on_message_received` that
  fills it. `hold()` keeps the frames in memory, in order, until `drain()` writes them, which
  the loop calls where its period has slack; with `container_bytes` (BLF) each container is
  small enough (8 KiB: ~0.2 ms) to be written in that slack. When a sync falls due and no
  period had the slack for it, the sync wins over the deadline: `must_drain` turns true and
  the loop drains at the end of that period, late as it may then be (the loop counts the
  overrun). `close()` drains first.
* `read_log(path)`: the frames back (`can.BLFReader` / `can.ASCReader`).
* `write_session_record(path, record)`: the session record JSON (configuration, parameter
  hash, versions, metrics, fault events), written atomically with eha_common.fileio.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

import can

from eha_common.errors import InputError
from eha_common.fileio import atomic_path, write_json_atomic

LOG_FORMATS = ("blf", "asc")
# BLF container size for real-time loops (FrameLog.hold): deflating one takes ~0.2 ms here,
# which fits in a period's slack; python-can's default 128 KiB takes 2-3 ms
REALTIME_CONTAINER_BYTES = 8192
# a real-time loop that found no slack for this many held frames (~1.3 s at 1 kHz) writes them
# anyway: one late period rather than a log that grows without bound in memory
HOLD_MAX_FRAMES = 4096
# a log is made durable at least this often (wall time): what a killed session can lose at most
# (docs/architecture.md#output-files: plus the period in which the sync falls due and the sync's
# own time)
SYNC_EVERY_S = 0.25
SESSION_RECORD_SCHEMA = "eha-hil-session"
SESSION_RECORD_VERSION = 1


class LogFormatError(InputError):
    pass


def log_format_of(path: str | os.PathLike[str]) -> str:
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in LOG_FORMATS:
        raise LogFormatError(f"{path}: log format from the suffix must be one of .blf, .asc (got "
                             f"{Path(path).suffix!r})")
    return fmt


class FrameLog:
    """Every frame of a session, in order, to a BLF or ASC file."""

    def __init__(self, path: str | os.PathLike[str], *, channel: int = 1, container_bytes: int | None = None) -> None:
        self.path = Path(path)
        self.format = log_format_of(self.path)
        if container_bytes is not None and not (isinstance(container_bytes, int) and container_bytes >= 1024):
            raise LogFormatError(f"{path}: container_bytes = {container_bytes!r}: expected an integer >= 1024")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.format == "blf":
            extra = {} if container_bytes is None else {"max_container_size": container_bytes}
            self._writer: can.io.generic.MessageWriter = can.BLFWriter(self.path, channel=channel, **extra)
        else:
            self._writer = can.ASCWriter(self.path, channel=channel)
        self._write = self._writer.on_message_received
        self._held: list[can.Message] | None = None
        self.frames_logged = 0
        self.frames_synced = 0
        self._sync_due = time.monotonic() + SYNC_EVERY_S
        self._closed = False

    def tx(self, msg: can.Message) -> None:
        msg.is_rx = False
        msg.timestamp = time.time()
        self._add(msg)

    def rx(self, msg: can.Message) -> None:
        msg.is_rx = True
        self._add(msg)

    def _add(self, msg: can.Message) -> None:
        """Write the frame now (synced when due), or hold it for the next drain."""
        self.frames_logged += 1
        if self._held is not None:
            self._held.append(msg)
            return
        self._write(msg)
        if time.monotonic() >= self._sync_due:
            self.sync()

    def sync(self) -> None:
        """Every frame written so far onto the disk, readable by python-can's readers."""
        # the next sync is due SYNC_EVERY_S after this one began: the frames it takes are those
        # logged up to now, so the sync's own time does not add to the interval
        self._sync_due = time.monotonic() + SYNC_EVERY_S
        w = self._writer
        # python-can's BLF writer keeps the current container in memory until it is full; its
        # _flush() writes it out (deflated) and starts the next one
        flush_container = getattr(w, "_flush", None)
        if flush_container is not None:
            flush_container()
        w.file.flush()
        self.frames_synced = self.frames_logged - self.held

    # -- holding frames for a real-time loop ----------------------------------------------
    def hold(self) -> None:
        """From now on keep frames in memory until `drain()` (or `release()` / `close()`)."""
        if self._held is None:
            self._held = []

    @property
    def held(self) -> int:
        return len(self._held) if self._held else 0

    @property
    def must_drain(self) -> bool:
        """Drain now, slack or not: a sync is due and frames wait for it (the sync wins over
        the period's deadline), or the held frames reached HOLD_MAX_FRAMES."""
        held = self._held
        if held is None:
            return False
        return len(held) >= HOLD_MAX_FRAMES or (
            self.frames_logged > self.frames_synced and time.monotonic() >= self._sync_due)

    def drain(self) -> None:
        """Write the held frames (in order), and make them durable when a sync is due; holding
        goes on."""
        held = self._held
        if held:
            write = self._write
            for msg in held:
                write(msg)
            held.clear()
        if time.monotonic() >= self._sync_due:
            self.sync()

    def release(self) -> None:
        """Drain and write every later frame at once again."""
        self.drain()
        self._held = None

    def close(self) -> Path:
        if not self._closed:
            self._closed = True
            try:
                self.release()
            finally:
                self._writer.stop()   # BLF: the header gets its object count and file size
                self.frames_synced = self.frames_logged
        return self.path

    def __enter__(self) -> "FrameLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | os.PathLike[str]) -> list[can.Message]:
    fmt = log_format_of(path)
    reader = can.BLFReader(str(path)) if fmt == "blf" else can.ASCReader(str(path))
    try:
        return list(reader)
    finally:
        reader.stop()


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("eha-hil", "python-can", "cantools", "pyserial", "numpy", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def write_session_record(path: str | os.PathLike[str], record: Mapping[str, Any]) -> Path:
    body = {"schema": SESSION_RECORD_SCHEMA, "version": SESSION_RECORD_VERSION, "versions": versions(),
            "argv": list(sys.argv), **record}
    return write_json_atomic(path, body)


def recover_frames(path: str | os.PathLike[str]) -> tuple[list[can.Message], str]:
    """The frames of a log that may have been cut off (a killed session), and how it ended:
    "clean" (read to its end) or a one-line description of where reading stopped. Everything
    before the cut is returned; a file that is not a BLF/ASC log at all is a LogFormatError."""
    p = Path(path)
    fmt = log_format_of(p)
    if not p.is_file():
        raise LogFormatError(f"{p}: no such log file")
    frames: list[can.Message] = []
    try:
        reader = can.BLFReader(str(p)) if fmt == "blf" else can.ASCReader(str(p))
    except Exception as exc:  # noqa: BLE001 - python-can raises several kinds for a bad header
        raise LogFormatError(f"{p}: not a readable {fmt.upper()} log ({type(exc).__name__}: {exc})") from exc
    ended = "clean"
    try:
        for msg in reader:
            frames.append(msg)
    except Exception as exc:  # noqa: BLE001 - a cut-off file ends in whatever the reader trips on
        ended = f"cut off after frame {len(frames)} ({type(exc).__name__})"
    finally:
        reader.stop()
    return frames, ended


def write_frames(path: str | os.PathLike[str], frames: list[can.Message]) -> Path:
    """A complete log of `frames` (directions and timestamps as read), written atomically."""
    p = Path(path)
    fmt = log_format_of(p)
    with atomic_path(p) as tmp:
        writer = can.BLFWriter(tmp) if fmt == "blf" else can.ASCWriter(tmp)
        try:
            for msg in frames:
                writer.on_message_received(msg)
        finally:
            writer.stop()
    return p
