"""MF4 (ASAM MDF 4) measurement files from frame logs, with asammdf.

python-can's MF4 writer (asammdf underneath) writes its file only when it is closed, so a
killed session would leave nothing: sessions log BLF while they run (hil.wire.log.FrameLog,
crash-safe) and the MF4 is written from that log at a clean stop (`--log-format mf4`), or
later by `eha log2mf4`.

An MF4 written here holds

* the frames, every one in log order, as the ASAM bus-logging channel group `CAN_DataFrame`
  (`CAN_DataFrame.ID`, `.DLC`, `.DataBytes`, `.Dir`: 1 transmitted by the controller, 0
  received), written by python-can's `can.MF4Writer`, so python-can's `MF4Reader`, asammdf's
  bus-logging tools and CANape read them as frames;
* the decoded signals: one channel group per DBC message that occurs in the log (acquisition
  name the message's), one channel `MESSAGE.Signal` per signal with the DBC's unit and scaling
  applied, so asammdf's viewer shows physical values.

The measurement starts at the first frame's time (the header's start time); channel times are
seconds from it. asammdf is imported here only, and this module only where MF4 is used.
"""

from __future__ import annotations

import gc
import importlib
import os
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import can
import cantools
import numpy as np
from cantools.database.errors import Error as CantoolsError

from eha_common.errors import InputError
from hil.wire.codec import DBC_PATH
from hil.wire.log import LOG_FORMATS, read_log, recover_frames

FRAMES_GROUP = "CAN_DataFrame"


class Mf4FormatError(InputError):
    """An MF4 file that cannot be read back as frames (not MDF, truncated, no CAN_DataFrame)."""


def mf4_backend():
    """python-can's MF4 module with asammdf loaded. Processes of this project import can without
    asammdf (eha_common.deferred_asammdf); the first MF4 use imports it and reloads python-can's
    MF4 module, whose classes then work."""
    import asammdf  # noqa: F401 - loaded for can.io.mf4
    import can.io.mf4 as backend

    if backend.asammdf is None:
        backend = importlib.reload(backend)
    return backend


def _load_dbc(path: str | Path):
    try:
        return cantools.database.load_file(str(path), strict=True)
    except (OSError, CantoolsError) as exc:
        raise Mf4FormatError(f"{path}: cannot load the DBC: {exc}") from None


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def write_mf4(out: str | os.PathLike[str], frames: list[can.Message], dbc_path: str | Path = DBC_PATH) -> dict:
    """Write `frames` (and their decoded signals) to `out` atomically. Returns counts: frames,
    decoded frames, frames whose id the DBC does not have, frames that did not decode."""
    backend = mf4_backend()
    from asammdf import MDF, Signal

    if not frames:
        raise Mf4FormatError(f"{out}: no frames to write")
    db = _load_dbc(dbc_path)
    out = Path(out)
    t0 = float(frames[0].timestamp)
    counts = {"frames": len(frames), "decoded": 0, "unknown_id": 0, "undecodable": 0, "messages": 0, "signals": 0}
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as tmpdir:
        raw_tmp = Path(tmpdir) / "frames.mf4"
        writer = backend.MF4Writer(str(raw_tmp))
        # the measurement starts at the first frame, not when the writer was made (python-can
        # stores times relative to its own start; its reader adds the header's start back)
        writer._mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)
        writer._start_time = writer.last_timestamp = t0
        try:
            for f in frames:
                writer.on_message_received(f)
        finally:
            writer.stop()
        per_msg: dict[str, tuple[list[float], list[dict]]] = {}
        for f in frames:
            try:
                msg = db.get_message_by_frame_id(f.arbitration_id)
            except KeyError:
                counts["unknown_id"] += 1
                continue
            try:
                values = msg.decode(bytes(f.data), decode_choices=False)
            except CantoolsError:
                counts["undecodable"] += 1
                continue
            times, rows = per_msg.setdefault(msg.name, ([], []))
            times.append(float(f.timestamp) - t0)
            rows.append(values)
            counts["decoded"] += 1
        mdf = MDF(str(raw_tmp))
        try:
            for name, (times, rows) in per_msg.items():
                msg = db.get_message_by_name(name)
                t = np.asarray(times)
                sigs = [Signal(np.asarray([float(r[s.name]) for r in rows]), t, name=f"{name}.{s.name}",
                               unit=s.unit or "", comment=(s.comment or f"{name} {s.name}"))
                        for s in msg.signals]
                mdf.append(sigs, acq_name=name,
                           comment=f"{name} (0x{msg.frame_id:X}) decoded with {Path(dbc_path).name}")
                counts["messages"] += 1
                counts["signals"] += len(sigs)
            saved = Path(mdf.save(str(Path(tmpdir) / "out.mf4"), overwrite=True))
        finally:
            mdf.close()
        os.chmod(saved, 0o666 & ~_umask())
        os.replace(saved, out)   # the same directory: the file appears whole or not at all
    return counts


def _open_mdf(p: Path):
    """asammdf's MDF(p), or None and why. A file it fails to open leaves a half-made object
    whose destructor complains on stderr; that complaint is not shown (the error is)."""
    from asammdf import MDF

    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    err = ""
    try:
        try:
            return MDF(str(p)), ""
        except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds for a bad or cut-off file
            err = f"{type(exc).__name__}: {exc}"
        gc.collect()
        return None, err
    finally:
        sys.unraisablehook = hook


def read_mf4(path: str | os.PathLike[str]) -> list[can.Message]:
    """The frames of an MF4 file (its CAN_DataFrame group), in order, read with asammdf.
    A file that is not MDF, is cut off or holds no CAN frames is an Mf4FormatError."""
    p = Path(path)
    if not p.is_file():
        raise Mf4FormatError(f"{p}: no such MF4 file")
    mdf, err = _open_mdf(p)
    if mdf is None:
        raise Mf4FormatError(f"{p}: not a readable MF4 file ({err})")
    try:
        try:
            ids = mdf.get(f"{FRAMES_GROUP}.ID")
            dlc = mdf.get(f"{FRAMES_GROUP}.DLC").samples
            data = mdf.get(f"{FRAMES_GROUP}.DataBytes").samples
            direction = mdf.get(f"{FRAMES_GROUP}.Dir").samples
            ide = mdf.get(f"{FRAMES_GROUP}.IDE").samples
        except Exception as exc:  # noqa: BLE001 - a missing channel or a cut-off data block
            raise Mf4FormatError(f"{p}: no readable {FRAMES_GROUP} channel group ({type(exc).__name__}: "
                                 f"{exc})") from None
        start = mdf.header.start_time.timestamp()
        n = len(ids.samples)
        if not (len(dlc) == len(data) == len(direction) == len(ide) == n):
            raise Mf4FormatError(f"{p}: {FRAMES_GROUP} channels of different lengths (cut off?)")
        return [can.Message(timestamp=start + float(ids.timestamps[i]), arbitration_id=int(ids.samples[i]),
                            is_extended_id=bool(ide[i]), dlc=int(dlc[i]), data=bytes(data[i][:int(dlc[i])]),
                            is_rx=not bool(direction[i]), channel=1)
                for i in range(n)]
    finally:
        mdf.close()


def read_frames(path: str | os.PathLike[str]) -> tuple[list[can.Message], str]:
    """The frames of a BLF/ASC log (what is there of a cut-off one, and how it ended) or of an
    MF4 file (whole, or an error)."""
    p = Path(path)
    suffix = p.suffix.lower().lstrip(".")
    if suffix in ("mf4", "mdf"):
        return read_mf4(p), "clean"
    if suffix not in LOG_FORMATS:
        raise Mf4FormatError(f"{p}: expected a .blf, .asc or .mf4 log (got {p.suffix!r})")
    return recover_frames(p)


def log_to_mf4(log: str | os.PathLike[str], out: str | os.PathLike[str] | None = None,
               dbc_path: str | Path = DBC_PATH) -> tuple[Path, dict]:
    """A session's BLF/ASC log as MF4 (default: beside it, suffix .mf4), read back to check
    that every frame is there."""
    log = Path(log)
    out = Path(out) if out is not None else log.with_suffix(".mf4")
    frames = read_log(log)
    counts = write_mf4(out, frames, dbc_path)
    back = read_mf4(out)
    if len(back) != len(frames):
        raise Mf4FormatError(f"{out}: {len(back)} frames read back, {len(frames)} written")
    return out, counts
