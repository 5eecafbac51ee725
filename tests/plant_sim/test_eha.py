import math

import pytest

from plant_sim.eha import (
    PlantCoefficients,
    electrical_damping,
    generator_current,
    generator_emf,
    passive_rod_force,
    resistance_for_damping,
    rod_force,
)
from plant_sim.params import load_params


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


def test_magnitude_check_of_paper_notes(t1):
    """docs/physics.md#baseline-parameters: Table 1, R = 4 ohm, v = 0.5 m/s -> omega ~ 520 rad/s, E ~ 41 V,
    I ~ 5.0 A, I^2 R0 ~ 76 W, electrical damping ~ 1000 N s/m (5 %)."""
    co = PlantCoefficients.from_params(t1)
    v, r = 0.5, 4.0
    omega = t1.eha.shaft_ratio_rad_per_m * t1.eha.volumetric_efficiency * v
    i = generator_current(v, r, 1.0, co)
    assert omega == pytest.approx(520, rel=0.05)
    assert generator_emf(v, co) == pytest.approx(41, rel=0.05)
    assert i == pytest.approx(5.0, rel=0.05)
    assert i * i * co.r0 == pytest.approx(76, rel=0.05)
    assert electrical_damping(r, 1.0, co) == pytest.approx(1000, rel=0.05)


def test_eq15_and_corrected_current_agree_on_units(t1):
    """eq (15) x A with ke in V min/r equals the SI form, and I = 60 ke eta_v A v / (q Rt)."""
    e, g = t1.eha, t1.generator
    co = PlantCoefficients.from_params(t1)
    r, v = 7.0, 0.3
    rt = g.winding_resistance_ohm + r + g.regen_circuit_resistance_ohm
    q = e.displacement_m3_per_rev
    eq15 = (120 * math.pi * g.ke_v_min_per_rev * g.kt_n_m_per_a * e.volumetric_efficiency * e.piston_area_m2
            / (q ** 2 * e.mechanical_efficiency * rt)) * e.piston_area_m2
    assert electrical_damping(r, 1.0, co) == pytest.approx(eq15, rel=1e-12)
    i_ref = 60 * g.ke_v_min_per_rev * e.volumetric_efficiency * e.piston_area_m2 * v / (q * rt)
    assert generator_current(v, r, 1.0, co) == pytest.approx(i_ref, rel=1e-12)
    assert resistance_for_damping(electrical_damping(r, 1.0, co), co) == pytest.approx(r)


def test_consistent_force_opposes_motion_both_ways_literal_does_not(t1):
    """Erratum 3 (docs/physics.md#item-3): v|v| keeps the pipeline force dissipative on rebound; the printed v^2 pushes
    the wrong way there."""
    cons = PlantCoefficients.from_params(t1)
    lit = PlantCoefficients.from_params(t1.with_values(eha={"form": "paper_literal"}))
    for v in (0.4, -0.4):
        assert rod_force(v, 0.0, cons) * v < 0
    assert passive_rod_force(-0.4, lit) < 0 and passive_rod_force(0.4, lit) < 0  # same sign both ways
    assert lit.reflected_mass == 0.0 and cons.reflected_mass == pytest.approx(26, rel=0.05)
    # eq (19)'s extra pipeline current exists only in the literal form
    assert generator_current(0.5, 4.0, 1.0, lit) > generator_current(0.5, 4.0, 1.0, cons)


def test_open_circuit_has_no_current_and_no_electrical_force(t1):
    co = PlantCoefficients.from_params(t1)
    assert generator_current(0.5, 4.0, 0.0, co) == 0.0
    assert electrical_damping(4.0, 0.0, co) == 0.0
    assert generator_emf(0.5, co) > 0  # the rotor still turns
