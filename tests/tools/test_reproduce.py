"""`eha reproduce` on short roads: the JSON has exactly the required layout, its changes are
computed from its own before/after values, and with the shipped calibrated sets the paper's
literal rule gives the paper's sign for every Table 2 change."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tools.paper import PAPER_TABLE2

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
    assert set(r["table2"]) == {"before", "after", "change_pct"}
    assert set(r["table2"]["change_pct"]) == KEYS
    assert KEYS <= set(r["table2"]["before"]) and KEYS <= set(r["table2"]["after"])
    assert {"before", "after", "change_pct"} <= set(r["bench"])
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
