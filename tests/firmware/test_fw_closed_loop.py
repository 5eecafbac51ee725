"""The firmware in closed loop with the scalar plant in one process (tools.firmware.fwsim): LQG within
10 % of the batch simulator's full-state LQR on the same road, and the 4 -> 9 -> 4 V cycle."""

import numpy as np

from firmware_py import constants as C
from firmware_py.controller import EM_DISCHARGE, POLICY_LQG, POLICY_PAPER_RULE
from plant_sim.batch import simulate_batch
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from plant_sim.sensors import load_calibration
from tools.firmware.fwsim import run_closed_loop


def test_lqg_reaches_the_full_state_lqr_sigma_a():
    """Same plant, same road, same storage start: the only difference is sensors + Kalman
    filter + quantised digipot against the batch simulator's ideal full-state LQR (lqr_clipped)
    with the shipped 20 m/s bin's gain on the four car states (the road state z, which the
    batch does not carry, only adds a feed-forward the car's gains do not depend on).
    10 % is the issue's bound; the Kalman error (a few mm/s on the velocities) costs ~1 %."""
    p = load_params(C.PARAM_SET_SOURCE)
    road = iso8608_road("C", 20.0, 4.0, 1e-3, seed=3)
    b = C.GT_SPEEDS_M_S.index(20.0)
    ref = simulate_batch([p], road, policy="lqr_clipped", lqr_gain=np.asarray(C.GT_K[5 * b:5 * b + 4]))
    rec = run_closed_loop(p, road, ticks=4000, policy=POLICY_LQG, seed=1,
                          supercap_initial_v=p.storage.supercap_initial_v)
    a = rec.array("sprung_acc_m_s2")
    sigma_fw = float(np.sqrt(np.mean(a ** 2)))
    sigma_ref = float(ref.sigma_a[0])
    assert not any(rec.fault)
    assert abs(sigma_fw - sigma_ref) <= 0.10 * sigma_ref, (sigma_fw, sigma_ref)
    # and the estimate tracks the truth: velocities within a few cm/s RMS
    est = np.array(rec.estimate)[:, :4]
    truth = np.array(rec.state)
    err = np.sqrt(np.mean((est - truth) ** 2, axis=0))
    assert err[1] < 0.02 and err[0] < 0.002, err


def test_paper_rule_policy_runs_closed_loop_and_differs():
    p = load_params(C.PARAM_SET_SOURCE)
    road = iso8608_road("C", 20.0, 1.0, 1e-3, seed=5)
    lqg = run_closed_loop(p, road, ticks=1000, policy=POLICY_LQG, seed=2, supercap_initial_v=6.0)
    rule = run_closed_loop(p, road, ticks=1000, policy=POLICY_PAPER_RULE, seed=2, supercap_initial_v=6.0)
    assert not any(lqg.fault) and not any(rule.fault)
    # the paper's rule tracks on a subset of the LQG's ticks: it asks for R_max at least as often
    assert sum(c == C.DIGIPOT_CODE_RMAX for c in rule.code) > sum(c == C.DIGIPOT_CODE_RMAX for c in lqg.code)


def test_energy_manager_cycles_the_supercap_4_9_4():
    """A 0.5 F bank from 8.9 V on a C road: charge to 9 V, discharge to 4 V, charge to 9 V,
    discharge to 4 V; every switch at the firmware's threshold, never both gates on."""
    p = load_params(C.PARAM_SET_SOURCE).with_values(storage={"supercap_capacitance_f": 0.5})
    road = iso8608_road("C", 20.0, 3.6, 1e-3, seed=4)
    rec = run_closed_loop(p, road, ticks=3600, policy=POLICY_LQG, seed=3, supercap_initial_v=8.9)
    a = np.array(rec.gate_a)
    b = np.array(rec.gate_b)
    assert not np.any(a & b)
    assert not any(rec.fault)
    to_dis = [k for k in range(1, len(a)) if a[k - 1] and not a[k]]
    to_chg = [k for k in range(1, len(b)) if b[k - 1] and not b[k]]
    assert len(to_dis) >= 2 and len(to_chg) >= 2, (to_dis, to_chg)
    assert to_dis[0] < to_chg[0] < to_dis[1] < to_chg[1]
    v_meas = np.array([c[3] for c in rec.counts]) * C.ADC_UNIT_PER_COUNT[3]
    for k in to_dis:
        assert np.all(v_meas[k - C.EM_DEBOUNCE_TICKS + 1:k + 1] >= C.EM_DISCHARGE_AT_V - 1e-6)
    for k in to_chg:
        assert np.all(v_meas[k - C.EM_DEBOUNCE_TICKS + 1:k + 1] <= C.EM_CHARGE_AT_V + 1e-6)
    # the bank really went there (terminal voltage; ESR lifts it once the load stops), within
    # what the sensor can be off by: 4 sigma of its noise plus one ADC count
    v = rec.array("supercap_voltage_v")
    tol = 4.0 * load_calibration().channel("supercap_v").noise_sigma + C.ADC_UNIT_PER_COUNT[3]
    for k in to_dis:  # the samples the debounce counted (the switch itself moves the terminal by the ESR drop)
        assert np.all(v[k - C.EM_DEBOUNCE_TICKS:k] >= C.EM_DISCHARGE_AT_V - tol), (k, v[k - C.EM_DEBOUNCE_TICKS:k])
    for k in to_chg:
        assert np.all(v[k - C.EM_DEBOUNCE_TICKS:k] <= C.EM_CHARGE_AT_V + tol), (k, v[k - C.EM_DEBOUNCE_TICKS:k])
    assert rec.em_state[to_dis[0] + C.EM_DEAD_TICKS] == EM_DISCHARGE
