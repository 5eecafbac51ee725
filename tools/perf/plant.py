"""Plant benchmarks for `make bench`: the batch simulator against python-control on the same
case, measured side by side in one run, and the scalar plant's cost per control period.

The case: paper_table1, ISO 8608 class C at 20 m/s for 10 s (seed 0), the nonlinear plant
(consistent EHA form, pipeline v|v|, rotor inertia) under the passivity-clipped LQR sampled at
1 kHz (R held over each period, like the firmware and simulate_batch).

Reference (`batch_speedup_vs_python_control`, `batch_metric_diff_pct`): the same sampled-data
closed loop as a python-control discrete-time `control.nlsys` (dt = 1 ms) whose update
integrates the continuous plant over the period with scipy's adaptive RK45 (rtol 1e-8) under
the held R, simulated by `control.input_output_response`. It shares the plant equations
(plant_sim.quarter_car.derivatives) but not the integrator, so the metric difference measures
the batch's fixed-step RK4 error.

Also reported: the continuous-time closed loop (controller evaluated inside the ODE, which is
how a Simulink model like the paper's runs) as a continuous `control.nlsys` with RK45 and
max_step = the road step; its metric difference to the batch is the cost of 1 kHz sampling,
a property of the controller, not an error of either simulator.

`plant_process_us_per_period`: the HIL plant process's work per lockstep period (2 RK4
substeps, ScalarPlant.advance + SensorModel.adc_counts_of, `plant_us_per_period` below,
wall time, best of 3), beside the same on the general path (`fast=False`, the reference the
fast path is tested bit-identical against) and their ratio `plant_fast_path_speedup`.

Other times are this process's CPU time (time.process_time): the machine is shared, and wall time
would charge other jobs to whichever side ran while they did. Everything here runs on one
thread. Each side is timed REPEATS times and its best run kept, as timeit does.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import control
import numpy as np
from scipy.integrate import solve_ivp

from plant_sim.batch import ideal_resistance, simulate_batch
from plant_sim.eha import PlantCoefficients, electrical_damping, generator_current, rod_force
from plant_sim.metrics import metrics_from_series
from plant_sim.params import ParamSet, load_params
from plant_sim.plant import ScalarPlant
from plant_sim.quarter_car import accelerations, derivatives
from plant_sim.road import iso8608_road
from plant_sim.sensors import SensorModel
from tools.firmware.design import lqr_gain

COMPARED = ("sigma_a", "sigma_fd", "sigma_preg", "eta")
N_SETS = 50


def _sweep_sets(base: ParamSet, n: int) -> list[ParamSet]:
    """n sets around the base: A, q, ke spread over +-20 % (the paper's sensitivity range);
    the first is the base itself."""
    rng = np.random.default_rng(1)
    out = [base]
    for _ in range(n - 1):
        s = rng.uniform(0.8, 1.2, 3)
        out.append(base.with_values(
            eha={"piston_area_m2": base.eha.piston_area_m2 * s[0],
                 "motor_displacement_ml_per_rev": base.eha.motor_displacement_ml_per_rev * s[1]},
            generator={"ke_v_min_per_rev": base.generator.ke_v_min_per_rev * s[2]}))
    return out


def _metrics_of_states(co, gain, x: np.ndarray, r_applied: np.ndarray) -> dict[str, float]:
    """Metrics from states x (4, N) at the period ends and the R applied in each period."""
    d, v2, e, v1 = x
    v = v2 - v1
    c_e = electrical_damping(r_applied, 1.0, co)
    a2, _ = accelerations(d, v2, e, v1, rod_force(v, c_e, co), co)
    i = generator_current(v, r_applied, 1.0, co)
    return metrics_from_series(co, a2, co.kt * e, i * i * co.r0, v).as_dict()


def _reference_sampled(p: ParamSet, road, gain, dt: float):
    co = PlantCoefficients.from_params(p)

    def update(t, x, u, params):
        r = float(ideal_resistance("lqr_clipped", x[0], x[1], x[2], x[3], co, gain))
        c_e = electrical_damping(r, 1.0, co)
        zd = float(u[0])
        sol = solve_ivp(lambda _t, y: derivatives(y[0], y[1], y[2], y[3], zd, c_e, co), (0.0, dt), x,
                        method="RK45", rtol=1e-8, atol=1e-11)
        return sol.y[:, -1]

    sys = control.nlsys(update, None, inputs=1, states=4, outputs=4, dt=dt, name="eha_sampled")
    n = int(round(road.duration_s / dt))
    t = np.arange(n + 1) * dt
    t0 = time.process_time()
    res = control.input_output_response(sys, t, road.zdot_m_s[: n + 1], np.zeros(4))
    wall = time.process_time() - t0
    x = np.asarray(res.states)
    r = np.array([float(ideal_resistance("lqr_clipped", *x[:, k], co, gain)) for k in range(n)])
    return wall, _metrics_of_states(co, gain, x[:, 1:], r)


def _reference_continuous(p: ParamSet, road, gain):
    co = PlantCoefficients.from_params(p)

    def rhs(t, x, u, params):
        r = ideal_resistance("lqr_clipped", x[0], x[1], x[2], x[3], co, gain)
        return np.array(derivatives(x[0], x[1], x[2], x[3], u[0], electrical_damping(r, 1.0, co), co))

    sys = control.nlsys(rhs, None, inputs=1, states=4, outputs=4, name="eha_continuous")
    t0 = time.process_time()
    res = control.input_output_response(sys, road.t_s, road.zdot_m_s, np.zeros(4),
                                        solve_ivp_kwargs={"max_step": road.dt_s})
    wall = time.process_time() - t0
    x = np.asarray(res.states)[:, 1:]
    r = ideal_resistance("lqr_clipped", *x, co, gain)
    return wall, _metrics_of_states(co, gain, x, r)


def _diff_pct(a: dict, b: dict) -> float:
    return max(abs(a[k] - b[k]) / abs(b[k]) * 100.0 for k in COMPARED)


REPEATS = 3


def run(progress: Callable[[str], None]) -> dict[str, float]:
    base = load_params("paper_table1")
    road = iso8608_road("C", 20.0, 10.0, 1e-3, 0)
    gain = lqr_gain(base.quarter_car)
    sets = _sweep_sets(base, N_SETS)

    progress(f"simulate_batch: {N_SETS} sets x 10 s, lqr_clipped")
    simulate_batch(sets[:2], iso8608_road("C", 20.0, 0.2, 1e-3, 0), policy="lqr_clipped", lqr_gain=gain)
    # best of REPEATS on both sides (timeit's convention: noise on a shared machine only adds)
    batch_per_sim = math.inf
    for _ in range(REPEATS):
        t0 = time.process_time()
        batch = simulate_batch(sets, road, policy="lqr_clipped", lqr_gain=gain)
        batch_per_sim = min(batch_per_sim, (time.process_time() - t0) / N_SETS)
    mine = batch.metrics(0)

    big = _sweep_sets(base, 4 * N_SETS)
    t0 = time.process_time()
    simulate_batch(big, road, policy="lqr_clipped", lqr_gain=gain)
    batch_per_sim_200 = (time.process_time() - t0) / len(big)

    progress("python-control: sampled-data nlsys (dt = 1 ms, RK45 inside each period)")
    ref_wall = math.inf
    for _ in range(REPEATS):
        wall, ref = _reference_sampled(base, road, gain, 1e-3)
        ref_wall = min(ref_wall, wall)
    progress("python-control: continuous-time nlsys (RK45, max_step = road step)")
    cont_wall, cont = _reference_continuous(base, road, gain)

    progress("scalar plant: 2 s of control periods")
    plant = ScalarPlant(base, iso8608_road("C", 20.0, 2.0, 1e-3, 0))
    t0 = time.process_time()
    for _ in range(2000):
        plant.step(4.0, True, False)
    plant_us = (time.process_time() - t0) / 2000 * 1e6
    progress("plant process's per-period work (2 substeps): fast path and general path side by side")
    fast_us = plant_us_per_period(base, substeps=2, mode="advance")
    general_us = plant_us_per_period(base, substeps=2, mode="reference")

    return {
        "batch_speedup_vs_python_control": ref_wall / batch_per_sim,
        "batch_metric_diff_pct": _diff_pct(mine, ref),
        "batch_ms_per_sim_p50": batch_per_sim * 1e3,
        "batch_ms_per_sim_p200": batch_per_sim_200 * 1e3,
        "python_control_s_per_sim": ref_wall,
        "batch_speedup_vs_python_control_continuous": cont_wall / batch_per_sim,
        "continuous_control_metric_diff_pct": _diff_pct(mine, cont),
        "scalar_plant_us_per_period": plant_us,
        # what hil.plant.server does per lockstep period: advance() + SensorModel.adc_counts_of
        "plant_process_us_per_period": fast_us,
        "plant_process_general_path_us_per_period": general_us,
        "plant_fast_path_speedup": general_us / fast_us,
    }


TIMING_MODES = ("advance", "step", "reference")


def plant_us_per_period(params: str | ParamSet = "paper_table1", *, substeps: int = 2, mode: str = "advance",
                        periods: int = 3000, repeats: int = 3, seed: int = 0) -> float:
    """Wall time (us, best of `repeats` runs of `periods` periods) of the HIL plant process's
    per-period plant work on an ISO 8608 class C road at 20 m/s, R = 4 ohm, gate A toggling
    each period. `mode`:
    * "advance": advance() + SensorModel.adc_counts_of(plant), the cheapest interface;
    * "step": step() + SensorModel.adc_counts(plant.outputs) (a PlantOutputs every period);
    * "reference": as "step" on the general path (fast=False), i.e. the cost before the
      fast path existed.
    Runs in this process; for a bench figure, not for asserts."""
    if mode not in TIMING_MODES:
        raise ValueError(f"plant_us_per_period mode = {mode!r}: expected one of {', '.join(TIMING_MODES)}")
    ps = load_params(params) if isinstance(params, str) else params
    period = 1e-3
    road = iso8608_road("C", 20.0, periods * period + 0.1, period, seed)
    best = math.inf
    for _ in range(repeats):
        plant = ScalarPlant(ps, road, control_period_s=period, substeps=substeps, fast=mode != "reference")
        sensors = SensorModel(seed=seed)
        t0 = time.perf_counter()
        if mode == "advance":
            for k in range(periods):
                plant.advance(4.0, k % 2 == 0, False)
                sensors.adc_counts_of(plant)
        else:
            for k in range(periods):
                sensors.adc_counts(plant.step(4.0, k % 2 == 0, False))
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / periods
