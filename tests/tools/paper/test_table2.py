"""The committed Table 2 search (tools/data/table2_search.json, written by `make table2-search`):
its layout and design follow from its own rows, and a few rows recompute from their recorded
readings and calibrated values to the recorded four changes. The recomputation is also the
guard on the physics: a change to the model that moves any of these figures across its 30 %
band (or just moves it) fails here, naming the reading and the figure."""

from __future__ import annotations

import argparse
import math

import pytest

from tools.commands import reproduce as reproduce_cmd
from tools.executor import InProcessExecutor
from tools.paper.published import KEYS, PAPER_TABLE2
from tools.paper.table2 import (
    CONSISTENT_COST_FACTOR,
    FACTORS,
    READING_FLAGS,
    SCHEMA,
    Reading,
    ReadingError,
    judge,
    load_search,
    movement,
    ofat_readings,
    pair_readings,
    reached_by,
    reading_from_dict,
    sets_from_fitted,
    table2_values,
)

SEARCH = load_search()
ROWS = {r["id"]: r for r in SEARCH["rows"]}


def _recomputed_ids() -> list[str]:
    """Today's row and, per figure, the first reading that reaches it (or the reading the
    optimiser searched under): at most five rows."""
    ids = ["today"]
    for k in KEYS:
        f = SEARCH["feasibility"][k]
        rid = f["reached_by"][0] if "reached_by" in f else f["best"]["reading"]
        if rid not in ids:
            ids.append(rid)
    return ids


def test_layout_and_counts():
    assert SEARCH["schema"] == SCHEMA
    assert SEARCH["n_readings"] == len(SEARCH["rows"]) == len(ROWS)
    stages = [r["stage"] for r in SEARCH["rows"]]
    assert stages.count("today") == 1
    assert stages.count("ofat") == len(ofat_readings()) - 1
    assert SEARCH["wall_time_s"]["total"] > 0
    for r in SEARCH["rows"]:
        assert set(r["change_pct"]) == set(KEYS)
        assert r["id"] == reading_from_dict(r["reading"]).ident()
        assert set(r["calibration"]["residuals"]) >= {f"table2.change.{k}" for k in KEYS}


def test_bands_and_feasibility_follow_from_the_rows():
    bound = SEARCH["rows"][0]["calibration"]["cost"] * CONSISTENT_COST_FACTOR
    for r in SEARCH["rows"]:
        assert r["consistent"] == (r["calibration"]["cost"] <= bound), r["id"]
        j = judge(r["change_pct"])
        assert j["within_band"] == r["within_band"], r["id"]
        assert j["all_signs"] == r["all_signs"], r["id"]
    for k in KEYS:
        f = SEARCH["feasibility"][k]
        assert f["paper_change_pct"] == PAPER_TABLE2["change_pct"][k]
        by = reached_by(SEARCH["rows"], k)
        if by:
            assert f["reached_by"] == by and "best" not in f
        else:
            assert "reached_by" not in f and "best" in f and "box" in f
        today = ROWS["today"]
        assert ("under_today" in f) == (not today["within_band"][k])
    assert SEARCH["all_four_within_band"] == [r["id"] for r in SEARCH["rows"]
                                              if r["consistent"] and all(r["within_band"].values())]


def test_pairs_are_the_most_moving_factors_of_the_one_factor_rows():
    ofat = [r for r in SEARCH["rows"] if r["stage"] in ("today", "ofat")]
    assert ofat[0]["id"] == "today"
    move = movement(ofat)
    for k in KEYS:
        for f, v in move[k].items():
            assert v == pytest.approx(SEARCH["design"]["movement_pct_of_paper_change"][k][f], rel=1e-12, abs=1e-12)
    pairs, readings = pair_readings(move)
    assert pairs == SEARCH["design"]["pairs"]
    assert [r.ident() for r in readings] == [r["id"] for r in SEARCH["rows"] if r["stage"] == "pair"]


@pytest.mark.parametrize("row_id", _recomputed_ids())
def test_row_recomputes_and_stays_in_its_bands(row_id):
    row = ROWS[row_id]
    reading = reading_from_dict(row["reading"])
    vals = table2_values(InProcessExecutor(), reading, [sets_from_fitted(reading, row["fitted"])])[0]
    for k in KEYS:
        assert vals["change_pct"][k] == pytest.approx(row["change_pct"][k], rel=1e-9, abs=1e-9), (row_id, k)
        for w in ("before", "after"):
            assert vals[w][k] == pytest.approx(row[w][k], rel=1e-9), (row_id, w, k)
    moved = {k for k, inside in judge(vals["change_pct"])["within_band"].items() if inside != row["within_band"][k]}
    assert not moved, f"reading {row_id}: the physics moved {sorted(moved)} across the 30 % band"


OPTIMISED = [(k, which) for k in KEYS for which in ("best", "under_today") if which in SEARCH["feasibility"][k]]


@pytest.mark.parametrize("key, which", OPTIMISED[:2])
def test_optimiser_best_recomputes(key, which):
    best = SEARCH["feasibility"][key][which]
    reading = reading_from_dict(ROWS[best["reading"]]["reading"])
    vals = table2_values(InProcessExecutor(), reading, [sets_from_fitted(reading, best["fitted"])])[0]
    assert vals["change_pct"][key] == pytest.approx(best["best_change_pct"], rel=1e-9, abs=1e-9)
    assert judge(vals["change_pct"])["within_band"][key] == best["within_band"]


def test_optimisers_report_their_box_and_convergence():
    for key, which in OPTIMISED:
        entry = SEARCH["feasibility"][key]
        box = entry["box"] if which == "best" else entry[which]["box"]
        best = entry[which]
        assert box and all(lo < hi for lo, hi in box.values())
        assert set(best["fitted"]) == set(box)
        assert all(lo <= best["fitted"][p] <= hi for p, (lo, hi) in box.items())
        conv = best["convergence"]
        assert conv["nit"] == len(conv["history"]) and conv["nit"] >= 1
        assert conv["best_objective"] <= conv["start_objective"]


def test_every_factor_is_a_flag_of_reproduce_and_every_row_parses():
    p = argparse.ArgumentParser()
    reproduce_cmd.add_arguments(p)
    options = {s for a in p._actions for s in a.option_strings}
    assert {flag for flag, _ in READING_FLAGS.values()} <= options
    assert set(READING_FLAGS) == set(FACTORS)
    for r in SEARCH["rows"]:
        args = p.parse_args([*r["flags"], "--json", "unused.json"])
        rd = r["reading"]
        assert args.road_convention == rd["road_convention"] and args.road_n0 == rd["road_n0"]
        assert args.road_intensity == rd["road_intensity"] and args.road_spectrum == rd["road_spectrum"]
        assert args.eta_definition == rd["eta_definition"] and args.headline_policy == rd["control_law"]
        assert args.duration == rd["duration_s"] and args.road_seed == rd["road_seed"]
        assert args.before == ("calibrated_before" if rd["before"] == "fitted" else "before")
        assert args.discharge_topology in ("set", rd["discharge_topology"])


def test_a_bad_reading_names_the_factor():
    with pytest.raises(ReadingError, match=r"reading eta_definition = 'eq23'"):
        Reading(eta_definition="eq23")
    with pytest.raises(ReadingError, match=r"unknown factor\(s\) colour"):
        reading_from_dict({"colour": "red"})
    assert math.isfinite(Reading(road_n0=0.5).t2_road().n0_per_m)
