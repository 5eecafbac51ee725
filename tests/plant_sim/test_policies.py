import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim.batch import POLICIES, clipped_resistance, ideal_resistance
from plant_sim.eha import PlantCoefficients, electrical_damping, rod_force
from plant_sim.params import load_params

CO = PlantCoefficients.from_params(load_params("paper_table1"))
CO_FX = PlantCoefficients.from_params(load_params("paper_table1").with_values(
    effects={"coulomb_friction_n": 50.0, "rectifier_drop_v": 1.0}))


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-2.0, 2.0), f=st.floats(-5000.0, 5000.0), with_effects=st.booleans())
def test_clipped_resistance_is_in_range_passive_and_tracks_what_it_can(v, f, with_effects):
    """Erratum 9 (docs/physics.md#item-9): the commanded R stays in the digipot's range, the resulting force never
    pushes (F v <= 0 for the electrical part), and a force inside [F(R_max), F(R_min)] at this
    velocity is met exactly through the same force law."""
    co = CO_FX if with_effects else CO
    r = float(clipped_resistance(f, v, co))
    assert co.r_min - 1e-9 <= r <= co.r_max + 1e-9
    f_r = rod_force(v, electrical_damping(r, 1.0, co), co)
    f_passive = rod_force(v, 0.0, co)
    assert (f_r - f_passive) * v <= 1e-9
    f_lo = rod_force(v, electrical_damping(co.r_max, 1.0, co), co)
    f_hi = rod_force(v, electrical_damping(co.r_min, 1.0, co), co)
    if min(f_lo, f_hi) + 1e-6 < f < max(f_lo, f_hi) - 1e-6:
        assert f_r == pytest.approx(f, rel=1e-9, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(x=st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=4))
def test_paper_rules_differ_only_when_the_skyhook_test_fails(x):
    k = np.array([2000.0, 3000.0, -5e4, 800.0])
    d, v2, e, v1 = x
    lit = float(ideal_resistance("paper_rule_literal", d, v2, e, v1, CO, k))
    rmax = float(ideal_resistance("paper_rule_rmax", d, v2, e, v1, CO, k))
    if v2 * (v2 - v1) > 0:
        assert lit == rmax
    else:
        assert lit == CO.r_min and rmax == CO.r_max
    assert set(POLICIES) == {"passive", "paper_rule_literal", "paper_rule_rmax", "lqr_clipped"}
