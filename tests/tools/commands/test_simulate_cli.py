import json
import subprocess
import sys

import pytest

KEYS = {"sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n", "config",
        # beside the paper's: ISO 2631-1 comfort, the band split, the energies, the real efficiency
        "sigma_a_wk", "sigma_a_0_3hz", "sigma_a_3_7hz", "sigma_a_7_15hz", "sigma_a_15_50hz",
        "harvested_energy_j", "bank_energy_j", "battery_energy_j", "eta_actual_damper"}


def _eha(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tools.cli", "simulate", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_simulate_writes_the_metrics(tmp_path, repo_root, json_keys_snapshot):
    out = tmp_path / "m.json"
    r = _eha("--road", "C", "--speed", "20", "--duration", "2", "--params", "paper_table1",
             "--policy", "lqr_clipped", "--seed", "3", "--json", str(out), cwd=repo_root)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    json_keys_snapshot("simulate", data)
    assert set(data) == KEYS
    assert json.loads(r.stdout) == data
    cfg = data["config"]
    assert cfg["params"] == "paper_table1" and cfg["road"] == "C" and cfg["seed"] == 3
    assert cfg["policy"] == "lqr_clipped" and cfg["duration_s"] == pytest.approx(2.0)
    assert len(cfg["params_hash"]) == 16
    assert 0.5 < data["sigma_a"] < 10 and data["sigma_preg"] > 0
    # Wk weighs the body's 1-2 Hz motion by about one half and the 4-8 Hz band by about one
    assert 0.3 * data["sigma_a"] < data["sigma_a_wk"] < data["sigma_a"]
    assert data["harvested_energy_j"] > 0 and 0 < data["eta_actual_damper"] < 1


@pytest.mark.parametrize("args, match", [
    (("--params", "no_such_set"), "no_such_set"),
    (("--road", "Q"), "road class 'Q'"),
    (("--duration", "-1"), "duration_s = -1.0"),
    (("--policy", "passive", "--resistance", "80"), "resistance_ohm"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, repo_root, args, match):
    out = tmp_path / "m.json"
    r = _eha(*args, "--json", str(out), cwd=repo_root)
    assert r.returncode == 2
    assert match in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_a_runaway_simulation_is_exit_2_not_nan(tmp_path, repo_root):
    from plant_sim.params import dumps_params, load_params
    # the printed C2 v^2 runs away on rebound; the end stops would catch it, so they are off
    lit = load_params("paper_table1").with_values(eha={"form": "paper_literal"},
                                                  end_stops={"linear_n_per_m": 0.0, "cubic_n_per_m3": 0.0})
    f = tmp_path / "literal.toml"
    f.write_text(dumps_params(lit))
    out = tmp_path / "m.json"
    r = _eha("--road", "E", "--speed", "30", "--duration", "2", "--dt", "5e-4", "--seed", "1",
             "--policy", "paper_rule_rmax", "--params", str(f), "--json", str(out), cwd=repo_root)
    assert r.returncode == 2 and "diverged at t = " in r.stderr and not out.exists()
