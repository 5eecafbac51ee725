"""The generated constants module is up to date with its three sources.

"Up to date" is judged as the firmware sees it (tools.firmware.constcheck): source hashes and integers
exactly, floats within 2 float32 ulps, so another machine's LAPACK rounding passes and a real
change of a source fails, naming the constant."""

import subprocess
import sys
from pathlib import Path

from firmware_py import constants, hal
from plant_sim.params import load_params
from plant_sim.sensors import load_calibration
from tools.commands.gains import CONSTANTS_FILE, generate, stale_constants
from tools.firmware.constcheck import FLOAT32_ULPS, Preimage, compare_constants, read_module_constants, ulp32
from tools.firmware.gains import load_design

DATA = Path(load_params("paper_table1").source).parent


def test_hashes_match_the_sources():
    design = load_design()
    assert constants.DESIGN_HASH == design.hash
    assert constants.PARAM_SET_SOURCE == design.params
    assert constants.PARAM_HASH == load_params(constants.PARAM_SET_SOURCE).hash
    assert constants.CALIBRATION_HASH == load_calibration().hash


def test_committed_module_is_what_eha_gains_writes():
    fresh = generate()
    assert stale_constants(CONSTANTS_FILE, fresh) == [], "run `eha gains` and commit"
    # the same names in the same order: a renamed or added constant is a real change
    assert list(read_module_constants(CONSTANTS_FILE)) == list(fresh.constants)


def test_a_perturbation_of_one_part_in_1e10_passes_and_one_in_1e5_fails():
    fresh = generate()
    def scaled(f):
        return {k: (tuple(v * f if isinstance(v, float) else v for v in val) if isinstance(val, tuple)
                    else val * f if isinstance(val, float) else val) for k, val in fresh.constants.items()}
    assert compare_constants(scaled(1 + 1e-10), fresh.constants, fresh.preimages) == []
    diffs = compare_constants(scaled(1 + 1e-5), fresh.constants, fresh.preimages)
    names = {d.split(":")[0] for d in diffs}
    assert {"GT_K", "GT_M", "EHA_KC", "CONTROL_PERIOD_S"} <= names
    k = next(d for d in diffs if d.startswith("GT_K:"))
    assert "1e-05 relative" in k and f"{FLOAT32_ULPS} float32 ulps" in k


def test_hashes_and_integers_compare_exactly():
    fresh = generate()
    for name, bad in (("PARAM_HASH", "0" * 16), ("EM_DEAD_TICKS", fresh.constants["EM_DEAD_TICKS"] + 1),
                      ("DIGIPOT_PASSIVE_CODE", fresh.constants["DIGIPOT_PASSIVE_CODE"] + 1)):
        committed = {**fresh.constants, name: bad}
        assert [d.split(":")[0] for d in compare_constants(committed, fresh.constants, fresh.preimages)] == [name]


def test_a_derived_integer_may_differ_by_one_only_at_its_rounding_edge():
    fresh = {"DIGIPOT_PASSIVE_CODE": 20}
    at_edge = {"DIGIPOT_PASSIVE_CODE": Preimage(19.5 + 2 * ulp32(19.5) / 4, "round")}
    inside = {"DIGIPOT_PASSIVE_CODE": Preimage(19.6, "round")}
    assert compare_constants({"DIGIPOT_PASSIVE_CODE": 19}, fresh, at_edge) == []
    assert compare_constants({"DIGIPOT_PASSIVE_CODE": 19}, fresh, inside) != []
    assert compare_constants({"DIGIPOT_PASSIVE_CODE": 18}, fresh, at_edge) != []
    floor_edge = {"SPEED_VALID_MAX_COUNT": Preimage(6000.0 - ulp32(6000.0), "floor")}
    assert compare_constants({"SPEED_VALID_MAX_COUNT": 6000}, {"SPEED_VALID_MAX_COUNT": 5999}, floor_edge) == []


def test_eha_gains_check_names_the_constant_a_changed_parameter_moves(tmp_path):
    src = (DATA / "paper_table1.toml").read_text(encoding="utf-8")
    assert "piston_area_m2 = 7.66e-4" in src
    changed = tmp_path / "paper_table1.toml"
    changed.write_text(src.replace("piston_area_m2 = 7.66e-4", "piston_area_m2 = 7.67e-4"), encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "gains", "--check", "--params", str(changed)],
                       capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert "out of date" in lines[0]
    named = {ln.strip().split(":")[0] for ln in lines[1:]}
    assert {"PARAM_HASH", "EHA_KC", "EHA_N_PER_A", "GT_M", "GT_L"} <= named
    assert "CALIBRATION_HASH" not in named and "EM_DEAD_TICKS" not in named


def test_calibration_constants_follow_the_file():
    cal = load_calibration()
    assert cal.names == hal.ADC_CHANNEL_NAMES
    for i, ch in enumerate(cal.channels):
        assert constants.ADC_ZERO_COUNT[i] == ch.zero_count
        assert constants.ADC_UNIT_PER_COUNT[i] == ch.unit_per_count
        assert constants.ADC_VALID_MIN[i] == ch.valid_min_count
        assert constants.ADC_VALID_MAX[i] == ch.valid_max_count
    # round trip through the sensor model's conversion: 1 LSB resolution
    defl = cal.channel("deflection")
    assert abs(float(defl.value(defl.counts(0.0123))) - 0.0123) <= defl.unit_per_count / 2


def test_eha_gains_check_and_bad_design_file(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "tools.cli", "gains", "--check"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    bad = tmp_path / "fw.toml"
    src = (Path(CONSTANTS_FILE).parent / "firmware.toml").read_text(encoding="utf-8")
    bad.write_text(src.replace("dead_ticks = 2", "dead_ticks = 0"), encoding="utf-8")
    out = tmp_path / "c.py"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "gains", "--design", str(bad), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "dead_ticks" in r.stderr and str(bad) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
