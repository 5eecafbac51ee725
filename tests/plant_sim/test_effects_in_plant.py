"""The extra effects of plant_sim.effects as the plant uses them (seal friction, force offset,
rectifier drop; rotor inertia is tested with the EHA)."""
import numpy as np
import pytest

from eha_common.errors import InputError
from plant_sim.batch import BatchInputError, simulate_batch
from plant_sim.eha import PlantCoefficients, generator_current, rod_force
from plant_sim.params import load_params
from plant_sim.plant import ScalarPlant
from plant_sim.road import iso8608_road, sine_road


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


def test_friction_and_offset_enter_the_one_force_law(t1):
    base = PlantCoefficients.from_params(t1)
    fr = PlantCoefficients.from_params(t1.with_values(effects={"coulomb_friction_n": 80.0, "force_offset_n": 15.0}))
    for v in (0.3, -0.3):
        extra = rod_force(v, 900.0, fr) - rod_force(v, 900.0, base)
        assert extra == pytest.approx(-80.0 * np.sign(v) - 15.0, rel=1e-6)


def test_rectifier_drop_gives_a_current_dead_band(t1):
    p = t1.with_values(effects={"rectifier_drop_v": 1.4})
    co = PlantCoefficients.from_params(p)
    vd = 1.4 / co.k_emf
    assert generator_current(0.9 * vd, 4.0, 1.0, co) == 0.0
    assert rod_force(0.9 * vd, 1000.0, co) == pytest.approx(rod_force(0.9 * vd, 0.0, co))
    i = generator_current(0.5, 4.0, 1.0, co)
    rt = p.generator.winding_resistance_ohm + 4.0 + p.generator.regen_circuit_resistance_ohm
    assert i == pytest.approx((co.k_emf * 0.5 - 1.4) / rt)


def test_stiff_friction_needs_substeps_and_then_batch_matches_scalar(t1):
    p = t1.with_values(effects={"coulomb_friction_n": 60.0, "rectifier_drop_v": 1.2})
    road = iso8608_road("C", 20.0, 2.0, 1e-3, 3)
    with pytest.raises(BatchInputError, match="substeps >= "):
        simulate_batch([p], road, policy="passive")
    batch = simulate_batch([p], road, policy="passive", substeps=10).metrics(0)
    plant = ScalarPlant(p, road)
    rec = np.empty((2, 2000))
    for j in range(2000):
        o = plant.step(4.0, True, False)
        rec[:, j] = o.sprung_acc_m_s2, o.regen_power_w
    assert batch["sigma_a"] == pytest.approx(np.sqrt(np.mean(rec[0] ** 2)), rel=1e-3)
    assert batch["sigma_preg"] == pytest.approx(np.sqrt(np.mean(rec[1] ** 2)), rel=1e-3)
    plain = simulate_batch([t1], road, policy="passive").metrics(0)
    assert batch["sigma_preg"] < plain["sigma_preg"]      # the dead band costs regeneration


@pytest.mark.parametrize("field, value", [("oil_compressibility_n_per_m", 4e6), ("backlash_m", 1e-3),
                                          ("sensor_delay_s", 2e-3)])
def test_stateful_effects_are_refused_by_the_batch_not_ignored(t1, field, value):
    p = t1.with_values(effects={field: value})
    ScalarPlant(p, sine_road(0.03, 2.0, 1.0, 1e-3))          # the scalar plant models them
    with pytest.raises(BatchInputError, match=rf"\[effects\]\.{field}"):
        simulate_batch([p], sine_road(0.03, 2.0, 1.0, 1e-3), policy="passive")


def test_oil_column_needs_the_consistent_form_and_a_delay_needs_a_sample(t1):
    lit = t1.with_values(eha={"form": "paper_literal"}, effects={"oil_compressibility_n_per_m": 4e6})
    with pytest.raises(InputError, match="oil_compressibility_n_per_m"):
        ScalarPlant(lit, sine_road(0.03, 2.0, 1.0, 1e-3))
    with pytest.raises(InputError, match="sensor_delay_s"):
        ScalarPlant(t1.with_values(effects={"sensor_delay_s": 2e-4}), sine_road(0.03, 2.0, 1.0, 1e-3))


def _run(p, road, n, r=4.0):
    plant = ScalarPlant(p, road)
    return [plant.step(r, True, False) for _ in range(n)]


def test_sensor_delay_shifts_the_measured_outputs_by_exactly_n_samples(t1):
    road = iso8608_road("C", 20.0, 1.0, 1e-3, 4)
    plain = _run(t1, road, 600)
    for delay, n in ((3e-3, 3), (2.4e-3, 2)):
        late = _run(t1.with_values(effects={"sensor_delay_s": delay}), road, 600)
        for name in ("sprung_acc_m_s2", "unsprung_acc_m_s2", "actuator_force_n", "generator_current_a"):
            a = np.array([getattr(o, name) for o in plain])
            b = np.array([getattr(o, name) for o in late])
            assert np.array_equal(b[n:], a[:-n]), name
            assert np.all(b[:n] == 0.0)                        # the rest state before the line fills
        for name in ("suspension_deflection_m", "suspension_velocity_m_s", "tyre_dynamic_force_n",
                     "supercap_voltage_v", "regen_power_w"):
            assert [getattr(o, name) for o in late] == [getattr(o, name) for o in plain], name


def test_backlash_gives_zero_damping_force_inside_the_gap_after_a_reversal(t1):
    """Rotor inertia off (so the actuator force is the rod force alone): after each reversal of
    the suspension velocity the damping path carries no force and no current until the rod
    has crossed the play; the rigid plant has force there."""
    p0 = t1.with_values(eha={"rotor_inertia_kg_m2": 0.0})
    gap = 2e-3
    road = sine_road(0.03, 1.5, 2.0, 1e-3)
    rigid = _run(p0, road, 2000)
    play = _run(p0.with_values(effects={"backlash_m": gap}), road, 2000)
    v = np.array([o.suspension_velocity_m_s for o in play])
    d = np.array([o.suspension_deflection_m for o in play])
    f = np.array([o.actuator_force_n for o in play])
    i = np.array([o.generator_current_a for o in play])
    co = PlantCoefficients.from_params(p0)
    c_e = co.k_force / (p0.generator.winding_resistance_ohm + 4.0 + p0.generator.regen_circuit_resistance_ohm)
    free = (f == 0.0) & (np.abs(v) > 1e-3)
    assert free.sum() > 20
    # the rigid damper would push at these velocities; the rigid plant never shows zero force there
    assert np.all(i[free] == 0.0) and np.all(np.abs(rod_force(v[free], c_e, co)) > 1.0)
    f_rigid = np.array([o.actuator_force_n for o in rigid])
    v_rigid = np.array([o.suspension_velocity_m_s for o in rigid])
    assert not np.any((f_rigid == 0.0) & (np.abs(v_rigid) > 1e-3))
    # each stretch of zero force is a reversal: the velocity changes sign across it, and the
    # rod travels the gap meanwhile
    zero = f == 0.0
    starts = np.flatnonzero(zero[1:] & ~zero[:-1]) + 1
    ends = np.flatnonzero(zero[:-1] & ~zero[1:])
    ends = ends[ends >= starts[0]]
    assert len(starts[:len(ends)]) >= 5                       # 1.5 Hz over 2 s: 5-6 reversals
    for s0, s1 in zip(starts, ends):
        assert np.sign(v[s0 - 1]) != np.sign(v[s1 + 1])
        assert abs(d[s1 + 1] - d[s0 - 1]) == pytest.approx(gap, rel=0.1)
    # with the play taken up the force is the rigid law at the same velocity (R fixed)
    engaged = ~free & (np.abs(v) > 0.05)
    assert f[engaged] == pytest.approx(rod_force(v[engaged], c_e, co), rel=1e-9)


def _force_lag_periods(out):
    """Mean number of periods from each sign change of the suspension velocity to the next
    sign change of the actuator force."""
    v = np.array([o.suspension_velocity_m_s for o in out])
    f = np.array([o.actuator_force_n for o in out])
    cross = np.flatnonzero(np.sign(v[1:]) != np.sign(v[:-1])) + 1
    fc = np.flatnonzero(np.sign(f[1:]) != np.sign(f[:-1])) + 1
    return float(np.mean([fc[fc >= c][0] - c for c in cross if np.any(fc >= c)])), f


def test_oil_column_lags_and_tends_to_the_rigid_damper(t1):
    """A series oil column k delays the damping force by about its time constant c_e / k
    (near a reversal the damper is linear, c_e at this R); as k grows the force tends to the
    rigid damper's (RMS difference falling, < 1 % at 3e7 N/m)."""
    road = sine_road(0.03, 1.5, 2.0, 1e-3)
    p0 = t1.with_values(eha={"rotor_inertia_kg_m2": 0.0})
    lag_rigid, rigid = _force_lag_periods(_run(p0, road, 2000))
    assert lag_rigid == 0.0
    co = PlantCoefficients.from_params(p0)
    c_e = co.k_force / (p0.generator.winding_resistance_ohm + 4.0 + p0.generator.regen_circuit_resistance_ohm)
    errs, lags = [], []
    for k in (3e5, 3e6, 3e7):
        lag, f = _force_lag_periods(_run(p0.with_values(effects={"oil_compressibility_n_per_m": k}), road, 2000))
        lags.append(lag)
        errs.append(np.sqrt(np.mean((f - rigid)[500:] ** 2)) / np.sqrt(np.mean(rigid[500:] ** 2)))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.01
    tau_periods = c_e / 3e5 / 1e-3
    assert 0.5 * tau_periods <= lags[0] <= 2.0 * tau_periods
    assert lags[0] > lags[1] > lags[2] == 0.0


def test_oil_column_step_is_the_record_models_step():
    """effects.oil_column_step (the plant's scalar step) is oil_column_record's inner step."""
    from plant_sim import effects as fx
    t = np.arange(400) * 1e-3
    v = 0.3 * np.sin(2 * np.pi * 3.0 * t) + 0.05 * np.sin(2 * np.pi * 17.0 * t)
    damper = fx.DamperLaw(200.0, 1500.0, 3000.0, 0.01)
    ref = fx.oil_column_record(t, v, 2e6, damper, substeps=1)
    f, u = float(damper.force(v[0])), v[0]
    out = [f]
    for j in range(1, len(t)):
        f, u = fx.oil_column_step(f, u, v[j - 1], v[j], t[j] - t[j - 1], 2e6, damper)
        out.append(f)
    assert np.allclose(out, ref, rtol=1e-12, atol=1e-9)
