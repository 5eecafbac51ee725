"""A BLF/ASC/MF4 log of a displacement-controlled force test -> the force test it holds
(`eha log2csv`, and `eha discrepancy` given a log). One DBC message carries the DAQ sample;
which message and which of its signals are displacement, force, current and the sample
counter is the caller's to say.

Decoding: every frame of the message id, either direction, is decoded with cantools
(strict: a frame of the wrong length is an error naming it). When the message carries the
project's E2E protection (signals `<message>_CRC` and `<message>_Counter`, attribute
E2EDataID) the CRC-8 of each frame is checked with hil.wire.codec, and a frame that fails is an
error naming its index and time: a converter must not quietly turn a corrupt log into data.

Time: with `--step SIGNAL` (a sample counter in the same frame, unwrapped at its bit width)
t = step * --sample-period-s, which is exact however the frames were delivered; without it
the log's timestamps are used (wall clock: fine for a rig logging at a fixed rate, jittery
for a lockstep HIL session). Samples whose step repeats (a frame logged twice) are dropped;
gaps are reported on stdout and kept as gaps (the time column says where); a gap longer than
the counter's period (128 samples for EHA_DAQ's 7-bit DaqStep) cannot be seen in it.
A frame whose 1-bit `...Saturated` flag is set (EHA_DAQ's DaqSaturated: a value sent at its
range limit) is an error naming the first such frame and their count.
"""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
from cantools.database.errors import Error as CantoolsError

from eha_common.errors import InputError
from hil.wire.codec import DBC_PATH
from hil.wire.e2e import e2e_crc
from hil.wire.log import read_log
from tools.forcetest.file import MIN_SAMPLES, ForceTest


class LogConversionError(InputError):
    """A log that cannot become a force-test file (missing message, corrupt frame, ...)."""


def _load_dbc(path: Path):
    try:
        return cantools.database.load_file(str(path), strict=True)
    except (OSError, CantoolsError) as exc:
        raise LogConversionError(f"{path}: cannot load the DBC: {exc}") from None


def convert(log_path: str | Path, *, message: str, displacement: str, force: str,
            current: str | None = None, step: str | None = None, sample_period_s: float | None = None,
            dbc_path: str | Path = DBC_PATH) -> tuple[ForceTest, dict[str, float]]:
    """The force test in a log, and conversion statistics (frames, dropped repeats, gaps)."""
    log_path, dbc_path = Path(log_path), Path(dbc_path)
    db = _load_dbc(dbc_path)
    try:
        msg = db.get_message_by_name(message)
    except KeyError:
        names = ", ".join(sorted(m.name for m in db.messages))
        raise LogConversionError(f"{dbc_path}: no message {message!r}; it has {names}") from None
    wanted = {"displacement": displacement, "force": force}
    if current:
        wanted["current"] = current
    if step:
        wanted["step"] = step
    have = {s.name for s in msg.signals}
    for role, sig in wanted.items():
        if sig not in have:
            raise LogConversionError(f"{dbc_path}: message {message} has no signal {sig!r} (given for "
                                     f"--{role}); its signals: {', '.join(sorted(have))}")
    if step and not (sample_period_s and sample_period_s > 0):
        raise LogConversionError("--step needs --sample-period-s > 0 (the DAQ sample period)")
    e2e = f"{message}_CRC" in have and "E2EDataID" in (msg.dbc.attributes if msg.dbc else {})
    data_id = int(msg.dbc.attributes["E2EDataID"].value) if e2e else 0
    if not log_path.exists():
        raise LogConversionError(f"{log_path}: no such log file")
    try:
        if log_path.suffix.lower() == ".mf4":
            from tools.outputs.mf4 import read_mf4  # asammdf only where MF4 is read

            frames = read_mf4(log_path)
        else:
            frames = read_log(log_path)
    except InputError:
        raise
    except Exception as exc:  # python-can raises bare exceptions of many kinds on a corrupt log
        raise LogConversionError(f"{log_path}: not a readable {log_path.suffix} log: {type(exc).__name__}: "
                                 f"{exc}") from None
    # a 1-bit signal named ...Saturated flags a sample sent at its range limit (EHA_DAQ's
    # DaqSaturated): such a sample is not a measurement, and the converter does not pass it on
    sat_flags = [s.name for s in msg.signals if s.name.endswith("Saturated") and s.length == 1]
    saturated: list[str] = []
    rows: list[tuple[float, ...]] = []
    n_frames = 0
    for idx, fr in enumerate(frames):
        if fr.arbitration_id != msg.frame_id or fr.is_extended_id != msg.is_extended_frame:
            continue
        n_frames += 1
        data = bytes(fr.data)
        where = f"{log_path}: frame {idx} ({message}, t = {fr.timestamp:.6f} s)"
        if len(data) != msg.length:
            raise LogConversionError(f"{where}: {len(data)} data bytes, the DBC says {msg.length}")
        if e2e and e2e_crc(data_id, data) != data[0]:
            raise LogConversionError(f"{where}: CRC-8 0x{e2e_crc(data_id, data):02X} expected, "
                                     f"got 0x{data[0]:02X}")
        try:
            values = msg.decode(data, decode_choices=False)
        except CantoolsError as exc:
            raise LogConversionError(f"{where}: cannot decode: {exc}") from None
        if any(values[f] for f in sat_flags):
            saturated.append(where)
        rows.append((float(fr.timestamp), *(float(values[wanted[k]]) for k in ("displacement", "force")),
                     float(values[current]) if current else 0.0,
                     float(values[step]) if step else 0.0))
    if saturated:
        raise LogConversionError(f"{saturated[0]}: {'/'.join(sat_flags)} set: a value was at its signal's range "
                                 f"limit ({len(saturated)} such frames); lower the amplitude or widen the range")
    if len(rows) < MIN_SAMPLES:
        raise LogConversionError(f"{log_path}: {len(rows)} frames of {message}, expected at least {MIN_SAMPLES}")
    arr = np.array(rows)
    stats = {"frames": float(n_frames)}
    if step:
        bits = msg.get_signal_by_name(step).length
        raw = arr[:, 4].astype(np.int64)
        d = np.diff(raw) % (1 << bits)
        steps = np.concatenate([[0], np.cumsum(d)])
        keep = np.concatenate([[True], d != 0])
        arr, steps = arr[keep], steps[keep]
        t = steps * float(sample_period_s)
        gaps = np.diff(steps) - 1
        stats.update(repeats_dropped=float(np.sum(~keep)), gaps=float(np.sum(gaps > 0)),
                     samples_missing=float(np.sum(gaps)))
    else:
        t = arr[:, 0] - arr[0, 0]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise LogConversionError(f"{log_path}: frame timestamps do not increase at sample {bad[0] + 1}; "
                                     "give --step SIGNAL --sample-period-s S to time samples by their counter")
    rate = (len(t) - 1) / (t[-1] - t[0])
    meta = {"sample_rate_hz": f"{rate:.6g}", "source": f"{log_path.name} ({message})",
            "timebase": f"{step} x {sample_period_s:g} s" if step else "log timestamps"}
    test = ForceTest(t, arr[:, 1], arr[:, 2], None, arr[:, 3] if current else None, meta, str(log_path))
    return test, stats
