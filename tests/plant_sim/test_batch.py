import control
import numpy as np
import pytest

from plant_sim.batch import BatchInputError, ideal_resistance, simulate_batch
from plant_sim.eha import PlantCoefficients, electrical_damping
from plant_sim.metrics import metrics_from_series
from plant_sim.params import load_params
from plant_sim.plant import ScalarPlant
from plant_sim.quarter_car import state_space
from plant_sim.road import bump_road, iso8608_road
from tools.firmware.design import lqr_gain


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


@pytest.fixture(scope="module")
def road10():
    return iso8608_road("C", 20.0, 10.0, 1e-3, 0)


def _linear_set(p):
    return p.with_values(eha={"pipe_friction_coefficient": 0.0, "local_loss_coefficient": 0.0,
                              "rotor_inertia_kg_m2": 0.0})


def test_linear_passive_case_matches_control_forced_response(t1, road10):
    """Pipeline off, J = 0, fixed R, MOSFET A on: the EHA is a linear damper c_e(R), so the
    batch simulator must reproduce python-control's forced_response of eq (2) with
    cs + c_e(R) on the same road (0.5 % RMS)."""
    lin = _linear_set(t1)
    r = 4.0
    res = simulate_batch([lin], road10, policy="passive", resistance_ohm=r)
    co = PlantCoefficients.from_params(lin)
    c_total = lin.quarter_car.inherent_damping_n_s_per_m + electrical_damping(r, 1.0, co)
    qc = lin.quarter_car.__class__(**{**lin.quarter_car.__dict__, "inherent_damping_n_s_per_m": c_total})
    a, b, c, d = state_space(qc)
    sys = control.ss(a, b[:, [0]], c, d[:, [0]])
    n = res.n_steps
    # the batch holds z' over each 1 ms period: discretise the same way (exact for that input)
    out = control.forced_response(control.c2d(sys, road10.dt_s, "zoh"), road10.t_s[:n + 1],
                                  road10.zdot_m_s[:n + 1])
    y = out.outputs[:, 1:]
    sigma_a_ref = np.sqrt(np.mean(y[0] ** 2))
    sigma_fd_ref = np.sqrt(np.mean(y[2] ** 2))
    assert res.sigma_a[0] == pytest.approx(sigma_a_ref, rel=5e-3)
    assert res.sigma_fd[0] == pytest.approx(sigma_fd_ref, rel=5e-3)


@pytest.mark.parametrize("policy", ["passive", "lqr_clipped", "paper_rule_literal"])
def test_scalar_plant_and_batch_agree(t1, policy):
    """The scalar plant (10 RK4 substeps per 1 ms) driven by the same ideal controller and the
    batch simulator (one RK4 step per 1 ms) give the same metrics within 0.5 %."""
    road = iso8608_road("C", 20.0, 3.0, 1e-3, 1)
    k = lqr_gain(t1.quarter_car)
    plant = ScalarPlant(t1, road)
    rec = np.empty((4, 3000))
    for j in range(3000):
        r = float(ideal_resistance(policy, *plant.state, plant.co, k))
        o = plant.step(r, True, False)
        rec[:, j] = (o.sprung_acc_m_s2, o.tyre_dynamic_force_n, o.regen_power_w, o.suspension_velocity_m_s)
    ms = metrics_from_series(plant.co, *rec).as_dict()
    mb = simulate_batch([t1], road, policy=policy, lqr_gain=None if policy == "passive" else k).metrics(0)
    for name in ("sigma_a", "sigma_fd", "sigma_preg", "eta", "xi"):
        assert mb[name] == pytest.approx(ms[name], rel=5e-3), name


def test_batch_is_vectorised_over_sets(t1, road10):
    """P different sets in one call give each set's own single-set result."""
    sets = [t1, load_params("before"), t1.with_values(eha={"piston_area_m2": 8.5e-4})]
    k = lqr_gain(t1.quarter_car)
    short = iso8608_road("C", 20.0, 1.0, 1e-3, 2)
    together = simulate_batch(sets, short, policy="paper_rule_rmax", lqr_gain=k)
    for j, s in enumerate(sets):
        alone = simulate_batch([s], short, policy="paper_rule_rmax", lqr_gain=k)
        assert together.sigma_a[j] == pytest.approx(alone.sigma_a[0], rel=1e-12)
        assert together.sigma_preg[j] == pytest.approx(alone.sigma_preg[0], rel=1e-12)


def test_bad_requests_are_input_errors(t1, road10):
    with pytest.raises(BatchInputError, match="policy 'skyhook'"):
        simulate_batch([t1], road10, policy="skyhook")
    with pytest.raises(BatchInputError, match="needs lqr_gain"):
        simulate_batch([t1], road10, policy="lqr_clipped")
    with pytest.raises(BatchInputError, match=r"lqr_gain shape \(3,\)"):
        simulate_batch([t1], road10, policy="lqr_clipped", lqr_gain=[1, 2, 3])
    with pytest.raises(BatchInputError, match="resistance_ohm"):
        simulate_batch([t1], road10, policy="passive", resistance_ohm=-1.0)


def test_series_are_the_scalar_plants_outputs(t1):
    """keep_series rows are what ScalarPlant.outputs shows period by period (same names)."""
    road = iso8608_road("C", 20.0, 0.5, 1e-3, 6)
    k = lqr_gain(t1.quarter_car)
    res = simulate_batch([t1], road, policy="paper_rule_rmax", lqr_gain=k, keep_series=True)
    plant = ScalarPlant(t1, road)
    names = ("sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_velocity_m_s", "tyre_dynamic_force_n",
             "actuator_force_n", "generator_current_a", "regen_power_w", "load_resistance_ohm")
    # the two differ only by RK4 error (1 ms vs 0.1 ms steps): 1e-4 of each signal's range
    scale = {name: 1e-4 * np.abs(res.series[name][0]).max() for name in names}
    for j in range(500):
        r = float(ideal_resistance("paper_rule_rmax", *plant.state, plant.co, k))
        o = plant.step(r, True, False)
        for name in names:
            assert res.series[name][0, j] == pytest.approx(getattr(o, name), abs=scale[name]), (name, j)
    assert res.series["time_s"][-1] == pytest.approx(plant.outputs.time_s)


def test_a_runaway_set_is_flagged_and_does_not_poison_the_others(t1):
    """The printed v^2 pipeline term (paper_literal) pushes with the motion on rebound; on a
    class E road at 30 m/s with little electrical damping it runs away. The batch flags that
    set (metrics NaN, time recorded) and the other sets are unaffected; the scalar plant and
    `eha simulate` refuse with SimulationDiverged (an InputError: exit 2). The end stops would
    catch the runaway (their force grows with the cube of the penetration), so this set has
    them switched off."""
    from plant_sim.eha import SimulationDiverged
    lit = t1.with_values(eha={"form": "paper_literal"}, end_stops={"linear_n_per_m": 0.0, "cubic_n_per_m3": 0.0})
    road = iso8608_road("E", 30.0, 2.0, 5e-4, 1)
    k = lqr_gain(t1.quarter_car)
    both = simulate_batch([t1, lit], road, policy="paper_rule_rmax", lqr_gain=k)
    alone = simulate_batch([t1], road, policy="paper_rule_rmax", lqr_gain=k)
    assert np.isnan(both.diverged_at_s[0]) and 0 < both.diverged_at_s[1] <= 2.0
    assert np.isnan(both.sigma_a[1]) and np.isnan(both.sigma_preg[1])
    assert both.sigma_a[0] == pytest.approx(alone.sigma_a[0], rel=1e-12)
    # open circuit (safe state: only cs + pipeline) over a 15 cm bump at 20 m/s
    plant = ScalarPlant(lit, bump_road(0.15, 0.5, 20.0, 2.0, 1e-3))
    with pytest.raises(SimulationDiverged, match="ran away"):
        for _ in range(2000):
            plant.step(4.0, False, False)
    cons = ScalarPlant(t1, bump_road(0.15, 0.5, 20.0, 2.0, 1e-3))
    for _ in range(2000):
        cons.step(4.0, False, False)           # v|v| keeps it dissipative: no runaway


def test_digipot_taps_only(t1):
    """With the digipot's 256 taps the commanded R sits on a tap and the metrics move by
    little (the tap step is 50/255 ohm)."""
    road = iso8608_road("C", 20.0, 2.0, 1e-3, 8)
    k = lqr_gain(t1.quarter_car)
    ideal = simulate_batch([t1], road, policy="lqr_clipped", lqr_gain=k)
    taps = simulate_batch([t1], road, policy="lqr_clipped", lqr_gain=k, digipot_taps_only=True, keep_series=True)
    g = t1.generator
    codes = (taps.series["load_resistance_ohm"][0] - g.digipot_wiper_ohm) / g.digipot_max_ohm * (g.digipot_taps - 1)
    assert np.allclose(codes, np.round(codes), atol=1e-9)
    assert taps.sigma_a[0] == pytest.approx(ideal.sigma_a[0], rel=0.02)
    assert taps.sigma_a[0] != ideal.sigma_a[0]


def test_expanded_rk4_step_is_the_scalar_plants_rk4_step(t1):
    """The batch's RK4 (expanded into per-set maps over the stage forces) is the same step as
    quarter_car.rk4_step on the same equations: one step from random states agrees to rounding."""
    from plant_sim.batch import _Rk4Maps
    from plant_sim.eha import rod_force
    from plant_sim.quarter_car import end_stop_force, rk4_step
    sets = [t1, t1.with_values(eha={"piston_area_m2": 8.5e-4}), load_params("before")]
    co = PlantCoefficients.stack(sets)
    h, zd = 1e-3, 0.37
    maps = _Rk4Maps(co, h, len(sets))
    rng = np.random.default_rng(5)
    for _ in range(5):
        # deflections up to ~0.15 m: some sets sit in an end stop at some stages
        x = rng.normal(0.0, [0.06, 0.3, 0.005, 0.4], (len(sets), 4)).T        # X = [d, v2, e, v1]
        r = rng.uniform(co.r_min, co.r_max)
        c_e = electrical_damping(r, 1.0, co)
        w = np.zeros((16, len(sets)))
        w[:4] = x[0], x[2], x[1] - x[3], x[3]                                # z = [d, e, v, v1]
        w[10] = w[15] = zd
        w[4:10] = np.einsum("rip,ip->rp", maps.restart, w)
        forces = [rod_force(w[2], c_e, co) - co.cs * w[2] + end_stop_force(w[0], co)]
        for fv, fd, vterms, dterms in zip(w[4:7], w[7:10], maps.stage_terms, maps.stage_d_terms):
            vs = fv + sum(coef * forces[j] for coef, j in vterms)
            ds = fd + sum(coef * forces[j] for coef, j in dterms)
            forces.append(rod_force(vs, c_e, co) - co.cs * vs + end_stop_force(ds, co))
        w[11:15] = forces
        z_new = np.einsum("rip,ip->rp", maps.step, w)[:4]
        for j, s in enumerate(sets):
            one = PlantCoefficients.from_params(s)
            d, v2, e, v1, _ = rk4_step(*x[:, j], zd, float(r[j]), 1.0, h, one)
            assert z_new[:, j] == pytest.approx([d, e, v2 - v1, v1], rel=1e-9, abs=1e-15)


def test_eta_readings_beside_eq22():
    """The readings of eta come from the same samples: eq22 is `eta` itself; the passive and the
    actual damper dissipate more than cs alone, and the actual damper's ratio is an efficiency."""
    from plant_sim.batch import simulate_batch
    from plant_sim.metrics import ETA_READINGS
    from plant_sim.params import load_params
    from plant_sim.road import iso8608_road

    sets = [load_params("paper_table1"), load_params("before")]
    res = simulate_batch(sets, iso8608_road("C", 20.0, 2.0, 1e-3, 3), policy="passive")
    assert set(res.eta_readings) == set(ETA_READINGS)
    np.testing.assert_array_equal(res.eta_readings["eq22"], res.eta)
    assert np.all(res.eta_readings["passive_damper"] < res.eta)
    assert np.all(res.eta_readings["actual_damper"] < res.eta)
    assert np.all((res.eta_readings["actual_damper"] > 0) & (res.eta_readings["actual_damper"] < 1))
    # with the fixed passive R the passive suspension is this one: the two readings agree
    np.testing.assert_allclose(res.eta_readings["passive_damper"], res.eta_readings["actual_damper"], rtol=1e-9)
    assert np.all(np.isfinite(res.eta_readings["eq22_rms"]))
