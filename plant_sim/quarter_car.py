"""Quarter car, paper eq (1)-(2): state X = [x2-x1, x2', x1-z, x1'], input U = [z', F],
output Y = [x2'', x2-x1, kt (x1-z), x1'].

`state_space` is the linear model the controller design uses; `accelerations` and `rk4_step`
are the nonlinear plant (EHA force from plant_sim.eha) shared by the scalar plant and the
batch simulator."""

from __future__ import annotations

import numpy as np

from plant_sim.eha import electrical_damping, electrical_velocity, generator_current, passive_rod_force, rod_force
from plant_sim.params import QuarterCarParams


def state_space(qc: QuarterCarParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of eq (2). F is the actuator force on the sprung mass (+ up)."""
    ms, mu = qc.sprung_mass_kg, qc.unsprung_mass_kg
    ks, cs, kt = qc.spring_stiffness_n_per_m, qc.inherent_damping_n_s_per_m, qc.tyre_stiffness_n_per_m
    a = np.array([
        [0.0, 1.0, 0.0, -1.0],
        [-ks / ms, -cs / ms, 0.0, cs / ms],
        [0.0, 0.0, 0.0, 1.0],
        [ks / mu, cs / mu, -kt / mu, -cs / mu],
    ])
    b = np.array([
        [0.0, 0.0],
        [0.0, 1.0 / ms],
        [-1.0, 0.0],
        [0.0, -1.0 / mu],
    ])
    c = np.array([
        [-ks / ms, -cs / ms, 0.0, cs / ms],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, kt, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ])
    d = np.array([
        [0.0, 1.0 / ms],
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0],
    ])
    return a, b, c, d


def end_stop_force(d, co):
    """Force of the bump and rebound stops on the sprung mass (+ up; minus this on the
    unsprung), docs/physics.md#end-stops: s (k1 + k3 s^2) on the penetration s past the stop's
    travel, pushing the masses apart in compression (d = x2 - x1 below co.stop_bump_m < 0) and
    together in extension (d above co.stop_rebound_m); 0 in between. Floats and arrays (P,)
    alike: both branches are evaluated with max(., 0), so an idle stop adds exactly 0.0 and a
    float and an array give the same bits."""
    if isinstance(d, np.ndarray):
        sb = np.maximum(co.stop_bump_m - d, 0.0)
        sr = np.maximum(d - co.stop_rebound_m, 0.0)
    else:
        x = co.stop_bump_m - d
        sb = 0.0 if 0.0 > x else x
        x = d - co.stop_rebound_m
        sr = 0.0 if 0.0 > x else x
    return sb * (co.stop_k1 + co.stop_k3 * sb * sb) - sr * (co.stop_k1 + co.stop_k3 * sr * sr)


def end_stop_energy(d, co):
    """Elastic energy stored in the stops at deflection d (the integral of end_stop_force
    over the penetration), J."""
    sb = np.maximum(co.stop_bump_m - d, 0.0)
    sr = np.maximum(d - co.stop_rebound_m, 0.0)
    return sum(0.5 * co.stop_k1 * s * s + 0.25 * co.stop_k3 * s ** 4 for s in (sb, sr))


def accelerations(d, v2, e, v1, f_rod, co):
    """(x2'', x1'') of eq (1) with the actuator force f_rod on the sprung mass (-f_rod on the
    unsprung) plus the reflected rotor inertia m_J between the two masses (erratum 5 (docs/physics.md#item-5)):
        ms x2'' = -ks d - cs v + f_stop(d) + f_rod - m_J (x2'' - x1'')
        mu x1'' =  ks d + cs v - f_stop(d) - kt e - f_rod + m_J (x2'' - x1'')
    solved with the pre-inverted 2x2 mass matrix folded into co.acc_* (m_J = 0 gives eq (1)
    exactly). Works on floats and on arrays of shape (P,)."""
    return accelerations_v(d, v2 - v1, e, f_rod, co)


def accelerations_v(d, v, e, f_rod, co):
    """accelerations() given the suspension velocity v = x2' - x1' directly (with the end
    stops' force of the deflection d)."""
    g = f_rod - co.ks * d - co.cs * v + end_stop_force(d, co)
    return co.acc_s_g * g - co.acc_s_e * e, co.acc_u_g * g - co.acc_u_e * e


def actuator_force(a2, a1, f_rod, co):
    """Total actuator force on the sprung mass including the rotor inertia's reaction."""
    return f_rod - co.reflected_mass * (a2 - a1)


def derivatives(d, v2, e, v1, zdot, c_e, co):
    """dX/dt of the quarter car with the EHA: the one set of plant equations. c_e is the
    electrical damping of the period (plant_sim.eha.electrical_damping of R and the load
    path), zdot the road velocity; the force law is plant_sim.eha.rod_force."""
    v = v2 - v1
    a2, a1 = accelerations_v(d, v, e, rod_force(v, c_e, co), co)
    return v, a2, v1 - zdot, a1


def rk4_step(d, v2, e, v1, zdot, resistance_ohm, load, h, co, *, account=False):
    """One classical RK4 step of length h (the scalar plant's substep) with the road
    velocity zdot, the resistance R and the load path held over the step. The batch
    simulator runs the same `derivatives` through a stacked RK4 of its own.

    Returns (d, v2, e, v1, p) with p the step's mean regenerated power I^2 R0 (RK4-weighted,
    so its integral is as accurate as the state). With account=True p is a tuple of
    step-mean powers (p_reg, p_road, p_cs, p_pipe, p_eha_el) for the energy balance: road
    input -kt (x1-z) z', inherent damper cs v^2, pipeline loss -f_pipe v, and the whole
    electrical branch c_e v^2 (motor losses + I^2 (r + R + R0)).
    """
    c_e = electrical_damping(resistance_ohm, load, co)
    r0 = co.r0

    def f(d_, v2_, e_, v1_):
        k = derivatives(d_, v2_, e_, v1_, zdot, c_e, co)
        v = k[0]
        i = generator_current(v, resistance_ohm, load, co)
        if account:
            p = (i * i * r0, -co.kt * e_ * zdot, co.cs * v * v, -passive_rod_force(v, co) * v,
                 c_e * electrical_velocity(v, co) * v)
        else:
            p = i * i * r0
        return k[0], k[1], k[2], k[3], p

    k1 = f(d, v2, e, v1)
    h2 = 0.5 * h
    k2 = f(d + h2 * k1[0], v2 + h2 * k1[1], e + h2 * k1[2], v1 + h2 * k1[3])
    k3 = f(d + h2 * k2[0], v2 + h2 * k2[1], e + h2 * k2[2], v1 + h2 * k2[3])
    k4 = f(d + h * k3[0], v2 + h * k3[1], e + h * k3[2], v1 + h * k3[3])
    h6 = h / 6.0
    d_n = d + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    v2_n = v2 + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    e_n = e + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    v1_n = v1 + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    if account:
        p = tuple((a + 2.0 * b + 2.0 * c + dd) / 6.0 for a, b, c, dd in zip(k1[4], k2[4], k3[4], k4[4]))
    else:
        p = (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]) / 6.0
    return d_n, v2_n, e_n, v1_n, p
