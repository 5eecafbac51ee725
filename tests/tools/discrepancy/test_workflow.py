"""The discrepancy workflow on bench files with hidden effects (tests/discrepancy/bench_files.py,
simulated independently of the workflow's model code): every case names exactly the hidden
set, with sizes close to the hidden ones, and where an effect is hidden the gap shrinks by at
least 40 %."""

from __future__ import annotations

import bench_files
import numpy as np
import pytest

from plant_sim.params import load_params
from tools.discrepancy import analyse
from tools.forcetest.file import read_forcetest

#: the parameter that states each effect's size, and how close to the hidden size it must be.
#: Shape parameters found by a 1-D search on 500-2000 Hz data are good to a few %; 10 % is the
#: tolerance we defend for every one (offset/friction/mass are linear and far better).
SIZE_KEY = {
    "coulomb_friction": ("friction_n", 0.05),
    "rotor_inertia": ("reflected_mass_kg", 0.05),
    "oil_compressibility": ("series_stiffness_n_per_m", 0.10),
    "force_offset": ("offset_n", 0.05),
    "backlash": ("gap_m", 0.10),
    "rectifier_drop": ("drop_v", 0.10),
    "sensor_delay": ("delay_s", 0.10),
}

PARAMS = load_params("paper_table1")


def test_suite_covers_every_effect_at_two_sizes_and_the_null_cases():
    cases = bench_files.CASES
    singles = [c for c in cases if len(c.hidden) == 1]
    for name in SIZE_KEY:
        sizes = {c.hidden[name] for c in singles if name in c.hidden}
        assert len(sizes) >= 2, name
    assert sum(len(c.hidden) == 2 for c in cases) >= 2
    clean = [c for c in cases if not c.hidden]
    assert len(clean) >= 2 and max(c.noise_n for c in clean) >= 10
    assert {c.sample_rate_hz for c in cases} >= {500, 1000, 2000}
    assert len(cases) >= 14


@pytest.mark.parametrize("case", bench_files.CASES, ids=[c.name for c in bench_files.CASES])
def test_names_the_hidden_effects(case, bench_file):
    res = analyse(read_forcetest(bench_file(case.name)), PARAMS)
    report = res.report
    named = {e["name"]: e for e in report["effects"]}
    assert sorted(named) == sorted(case.hidden), (
        f"hidden {sorted(case.hidden)}, named {sorted(named)}; steps {report['nominal']['selection']['steps']}")
    for name, size in case.hidden.items():
        key, tol = SIZE_KEY[name]
        assert named[name]["parameters"][key] == pytest.approx(size, rel=tol), (name, named[name]["parameters"])
        ev = named[name]["evidence"]
        assert ev["held_out_rss_reduction"] >= 0.2 and ev["bic_drop"] > 0
    if case.hidden:
        assert report["gap_after"] <= 0.6 * report["gap_before"]
    else:
        assert report["gap_after"] == report["gap_before"]
        # nothing left to explain: the nominal residual is at the noise floor
        resid = report["nominal"]["residual"]
        assert resid["rms_n"] == pytest.approx(np.hypot(case.noise_n, case.lsb_n / np.sqrt(12)), rel=0.1)
        # and the nominal fit is the generator's rig: ks, cs + c_e(R) at the unknown load, C2
        c_true = bench_files.CS_N_S_PER_M + (bench_files.EMF_PER_V * bench_files.FORCE_PER_A
                                             / bench_files.loop_resistance(case))
        batch, rls = report["nominal"]["parameters"], report["nominal"]["rls"]
        for ks, c in ((batch["ks_n_per_m"], batch["c_n_s_per_m"]),
                      (rls["ks_n_per_m"]["value"], rls["c_n_s_per_m"]["value"])):
            assert ks == pytest.approx(bench_files.KS_N_PER_M, rel=0.01)
            assert c == pytest.approx(c_true, rel=0.02)
    # per segment: reported, and where an effect was hidden, better on the whole
    segs = report["segments"]
    assert len(segs) >= 4
    assert sum(s["samples"] for s in segs) == len(res.rec.t)
    if case.hidden:
        assert np.mean([s["gap_after"] / s["gap_before"] for s in segs]) < 0.7


def test_the_leak_candidate_is_the_plants_bypass_on_the_whole_law(tmp_path):
    """A leak alone (case set A_leakage_0.5, 500 Hz): the candidate's fitted force is the
    plant's own composition of the named model (plant_sim.effects.rod_force_record with the
    bypass on the whole law, C2 included) to rounding, its size and the law behind it are the
    generator's, and the gap shrinks by 40 %."""
    from tools.discrepancy.physical import plant_prediction

    case = next(c for c in bench_files.ALL_CASES if c.name == "A_leakage_0.5")
    res = analyse(read_forcetest(bench_files.write_bench_file(case, tmp_path / "leak.csv")), PARAMS)
    assert res.final.effects == ("leakage",)
    assert float(np.max(np.abs(plant_prediction(res.rec, res.final) - res.final.pred))) < 1e-6
    (leak,) = res.report["effects"]
    assert leak["parameters"]["leakage_m_s_at_1kn"] == pytest.approx(case.hidden["leakage"], rel=0.05)
    c_true = bench_files.CS_N_S_PER_M + (bench_files.EMF_PER_V * bench_files.FORCE_PER_A
                                         / bench_files.loop_resistance(case))
    assert res.report["nominal"]["refit_with_effects"]["c_n_s_per_m"] == pytest.approx(c_true, rel=0.05)
    assert res.report["gap_after"] <= 0.6 * res.report["gap_before"]
