"""Logs of a HIL session: every frame in both directions, and the session record.

* `FrameLog`: a BLF (default) or ASC log through python-can's writers (`can.BLFWriter`,
  `can.ASCWriter`). Transmitted frames are logged with `is_rx=False` (the BLF direction flag),
  received ones with `is_rx=True`; the timestamp is the wall clock at send/receive. The log
  is written beside its target as `.<name>.*.part` and renamed onto the target by `close()`,
  also when the session ended with an error: the frames up to that point are whole and kept
  (only a killed process leaves the `.part` behind, never a half file under the target name).
* `read_log(path)`: the frames back (`can.BLFReader` / `can.ASCReader`).
* `write_session_record(path, record)`: the session record JSON (configuration, parameter
  hash, versions, metrics, fault events), written atomically with plant_sim.fileio.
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

from plant_sim.errors import InputError
from plant_sim.fileio import atomic_path, write_json_atomic

LOG_FORMATS = ("blf", "asc")
SESSION_RECORD_SCHEMA = "eha-hil-session"
SESSION_RECORD_VERSION = 1


class LogFormatError(InputError):
    pass


def log_format_of(path: str | os.PathLike[str]) -> str:
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in LOG_FORMATS:
        raise LogFormatError(f"{path}: log format from the suffix must be one of .blf, .asc (got {Path(path).suffix!r})")
    return fmt


class FrameLog:
    """Every frame of a session, in order, to a BLF or ASC file."""

    def __init__(self, path: str | os.PathLike[str], *, channel: int = 1) -> None:
        self.path = Path(path)
        self.format = log_format_of(self.path)
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        if self.format == "blf":
            self._writer: can.io.generic.MessageWriter = can.BLFWriter(self._tmp, channel=channel)
        else:
            self._writer = can.ASCWriter(self._tmp, channel=channel)
        self.frames_logged = 0
        self._closed = False

    def tx(self, msg: can.Message) -> None:
        msg.is_rx = False
        msg.timestamp = time.time()
        self._writer.on_message_received(msg)
        self.frames_logged += 1

    def rx(self, msg: can.Message) -> None:
        msg.is_rx = True
        self._writer.on_message_received(msg)
        self.frames_logged += 1

    def close(self) -> Path:
        if not self._closed:
            self._closed = True
            self._writer.stop()
            self._atomic.__exit__(None, None, None)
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
