"""The extra effects of plant_sim.effects as the plant uses them (seal friction, force offset,
rectifier drop; rotor inertia is tested with the EHA)."""
import numpy as np
import pytest

from plant_sim.batch import BatchInputError, simulate_batch
from plant_sim.eha import PlantCoefficients, generator_current, rod_force
from plant_sim.errors import InputError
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
def test_unmodelled_effects_are_refused_not_ignored(t1, field, value):
    p = t1.with_values(effects={field: value})
    with pytest.raises(InputError, match=rf"\[effects\]\.{field}"):
        ScalarPlant(p, sine_road(0.03, 2.0, 1.0, 1e-3))
    with pytest.raises(BatchInputError, match=rf"\[effects\]\.{field}"):
        simulate_batch([p], sine_road(0.03, 2.0, 1.0, 1e-3), policy="passive")
