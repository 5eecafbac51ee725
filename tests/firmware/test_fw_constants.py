"""The generated constants module is up to date with its three sources."""

import subprocess
import sys
from pathlib import Path

from firmware_py import constants, hal
from plant_sim.params import load_params
from plant_sim.sensors import load_calibration
from tools.gains import CONSTANTS_FILE, generate, load_design


def test_hashes_match_the_sources():
    design = load_design()
    assert constants.DESIGN_HASH == design.hash
    assert constants.PARAM_SET_SOURCE == design.params
    assert constants.PARAM_HASH == load_params(constants.PARAM_SET_SOURCE).hash
    assert constants.CALIBRATION_HASH == load_calibration().hash


def test_committed_module_is_what_eha_gains_writes():
    text, _ = generate()
    assert Path(CONSTANTS_FILE).read_text(encoding="utf-8") == text, "run `eha gains` and commit"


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
