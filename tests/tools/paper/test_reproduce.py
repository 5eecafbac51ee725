"""`eha reproduce` on short roads: the JSON has exactly the required layout, its changes are
computed from its own before/after values, and with the shipped calibrated sets the paper's
literal rule gives the paper's sign for every Table 2 change."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import pytest

from tools.paper.published import PAPER_TABLE2

KEYS = {"sigma_a", "sigma_fd", "sigma_preg", "eta"}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    out = d / "r.json"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "reproduce", "--duration", "3", "--json", str(out),
                           "--plots", str(d / "png"), "--policy", "lqr_clipped"],
                          capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text()), d


def test_required_layout(report, json_keys_snapshot):
    json_keys_snapshot("reproduce", report[0])
    r, _ = report
    assert set(r["table2"]) == {"before", "after", "change_pct", "reading", "readings", "feasibility"}
    # the paper's four and, beside them, the ISO 2631-1 Wk comfort and the harvested energy
    assert set(r["table2"]["change_pct"]) == KEYS | {"sigma_a_wk", "harvested_energy_j"}
    assert r["table2"]["before"]["harvested_energy_j"] > 0 and r["table2"]["before"]["sigma_a_wk"] > 0
    assert KEYS <= set(r["table2"]["before"]) and KEYS <= set(r["table2"]["after"])
    assert {"before", "after", "change_pct", "reading", "readings", "feasibility"} <= set(r["bench"])
    assert {"sigma_a", "sigma_preg"} <= set(r["bench"]["change_pct"])
    assert set(r["policies"]) == {"paper_rule_literal", "lqr_clipped"}


def test_changes_follow_from_the_values(report):
    r, _ = report
    for block in (r["table2"], r["bench"]):
        for k, ch in block["change_pct"].items():
            assert ch == pytest.approx(100.0 * (block["after"][k] / block["before"][k] - 1.0), rel=1e-12)
            assert math.isfinite(ch)


def test_literal_rule_gives_the_papers_signs(report):
    r, _ = report
    for k in KEYS:
        assert math.copysign(1, r["table2"]["change_pct"][k]) == math.copysign(1, PAPER_TABLE2["change_pct"][k]), k
    assert r["comparison"]["targets_met"]["table2_signs"]


def test_figures_written(report):
    r, d = report
    names = sorted(p.name for p in (d / "png").iterdir())
    assert names == ["fig09_sprung_acceleration.png", "fig10_tyre_dynamic_load.png", "fig11_regen_power.png",
                     "fig13_bench_sprung_acceleration.png", "fig14_bench_regen_power.png"]


def test_table2_carries_the_search_and_this_runs_reading(report):
    r, _ = report
    from tools.paper.table2 import load_search

    search = load_search()
    assert [x["id"] for x in r["table2"]["readings"]] == [x["id"] for x in search["rows"]]
    assert r["table2"]["feasibility"] == search["feasibility"]
    for k in KEYS:
        f = r["table2"]["feasibility"][k]
        assert f.get("reached_by") or ("best" in f and f["box"]), k
    assert r["table2"]["reading"]["control_law"] == "paper_rule_literal"
    assert r["table2"]["reading"]["eta_definition"] == "eq22"


def test_bench_carries_its_search_and_this_runs_reading(report):
    """The bench block carries the committed bench search: for each of the two measured figures
    either readings that reach the paper or the optimiser's best with its box."""
    r, _ = report
    from tools.paper.bench_test import BenchReading, load_search

    search = load_search()
    assert [x["id"] for x in r["bench"]["readings"]] == [x["id"] for x in search["rows"]]
    assert r["bench"]["feasibility"] == search["feasibility"]
    for k in ("sigma_a", "sigma_preg", "both"):
        f = r["bench"]["feasibility"][k]
        assert f.get("reached_by") or ("best" in f and f["box"] and math.isfinite(f["best"]["best_distance_pct"])), k
    assert r["bench"]["reading"] == dataclasses.asdict(BenchReading())


def test_bench_flags_reach_the_bench_block(tmp_path):
    """--bench-control fixed_resistance: the headline's bench is the passive policy's bench of
    today's rig (the EHA at its fixed R), computed here in this process on the same sets."""
    from plant_sim.params import load_params
    from tools.executor import InProcessExecutor
    from tools.paper.bench_test import BenchReading, bench_pair

    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "reproduce", "--duration", "2", "--json", str(out),
                           "--policy", "lqr_clipped", "--bench-control", "fixed_resistance",
                           "--bench-sprung-mass", "80"], capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert r["bench"]["reading"]["control"] == "fixed_resistance" and r["bench"]["reading"]["sprung_mass"] == 80.0
    want, _ = bench_pair(InProcessExecutor(), load_params("calibrated_before"), load_params("calibrated"),
                         BenchReading(sprung_mass=80.0), "passive", duration_s=2.0)
    for w in ("before", "after", "change_pct"):
        for k in ("sigma_a", "sigma_preg"):
            assert r["bench"][w][k] == pytest.approx(want[w][k], rel=1e-12), (w, k)


def test_reading_flags_change_the_headline(tmp_path):
    """Another control law and eta reading: the headline follows them, and the headline's eta is
    the chosen reading's (the same run's policies block holds the same numbers)."""
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "reproduce", "--duration", "2", "--json", str(out),
                           "--policy", "lqr_clipped", "--headline-policy", "lqr_clipped",
                           "--eta-definition", "actual_damper", "--discharge-topology", "bypass"],
                          capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert r["headline_policy"] == "lqr_clipped" and set(r["policies"]) == {"lqr_clipped"}
    assert r["table2"]["reading"]["eta_definition"] == "actual_damper"
    assert r["table2"]["reading"]["discharge_topology"] == "bypass"
    assert r["table2"]["change_pct"] == r["policies"]["lqr_clipped"]["table2"]["change_pct"]
    assert 0 < r["table2"]["before"]["eta"] < 100 and 0 < r["table2"]["after"]["eta"] < 100


def test_bad_reading_flag_is_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "reproduce", "--json", str(tmp_path / "r.json"),
                           "--eta-definition", "eq23"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--eta-definition" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "reproduce", "--json", str(tmp_path / "r.json"),
                           "--bench-sprung-mass", "-5"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--bench-sprung-mass" in proc.stderr and "mass in kg" in proc.stderr
