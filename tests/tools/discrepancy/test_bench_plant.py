"""plant_sim.bench.BenchPlant: the plant's bench-test mode. Its samples follow the EHA law and
the effects of plant_sim (scalar steps agree with the vectorised record helpers), and the
discrepancy workflow names the effect switched on in it."""

from __future__ import annotations

import numpy as np
import pytest

from eha_common.errors import ParameterError
from plant_sim import effects as fx
from plant_sim.bench import PAPER_IDENTIFICATION_TEST, SWEEP_16S, BenchPlant, SineSegment, imposed_motion
from plant_sim.params import EffectsParams, load_params
from tools.discrepancy import analyse
from tools.forcetest.file import ForceTest

P = load_params("paper_table1")
NO_J = P.with_values(eha={"rotor_inertia_kg_m2": 0.0})
SHORT = (SineSegment(1.0, 0.03, 2), SineSegment(2.5, 0.02, 4))


def test_clean_force_is_the_paper_law():
    r_load = 4.0     # the load of the magnitude check
    run = BenchPlant(NO_J, SHORT, load_resistance_ohm=r_load).run()
    x, v, f = run["displacement_m"], run["velocity_m_s"], run["force_N"]
    g, qc = P.generator, P.quarter_car
    loop_ohm = g.winding_resistance_ohm + r_load + g.regen_circuit_resistance_ohm
    c_e = fx.emf_per_velocity_v_s_per_m(P.eha, g) * fx.force_per_current_n_per_a(P.eha, g) / loop_ohm
    assert c_e == pytest.approx(1000, rel=0.05)  # docs/physics.md#magnitude-check at R = 4 ohm
    # the paper's identified ks and cs (13 000 N/m, 500 N s/m) are the set's own values
    assert (qc.spring_stiffness_n_per_m, qc.inherent_damping_n_s_per_m) == (13000.0, 500.0)
    expected = (qc.spring_stiffness_n_per_m * x + (qc.inherent_damping_n_s_per_m + c_e) * v
                + P.eha.pipeline_coefficient_n_s2_per_m2 * v * np.abs(v))
    assert np.max(np.abs(f - expected)) < 1e-9 * np.max(np.abs(f))
    assert np.allclose(run["current_A"], fx.emf_per_velocity_v_s_per_m(P.eha, g) * v / loop_ohm)
    # the motion is continuous across the segment boundary and fades in from rest
    assert imposed_motion(SHORT, 0.0) == (0.0, 0.0, 0.0)
    xb = [imposed_motion(SHORT, 2.0 + d)[0] for d in (-1e-6, 1e-6)]
    assert abs(xb[0] - xb[1]) < 1e-8


def test_scalar_steps_agree_with_record_helpers():
    eff = EffectsParams(coulomb_friction_n=40.0, force_offset_n=-12.0, backlash_m=1e-3, sensor_delay_s=3.3e-3,
                        rectifier_drop_v=1.4)
    ps = P.with_values(effects={k: getattr(eff, k) for k in eff.__dataclass_fields__})
    plant = BenchPlant(ps, SHORT, load_resistance_ohm=2.0)
    run = plant.run()
    t, x, v = run["time_s"], run["displacement_m"], run["velocity_m_s"]
    a = np.array([imposed_motion(SHORT, ti)[2] for ti in t])
    rec = fx.rod_force_record(t, x, v, a, spring_n_per_m=plant.spring, damper=plant.law, effects=eff,
                              reflected_mass_kg=plant.reflected_mass_kg)
    assert np.max(np.abs(run["force_N"] - rec)) < 1e-6
    # oil column: RK4 substeps per sample against the record's trapezoid rule
    oil = EffectsParams(oil_compressibility_n_per_m=4e5)
    ps = NO_J.with_values(effects={"oil_compressibility_n_per_m": 4e5})
    plant = BenchPlant(ps, SHORT)
    run = plant.run()
    rec = fx.rod_force_record(run["time_s"], run["displacement_m"], run["velocity_m_s"], a,
                              spring_n_per_m=plant.spring, damper=plant.law, effects=oil)
    assert np.max(np.abs(run["force_N"] - rec)) < 0.005 * np.max(np.abs(rec))


def test_bad_bench_settings_are_parameter_errors():
    with pytest.raises(ParameterError, match="frequency_hz"):
        BenchPlant(P, (SineSegment(0.0, 0.03, 2),))
    with pytest.raises(ParameterError, match="cycles"):
        BenchPlant(P, (SineSegment(1.0, 0.03, 0),))
    with pytest.raises(ParameterError, match="sample_period_s"):
        BenchPlant(P, PAPER_IDENTIFICATION_TEST, sample_period_s=0.0)


def _measured(run, seed, noise=3.0):
    rng = np.random.default_rng(seed)
    f = np.round((run["force_N"] + rng.normal(0, noise, len(run["force_N"]))) / 0.5) * 0.5
    return f


def test_workflow_names_friction_and_the_plants_own_rotor_inertia():
    ps = P.with_values(effects={"coulomb_friction_n": 60.0})
    run = BenchPlant(ps, SWEEP_16S).run()
    test = ForceTest(run["time_s"], run["displacement_m"], _measured(run, 1), source="bench_plant")
    report = analyse(test, P).report
    named = {e["name"]: e["parameters"] for e in report["effects"]}
    # paper_table1's consistent form carries J = 2e-5 kg m^2: 26 kg at the rod, seen on a sweep
    assert sorted(named) == ["coulomb_friction", "rotor_inertia"]
    assert named["coulomb_friction"]["friction_n"] == pytest.approx(60.0, rel=0.05)
    assert named["rotor_inertia"]["reflected_mass_kg"] == pytest.approx(P.eha.reflected_mass_kg, rel=0.05)
    assert named["rotor_inertia"]["rotor_inertia_kg_m2"] == pytest.approx(2e-5, rel=0.05)


def test_workflow_reads_the_rectifier_drop_from_the_current():
    ps = NO_J.with_values(effects={"rectifier_drop_v": 1.4})
    run = BenchPlant(ps, SWEEP_16S, load_resistance_ohm=1.0).run()
    rng = np.random.default_rng(2)
    cur = np.round((run["current_A"] + rng.normal(0, 0.01, len(run["current_A"]))) / 0.005) * 0.005
    test = ForceTest(run["time_s"], run["displacement_m"], _measured(run, 3, noise=2.0), current_a=cur,
                     source="bench_plant")
    report = analyse(test, P).report
    assert [e["name"] for e in report["effects"]] == ["rectifier_drop"]
    params = report["effects"][0]["parameters"]
    assert params["drop_v"] == pytest.approx(1.4, rel=0.05)
    assert params["loop_resistance_ohm"] == pytest.approx(1.2 + 1.0 + 3.0, rel=0.05)
