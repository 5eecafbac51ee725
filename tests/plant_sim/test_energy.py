import numpy as np
import pytest

from plant_sim.eha import PlantCoefficients
from plant_sim.params import load_params
from plant_sim.quarter_car import rk4_step
from plant_sim.road import iso8608_road


def _energy(co, d, v2, e, v1):
    """Kinetic + potential energy about the static equilibrium, incl. the rotor's reflected mass."""
    v = v2 - v1
    return 0.5 * (co.ms * v2 ** 2 + co.mu * v1 ** 2 + co.ks * d ** 2 + co.kt * e ** 2
                  + co.reflected_mass * v ** 2)


@pytest.mark.parametrize("resistance, load, friction_n", [(4.0, 1.0, 0.0), (20.0, 1.0, 0.0), (4.0, 0.0, 0.0),
                                                       (4.0, 1.0, 80.0)])
def test_energy_balance_over_10_s(resistance, load, friction_n):
    """Road work = dissipated (cs, pipeline, hydraulic-motor losses, I^2 r, I^2 R) + regen
    (I^2 R0) + change of stored energy (masses, springs, tyre, rotor), within 1 % over 10 s.

    The road's power into the car is the tyre force times the road velocity, -kt (x1 - z) z'
    (the road pushes the tyre spring's lower end). Powers are integrated with the RK4 weights
    of the step, so each integral is as accurate as the state. With seal friction (stiff near
    v = 0) the step is 0.1 ms, as in the scalar plant; the friction loss is counted with the
    pipeline's (both are the passive rod force)."""
    p = load_params("paper_table1").with_values(effects={"coulomb_friction_n": friction_n})
    co = PlantCoefficients.from_params(p)
    road = iso8608_road("C", 20.0, 10.0, 1e-3, 4)
    sub = 10 if friction_n else 1
    h = road.dt_s / sub
    x = (0.0, 0.0, 0.0, 0.0)
    acc = np.zeros(5)
    for k in range(len(road.t_s) - 1):
        for _ in range(sub):
            *x, powers = rk4_step(*x, road.zdot_m_s[k], resistance, load, h, co, account=True)
            acc += np.array(powers) * h
    e_reg, e_road, e_cs, e_pipe, e_el = acc
    g = p.generator
    rt = g.winding_resistance_ohm + resistance + g.regen_circuit_resistance_ohm
    e_r = e_reg * g.winding_resistance_ohm / g.regen_circuit_resistance_ohm   # same loop current
    e_rload = e_reg * resistance / g.regen_circuit_resistance_ohm
    e_motor = e_el - e_reg * rt / g.regen_circuit_resistance_ohm
    eta = p.eha.volumetric_efficiency * p.eha.mechanical_efficiency
    # the electrical branch loses (1 - eta_v eta_m) of its power in the hydraulic motor
    assert e_motor == pytest.approx((1 - eta) * e_el, rel=1e-6, abs=1e-9)
    stored = _energy(co, *x)
    rhs = e_cs + e_pipe + e_motor + e_r + e_rload + e_reg + stored
    assert e_road > 100.0
    print(f"energy balance residual {abs(rhs - e_road) / e_road:.2e} of {e_road:.0f} J")
    assert rhs == pytest.approx(e_road, rel=0.01)
    if load == 0.0:
        assert e_reg == 0.0 and e_el == 0.0
    else:
        assert e_reg > 0.01 * e_road
