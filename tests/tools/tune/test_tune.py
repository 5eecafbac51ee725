"""The tuning study (tools/tune, docs/tuning.md): a few committed points of tools/data/tune.json
recomputed (they move when the physics, the firmware or the roads move), the modes in
firmware.toml are the study's, the shipped table is the balanced mode's, and the study's rules."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from firmware_py import constants
from tools.firmware.gains import load_design
from tools.tune.study import (
    GOALS,
    MODES,
    StudySpec,
    TuneInputError,
    firmware_run,
    pareto_front,
    passive_curve_run,
    shortfalls,
    speed_key,
)

TUNE = json.loads((__import__("pathlib").Path(__file__).resolve().parents[3] / "tools" / "data" / "tune.json")
                  .read_text())
CFG = TUNE["config"]
FRONT = speed_key(CFG["front_speed_m_s"])
FIGS = ("sigma_a_wk", "sigma_fd", "harvested_energy_j")


def _job(**kw):
    return {"params": CFG["params"], "duration_s": CFG["duration_s"], "tyre_weight_on": CFG["tyre_weight_on"],
            "speed_m_s": CFG["front_speed_m_s"], "seed": CFG["seeds"][0], **kw}


def test_the_passive_code_point_is_recomputed():
    got = firmware_run(_job(policy="passive", passive_code=None))
    want = TUNE["references"][FRONT]["passive"]["per_seed"][str(CFG["seeds"][0])]
    for k in FIGS:
        assert got[k] == pytest.approx(want[k], rel=1e-6), k
    assert got["fault_ticks"] == 0


def test_the_balanced_point_is_recomputed():
    mode = TUNE["modes"]["balanced"]
    w = {k: mode["inputs"][k] for k in ("q_acc", "q_deflection", "q_tyre", "r_force")}
    got = firmware_run(_job(policy="lqg", weights=w))
    want = TUNE["designs"][mode["design"]]["speeds"][FRONT]["per_seed"][str(CFG["seeds"][0])]
    for k in FIGS:
        assert got[k] == pytest.approx(want[k], rel=1e-6), k
    # the bank reaches the over-voltage cut while it harvests more (docs/tuning.md#the-modes)
    assert got["fault_ticks"] == want["fault_ticks"]


def test_the_passive_curve_is_recomputed_at_the_best_code():
    curve = TUNE["passive_curve"][FRONT]
    i = curve["codes"].index(curve["best_comfort_code"])
    runs = [passive_curve_run(_job(seed=s, codes=[curve["best_comfort_code"]])) for s in CFG["seeds"]]
    for k in FIGS:
        assert float(np.mean([r[k][0] for r in runs])) == pytest.approx(curve["mean"][k][i], rel=1e-6), k


def test_the_study_is_of_the_plant_and_firmware_of_today():
    from plant_sim.params import load_params

    assert CFG["params_hash"] == load_params(CFG["params"]).with_values(
        storage={"discharge_topology": "bypass"}).hash
    assert CFG["passive_code"] == constants.DIGIPOT_PASSIVE_CODE
    assert CFG["duration_s"] >= 60.0 and len(CFG["seeds"]) >= 3
    assert {speed_key(u) for u in (10.0, 20.0, 30.0)} <= set(TUNE["references"])


def test_firmware_toml_carries_the_studys_modes():
    d = load_design()
    for m in MODES:
        inputs = TUNE["modes"][m]["inputs"]
        assert d.modes[m] == {k: inputs[k] for k in ("q_acc", "q_deflection", "q_tyre", "r_force")}, m
        assert inputs["tyre_weight_on"] == d.tyre_weight_on and inputs["lqr_with_inertia"]


def test_the_balanced_table_is_the_studys_balanced_design(tmp_path):
    """The shipped file ([gain_table].mode = "balanced", the inertia on) makes eha gains design
    exactly the regulator the study ran as its balanced mode (docs/tuning.md#the-modes)."""
    from tools.firmware.design import regulator_gain
    from tools.firmware.gains import DESIGN_FILE, generate
    from tools.tune.study import study_params

    path = DESIGN_FILE
    d = load_design(path)
    assert d.mode == "balanced" and d.lqr_with_inertia
    g = generate(design_path=str(path)).constants
    params = study_params(CFG["params"])
    k = np.asarray(g["GT_K"]).reshape(g["GT_BINS"], -1)
    for b, u in enumerate(g["GT_SPEEDS_M_S"]):
        want, poles = regulator_gain(params, u, g["CONTROL_PERIOD_S"], d.weights("balanced"), d.road_class, True)
        np.testing.assert_allclose(k[b], want, rtol=1e-9, err_msg=f"bin {b}")
        assert np.max(np.abs(poles)) < 1.0


def test_each_modes_verdict_follows_from_its_paired_changes():
    for m in MODES:
        mode = TUNE["modes"][m]
        ch = TUNE["designs"][mode["design"]]["speeds"][FRONT]["change"]
        miss = shortfalls(m, ch)
        assert mode["goal_met"] == (max(miss) == 0.0), m
        assert list(mode["shortfall_pp"].values()) == pytest.approx(miss), m
        assert mode["goal"] == GOALS[m][0]
        # a paired change is the mean of the per-seed changes
        for against in ("passive", "best_passive"):
            for k in FIGS:
                c = ch[against][k]
                assert c["mean"] == pytest.approx(np.mean(c["per_seed"])) and c["min"] <= c["mean"] <= c["max"]


def test_pareto_front():
    pts = [{"sigma_a_wk": 1.0, "sigma_fd": 10.0, "harvested_energy_j": 5.0},
           {"sigma_a_wk": 2.0, "sigma_fd": 5.0, "harvested_energy_j": 5.0},
           {"sigma_a_wk": 2.0, "sigma_fd": 10.0, "harvested_energy_j": 5.0},     # beaten by both above
           {"sigma_a_wk": 3.0, "sigma_fd": 20.0, "harvested_energy_j": 9.0}]
    assert pareto_front(pts) == [0, 1, 3]


@pytest.mark.parametrize("kw, match", [
    ({"speeds_m_s": (50.0,), "front_speed_m_s": 50.0}, "2.5..40"),
    ({"front_speed_m_s": 25.0}, "front speed"),
    ({"seeds": (1, 1)}, "distinct"),
    ({"duration_s": 0.5}, "1..600"),
    ({"r_force_factors": (0.0,)}, "r-force-factors"),
])
def test_bad_study_requests_are_refused(kw, match):
    with pytest.raises(TuneInputError, match=match):
        StudySpec(**kw).check()


def test_cli_bad_request_exits_2_naming_it():
    r = subprocess.run([sys.executable, "-m", "tools.cli", "tune", "--seeds", "1,1"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "distinct" in r.stderr and len(r.stderr.strip().splitlines()) == 1
