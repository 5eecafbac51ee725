"""The calibration file and the plant side's sensor model (plant_sim.sensors): the same file
drives the firmware's conversion, so counts -> value in the firmware inverts value -> counts."""

from array import array

import numpy as np
import pytest

from firmware_py import hal as H
from firmware_py.controller import Controller
from plant_sim.sensors import DEFAULT_CALIBRATION, CalibrationError, SensorModel, load_calibration


def test_firmware_reads_back_what_the_sensor_model_writes():
    """No noise: every channel's firmware value is within half an LSB (+ float32) of the truth."""
    cal = load_calibration()
    truth = [3.3, -20.0, 0.0123, 7.25, 12.5]
    counts = [int(ch.counts(v)) for ch, v in zip(cal.channels, truth)]
    ctl = Controller()
    ctl.step(H.HAL_OK, array("H", counts), H.HAL_OK, 2000)
    got = list(ctl._y[:3]) + [ctl._f32[3], ctl._y[3]]
    for ch, v, g in zip(cal.channels, truth, got):
        assert abs(g - v) <= 0.5 * ch.unit_per_count * (1 + 1e-6) + 1e-6 * abs(v), ch.name


def test_noise_quantisation_and_saturation():
    cal = load_calibration()
    sm = SensorModel(cal, seed=3)
    samples = np.array([sm.adc_counts_from_values([0.0, 0.0, 0.0, 5.0, 0.0]) for _ in range(4000)])
    for i, ch in enumerate(cal.channels):
        sd = samples[:, i].std() * ch.unit_per_count
        expected = np.hypot(ch.noise_sigma, ch.unit_per_count / np.sqrt(12.0))
        assert sd == pytest.approx(expected, rel=0.15), ch.name
        assert samples[:, i].dtype.kind == "i"
    # a healthy sensor far past its range reads its own full-scale output (10 % or 90 % of the
    # 3.0 V reference for the ratiometric parts, the 2.7 V clamp for the divider), inside the
    # valid band: told apart from an open or shorted input (the converter's rails)
    sat = sm.adc_counts_from_values([1e3, -1e4, 1.0, 100.0, -1e3])
    for n, fraction in zip(sat, (0.9, 0.1, 0.9, 2.7 / 3.0, 0.1)):
        assert abs(n - fraction * 4095) <= 0.5
    for ch, n in zip(cal.channels, sat):
        assert ch.valid_min_count <= n <= ch.valid_max_count and n not in (0, 4095), ch.name


def test_speed_input_counts():
    sp = load_calibration().speed
    assert sp.counts(20.0) == 2000
    assert sp.counts(-1.0) == 0 and sp.counts(1e6) == sp.max_count


@pytest.mark.parametrize("edit,field", [
    (("sensitivity_v_per_unit = 0.012", "sensitivity_v_per_unit = 0.0"), "sensitivity_v_per_unit"),
    (("valid_max_count = 3890", "valid_max_count = 5000"), "valid band"),
    (("valid_max_count = 3890", "valid_max_count = 3600"), "outside the valid band"),
    (("output_max_v = 2.7", "output_max_v = 3.5"), "output range"),
    (("noise_sigma = 0.05\n", "noise_sigma = \"low\"\n"), "noise_sigma"),
    (("bits = 12", "bits = 12\nextra = 1"), "extra"),
    (("units_per_m_s = 100", "units_per_m_s = 0"), "units_per_m_s"),
])
def test_bad_calibration_names_the_file_and_field(tmp_path, edit, field):
    src = DEFAULT_CALIBRATION.read_text(encoding="utf-8")
    assert edit[0] in src
    bad = tmp_path / "cal.toml"
    bad.write_text(src.replace(edit[0], edit[1], 1), encoding="utf-8")
    with pytest.raises(CalibrationError) as ei:
        load_calibration(bad)
    assert str(bad) in str(ei.value) and field in str(ei.value)


def test_calibration_hash_ignores_comments_but_not_values(tmp_path):
    src = DEFAULT_CALIBRATION.read_text(encoding="utf-8")
    a = tmp_path / "a.toml"
    a.write_text("# another comment\n" + src, encoding="utf-8")
    b = tmp_path / "b.toml"
    b.write_text(src.replace("noise_sigma = 0.3", "noise_sigma = 0.31"), encoding="utf-8")
    h = load_calibration().hash
    assert load_calibration(a).hash == h != load_calibration(b).hash
