"""An FMU as the plant (hil.plant.fmu, docs/fmi.md): our exported plant FMU round trip, a
vehicle-only FMU that is not ours (a linear quarter car in C, built here), and the refusals."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.controller.runner import read_truth
from plant_sim.params import dumps_params, load_params
from tests.fmu_sources import GCC, QUARTER_CAR_MAP, build_quarter_car

pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is needed to build the test's FMU (.ci/install-debian)")

DEMO_TIMEOUT_S = 240


def _eha(*argv: str, timeout: float = DEMO_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("plant_fmu")


@pytest.fixture(scope="module")
def our_fmu(work) -> Path:
    out = work / "eha_plant.fmu"
    r = _eha("export-fmu", "plant", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def quarter_car(work) -> tuple[Path, Path]:
    fmu = build_quarter_car(work)
    mapping = work / "quarter_car.toml"
    mapping.write_text(QUARTER_CAR_MAP, encoding="utf-8")
    return fmu, mapping


def test_exported_plant_fmu_passes_fmpy_validation(our_fmu):
    from fmpy.model_description import read_model_description
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(our_fmu)) == []
    md = read_model_description(str(our_fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    names = {v.name: v.causality for v in md.modelVariables}
    for name in ("road_velocity_m_s", "load_resistance_ohm", "gate_a", "gate_b"):
        assert names[name] == "input"
    for name in ("sprung_acc_m_s2", "generator_current_a", "supercap_voltage_v", "supercap_bank_v"):
        assert names[name] == "output"
    # the parameter set, the EHA, the storage and the effects are parameters
    for name in ("quarter_car.sprung_mass_kg", "eha.piston_area_m2", "storage.supercap_capacitance_f",
                 "effects.coulomb_friction_n", "storage.discharge_topology"):
        assert names[name] == "parameter"


def test_demo_on_our_plant_fmu_gives_the_native_truth_files(our_fmu, work):
    native, fmu = work / "native", work / "fmu"
    common = ("demo", "--duration", "0.6", "--seed", "5", "--log-format", "asc", "--seeds", "1", "--modes", "balanced")
    r = _eha(*common, "--out", str(native))
    assert r.returncode == 0, r.stderr
    r = _eha(*common, "--out", str(fmu), "--plant-fmu", str(our_fmu))
    assert r.returncode == 0, r.stderr
    for session in ("controlled", "passive"):
        a = (native / session / "plant_truth.csv").read_bytes()
        b = (fmu / session / "plant_truth.csv").read_bytes()
        assert a.count(b"\n") == 602 and a == b, session
    record = json.loads((fmu / "controlled" / "session.json").read_text())
    assert record["plant"]["plant_fmu"]["coupling"] == "whole_plant"
    assert record["plant"]["plant_fmu_error"] is None


def test_a_quarter_car_of_another_tool_is_the_vehicle_and_the_firmware_controls_it(quarter_car, work):
    fmu, mapping = quarter_car
    # our plant without the rotor's reflected mass (the vehicle-only coupling adds none): the
    # same linear quarter car, so the two differ by the coupling's one-period delay only
    params = work / "no_rotor.toml"
    params.write_text(dumps_params(load_params("paper_table1").with_values(eha={"rotor_inertia_kg_m2": 0.0}),
                                   {"derived from": "paper_table1"}), encoding="utf-8")
    common = ("demo", "--duration", "2", "--seed", "2", "--params", str(params), "--seeds", "1", "--modes", "balanced")
    r = _eha(*common, "--out", str(work / "qc"), "--plant-fmu", str(fmu), "--fmu-map", str(mapping))
    assert r.returncode == 0, r.stderr
    r = _eha(*common, "--out", str(work / "qc_native"))
    assert r.returncode == 0, r.stderr
    controlled = read_truth(work / "qc" / "controlled" / "plant_truth.csv")
    passive = read_truth(work / "qc" / "passive" / "plant_truth.csv")
    # the firmware controls the FMU's car: the LQG moves the digipot, the passive law holds one code
    assert len(set(controlled["digipot_code"][1:])) > 20
    assert len(set(passive["digipot_code"][50:])) == 1
    assert float(np.std(controlled["sprung_acc_m_s2"])) > 0.5
    # what the FMU does not return stays empty; our actuator fills the electrical side
    assert all(math.isnan(v) for v in controlled["tyre_dynamic_force_n"])
    assert max(controlled["generator_current_a"]) > 0.5
    report = json.loads((work / "qc" / "demo_report.json").read_text())
    assert report["passive"]["sigma_fd_n"] is None
    native = json.loads((work / "qc_native" / "demo_report.json").read_text())
    # the delay's phase lag at the wheel-hop mode (~11 Hz) is 2 pi f tau ~ 0.07 rad: the passive
    # figures agree within a few per cent
    for key in ("sigma_a_m_s2", "sigma_preg_w"):
        assert report["passive"][key] == pytest.approx(native["passive"][key], rel=0.03), key


def _plant(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--port", "0",
                           "--accept-timeout", "5", *argv], capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)


def test_a_bad_fmu_or_mapping_is_exit_2_naming_it(quarter_car, work):
    fmu, mapping = quarter_car
    junk = work / "junk.fmu"
    junk.write_text("not a zip", encoding="utf-8")
    r = _plant("--plant-fmu", str(junk))
    assert r.returncode == 2 and "junk.fmu" in r.stderr and "not a valid FMU" in r.stderr
    wrong = work / "wrong.toml"
    wrong.write_text(QUARTER_CAR_MAP.replace("body_acc =", "chassis_acc ="), encoding="utf-8")
    r = _plant("--plant-fmu", str(fmu), "--fmu-map", str(wrong))
    assert r.returncode == 2 and "'chassis_acc'" in r.stderr and "does not have" in r.stderr
    # no mapping: the quarter car's names are not ours, the missing connection is named
    r = _plant("--plant-fmu", str(fmu))
    assert r.returncode == 2 and "road_velocity_m_s" in r.stderr and "--fmu-map" in r.stderr
    r = _eha("demo", "--duration", "0.1", "--out", str(work / "bad"), "--plant-fmu", str(fmu), "--fmu-map",
             str(wrong), timeout=60)
    assert r.returncode == 2 and "'chassis_acc'" in r.stderr
    assert not (work / "bad" / "controlled").exists()


def test_a_failing_do_step_stops_the_run_cleanly(quarter_car, work):
    fmu, mapping = quarter_car
    failing = work / "failing.toml"
    failing.write_text(QUARTER_CAR_MAP.replace("[outputs]", "[parameters]\nfail_at_s = 0.2\n[outputs]"),
                       encoding="utf-8")
    out = work / "failing"
    r = _eha("demo", "--duration", "0.5", "--seeds", "1", "--modes", "balanced", "--out", str(out),
             "--plant-fmu", str(fmu), "--fmu-map", str(failing))
    assert r.returncode == 2
    assert "linear_quarter_car.fmu" in r.stderr and "doStep(0.200000" in r.stderr
    record = json.loads((out / "controlled" / "session.json").read_text())
    assert record["status"] == "failed" and record["plant"]["reason"] == "plant_fmu_error"
    # the 200 steps before the failure (and the step-0 sample) are in the truth file
    truth = read_truth(out / "controlled" / "plant_truth.csv")
    assert truth["step"][-1] == 200 and len(truth["step"]) == 201


def test_a_damper_fmu_on_the_bench_gives_its_force_law_on_the_wire(work):
    from hil.controller.bench_session import BenchRun, run_bench
    from plant_sim.bench import SineSegment, imposed_motion
    from tests.fmu_sources import DAMPER_MAP, DAMPER_VARS, build_damper
    fmu = build_damper(work)
    mapping = work / "damper.toml"
    mapping.write_text(DAMPER_MAP, encoding="utf-8")
    out = work / "bench"
    outcome = run_bench(BenchRun(out_dir=str(out), segments="2:0.01:1", digipot_code=128, plant_fmu=str(fmu),
                                 fmu_map=str(mapping)))
    plant = outcome.record["plant"]
    assert plant["reason"] == "stop_frame" and plant["plant_fmu"]["coupling"] == "bench_damper"
    assert plant["samples"] == plant["profile_samples"] == 1000 and plant["daq_saturated"] == 0
    csv = out / "bench.csv"
    r = _eha("log2csv", str(outcome.log_path), "--out", str(csv), timeout=60)
    assert r.returncode == 0, r.stderr
    from tools.forcetest.file import read_forcetest
    test = read_forcetest(csv)
    p = {name: start for name, _, start, _ in DAMPER_VARS if start is not None}
    r_load = load_params("paper_table1").generator.digipot_resistance_ohm(128)
    c = p["c0"] + p["kf"] / (r_load + p["r_loop"])
    seg = (SineSegment(2.0, 0.01, 2),)
    motion = np.array([imposed_motion(seg, float(t))[:2] for t in test.time_s])
    # the FMU's force law at the table's motion of each sample, to the DAQ's 0.1 N resolution
    expected = p["k"] * motion[:, 0] + c * motion[:, 1]
    assert np.max(np.abs(test.force_n - expected)) <= 0.05 + 1e-6
    assert np.max(np.abs(test.current_a - p["ki"] * np.abs(motion[:, 1]) / (r_load + p["r_loop"]))) <= 5e-4 + 1e-9


def test_the_same_car_behind_fmi_3_gives_the_fmi_2_truth_file(quarter_car, work):
    from fmpy.validation import validate_fmu
    fmu2, mapping = quarter_car
    fmu3 = build_quarter_car(work, fmi="3.0")
    assert validate_fmu(str(fmu3)) == []
    truths = []
    for fmu in (fmu2, fmu3):
        out = work / f"car_{fmu.stem}"
        r = _plant_run(out, fmu, mapping)
        truths.append((out / "controlled" / "plant_truth.csv").read_bytes())
        record = json.loads((out / "controlled" / "session.json").read_text())
        assert record["plant"]["plant_fmu"]["fmi_version"] == ("2.0" if fmu is fmu2 else "3.0"), r
    # the same C physics and the same doubles through either interface
    assert truths[0].count(b"\n") == 302 and truths[0] == truths[1]


def _plant_run(out: Path, fmu: Path, mapping: Path) -> str:
    from firmware_py.controller import POLICY_LQG
    from hil.controller.runner import LockstepRun, run_lockstep
    outcome = run_lockstep(LockstepRun(out_dir=str(out / "controlled"), ticks=300, seed=4, policy=POLICY_LQG,
                                       supercap_initial_v=8.0, plant_fmu=str(fmu), fmu_map=str(mapping)))
    assert outcome.record["status"] == "complete"
    return outcome.record["plant"]["reason"]


def test_a_campaign_runs_our_plant_fmu_to_the_native_figures(our_fmu, work):
    campaign = work / "fmu_campaign.toml"
    base = """[[matrix]]
mode = "wire"
road = "C"
speed_m_s = 20.0
duration_s = 0.6
seed_range = [2, 2]
supercap_initial_v = 8.95
"""
    campaign.write_text(f'schema = "eha-campaign"\nversion = 1\nname = "fmu"\n\n{base}\n{base}'
                        f'plant_fmu = "{our_fmu.name}"\n', encoding="utf-8")
    out = work / "campaign"
    r = _eha("campaign", str(campaign), "--out", str(out), timeout=400)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    native = {r["axes"]["seed"]: r for r in rows if not r["axes"]["plant_fmu"]}
    fmu = {r["axes"]["seed"]: r for r in rows if r["axes"]["plant_fmu"]}
    assert set(native) == set(fmu) == {2} and all(Path(r["axes"]["plant_fmu"]) == our_fmu for r in fmu.values())
    for seed, row in fmu.items():
        # the same plant through the FMU: every figure and verdict of the native scenario
        assert row["metrics"]["sigma_a"] == native[seed]["metrics"]["sigma_a"]
        assert row["metrics"]["supercap_bank_v_max"] == native[seed]["metrics"]["supercap_bank_v_max"]
        assert {k: v["verdict"] for k, v in row["invariants"].items()} == \
               {k: v["verdict"] for k, v in native[seed]["invariants"].items()}


def test_a_campaign_refuses_a_bad_plant_fmu_before_it_runs(quarter_car, work):
    fmu, _ = quarter_car
    campaign = work / "bad_fmu_campaign.toml"
    campaign.write_text(f"""schema = "eha-campaign"
version = 1
name = "bad"

[[matrix]]
mode = "wire"
road = "C"
speed_m_s = 20.0
duration_s = 0.2
seed_range = [1, 1]
plant_fmu = "{fmu}"
""", encoding="utf-8")
    r = _eha("campaign", str(campaign), "--out", str(work / "bad_campaign"), timeout=60)
    assert r.returncode == 2 and "matrix[1].plant_fmu" in r.stderr and "road_velocity_m_s" in r.stderr


def test_the_fault_matrix_on_our_plant_fmu_detects_as_on_the_native_plant(our_fmu, work):
    keys = ("detected", "detected_by", "safe_tick", "ticks_to_safe", "recovered", "recovery_ticks", "cleared_at_tick")
    results = []
    for name, extra in (("native", ()), ("fmu", ("--plant-fmu", str(our_fmu)))):
        out = work / f"faults_{name}.json"
        r = _eha("faults", "--only", "frozen_sensor", "--only", "supercap_overvoltage", "--json", str(out), *extra,
                 timeout=300)
        assert r.returncode == 0, r.stderr
        results.append({f["fault"]: {k: f[k] for k in keys} for f in json.loads(out.read_text())["faults"]})
    assert results[0] == results[1]
    assert all(f["detected"] and f["recovered"] for f in results[1].values())
