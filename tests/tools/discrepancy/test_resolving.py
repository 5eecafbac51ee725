"""What the record can tell (issue: a small play beside another effect, a clear winner reported
as a tie). A sub-millimetre play beside a force offset or Coulomb friction at a few kHz, with a
displacement sensor of 5 um noise: both effects are named, the play at its size, its force
contribution as the stated resolvability limit predicts, and the channel timing reads no lag
from its lost motion. A compliant oil column on segments up to 10 Hz is named with no
alternative (a late channel is clearly worse in the fast segments); on a 0.5-3 Hz sweep the
column and a late channel still tie."""

from __future__ import annotations

import bench_files
import pytest

from plant_sim.params import load_params
from tools.discrepancy import analyse
from tools.forcetest.file import read_forcetest

PARAMS = load_params("paper_table1")


def _analyse(case, tmp_path):
    return analyse(read_forcetest(bench_files.write_bench_file(case, tmp_path / f"{case.name}.csv")), PARAMS).report


@pytest.mark.parametrize("hidden, rate", [({"backlash": 0.3e-3, "force_offset": 25.0}, 5000),
                                          ({"backlash": 0.5e-3, "coulomb_friction": 35.0}, 1000)],
                         ids=["offset_5kHz", "friction_1kHz"])
def test_a_sub_millimetre_play_beside_another_effect_is_named_with_it(tmp_path, hidden, rate):
    # 0.15 and 0.25 mm each way, 30 mm throughout; generator A samples the force at the
    # displacement's instants, so there is no lag to find
    case = bench_files.BenchCase("play", hidden, rate, bench_files.SHORT_30MM, noise_n=3.0, seed=51,
                                 noise_x_m=5e-6)
    report = _analyse(case, tmp_path)
    named = {e["name"]: e for e in report["effects"]}
    assert sorted(named) == sorted(hidden) and all(not e["alternatives"] for e in named.values())
    play = named["backlash"]
    assert play["parameters"]["gap_m"] == pytest.approx(hidden["backlash"], rel=0.05)
    assert report["gap_after"] <= 0.6 * report["gap_before"]
    # the timing: no lag read from the lost motion, none aligned, no note
    al = report["nominal"]["alignment"]
    assert abs(al["lag_samples"]) < 0.1
    assert not [n for n in report["notes"] if n["kind"] == "timing"]
    # the stated limit: the lost damping force's RMS is the noise floor at g_F and grows as
    # (g / g_F)^(3/4) (tools.discrepancy.resolution); the measured contribution follows it
    rz = play["evidence"]["resolvability"]
    (force_rule,) = [r for r in rz["rules"] if "takes away" in r["rule"]]
    limits = report["nominal"]["resolution"]["backlash_limits_m"]
    assert force_rule["limit"] == limits["force_noise"] and force_rule["margin"] > 1.0
    noise = report["nominal"]["resolution"]["force_noise_floor_n"]
    predicted = noise * force_rule["margin"] ** 0.75
    assert play["evidence"]["contribution_rms_n"] == pytest.approx(predicted, rel=0.2)
    assert rz["resolvable"] and rz["margin"] == min(r["margin"] for r in rz["rules"])


def test_a_column_is_told_from_a_late_channel_by_segments_up_to_10_hz(tmp_path):
    case = bench_files.BenchCase("oil_10hz", {"oil_compressibility": 3.0e5}, 1000, bench_files.SWEEP_10HZ,
                                 noise_n=3.0, load_ohm=1.0, seed=52)
    report = _analyse(case, tmp_path)
    (oil,) = report["effects"]
    assert oil["name"] == "oil_compressibility" and oil["alternatives"] == []
    assert oil["parameters"]["series_stiffness_n_per_m"] == pytest.approx(3.0e5, rel=0.1)
    # the late channel passed the held-out test, and was dropped as clearly worse, not tied
    delay = [c for c in report["candidates"] if c["name"] == "sensor_delay"]
    assert delay and all("ties" not in c["reason"] for c in delay)


def test_a_column_and_a_late_channel_still_tie_on_a_slow_sweep(bench_file):
    report = analyse(read_forcetest(bench_file("oil_1e6")), PARAMS).report
    (oil,) = report["effects"]
    assert oil["name"] == "oil_compressibility"
    (alt,) = oil["alternatives"]
    assert alt["name"] == "sensor_delay"
    # nowhere on 0.5-3 Hz do the two fitted forces part by the noise: the segments' rule decides
    assert alt["tie_rule"] == "segments" and alt["separating_pieces"] < 2
    assert abs(alt["mean_held_out_excess_error"]) <= alt["tie_limit"]
    assert report["next_experiment"]["possible"] and report["next_experiment"]["frequency_hz"] > 3.0
