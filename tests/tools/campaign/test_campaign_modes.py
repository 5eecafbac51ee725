"""Campaign scenarios that name their drive mode, bounds that follow the shipped modes' measured
changes (`"study + X"`, per mode in `[bounds.<mode>]`), and the table of the modes against
passive by road class and speed (summary.json, the printed table, report.html)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.campaign.spec import CampaignFileError, load_campaign

REPO = Path(__file__).resolve().parents[3]
STUDY = json.loads((REPO / "tools" / "data" / "tune.json").read_text())

HEAD = """schema = "eha-campaign"
version = 1
name = "modes"
description = "drive modes"
"""
MATRIX = """
[[matrix]]
mode = "inprocess"
road = ["A", "C"]
speed_m_s = [10.0, 30.0]
duration_s = 0.6
seed_range = [1, 1]
supercap_initial_v = 6.0
params = "{params}"
policy = "lqg"
faults = "none"
drive_mode = ["comfort", "balanced", "harvest"]
"""


def _study(mode: str, metric: str, speed: str) -> float:
    return STUDY["modes"][mode]["change_pct"][speed]["passive"][metric]["mean"]


def _write(tmp_path: Path, bounds: str, params: str = "paper_table1") -> Path:
    p = tmp_path / "modes.toml"
    p.write_text(HEAD + bounds + MATRIX.format(params=params), encoding="utf-8")
    return p


def test_bounds_follow_each_modes_measured_change(tmp_path):
    c = load_campaign(_write(tmp_path, '[bounds]\nsigma_a_vs_passive_max_pct = "study + 15"\n'
                                       '[bounds.harvest]\nsigma_fd_vs_passive_max_pct = "study - 1.5"\n'
                                       'sigma_a_vs_passive_max_pct = 4.0\n'))
    assert len(c.scenarios) == 2 * 2 * 3
    for sc in c.scenarios:
        b = c.bounds_for(sc)
        speed = "10" if sc.speed_m_s == 10.0 else "30"   # the study's speeds are 10, 20, 30 m/s
        if sc.drive_mode == "harvest":
            assert b == {"sigma_a_vs_passive_max_pct": 4.0,
                         "sigma_fd_vs_passive_max_pct": pytest.approx(_study("harvest", "sigma_fd", speed) - 1.5)}
        else:
            assert b == {"sigma_a_vs_passive_max_pct": pytest.approx(_study(sc.drive_mode, "sigma_a", speed) + 15)}
    assert {sc.name.rsplit("/", 1)[-1] for sc in c.scenarios} == {"none", "comfort", "harvest"}


@pytest.mark.parametrize("bounds, message", [
    ('[bounds]\nsigma_a_vs_passive_max_pct = "measured"\n', "bounds.sigma_a_vs_passive_max_pct"),
    ('[bounds.sport]\nsigma_a_vs_passive_max_pct = 1.0\n', "bounds"),
    ('[bounds.harvest]\nsigma_x_max_pct = 1.0\n', "bounds.harvest"),
])
def test_a_bad_bound_names_its_key(tmp_path, bounds, message):
    with pytest.raises(CampaignFileError, match=message.replace(".", r"\.")):
        load_campaign(_write(tmp_path, bounds))


def test_a_bad_drive_mode_names_its_key(tmp_path):
    p = _write(tmp_path, "")
    p.write_text(p.read_text().replace('"comfort", "balanced"', '"sport"'))
    with pytest.raises(CampaignFileError, match=r"matrix\[1\]\.drive_mode.*'sport'"):
        load_campaign(p)


def test_the_campaign_reports_the_modes_against_passive_by_road_and_speed(tmp_path):
    bypass = REPO / "campaigns" / "paper_table1_bypass.toml"
    p = _write(tmp_path, '[bounds]\nsigma_a_vs_passive_max_pct = "study + 15"\n', params=str(bypass))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "campaign", str(p), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode in (0, 1), r.stderr[-2000:]
    summ = json.loads((out / "summary.json").read_text())
    table = summ["modes_vs_passive"]
    modes = ("comfort", "balanced", "harvest")
    assert [(e["road"], e["speed_m_s"], e["drive_mode"]) for e in table] == [
        (road, speed, mode) for road in ("A", "C") for speed in (10.0, 30.0) for mode in modes]
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    for e in table:
        ax = [(x["axes"], x["metrics"]) for x in rows]
        mine = [m for a, m in ax if (a["road"], a["speed_m_s"], a["drive_mode"]) == (e["road"], e["speed_m_s"],
                                                                                  e["drive_mode"])]
        assert e["scenarios"] == len(mine) == 1
        m = mine[0]
        want = 100 * (m["sigma_a_wk"] - m["passive_sigma_a_wk"]) / m["passive_sigma_a_wk"]
        assert e["sigma_a_wk_vs_passive_pct"]["mean"] == pytest.approx(want)
        want = 100 * (m["harvested_energy_j"] - m["passive_harvested_energy_j"]) / m["passive_harvested_energy_j"]
        assert e["harvested_energy_vs_passive_pct"]["mean"] == pytest.approx(want)
        assert e["sigma_fd_vs_passive_pct"]["mean"] == pytest.approx(m["sigma_fd_vs_passive_pct"])
    # comfort runs balanced's gains (docs/tuning.md#the-modes): the same figures, to the bit
    by = {(e["road"], e["speed_m_s"], e["drive_mode"]): e for e in table}
    for road in ("A", "C"):
        for speed in (10.0, 30.0):
            assert by[(road, speed, "comfort")]["sigma_fd_vs_passive_pct"] == \
                by[(road, speed, "balanced")]["sigma_fd_vs_passive_pct"]
    assert "modes against passive (%)" in r.stdout and "road C, 30 m/s" in r.stdout
    html = (out / "report.html").read_text()
    assert '<section id="modes">' in html
