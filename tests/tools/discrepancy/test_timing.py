"""The channel timing of the discrepancy workflow (tools.discrepancy.timing): the fractional
shift is exact on a band-limited signal and leaves white noise its variance; a sub-sample lag
between the force and the displacement (generator B's integrating force ADC) is estimated,
aligned before the nominal fit and reported as a timing note; an in-step record is left alone;
and a genuine sensor delay of a sample and a half is not aligned away but named."""

from __future__ import annotations

import math

import bench_files
import numpy as np
import pytest

from plant_sim.params import load_params
from tools.discrepancy import analyse
from tools.discrepancy.timing import advance
from tools.forcetest.file import read_forcetest

PARAMS = load_params("paper_table1")


def test_advance_is_an_exact_fractional_shift_and_keeps_the_noise():
    size = 4000
    n = np.arange(size)

    def signal(k):
        """Faded in and out as a force test is (at rest at both ends), plus a ramp (a drifting zero)."""
        fade = np.sin(math.pi * np.clip(k, 0, size - 1) / (size - 1)) ** 2
        return fade * (np.sin(2 * math.pi * 7 * k / size) + 0.3 * np.cos(2 * math.pi * 31 * k / size)) + 2e-4 * k
    for lag in (0.4375, -0.8, 2.5):
        # exact to rounding away from the ends (where the reference itself leaves the record)
        assert np.max(np.abs(advance(signal(n), lag) - signal(n + lag))[50:-50]) < 1e-9
    noise = np.random.default_rng(1).normal(0.0, 1.0, n.size)
    moved = advance(noise, 0.5)
    assert np.std(moved) == pytest.approx(np.std(noise), rel=0.02)
    # still white: the lag-1 autocorrelation of white noise stays near 0 (a two-point average would give 0.5)
    assert abs(np.corrcoef(moved[1:], moved[:-1])[0, 1]) < 0.05


def _analyse(case, tmp_path):
    return analyse(read_forcetest(bench_files.write_bench_file(case, tmp_path / f"{case.name}.csv")), PARAMS).report


def test_the_integrating_adc_lag_is_aligned_and_noted(tmp_path):
    """Generator B's force is the mean over the sub-samples ending at each instant: (sub - 1) /
    (2 sub) = 7/16 of a sample late at 500 Hz. Aligned by it, the nominal residual of a null file
    is the noise itself; unaligned it is not."""
    case = bench_files.BenchCase("lag_null_500Hz", {}, 500, noise_n=2.0, lsb_n=0.5, seed=31, generator="B")
    report = _analyse(case, tmp_path)
    al = report["nominal"]["alignment"]
    assert al["applied"] is True
    assert al["lag_samples"] == pytest.approx(7 / 16, abs=0.02)
    assert al["lag_ms"] == pytest.approx(1e3 * al["lag_s"]) and al["lag_s"] == pytest.approx(al["lag_samples"] / 500)
    (note,) = [n for n in report["notes"] if n.get("aligned")]
    assert note["kind"] == "timing" and note["delay_samples"] == al["lag_samples"] and note["delay_ms"] == al["lag_ms"]
    assert report["effects"] == []
    resid = report["nominal"]["residual"]["rms_n"]
    assert resid == pytest.approx(math.hypot(case.noise_n, case.lsb_n / math.sqrt(12)), rel=0.1)


def test_an_in_step_record_is_left_alone(tmp_path):
    case = bench_files.BenchCase("lag_null_a", {}, 500, noise_n=2.0, lsb_n=0.5, seed=31, generator="A")
    report = _analyse(case, tmp_path)
    al = report["nominal"]["alignment"]
    assert abs(al["lag_samples"]) < 0.02 and al["applied"] is False
    assert not any(n.get("aligned") for n in report["notes"])


@pytest.mark.parametrize("generator, lag_samples", [("A", 1.5), ("B", 1.5 + 7 / 16)])
def test_a_sensor_delay_of_more_than_a_sample_is_not_aligned_away(tmp_path, generator, lag_samples):
    case = bench_files.BenchCase(f"delay_1.5ms_{generator}", {"sensor_delay": 1.5e-3}, 1000, noise_n=2.0,
                                 seed=32, generator=generator)
    report = _analyse(case, tmp_path)
    al = report["nominal"]["alignment"]
    assert al["applied"] is False and al["lag_samples"] >= 1.0
    groups = [{e["name"], *(a["name"] for a in e["alternatives"])} for e in report["effects"]]
    assert len(groups) == 1 and "sensor_delay" in groups[0]
    named = report["effects"][0]
    if named["name"] == "sensor_delay":
        assert named["parameters"]["delay_s"] == pytest.approx(lag_samples * 1e-3, rel=0.1)
    assert report["gap_after"] <= 0.6 * report["gap_before"]
