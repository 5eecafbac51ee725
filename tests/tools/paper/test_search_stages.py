"""The reading stages both paper searches share (tools.paper.table2_search.reading_stages),
replayed on each committed search: calibrating is replaced by handing back the committed row of
each reading asked for (marked with its stage, as run_stage does), so the stages must ask for
exactly the committed readings, in the committed order, and come back with the committed pairs
and consistency marks."""

from __future__ import annotations

import copy

import pytest

from tools.paper import bench_test, table2
from tools.paper.table2_search import reading_stages

SEARCHES = {
    "table2": (table2.load_search(), table2.ofat_readings, table2.movement, table2.pair_readings),
    "bench_test": (bench_test.load_search(), bench_test.ofat_readings, bench_test.movement,
                   bench_test.pair_readings),
}


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_the_stages_ask_for_the_committed_readings_and_find_the_committed_pairs(name):
    search, ofat_readings, movement, pair_readings = SEARCHES[name]
    committed = {r["id"]: r for r in search["rows"]}
    asked: list[tuple[str, str]] = []

    def run(readings, stage):
        rows = []
        for r in readings:
            asked.append((stage, r.ident()))
            row = copy.deepcopy(committed[r.ident()])
            del row["consistent"]
            row["stage"] = stage             # as run_stage marks its rows
            rows.append(row)
        return rows

    rows, cost_bound, move, pairs, wall = reading_stages(ofat_readings(), run, movement, pair_readings,
                                                         log=lambda m: None)
    ofat = [r.ident() for r in ofat_readings()]
    assert ofat[0] == "today"
    assert asked == [("ofat", i) for i in ofat] + [("pair", r["id"]) for r in search["rows"]
                                                     if r["stage"] == "pair"]
    assert [r["id"] for r in rows] == [r["id"] for r in search["rows"]]
    assert [r["stage"] for r in rows] == [r["stage"] for r in search["rows"]]
    assert [r["consistent"] for r in rows] == [r["consistent"] for r in search["rows"]]
    assert pairs == search["design"]["pairs"]
    assert cost_bound == pytest.approx(table2.CONSISTENT_COST_FACTOR * committed["today"]["calibration"]["cost"],
                                       rel=1e-12)
    assert set(move) == set(search["design"]["movement_pct_of_paper_change"])
    assert wall >= 0.0
