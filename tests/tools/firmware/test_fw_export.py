"""`eha export`: the C header compiles with gcc -std=c99 -Wall -Werror, and the golden vectors
replay through the tick with every output matching exactly."""

import subprocess
import sys
from array import array
from pathlib import Path

import pytest

from firmware_py import constants as C
from firmware_py.controller import Controller
from tools.commands.export import HEADER_NAME, SCENARIOS, render_header
from tools.firmware.export import FIRMWARE_C_DIR, VECTOR_COLUMNS, read_vectors

# the golden vectors are the firmware's (tests/firmware/golden, read by the C tests too)
GOLDEN = Path(__file__).resolve().parents[2] / "firmware" / "golden"


def replay(path: Path) -> int:
    """Replay one vector file through a fresh controller; return the number of ticks checked."""
    meta, rows = read_vectors(path)
    assert meta["firmware_param_hash"] == C.PARAM_HASH, f"{path}: stale vectors, run `eha export`"
    assert meta["calibration_hash"] == C.CALIBRATION_HASH and meta["design_hash"] == C.DESIGN_HASH
    ctl = Controller(policy=int(meta["policy"]))
    counts = array("H", bytes(10))
    f32 = array("f", [0.0])
    for row in rows:
        tick, adc_status = row[0], row[1]
        for i in range(5):
            counts[i] = row[2 + i]
        ctl.step(adc_status, counts, row[7], row[8], row[9], row[10])
        got = [ctl.digipot_code, int(ctl.gate_a), int(ctl.gate_b), ctl.fault, ctl.em_state, ctl.adc_clipped,
               ctl.drive_mode, ctl.mode_rejects]
        assert got == row[11:19], f"{path.name} tick {tick}: outputs {got}, vectors {row[11:19]}"
        floats = [ctl.force_cmd_n, *ctl.estimate]
        for name, g, want in zip(("force_cmd_n", "x0", "x1", "x2", "x3", "x4"), floats, row[19:]):
            f32[0] = want
            assert f32[0] == want, f"{path.name} tick {tick}: {name} {want!r} is not a float32 value"
            assert g == want, f"{path.name} tick {tick}: {name} {g!r} != {want!r}"
    return len(rows)


@pytest.mark.parametrize("name", [s.name for s in SCENARIOS])
def test_committed_golden_vectors_replay_exactly(name):
    assert replay(GOLDEN / "vectors" / f"{name}.csv") > 0


def test_golden_vectors_cover_every_input_reachable_fault_and_both_thresholds():
    faults = 0
    for sc in SCENARIOS:
        _, rows = read_vectors(GOLDEN / "vectors" / f"{sc.name}.csv")
        for r in rows:
            faults |= r[VECTOR_COLUMNS.index("fault")]
    assert faults == 0x7F          # all bits but FAULT_INTERNAL
    _, rows = read_vectors(GOLDEN / "vectors" / "supercap_cycle.csv")
    states = [r[VECTOR_COLUMNS.index("em_state")] for r in rows]
    assert states.count(2) >= 2 and states.count(4) >= 2   # through 9 V and through 4 V


def test_committed_header_is_current():
    assert (GOLDEN / HEADER_NAME).read_text(encoding="utf-8") == render_header()


def test_header_compiles_with_gcc_c99_wall_werror(tmp_path, gcc):
    (tmp_path / HEADER_NAME).write_text(render_header(), encoding="utf-8")
    src = tmp_path / "use.c"
    src.write_text('#include "eha_firmware.h"\n'
                   "float first_gain(void) { return EHA_CAL_REFERENCE.gt_mode_k[EHA_MODE_BALANCED][0][0]\n"
                   "    + EHA_CAL_REFERENCE.adc_zero_count[EHA_ADC_DEFLECTION]; }\n"
                   "unsigned passive(void) { return EHA_CAL_REFERENCE.digipot_passive_code + EHA_FAULT_INTERNAL; }\n",
                   encoding="utf-8")
    for target in (["-x", "c", str(tmp_path / HEADER_NAME)], [str(src)]):
        r = subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-fsyntax-only", "-I", str(tmp_path),
                            "-I", str(FIRMWARE_C_DIR), *target], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


def test_eha_export_cli_writes_replayable_vectors(tmp_path):
    out = tmp_path / "exp"
    c_dir = tmp_path / "c"
    c_dir.mkdir()
    r = subprocess.run([sys.executable, "-m", "tools.cli", "export", "--out", str(out), "--only", "fault_speed_invalid",
                        "--only", "bump", "--c-dir", str(c_dir)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # what the command writes is what is committed: the header and each vector file, byte for byte
    committed_header = (GOLDEN / HEADER_NAME).read_text(encoding="utf-8")
    assert (out / HEADER_NAME).read_text(encoding="utf-8") == committed_header
    assert (c_dir / HEADER_NAME).read_text(encoding="utf-8") == committed_header
    written = sorted(p.name for p in (out / "vectors").iterdir())
    assert written == ["bump.csv", "fault_speed_invalid.csv"]
    for name in written:
        assert (out / "vectors" / name).read_bytes() == (GOLDEN / "vectors" / name).read_bytes(), name
    # a current C header is left as it is (its time stamp drives the make rebuild)
    stamp = (c_dir / HEADER_NAME).stat().st_mtime_ns
    r = subprocess.run([sys.executable, "-m", "tools.cli", "export", "--out", str(out), "--only", "bump",
                        "--c-dir", str(c_dir)], capture_output=True, text=True)
    assert r.returncode == 0 and "is current" in r.stdout and (c_dir / HEADER_NAME).stat().st_mtime_ns == stamp
    r = subprocess.run([sys.executable, "-m", "tools.cli", "export", "--out", str(out),
                        "--c-dir", str(tmp_path / "no")], capture_output=True, text=True)
    assert r.returncode == 2 and "--c-dir" in r.stderr
    for name in ("fault_speed_invalid", "bump"):
        assert replay(out / "vectors" / f"{name}.csv") > 0
    # bad --out: a file in the way
    f = tmp_path / "file"
    f.write_text("x", encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "export", "--out", str(f)], capture_output=True, text=True)
    assert r.returncode == 2 and "--out" in r.stderr


def test_hung_converter_vector_trips_adc_stuck_within_five_ticks():
    from firmware_py.controller import FAULT_ADC_STUCK
    _, rows = read_vectors(GOLDEN / "vectors" / "fault_adc_all_frozen.csv")
    first = next(i for i, r in enumerate(rows) if r[VECTOR_COLUMNS.index("fault")])
    assert rows[first][VECTOR_COLUMNS.index("fault")] & FAULT_ADC_STUCK
    assert 100 < first <= 105          # frozen from tick 100


def test_header_lists_every_policy():
    text = (GOLDEN / "eha_firmware.h").read_text()
    for name in ("EHA_POLICY_LQG", "EHA_POLICY_PAPER_RULE", "EHA_POLICY_PASSIVE"):
        assert f"#define {name} " in text
