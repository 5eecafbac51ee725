"""`eha demo` (what `make demo` runs), shortened: both sessions over the wire, the report (also
opened in headless chromium: every plot drawn, nothing fetched from outside the file), the files
in the output directory; and the firmware's passive policy it compares against."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from report_checks import check_self_contained_report

from firmware_py import constants
from firmware_py.controller import POLICY_LQG, POLICY_PASSIVE, Controller
from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from tools.firmware.fwsim import run_closed_loop

CODEC = FrameCodec()


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--out", str(out), "--duration", "0.5",
                        "--supercap-initial-v", "8.9"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, r


def test_demo_runs_both_sessions_and_writes_its_outputs(demo_run, json_keys_snapshot):
    out, r = demo_run
    text = r.stdout
    for needle in ("sigma_a (m/s^2)", "sigma_Fd (N)", "sigma_Preg (W)", "eta, the paper's definition eq 22 (%)",
                   "sigma_a ISO 2631-1 Wk (m/s^2)", "harvested energy, int P_reg (J)",
                   "supercap energy gained (J)", "MOSFET switches, controlled", "bus load at 1 Mbit/s",
                   "[demo] controlled: done", "[demo] passive: done"):
        assert needle in text, needle
    for name in ("controlled", "passive"):
        rec = json.loads((out / name / "session.json").read_text())
        json_keys_snapshot("demo_session", rec)
        assert rec["metrics"]["ticks"] == 500 and rec["metrics"]["reply_timeouts"] == 0
        frames = read_log(out / name / "frames.blf")
        assert len(frames) == rec["metrics"]["frames_logged"] > 1000
        # the firmware never asks for both MOSFETs at once (the plant would count shoot-through),
        # and it did switch them: MOSFET A on in some command of the controlled run
        cmd_id = CODEC.spec("EHA_CMD").frame_id
        gates = [(d.signals["GateA"], d.signals["GateB"]) for d in
                 (CODEC.decode(f, scaling=False) for f in frames if not f.is_rx and f.arbitration_id == cmd_id)]
        assert len(gates) == 500 and (1, 1) not in gates
        assert rec["plant"]["shoot_through"] == 0 and rec["plant"]["watchdog_trips"] == 0
        if name == "controlled":
            assert (1, 0) in gates and (0, 1) in gates
    for png in ("sprung_acceleration.png", "tyre_load.png", "regen_power.png", "supercap_mosfets.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rep = json.loads((out / "demo_report.json").read_text())
    json_keys_snapshot("demo_report", rep)
    # started at 8.9 V the bank crosses 9 V: the energy manager turns A off and B on
    assert rep["mosfet_b_switched_on"]
    sw = rep["controlled"]["mosfet_switches"]
    assert {"mosfet": "A", "on": True} in [{k: s[k] for k in ("mosfet", "on")} for s in sw]
    # the report's figures are the RMS of what the plant did, recomputed here from its own truth
    # files (row 0 is the state before the first period), and the energy the bank gained
    for name in ("passive", "controlled"):
        cols = np.genfromtxt(out / name / "plant_truth.csv", delimiter=",", names=True)
        rms = {k: float(np.sqrt(np.mean(cols[c][1:] ** 2))) for k, c in
               (("sigma_a_m_s2", "sprung_acc_m_s2"), ("sigma_fd_n", "tyre_dynamic_force_n"),
                ("sigma_preg_w", "regen_power_w"))}
        for k, v in rms.items():
            assert rep[name][k] == pytest.approx(v, rel=1e-9), (name, k)
        assert rep[name]["sigma_a_m_s2"] > 0.1          # a C road at 20 m/s moves the body
        cap = load_params("paper_table1").storage.supercap_capacitance_f
        v0, v1 = cols["supercap_voltage_v"][0], cols["supercap_voltage_v"][-1]
        assert rep[name]["supercap_energy_gained_j"] == pytest.approx(0.5 * cap * (v1 ** 2 - v0 ** 2), rel=1e-9)
    # the passive run really held the passive code: the plant applied it at every step
    codes = np.loadtxt(out / "passive" / "plant_truth.csv", delimiter=",", skiprows=1, usecols=1)
    assert set(codes[1:].astype(int)) == {constants.DIGIPOT_PASSIVE_CODE}
    # the session report: identity, Table-2 rows, the PSD against passive, the four PNGs and
    # each session's traces from its log, all inside the one file
    text, alts = check_self_contained_report(out / "report.html",
                                             ("identity", "metrics", "plots", "faults", "counters"), 1 + 4 + 2 * 2)
    assert rep["report_html"] == str(out / "report.html")
    assert any(a.startswith("PSD of the sprung acceleration") for a in alts)
    assert any(a.startswith("controlled: supercap voltage and MOSFET") for a in alts)
    for name in ("controlled", "passive"):
        rec = json.loads((out / name / "session.json").read_text())
        assert rec["firmware"]["build_id"] in text and rec["params_hash"] in text
    metrics = text.split('<section id="metrics">')[1].split("</section>")[0]
    assert f"<td>{rep['controlled']['sigma_a_m_s2']:.4f}</td>" in metrics


def test_the_report_opens_in_a_browser_with_every_plot_drawn(demo_run, browser):
    out, _ = demo_run
    report = out / "report.html"
    n_img = report.read_text(encoding="utf-8").count("<img ")
    browser.open("about:blank")
    browser.call("Network.enable", {}, browser.session)
    browser.navigate(report.as_uri())
    images = browser.evaluate("[...document.images].map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight])")
    assert len(images) == n_img >= 9
    for alt, complete, width, height in images:
        assert complete and width > 100 and height > 100, alt   # decoded by the browser, not a broken icon
    fetched = [ev["params"]["request"]["url"] for ev in browser.events if ev["method"] == "Network.requestWillBeSent"]
    assert fetched and all(u.startswith(("file://", "data:")) for u in fetched), fetched
    sections = browser.evaluate("[...document.querySelectorAll('section')].map(s => s.id)")
    assert {"identity", "metrics", "plots", "faults", "counters"} <= set(sections)


def test_passive_policy_holds_the_passive_code_and_reports_its_force():
    p = load_params("paper_table1")
    road = iso8608_road("C", 20.0, 1.0, 1e-3, 3)
    passive = run_closed_loop(p, road, ticks=600, policy=POLICY_PASSIVE, seed=3, supercap_initial_v=6.0)
    lqg = run_closed_loop(p, road, ticks=600, policy=POLICY_LQG, seed=3, supercap_initial_v=6.0)
    ok = np.asarray(passive.fault) == 0
    assert ok.sum() > 500
    assert set(np.asarray(passive.code)[ok]) == {constants.DIGIPOT_PASSIVE_CODE}
    assert len(set(np.asarray(lqg.code)[np.asarray(lqg.fault) == 0])) > 5
    # the reported force opposes the estimated relative velocity (a damper), and is not zero
    est = np.asarray(passive.estimate)
    f = np.asarray(passive.force_cmd_n)
    v = est[:, 1] - est[:, 3]
    assert np.all(f[ok] * v[ok] <= 0) and np.abs(f[ok]).max() > 0
    # the energy manager still runs under the passive policy
    assert any(passive.gate_a)
    assert Controller(policy=POLICY_PASSIVE).policy == POLICY_PASSIVE


def test_demo_compares_passive_the_best_passive_and_the_three_modes_on_paired_seeds(demo_run):
    """The passive code labelled with its resistance and damping ratio, the tuning study's best
    fixed resistor for comfort and the three drive modes, each on the same three road seeds over
    the wire; the changes paired per seed; the line of what the modes trade."""
    import math

    from hil.wire.protocol import DRIVE_MODES

    out, r = demo_run
    rep = json.loads((out / "demo_report.json").read_text())
    seeds = rep["seeds"]
    assert len(seeds) >= 3 and seeds[0] == rep["seed"]
    gen = load_params("paper_table1").generator
    p = rep["passive"]
    assert p["digipot_code"] == constants.DIGIPOT_PASSIVE_CODE
    assert p["resistance_ohm"] == pytest.approx(gen.digipot_resistance_ohm(constants.DIGIPOT_PASSIVE_CODE))
    q = load_params("paper_table1").quarter_car
    ce = constants.EHA_KC / (constants.EHA_R_SERIES_OHM + p["resistance_ohm"])
    zeta = (q.inherent_damping_n_s_per_m + ce) / (2 * math.sqrt(q.spring_stiffness_n_per_m * q.sprung_mass_kg))
    assert p["damping_ratio"] == pytest.approx(zeta, rel=1e-6)
    tune = json.loads((Path(__file__).resolve().parents[3] / "tools" / "data" / "tune.json").read_text())
    assert rep["best_passive"]["digipot_code"] == tune["references"]["20"]["best_passive"]["code"]
    for setting in ("passive", "best_passive", "comfort", "balanced", "harvest"):
        per = rep[setting]["per_seed"]
        assert len(per) == len(seeds)
        assert rep[setting]["mean"]["sigma_a_wk_m_s2"] == pytest.approx(
            sum(f["sigma_a_wk_m_s2"] for f in per) / len(per), rel=1e-12)
        if setting != "passive":
            ch = rep["paired_change_vs_passive"][setting]["harvested_energy_j"]["per_seed"]
            want = [100 * (f["harvested_energy_j"] - b["harvested_energy_j"]) / b["harvested_energy_j"]
                    for f, b in zip(per, rep["passive"]["per_seed"])]
            assert ch == pytest.approx(want, rel=1e-12)
    # `controlled` is the balanced mode's first seed, the session in controlled/
    assert rep["balanced"]["per_seed"][0]["sigma_a_wk_m_s2"] == rep["controlled"]["sigma_a_wk_m_s2"]
    # each mode ran over the wire selected by the plant's vehicle frame
    for name, mode in (("controlled", "balanced"), ("comfort", "comfort"), ("harvest", "harvest"),
                       (f"seed{seeds[-1]}/harvest", "harvest")):
        rec = json.loads((out / name / "session.json").read_text())
        assert rec["metrics"]["drive_mode"]["active"] == mode and rec["configuration"]["drive_mode"] == f"{mode}@0"
        switches = rec["metrics"]["drive_mode"]["switches"]   # balanced is the start mode: no switch
        assert [w["mode"] for w in switches] == ([] if mode == "balanced" else [DRIVE_MODES[mode]])
    for name in ("passive", "best_passive"):
        rec = json.loads((out / name / "session.json").read_text())
        assert rec["configuration"]["policy"] == 2
    codes = np.loadtxt(out / "best_passive" / "plant_truth.csv", delimiter=",", skiprows=1, usecols=1)
    assert set(codes[1:].astype(int)) == {rep["best_passive"]["digipot_code"]}
    assert rep["modes_trade"] in r.stdout and rep["modes_trade"].startswith("modes")
    assert "paired change against passive, mean [min..max]" in r.stdout
