"""CI's representative subset of the discrepancy case set (bench_files.CI_CASES: every effect,
both generators, 250 Hz to 5 kHz, quantised and drifting sensors, null files): each names
exactly its hidden set or an ambiguity group containing it, a null file nothing, no named effect
below its resolvability limit, and the gap shrinks by 40 % where an effect is hidden. The whole
set runs in `make discrepancy-cases`."""

from __future__ import annotations

import bench_files
import pytest

from plant_sim.params import load_params
from tools.discrepancy import analyse
from tools.forcetest.file import read_forcetest

PARAMS = load_params("paper_table1")


def test_the_subset_is_representative():
    subset = bench_files.CI_CASES
    assert len(subset) == 12
    assert {c.generator for c in subset} == {"A", "B"}
    assert {n for c in subset for n in c.hidden} == set(bench_files.SIZES)
    assert min(c.sample_rate_hz for c in subset) == 250 and max(c.sample_rate_hz for c in subset) == 5000
    assert any(c.drift for c in subset) and any(not c.hidden for c in subset)
    assert len(bench_files.ALL_CASES) == 2 * (2 * len(bench_files.SIZES) + len(bench_files.PAIRS) + 3
                                              + len(bench_files.resolving_cases("A")))


@pytest.mark.parametrize("case", bench_files.CI_CASES, ids=[c.name for c in bench_files.CI_CASES])
def test_case(case, tmp_path):
    report = analyse(read_forcetest(bench_files.write_bench_file(case, tmp_path / "f.csv")), PARAMS).report
    outcome, detail = bench_files.classify(case, report)
    assert outcome == ("null" if not case.hidden else outcome) and outcome != "fail", detail
    assert outcome in (("null",) if not case.hidden else ("exact", "group"))
