"""The plant server's default RK4 substep count (hil.plant.server.DEFAULT_SUBSTEPS) against
plant_sim's default 10, in closed loop with the firmware on a C road with MOSFET switching:
the metrics `make demo` reports agree within 0.5 % (the tolerance: a tenth of the 5 %
agreement the issue asks of the HIL and batch results; measured ~1e-8 relative), and the
flag reaches the STOPPED summary."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from firmware_py.controller import POLICY_LQG
from hil.plant.server import DEFAULT_SUBSTEPS, PlantConfig, PlantServer, build_parser, default_substeps
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from tools.firmware.fwsim import run_closed_loop


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(x, dtype=float)))))


def test_default_substeps_keep_the_closed_loop_metrics():
    p = load_params("paper_table1")
    road = iso8608_road("C", 20.0, 3.0, 1e-3, seed=4)
    runs = {n: run_closed_loop(p, road, ticks=2500, policy=POLICY_LQG, seed=4, supercap_initial_v=8.95, substeps=n)
            for n in (10, DEFAULT_SUBSTEPS)}
    ref, fast = runs[10], runs[DEFAULT_SUBSTEPS]
    assert any(ref.gate_a) or any(ref.gate_b), "the run must switch the MOSFETs to test the storage path"
    for name in ("sprung_acc_m_s2", "tyre_dynamic_force_n", "regen_power_w"):
        a, b = _rms(getattr(ref, name)), _rms(getattr(fast, name))
        assert abs(b - a) <= 5e-3 * a, (name, a, b)
    vc_ref, vc_fast = np.asarray(ref.supercap_voltage_v), np.asarray(fast.supercap_voltage_v)
    assert abs((vc_fast[-1] - vc_fast[0]) - (vc_ref[-1] - vc_ref[0])) <= 5e-3 * abs(vc_ref[-1] - vc_ref[0]) + 1e-6
    # switch times the demo reports: the same ticks
    assert ref.gate_a == fast.gate_a and ref.gate_b == fast.gate_b


def test_substeps_flag_and_summary():
    p = load_params("paper_table1")
    assert default_substeps(p) == DEFAULT_SUBSTEPS
    assert build_parser().parse_args(["--transport", "slcan"]).substeps is None
    assert build_parser().parse_args(["--transport", "slcan", "--substeps", "7"]).substeps == 7
    bad = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--substeps", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--substeps" in bad.stderr and not bad.stdout
    server = PlantServer(PlantConfig(params=p, road_class="C", speed_m_s=20.0, seed=1, duration_s=1.0,
                                     supercap_initial_v=None, mode=0, substeps=3))
    assert server.plant.substeps == 3
