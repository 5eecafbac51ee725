"""`eha log2csv`: a real BLF/ASC log of DAQ frames (python-can writers, a DBC loaded by
cantools, E2E CRC-8 from hil.wire.codec) -> the force-test CSV, then `eha discrepancy` names the
effect that was switched on in the plant's bench-test mode (plant_sim.bench.BenchPlant).

The DAQ message here is the test's own rig DBC (`--dbc`): the converter is told which
message and signals carry the sample, as for a rig with its own DBC."""

from __future__ import annotations

import json
import subprocess
import sys

import can
import cantools
import numpy as np
import pytest

from hil.wire.e2e import e2e_crc
from plant_sim.bench import SWEEP_16S, BenchPlant
from plant_sim.params import load_params
from tools.forcetest.file import read_forcetest

RIG_DBC = """VERSION "rig-daq-test 1"

NS_ :
\tCM_
\tBA_DEF_
\tBA_
\tBA_DEF_DEF_

BS_:

BU_: RIG PC

BO_ 768 RIG_DAQ: 8 RIG
 SG_ RIG_DAQ_CRC : 0|8@1+ (1,0) [0|255] "" PC
 SG_ RIG_DAQ_Counter : 8|4@1+ (1,0) [0|14] "" PC
 SG_ Step : 12|12@1+ (1,0) [0|4095] "" PC
 SG_ Displacement : 24|16@1- (2e-06,0) [-0.065536|0.065534] "m" PC
 SG_ Force : 40|16@1- (0.25,0) [-8192|8191.75] "N" PC
 SG_ Current : 56|8@1- (0.1,0) [-12.8|12.7] "A" PC

BO_ 769 RIG_STATUS: 8 RIG
 SG_ Temperature : 0|8@1+ (1,0) [0|255] "degC" PC

BA_DEF_ BO_ "E2EDataID" INT 0 65535;
BA_DEF_DEF_ "E2EDataID" 0;
BA_ "E2EDataID" BO_ 768 12288;
"""

PARAMS = load_params("paper_table1").with_values(eha={"rotor_inertia_kg_m2": 0.0},
                                                  effects={"coulomb_friction_n": 60.0})


def eha(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=240)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    dbc = d / "rig.dbc"
    dbc.write_text(RIG_DBC)
    db = cantools.database.load_file(str(dbc), strict=True)
    msg = db.get_message_by_name("RIG_DAQ")
    run = BenchPlant(PARAMS, SWEEP_16S).run()
    rng = np.random.default_rng(5)
    force = run["force_N"] + rng.normal(0.0, 3.0, len(run["force_N"]))
    frames = []
    t_wall = 100.0
    for k in range(len(force)):
        data = bytearray(msg.encode({"RIG_DAQ_CRC": 0, "RIG_DAQ_Counter": k % 15, "Step": k % 4096,
                                     "Displacement": float(np.clip(run["displacement_m"][k], -0.0655, 0.0655)),
                                     "Force": float(force[k]), "Current": float(run["current_A"][k])},
                                    strict=False))
        data[0] = e2e_crc(12288, data)
        t_wall += 1e-3 + rng.uniform(-3e-4, 3e-4)  # the logger's wall clock jitters
        frames.append(can.Message(timestamp=t_wall, arbitration_id=768, is_extended_id=False, data=data,
                                  is_rx=True))
        if k % 500 == 0:
            frames.append(can.Message(timestamp=t_wall, arbitration_id=769, is_extended_id=False,
                                      data=bytes(8), is_rx=True))
    frames.insert(2001, frames[2000])  # one frame logged twice
    return d, dbc, frames, run


def _write(path, frames):
    writer = can.BLFWriter(str(path)) if path.suffix == ".blf" else can.ASCWriter(str(path))
    for fr in frames:
        writer.on_message_received(fr)
    writer.stop()
    return path


ARGS = ("--message", "RIG_DAQ", "--displacement", "Displacement", "--force", "Force", "--current", "Current")


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_log_to_csv_to_named_effect(rig, suffix, tmp_path):
    d, dbc, frames, run = rig
    log = _write(tmp_path / f"session{suffix}", frames)
    csv = tmp_path / "force.csv"
    proc = eha("log2csv", str(log), "--out", str(csv), "--dbc", str(dbc), *ARGS,
               "--step", "Step", "--sample-period-s", "0.001")
    assert proc.returncode == 0, proc.stderr
    assert "1 repeated frames dropped, 0 gaps" in proc.stdout
    test = read_forcetest(csv)
    n = len(run["time_s"])
    assert len(test) == n
    assert np.allclose(test.time_s, np.arange(n) * 1e-3)            # the 12-bit step unwrapped
    assert np.max(np.abs(test.displacement_m - run["displacement_m"])) <= 1.01e-6
    assert np.max(np.abs(test.current_a - run["current_A"])) <= 0.051
    if suffix == ".asc":
        return  # the decoding is the same; run the workflow once
    out = tmp_path / "disc.json"
    proc = eha("discrepancy", str(csv), "--json", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert [e["name"] for e in report["effects"]] == ["coulomb_friction"]
    assert report["effects"][0]["parameters"]["friction_n"] == pytest.approx(60.0, rel=0.05)


def test_timestamps_as_timebase_and_bad_logs(rig, tmp_path):
    d, dbc, frames, _ = rig
    log = _write(tmp_path / "s.blf", frames)
    # without --step the (jittery, here also repeated) wall clock is refused, naming the place
    proc = eha("log2csv", str(log), "--out", str(tmp_path / "x.csv"), "--dbc", str(dbc), *ARGS)
    repeat_at = sum(1 for f in frames[:2002] if f.arbitration_id == 768) - 1  # the second copy
    assert proc.returncode == 2 and f"do not increase at sample {repeat_at};" in proc.stderr
    assert not (tmp_path / "x.csv").exists()
    bad = list(frames)
    corrupt = bytearray(bad[300].data)
    corrupt[4] ^= 0x10
    bad[300] = can.Message(timestamp=bad[300].timestamp, arbitration_id=768, is_extended_id=False, data=corrupt)
    log2 = _write(tmp_path / "corrupt.blf", bad)
    proc = eha("log2csv", str(log2), "--out", str(tmp_path / "y.csv"), "--dbc", str(dbc), *ARGS,
               "--step", "Step", "--sample-period-s", "0.001")
    assert proc.returncode == 2
    assert "frame 300 (RIG_DAQ" in proc.stderr and "CRC-8" in proc.stderr
    assert not (tmp_path / "y.csv").exists()
    proc = eha("log2csv", str(log), "--out", str(tmp_path / "z.csv"), "--dbc", str(dbc), "--message", "DAQ",
               "--displacement", "Displacement", "--force", "Force")
    assert proc.returncode == 2 and "no message 'DAQ'" in proc.stderr and "RIG_DAQ" in proc.stderr
    proc = eha("log2csv", str(log), "--out", str(tmp_path / "z.csv"), "--dbc", str(dbc), "--message", "RIG_DAQ",
               "--displacement", "Position", "--force", "Force")
    assert proc.returncode == 2 and "no signal 'Position'" in proc.stderr
    proc = eha("log2csv", str(tmp_path / "s.txt"), "--out", str(tmp_path / "z.csv"), "--dbc", str(dbc), *ARGS)
    assert proc.returncode == 2


def test_hil_daq_defaults_and_saturated_samples_refused(tmp_path):
    """EHA_DAQ frames of the HIL wire convert with the defaults (7-bit DaqStep unwrapped); a
    sample flagged DaqSaturated is refused, naming the frame, not passed on as data."""
    from hil.wire.codec import FrameCodec
    codec = FrameCodec()
    n = 400
    frames = []
    for k in range(n):
        x = 0.03 * np.sin(2 * np.pi * k / 1000)
        sig = {"DaqSaturated": 0, "DaqStep": k % 128, "DaqDisplacement": round(x, 5),
               "DaqForce": round(13000 * x, 1), "DaqCurrent": 0.0}
        fr = codec.encode("EHA_DAQ", sig, k % 15)
        frames.append(can.Message(timestamp=1.0 + k * 1e-3, arbitration_id=fr.arbitration_id,
                                  is_extended_id=False, data=fr.data))
    good = _write(tmp_path / "bench.blf", frames)
    csv = tmp_path / "bench.csv"
    proc = eha("log2csv", str(good), "--out", str(csv))
    assert proc.returncode == 0, proc.stderr
    test = read_forcetest(csv)
    assert np.allclose(test.time_s, np.arange(n) * 1e-3)
    assert np.allclose(test.force_n, 13000 * test.displacement_m, atol=13000 * 0.5e-5 + 0.05 + 1e-9)
    sat = codec.encode("EHA_DAQ", {"DaqSaturated": 1, "DaqStep": 120, "DaqDisplacement": 0.04095,
                                   "DaqForce": 3276.7, "DaqCurrent": 0.0}, 0)
    frames[120] = can.Message(timestamp=frames[120].timestamp, arbitration_id=sat.arbitration_id,
                              is_extended_id=False, data=sat.data)
    bad = _write(tmp_path / "sat.blf", frames)
    proc = eha("log2csv", str(bad), "--out", str(tmp_path / "sat.csv"))
    assert proc.returncode == 2
    assert "frame 120 (EHA_DAQ" in proc.stderr and "DaqSaturated" in proc.stderr and "(1 such frames)" in proc.stderr
    assert not (tmp_path / "sat.csv").exists()
