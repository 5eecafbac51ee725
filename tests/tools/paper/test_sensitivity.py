"""Sensitivity sweeps (paper Figures 6-8) on a short road: regenerated power rises with the
piston area A and the back-EMF constant ke and falls with the motor displacement q, as the
paper reports; the JSON/PNG outputs are written."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from plant_sim.params import load_params
from tools.commands.sensitivity import sweep
from tools.executor import Evaluation, InProcessExecutor, RoadSpec


@pytest.fixture(scope="module")
def result():
    ev = Evaluation(road=RoadSpec(kind="iso8608", duration_s=2.0, dt_s=1e-3, seed=1), policy="paper_rule_literal")
    return sweep(InProcessExecutor(), load_params("calibrated_before"), ev, np.linspace(0.8, 1.2, 3))


@pytest.mark.parametrize("key,direction", [("A", "rises"), ("q", "falls"), ("ke", "rises")])
def test_regen_power_direction(result, key, direction):
    s = result["sweeps"][key]
    p = s["curves"]["sigma_preg"]
    assert s["power"]["direction"] == direction
    if direction == "rises":
        assert p[-1] > p[0]
    else:
        assert p[-1] < p[0]
    assert s["power_direction_matches_paper"]


def test_sweep_holds_the_other_parameters(result):
    # the middle point of every sweep is the base set itself: all three agree exactly
    mids = [result["sweeps"][k]["curves"]["sigma_a"][1] for k in ("A", "q", "ke")]
    assert mids[0] == mids[1] == mids[2]


def test_cli_writes_json_and_one_png_per_figure(tmp_path, json_keys_snapshot):
    out = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "sensitivity", "--points", "3", "--duration", "0.5",
                           "--json", str(out), "--plots", str(tmp_path / "png")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    json_keys_snapshot("sensitivity", r)
    assert set(r["sweeps"]) == {"A", "q", "ke"}
    for name in ("fig06_piston_area", "fig07_motor_displacement", "fig08_ke"):
        png = tmp_path / "png" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "[sensitivity]" in proc.stderr
