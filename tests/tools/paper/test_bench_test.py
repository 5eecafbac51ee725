"""The bench test under its readings (tools/paper/bench_test.py, docs/bench-test.md): the rig's
physics where it has a design value (the accelerometer's band, the tyre bypassed), the two
evaluation paths agreeing, and the committed search (tools/data/bench_search.json, written by
`make bench-test-search`): its layout, bands and design follow from its own rows, and a few
rows and an optimiser's best recompute from their recorded readings and calibrated values."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from plant_sim.params import load_params
from tools.commands import reproduce as reproduce_cmd
from tools.executor import InProcessExecutor
from tools.paper.bench_test import (
    ACCELEROMETER_BANDS,
    BENCH_FACTORS,
    BENCH_FLAGS,
    SCHEMA,
    BenchReading,
    BenchReadingError,
    accelerometer,
    bench_pair,
    bench_reading_from_dict,
    bench_values,
    both_reached_by,
    judge,
    load_search,
    movement,
    ofat_readings,
    pair_readings,
    reached_by,
    sprung_mass_arg,
)
from tools.paper.published import BENCH_KEYS, PAPER_BENCH
from tools.paper.table2 import CONSISTENT_COST_FACTOR, Reading, sets_from_fitted

SEARCH = load_search()
ROWS = {r["id"]: r for r in SEARCH["rows"]}
EX = InProcessExecutor()


@pytest.fixture(scope="module")
def sets():
    return load_params("calibrated_before"), load_params("calibrated")


# ---------------------------------------------------------------- the rig

def test_accelerometer_band_passes_the_2hz_sine_with_its_filters_gain():
    """Steady state of a 2 Hz sine through the 0.5 Hz first-order high-pass and the 20 Hz
    second-order Butterworth low-pass: the amplitude ratio of the two analogue filters,
    f / sqrt(f^2 + fh^2) and 1 / sqrt(1 + (f / fl)^4)."""
    hp, lp = ACCELEROMETER_BANDS["band_20hz"]
    dt, f = 1e-3, 2.0
    t = np.arange(int(20.0 / dt)) * dt
    x = np.sin(2 * math.pi * f * t)
    y = accelerometer(x, "band_20hz", dt)
    tail = slice(int(10.0 / dt), None)      # the 0.5 Hz high-pass has settled (time constant 0.32 s)
    gain = np.sqrt(np.mean(y[tail] ** 2) / np.mean(x[tail] ** 2))
    expected = f / math.hypot(f, hp) / math.sqrt(1.0 + (f / lp) ** 4)
    assert gain == pytest.approx(expected, rel=2e-3)
    assert accelerometer(x, "none", dt) is x


def test_wheel_and_lower_mount_move_the_sprung_mass_alike(sets):
    """With the tyre bypassed the wheel follows the table, so the unsprung mass no longer enters
    the sprung mass's motion: the wheel on the table and the lower eye on it give the same
    sigma_a and sigma_Preg (within the rigid contact's 0.2 % at 2 Hz)."""
    b, a = sets
    out = {}
    for exc in ("wheel", "lower_mount"):
        blk, _ = bench_pair(EX, b, a, BenchReading(excitation=exc, control="fixed_resistance"), "paper_rule_literal")
        out[exc] = blk
    for k in BENCH_KEYS:
        for w in ("before", "after"):
            assert out["wheel"][w][k] == pytest.approx(out["lower_mount"][w][k], rel=0.01), (k, w)


def test_the_rigs_path_gives_the_executors_numbers_for_the_same_rig(sets):
    """A fixed resistance on today's rig through bench_chunk (its own gains and step count) and
    the passive policy through the executor (the path `eha calibrate` runs) are one simulation."""
    b, a = sets
    fixed, _ = bench_pair(EX, b, a, BenchReading(control="fixed_resistance"), "paper_rule_literal")
    passive, _ = bench_pair(EX, b, a, BenchReading(), "passive")
    for w in ("before", "after", "change_pct"):
        for k in fixed[w]:
            assert fixed[w][k] == pytest.approx(passive[w][k], rel=1e-12, abs=1e-12), (w, k)


def test_the_window_drops_the_first_five_seconds(sets):
    """from_5s samples 10 s after 5 s of settling: its road is 15 s, and with a fixed resistance
    (a linear-plus-C2 damper, periodic once settled) its RMS is the RMS of the last 10 s."""
    b, a = sets
    r = BenchReading(control="fixed_resistance", window="from_5s")
    assert r.road(10.0).duration_s == 15.0
    blk, m = bench_pair(EX, b, a, r, "paper_rule_literal", keep_series=True)
    acc = m["series.sprung_acc_m_s2"]
    assert acc.shape[1] == 15000
    assert blk["before"]["sigma_a"] == pytest.approx(float(np.sqrt(np.mean(acc[0, 5000:] ** 2))), rel=1e-12)


def test_a_bad_reading_names_the_factor():
    with pytest.raises(BenchReadingError, match=r"bench reading excitation = 'hub'"):
        BenchReading(excitation="hub")
    with pytest.raises(BenchReadingError, match=r"unknown factor\(s\) colour"):
        bench_reading_from_dict({"colour": "red"})
    with pytest.raises(BenchReadingError, match=r"sprung_mass = -3"):
        BenchReading(sprung_mass=-3.0)
    with pytest.raises(argparse.ArgumentTypeError, match="quarter_car or a mass in kg"):
        sprung_mass_arg("heavy")
    assert sprung_mass_arg("80") == 80.0 and sprung_mass_arg("quarter_car") == "quarter_car"


# ---------------------------------------------------------------- the committed search

def test_layout_and_counts():
    assert SEARCH["schema"] == SCHEMA
    assert SEARCH["n_readings"] == len(SEARCH["rows"]) == len(ROWS)
    stages = [r["stage"] for r in SEARCH["rows"]]
    assert stages.count("today") == 1 and SEARCH["rows"][0]["id"] == "today"
    assert [r["id"] for r in SEARCH["rows"] if r["stage"] in ("today", "ofat")] == [
        r.ident() for r in ofat_readings()]
    assert SEARCH["wall_time_s"]["total"] > 0 and SEARCH["n_simulations"] > 0
    for r in SEARCH["rows"]:
        assert set(r["change_pct"]) == set(BENCH_KEYS)
        assert r["id"] == bench_reading_from_dict(r["reading"]).ident()


def test_bands_and_feasibility_follow_from_the_rows():
    bound = ROWS["today"]["calibration"]["cost"] * CONSISTENT_COST_FACTOR
    for r in SEARCH["rows"]:
        assert r["consistent"] == (r["calibration"]["cost"] <= bound), r["id"]
        j = judge(r["change_pct"])
        assert j["within_band"] == r["within_band"] and j["all_signs"] == r["all_signs"], r["id"]
    for k in (*BENCH_KEYS, "both"):
        f = SEARCH["feasibility"][k]
        by = both_reached_by(SEARCH["rows"]) if k == "both" else reached_by(SEARCH["rows"], k)
        if by:
            assert f["reached_by"] == by and "best" not in f
        else:
            assert "reached_by" not in f and f["best"] and f["box"]
    for k in BENCH_KEYS:
        assert SEARCH["feasibility"][k]["paper_change_pct"] == PAPER_BENCH["change_pct"][k]


def test_pairs_are_the_most_moving_factors_of_the_one_factor_rows():
    ofat = [r for r in SEARCH["rows"] if r["stage"] in ("today", "ofat")]
    move = movement(ofat)
    for k in BENCH_KEYS:
        for f, v in move[k].items():
            assert v == pytest.approx(SEARCH["design"]["movement_pct_of_paper_change"][k][f], rel=1e-12, abs=1e-12)
    pairs, readings = pair_readings(move)
    assert pairs == SEARCH["design"]["pairs"]
    assert [r.ident() for r in readings] == [r["id"] for r in SEARCH["rows"] if r["stage"] == "pair"]


def _recomputed_ids() -> list[str]:
    """Today's row and, per figure, the first reading that reaches it or the one the optimiser
    searched under."""
    ids = ["today"]
    for k in (*BENCH_KEYS, "both"):
        f = SEARCH["feasibility"][k]
        rid = f["reached_by"][0] if "reached_by" in f else f["best"]["reading"]
        if rid not in ids:
            ids.append(rid)
    return ids


@pytest.mark.parametrize("row_id", _recomputed_ids()[:3])
def test_row_recomputes_and_stays_in_its_bands(row_id):
    row = ROWS[row_id]
    reading = bench_reading_from_dict(row["reading"])
    v = bench_values(EX, reading, [sets_from_fitted(Reading(), row["fitted"])], with_table2=False)[0]
    for k in BENCH_KEYS:
        assert v["change_pct"][k] == pytest.approx(row["change_pct"][k], rel=1e-9, abs=1e-9), (row_id, k)
        for w in ("before", "after"):
            assert v[w][k] == pytest.approx(row[w][k], rel=1e-9), (row_id, w, k)
    moved = {k for k, inside in judge(v["change_pct"])["within_band"].items() if inside != row["within_band"][k]}
    assert not moved, f"bench reading {row_id}: the physics moved {sorted(moved)} across the 30 % band"


OPTIMISED = [(k, w) for k in (*BENCH_KEYS, "both") for w in ("best", "under_today") if w in SEARCH["feasibility"][k]]


@pytest.mark.parametrize("key, which", OPTIMISED[:1])
def test_optimiser_best_recomputes(key, which):
    best = SEARCH["feasibility"][key][which]
    reading = bench_reading_from_dict(ROWS[best["reading"]]["reading"])
    v = bench_values(EX, reading, [sets_from_fitted(Reading(), best["fitted"])], with_table2=False)[0]
    for k in BENCH_KEYS:
        assert v["change_pct"][k] == pytest.approx(best["change_pct"][k], rel=1e-9, abs=1e-9), k
    assert judge(v["change_pct"])["all_signs"] == best["all_signs"]


def test_optimisers_report_their_box_and_convergence():
    assert OPTIMISED, "the search ran no optimiser: every figure reached, then this test has nothing to check"
    for key, which in OPTIMISED:
        entry = SEARCH["feasibility"][key]
        box = entry["box"] if which == "best" else entry[which]["box"]
        best = entry[which]
        assert box and all(lo < hi for lo, hi in box.values())
        assert all(lo <= best["fitted"][p] <= hi for p, (lo, hi) in box.items())
        conv = best["convergence"]
        assert conv["nit"] == len(conv["history"]) >= 1
        assert conv["best_objective"] <= conv["start_objective"]
        d = best["distance_pct"]
        assert best["best_distance_pct"] == (max(d.values()) if key == "both" else d[key])


def test_every_factor_is_a_flag_of_reproduce_and_every_row_parses():
    p = argparse.ArgumentParser()
    reproduce_cmd.add_arguments(p)
    assert set(BENCH_FLAGS) == set(BENCH_FACTORS)
    for r in SEARCH["rows"]:
        args = p.parse_args([*r["flags"], "--json", "unused.json"])
        got = BenchReading(excitation=args.bench_excitation, sprung_mass=args.bench_sprung_mass,
                           control=args.bench_control, window=args.bench_window,
                           accelerometer=args.bench_accelerometer)
        assert got == bench_reading_from_dict(r["reading"]), r["id"]
