"""plant_sim.effects: each term on scalars and arrays alike, inverses that invert, and the
record helpers against closed-form answers."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from plant_sim import effects as fx
from plant_sim.params import EffectsParams, load_params

speeds = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(v=speeds, fc=st.floats(0, 200), drop=st.floats(0, 3), r=st.floats(0.5, 60))
def test_scalar_and_array_forms_agree(v, fc, drop, r):
    arr = np.array([v, -v, 0.5 * v])
    assert np.allclose(fx.coulomb_friction_force(arr, fc), [fx.coulomb_friction_force(x, fc) for x in arr])
    assert np.allclose(fx.rectified_current(arr, drop, r), [fx.rectified_current(x, drop, r) for x in arr])
    law = fx.DamperLaw(300.0, 1200.0, 250.0, 0.02)
    assert np.allclose(law.force(arr), [law.force(x) for x in arr])
    assert np.allclose(law.velocity(arr * 1000), [law.velocity(x * 1000) for x in arr])
    e = np.array([0.0, 0.001, -0.002])
    assert np.allclose(fx.backlash_update(arr * 0.01, e, 0.002),
                       [fx.backlash_update(x * 0.01, y, 0.002) for x, y in zip(arr, e)])


@settings(max_examples=100, deadline=None)
@given(u=speeds, c0=st.floats(0, 2000), ce=st.floats(0, 3000), a=st.floats(0, 800),
       vd=st.floats(0, 0.05))
def test_damper_velocity_inverts_force(u, c0, ce, a, vd):
    law = fx.DamperLaw(c0, ce, a, vd)
    if c0 + ce < 1.0 or (c0 < 1.0 and abs(u) <= vd * (1 + 1e-9)):
        return  # not invertible: flat inside the dead band
    assert law.velocity(law.force(u)) == pytest.approx(u, abs=1e-9)
    assert law.velocity(np.array([law.force(u)]))[0] == pytest.approx(u, abs=1e-9)


def test_friction_and_rectifier_shapes():
    assert fx.coulomb_friction_force(0.1, 50.0) == pytest.approx(50.0)
    assert fx.coulomb_friction_force(-0.1, 50.0) == pytest.approx(-50.0)
    assert fx.coulomb_friction_force(0.0, 50.0) == 0.0
    # below the drop no current, above it (E - drop) / R with the sign of E
    assert fx.rectified_current(1.0, 1.4, 4.2) == 0.0
    assert fx.rectified_current(-10.0, 1.4, 4.2) == pytest.approx(-8.6 / 4.2)
    law = fx.DamperLaw(500.0, 1000.0, 0.0, 0.02)
    assert law.force(0.01) == pytest.approx(5.0)  # inherent only inside the band
    assert law.force(0.3) == pytest.approx(500 * 0.3 + 1000 * 0.28)


def test_machine_constants_match_paper_notes():
    p = load_params("paper_table1")
    k_e = fx.emf_per_velocity_v_s_per_m(p.eha, p.generator)
    k_f = fx.force_per_current_n_per_a(p.eha, p.generator)
    # docs/physics.md#magnitude-check: v = 0.5 m/s -> E ~ 41 V; c_e(R = 4) ~ 1000 N s/m
    assert 0.5 * k_e == pytest.approx(41, rel=0.03)
    r_loop = p.generator.winding_resistance_ohm + 4.0 + p.generator.regen_circuit_resistance_ohm
    assert k_e * k_f / r_loop == pytest.approx(1000, rel=0.05)
    assert fx.rectifier_dead_band_m_s(1.4, p.eha, p.generator) == pytest.approx(1.4 / k_e)


def test_backlash_record_gap_travel():
    # x = A cos(w t): after the reversal at t = 0.5 s the damping path is idle until the rod
    # has travelled the whole gap b, i.e. until A (1 - cos(w dt)) = b
    t = np.arange(0, 1.5, 1e-4)
    amp, w, gap = 0.03, 2 * np.pi, 0.002
    x = amp * np.cos(w * t)
    v = -amp * w * np.sin(w * t)
    u = fx.backlash_record(x, v, gap)
    after = (t > 0.5) & (t < 0.9)
    idle = t[after][np.flatnonzero(u[after] != 0.0)[0]] - 0.5
    assert idle == pytest.approx(math.acos(1 - gap / amp) / w, abs=2e-4)
    assert np.all(u[(t > 0.8) & (t < 0.95)] == v[(t > 0.8) & (t < 0.95)])
    assert np.array_equal(fx.backlash_record(x, v, 0.0), v)


def test_oil_column_matches_maxwell_element():
    # linear damper c in series with k: steady state F = c v / (1 + j w T), T = c / k
    c, k, f_hz = 1500.0, 3e5, 2.0
    dt = 1e-3
    t = np.arange(0, 4, dt)
    w = 2 * np.pi * f_hz
    v = 0.2 * np.cos(w * t)
    f = fx.oil_column_record(t, v, k, fx.DamperLaw(c, 0.0, 0.0))
    tail = t > 2
    tau = c / k
    expected = np.real(c * 0.2 * np.exp(1j * w * t) / (1 + 1j * w * tau))
    assert np.max(np.abs(f[tail] - expected[tail])) < 0.002 * c * 0.2
    # stiff column -> the rigid damper
    law = fx.DamperLaw(400.0, 1100.0, 250.0, 0.01)
    stiff = fx.oil_column_record(t, v, 1e9, law)
    assert np.max(np.abs(stiff[tail] - law.force(v[tail]))) < 1.0


def test_oil_column_rate_is_the_record_integrand():
    law = fx.DamperLaw(400.0, 1100.0, 250.0, 0.0)
    # at equilibrium (column force = damper force of the rod velocity) the rate is zero
    assert fx.oil_column_force_rate(law.force(0.3), 0.3, 5e5, law) == pytest.approx(0.0, abs=1e-6)
    arr = fx.oil_column_force_rate(np.array([100.0, -300.0]), np.array([0.2, 0.1]), 5e5, law)
    assert arr[0] == pytest.approx(fx.oil_column_force_rate(100.0, 0.2, 5e5, law))


def test_delay_line_matches_record_delay():
    dt, delay = 1e-3, 3.4e-3
    t = np.arange(0, 0.5, dt)
    y = np.sin(2 * np.pi * 3 * t) + t
    line = fx.DelayLine(delay, dt)
    scalar = np.array([line.push(val) for val in y])
    assert np.allclose(scalar, fx.delay_record(t, y, delay), atol=1e-12)
    assert np.allclose(fx.delay_record(t, y, 0.0), y)
    with pytest.raises(ValueError):
        fx.DelayLine(-1.0, dt)


def test_rod_force_record_composes_terms():
    t = np.arange(0, 2, 1e-3)
    w = 2 * np.pi
    x = 0.03 * np.sin(w * t)
    v = 0.03 * w * np.cos(w * t)
    a = -0.03 * w * w * np.sin(w * t)
    law = fx.DamperLaw(500.0, 1000.0, 250.0)
    base = fx.rod_force_record(t, x, v, a, spring_n_per_m=13000, damper=law, effects=EffectsParams())
    assert np.allclose(base, 13000 * x + law.force(v))
    fx_on = EffectsParams(coulomb_friction_n=40.0, force_offset_n=25.0, sensor_delay_s=0.004)
    with_fx = fx.rod_force_record(t, x, v, a, spring_n_per_m=13000, damper=law, effects=fx_on,
                                  reflected_mass_kg=26.0)
    manual = fx.delay_record(t, base + fx.coulomb_friction_force(v, 40.0) + 26.0 * a + 25.0, 0.004)
    assert np.allclose(with_fx, manual)
    assert fx.active(fx_on) == ["coulomb_friction", "force_offset", "sensor_delay"]
    assert fx.active(EffectsParams()) == []


def test_record_loops_are_the_per_step_functions():
    rng = np.random.default_rng(0)
    t = np.arange(0, 2, 1e-3)
    x = 0.02 * np.sin(2 * np.pi * 1.3 * t) + 1e-4 * rng.standard_normal(len(t))
    v = np.gradient(x, t)
    gap = 0.0015
    e = x[0]
    engaged = []
    for xi in x:
        e = fx.backlash_update(float(xi), e, gap)
        engaged.append(e)
    assert np.array_equal(fx.backlash_record(x, v, gap), fx.backlash_velocity(v, x, np.array(engaged), gap))
    # the oil-column loop against a trapezoid built from DamperLaw.velocity by fixed-point
    law = fx.DamperLaw(400.0, 1100.0, 250.0, 0.01)
    k, dt = 4e5, 1e-3
    vv = 0.03 * 2 * np.pi * 1.3 * np.cos(2 * np.pi * 1.3 * t)
    f = [float(law.force(vv[0]))]
    for i in range(1, len(t)):
        f1 = f[-1]
        for _ in range(200):  # fixed point of the trapezoid rule
            f1 = f[-1] + 0.5 * k * dt * (vv[i - 1] - law.velocity(f[-1]) + vv[i] - law.velocity(f1))
        f.append(f1)
    rec = fx.oil_column_record(t, vv, k, law, substeps=1)
    assert np.max(np.abs(rec - np.array(f))) < 1e-6 * np.max(np.abs(f))


@settings(max_examples=60, deadline=None)
@given(xs=st.lists(st.floats(-0.05, 0.05, allow_nan=False), min_size=2, max_size=60),
       gap=st.floats(0.0, 0.01))
def test_play_operator_stays_within_the_gap(xs, gap):
    e = xs[0]
    for x in xs:
        e_new = fx.backlash_update(x, e, gap)
        assert abs(x - e_new) <= gap / 2 + 1e-15
        # it moves only when the rod pushes it at an end of the gap
        assert e_new == e or abs(abs(x - e_new) - gap / 2) < 1e-12
        e = e_new


@pytest.mark.parametrize("bench, tol", [(fx.BenchEffects(leakage_m_s_at_1kn=0.2), 1e-9),
                                        (fx.BenchEffects(progressive_spring_n_per_m3=5e6), 1e-9),
                                        (fx.BenchEffects(damping_drift_n_s_per_m_per_kj=200.0), 0.2)],
                         ids=["leakage", "progressive_spring", "damping_drift"])
def test_force_test_effects_the_plant_and_the_record_agree(bench, tol):
    """BenchPlant steps the BenchEffects per sample (the plant process's bench mode); the
    workflow's rod_force_record computes them over the record: the same force, exactly for the
    leak and the spring. The drift's record integrates the undrifted power (first order): it
    overstates the energy by the drift's share of the damping, ~9 % here, so its peak error is
    that share of the drift force's peak (about twice its RMS): tol 0.2 of the RMS."""
    from plant_sim.bench import SWEEP_16S, BenchPlant, motion_record

    params = load_params("paper_table1")
    plant = BenchPlant(params, SWEEP_16S, bench=bench)
    run = plant.run()
    plain = BenchPlant(params, SWEEP_16S).run()
    _, _, a = motion_record(SWEEP_16S, run["time_s"])
    f = fx.rod_force_record(run["time_s"], run["displacement_m"], run["velocity_m_s"], a,
                            spring_n_per_m=plant.spring, damper=plant.base_law, effects=params.effects,
                            reflected_mass_kg=plant.reflected_mass_kg, bench=bench)
    effect_rms = float(np.sqrt(np.mean((run["force_N"] - plain["force_N"]) ** 2)))
    assert effect_rms > 10.0
    assert float(np.max(np.abs(f - run["force_N"]))) <= tol * effect_rms
    assert bench.active() and len(bench.active()) == 1


def test_bypass_velocity_solves_its_equation_on_scalars_and_arrays():
    law = fx.DamperLaw(500.0, 1000.0, 250.0)
    u = np.linspace(-0.4, 0.4, 81)
    w = fx.bypass_velocity(u, law, 0.2)
    assert np.allclose(fx.bypass_piston_velocity(law.force(w), law, 0.2), u, atol=1e-12)
    assert [fx.bypass_velocity(float(x), law, 0.2) for x in u] == pytest.approx(list(w), abs=1e-14)
    with pytest.raises(ValueError, match="leakage_m_s_at_1kn"):
        fx.BenchEffects(leakage_m_s_at_1kn=-1.0)


@settings(max_examples=100, deadline=None)
@given(u=speeds, c0=st.floats(0, 2000), ce=st.floats(0, 3000), a=st.floats(0, 3000),
       vd=st.floats(0, 0.05), leak=st.floats(0.001, 1.0), scale=st.floats(1e-3, 1e4))
# a flat dead band: 2 u^2 / 2u rounded twice came out one ulp above u, and u^2 underflowed to 0
@example(u=0.005990833818354195, c0=0.0, ce=1.0, a=0.0, vd=0.03125, leak=1.0, scale=1.0)
@example(u=8.720270559930423e-162, c0=0.0, ce=1.0, a=0.0, vd=0.03125, leak=1.0, scale=1.0)
@example(u=1e-300, c0=0.0, ce=1.0, a=0.0, vd=0.03125, leak=1.0, scale=1.0)
# the inverse at the band's edge with a tiny linear term: c0^2 underflowed and doubled the velocity
@example(u=0.03125, c0=1.045240666753826e-194, ce=1.0, a=0.0, vd=0.03125, leak=1.0, scale=1.0)
def test_bypass_velocity_is_exact_on_the_whole_law(u, c0, ce, a, vd, leak, scale):
    """The closed form solves w + L sign(g) sqrt(|g(w)| / 1 kN) = u on every piece of the law
    (dead band, pipeline term, a large C2 with a large leak), keeps |w| <= |u| and the sign,
    agrees on scalars and arrays, and is unchanged when the law is scaled by k and L by
    1 / sqrt(k) (what the workflow's unit law relies on)."""
    law = fx.DamperLaw(c0, ce, a, vd)
    if c0 + ce + a < 1.0:
        return
    w = fx.bypass_velocity(u, law, leak)
    assert abs(w) <= abs(u) and w * u >= 0.0
    if c0 == 0.0 and a == 0.0 and abs(u) <= vd:
        # a law that is flat inside its dead band makes no force there, so nothing leaks: the
        # motor takes the whole flow (and the force does not tell w, so there is no inverse)
        assert w == u
    else:
        assert fx.bypass_piston_velocity(law.force(w), law, leak) == pytest.approx(u, abs=1e-9)
    assert fx.bypass_velocity(np.array([u]), law, leak)[0] == pytest.approx(w, abs=1e-12)
    scaled = fx.DamperLaw(c0 * scale, ce * scale, a * scale, vd)
    assert fx.bypass_velocity(u, scaled, leak / math.sqrt(scale)) == pytest.approx(w, abs=1e-9)
