"""The bump and rebound stops (docs/physics.md#end-stops): their characteristic, their energy,
and the travel they hold the suspension to on the roughest road the plant takes."""

import numpy as np
import pytest

from plant_sim.batch import simulate_batch
from plant_sim.bench import BenchPlant, SineSegment
from plant_sim.eha import PlantCoefficients
from plant_sim.params import load_params
from plant_sim.plant import ScalarPlant
from plant_sim.quarter_car import end_stop_energy, end_stop_force, rk4_step
from plant_sim.road import bump_road, iso8608_road
from plant_sim.sensors import load_calibration


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


def test_characteristic_is_zero_inside_the_travel_and_progressive_beyond(t1):
    co = PlantCoefficients.from_params(t1)
    st = t1.end_stops
    for d in (-st.bump_travel_m, -0.03, 0.0, 0.05, st.rebound_travel_m):
        assert end_stop_force(d, co) == 0.0
    # compression pushes the body up, extension pulls it down, by k1 s + k3 s^3
    for s in (0.005, 0.02, 0.04):
        assert end_stop_force(-st.bump_travel_m - s, co) == pytest.approx(st.linear_n_per_m * s
                                                                         + st.cubic_n_per_m3 * s ** 3)
        assert end_stop_force(st.rebound_travel_m + s, co) == pytest.approx(-(st.linear_n_per_m * s
                                                                              + st.cubic_n_per_m3 * s ** 3))
    # progressive: the stiffness rises with the penetration
    f = [end_stop_force(-st.bump_travel_m - s, co) for s in (0.01, 0.02, 0.03)]
    assert f[2] - f[1] > f[1] - f[0] > 0
    # floats and arrays give the same bits (the batch and the scalar plant share the law)
    d = np.array([-0.12, -0.08, -0.01, 0.0, 0.076, 0.11])
    assert end_stop_force(d, co).tolist() == [end_stop_force(float(x), co) for x in d]


def test_stop_energy_is_the_integral_of_its_force(t1):
    co = PlantCoefficients.from_params(t1)
    d = np.linspace(-0.12, -t1.end_stops.bump_travel_m, 20001)
    work = np.trapezoid(end_stop_force(d, co), d)
    assert end_stop_energy(-0.12, co) == pytest.approx(work, rel=1e-6)
    assert end_stop_energy(0.0, co) == 0.0


def test_energy_balance_through_the_stops(t1):
    """Open circuit on a class E road at 30 m/s: the suspension runs into both stops, and the road
    work still equals the dissipation (cs, pipeline) plus the stored energy, the stops' included,
    within 1 % over 5 s (the balance of tests/plant_sim/test_energy.py with the stop term)."""
    co = PlantCoefficients.from_params(t1)
    road = iso8608_road("E", 30.0, 5.0, 1e-3, 2)
    sub = 4
    h = road.dt_s / sub
    x = (0.0, 0.0, 0.0, 0.0)
    acc = np.zeros(5)
    d_min = d_max = 0.0
    for k in range(len(road.t_s) - 1):
        for _ in range(sub):
            *x, powers = rk4_step(*x, road.zdot_m_s[k], 4.0, 0.0, h, co, account=True)
            acc += np.array(powers) * h
        d_min, d_max = min(d_min, x[0]), max(d_max, x[0])
    assert d_min < -t1.end_stops.bump_travel_m and d_max > t1.end_stops.rebound_travel_m
    _, e_road, e_cs, e_pipe, e_el = acc
    assert e_el == 0.0
    d, v2, e, v1 = x
    stored = 0.5 * (co.ms * v2 ** 2 + co.mu * v1 ** 2 + co.ks * d ** 2 + co.kt * e ** 2
                    + co.reflected_mass * (v2 - v1) ** 2) + end_stop_energy(d, co)
    assert e_cs + e_pipe + stored == pytest.approx(e_road, rel=0.01)


@pytest.mark.parametrize("name", ["paper_table1", "calibrated", "calibrated_before"])
def test_class_e_at_40_m_s_open_circuit_stays_inside_the_deflection_sensor(name):
    """The worst the plant takes (class E, 40 m/s, the generator open: only cs and the pipeline
    damp) stays inside the deflection sensor's range, so the sensor covers the whole travel."""
    p = load_params(name)
    fs_lo, fs_hi = load_calibration().channel("deflection").full_scale
    worst = 0.0
    for seed in (1, 2, 3):
        plant = ScalarPlant(p, iso8608_road("E", 40.0, 5.0, 1e-3, seed), substeps=4)
        for _ in range(5000):
            plant.advance(p.generator.passive_resistance_ohm, False, False)
            worst = max(worst, abs(plant.state[0]))
    assert p.end_stops.bump_travel_m < worst < min(-fs_lo, fs_hi)


def test_batch_sees_the_stops_as_the_scalar_plant_does(t1):
    """A 150 mm bump at 15 m/s on the passive damper: both simulators reach the bump stop and
    agree on the deflection's extremes (the batch runs one RK4 step per period)."""
    road = bump_road(0.15, 1.0, 15.0, 1.0, 1e-3, start_s=0.2)
    res = simulate_batch([t1], road, policy="passive", keep_series=True, substeps=4)
    d_batch = res.series["suspension_deflection_m"][0]
    plant = ScalarPlant(t1, road, substeps=4, supercap_initial_v=t1.storage.supercap_initial_v)
    d_plant = []
    for _ in range(len(d_batch)):
        plant.advance(t1.generator.passive_resistance_ohm, True, False)
        d_plant.append(plant.state[0])
    assert min(d_plant) < -t1.end_stops.bump_travel_m
    assert min(d_batch) == pytest.approx(min(d_plant), rel=0.02)
    assert max(d_batch) == pytest.approx(max(d_plant), rel=0.05)


def test_bench_load_cell_sees_the_stop_past_the_travel(t1):
    """Past the rebound travel the table compresses the rebound stop: the load cell reads the
    stop's force on top of the spring and damper; inside the travel nothing changes."""
    seg = [SineSegment(0.5, 0.085, 2)]
    soft = t1.with_values(end_stops={"linear_n_per_m": 0.0, "cubic_n_per_m3": 0.0})
    with_stop = BenchPlant(t1, seg, substeps=1).run()
    without = BenchPlant(soft, seg, substeps=1).run()
    x = with_stop["displacement_m"]
    diff = with_stop["force_N"] - without["force_N"]
    inside = np.abs(x) <= t1.end_stops.rebound_travel_m
    assert np.all(diff[inside] == 0.0)
    s = x[~inside] - np.sign(x[~inside]) * t1.end_stops.rebound_travel_m
    want = np.sign(s) * (t1.end_stops.linear_n_per_m * np.abs(s) + t1.end_stops.cubic_n_per_m3 * np.abs(s) ** 3)
    np.testing.assert_allclose(diff[~inside], want, rtol=1e-9, atol=1e-9)
    assert np.max(diff) > 500.0
