"""Quarter car, paper eq (1)-(2): state X = [x2-x1, x2', x1-z, x1'], input U = [z', F],
output Y = [x2'', x2-x1, kt (x1-z), x1']."""

from __future__ import annotations

import numpy as np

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
