"""MF4 logs: a session run with `--log-format mf4` (one `eha faults` case over the real wire)
leaves its crash-safe BLF and, at its clean stop, an MF4 beside it; every frame reads back with
asammdf and decodes with cantools, and the decoded channels carry the DBC's values and units.
`eha log2mf4` converts a log; a bad or truncated MF4 is exit 2 with one line naming it."""

from __future__ import annotations

import subprocess
import sys

import cantools
import numpy as np
import pytest
from asammdf import MDF

from hil.wire.codec import DBC_PATH
from hil.wire.log import read_log

DB = cantools.database.load_file(str(DBC_PATH))


def _eha(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mf4")
    r = _eha("faults", "--json", str(tmp / "m.json"), "--only", "bad_crc", "--pre", "100", "--window", "10",
             "--post", "110", "--log-format", "mf4")
    assert r.returncode == 0, r.stdout + r.stderr
    return tmp / "faults" / "bad_crc.blf", tmp / "faults" / "bad_crc.mf4"


def test_every_frame_reads_back_from_the_mf4_and_decodes(logged):
    blf, mf4 = logged
    frames = read_log(blf)
    mdf = MDF(str(mf4))
    try:
        ids = mdf.get("CAN_DataFrame.ID")
        dlc = mdf.get("CAN_DataFrame.DLC").samples
        data = mdf.get("CAN_DataFrame.DataBytes").samples
        direction = mdf.get("CAN_DataFrame.Dir").samples
        start = mdf.header.start_time.timestamp()
        assert len(ids.samples) == len(frames) > 2 * 220   # a command and a reply a tick at least
        per_msg: dict[str, list[dict]] = {}
        for i, f in enumerate(frames):
            assert int(ids.samples[i]) == f.arbitration_id and int(dlc[i]) == f.dlc
            payload = bytes(data[i][: int(dlc[i])])
            assert payload == bytes(f.data), i
            assert bool(direction[i]) == (not f.is_rx), i          # 1: sent by the controller
            assert start + float(ids.timestamps[i]) == pytest.approx(f.timestamp, abs=1e-6)
            msg = DB.get_message_by_frame_id(int(ids.samples[i]))
            per_msg.setdefault(msg.name, []).append(msg.decode(payload, decode_choices=False))
        # bad_crc corrupts CRCs on the wire, not the layout: every frame decodes
        assert sum(map(len, per_msg.values())) == len(frames)
        # the decoded channels: the same values as cantools gives for the logged frames, with units
        for name, signal in (("EHA_CMD", "DigipotCode"), ("EHA_SENSOR_A", "AdcSprungAcc"),
                             ("EHA_STATUS", "DesiredForce"), ("EHA_SENSOR_B", "VehicleSpeed")):
            ch = mdf.get(f"{name}.{signal}")
            np.testing.assert_allclose(ch.samples, [v[signal] for v in per_msg[name]], rtol=0, atol=1e-9)
            assert ch.unit == (DB.get_message_by_name(name).get_signal_by_name(signal).unit or "")
        assert mdf.get("EHA_SENSOR_A.AdcSprungAcc").unit == "counts"
        assert mdf.get("EHA_STATUS.DesiredForce").unit == "N"
    finally:
        mdf.close()


def test_log2mf4_converts_and_a_bad_or_truncated_mf4_is_exit_2(logged, tmp_path):
    blf, mf4 = logged
    out = tmp_path / "again.mf4"
    r = _eha("log2mf4", str(blf), "--out", str(out), "--dbc", str(DBC_PATH))
    assert r.returncode == 0, r.stderr
    n = len(read_log(blf))
    assert f"{n} frames -> {out}: {n} decoded" in r.stdout
    cut = tmp_path / "cut.mf4"
    cut.write_bytes(mf4.read_bytes()[: mf4.stat().st_size // 2])
    junk = tmp_path / "junk.mf4"
    junk.write_bytes(b"MDF     not really" * 10)
    for bad in (cut, junk):
        r = _eha("log2mf4", str(bad), "--out", str(tmp_path / "x.mf4"))
        assert r.returncode == 2, (bad, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0] and "MF4" in lines[0] and "Traceback" not in r.stderr
        assert not (tmp_path / "x.mf4").exists()
    r = _eha("log2mf4", str(blf), "--out", str(tmp_path / "x.csv"))
    assert r.returncode == 2 and "--out" in r.stderr
