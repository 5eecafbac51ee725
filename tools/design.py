"""Controller design with python-control: the paper's LQR (eq 23-28) and, for the firmware,
its discrete LQG gain table.

Erratum 7 (paper-notes): q3 weights the tyre deflection x1 - z, while Y holds kt (x1 - z).
`tyre_weight_on="deflection"` (default) weights x1 - z as the text of eq (23) says;
"load" weights kt (x1 - z) as Y would."""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from plant_sim.params import QuarterCarParams
from plant_sim.quarter_car import state_space


@dataclass(frozen=True)
class LqrWeights:
    """Eq (23): q1 on x2'', q2 on x2 - x1, q3 on the tyre term, r on F^2."""
    q_acc: float = 1.2e5
    q_deflection: float = 1.65e8
    q_tyre: float = 9.5e9
    r_force: float = 1.0
    tyre_weight_on: str = "deflection"


PAPER_WEIGHTS = LqrWeights()


def weighted_outputs(qc: QuarterCarParams, tyre_weight_on: str) -> tuple[np.ndarray, np.ndarray]:
    """(C3, D3): the three weighted outputs [x2'', x2 - x1, tyre term] for the force input."""
    _, _, c, d = state_space(qc)
    if tyre_weight_on == "deflection":
        tyre_row = np.array([0.0, 0.0, 1.0, 0.0])
    elif tyre_weight_on == "load":
        tyre_row = c[2]
    else:
        raise ValueError(f"tyre_weight_on must be 'deflection' or 'load', got {tyre_weight_on!r}")
    c3 = np.vstack([c[0], c[1], tyre_row])
    d3 = np.array([[d[0, 1]], [0.0], [0.0]])
    return c3, d3


def lqr_cost_matrices(qc: QuarterCarParams, w: LqrWeights = PAPER_WEIGHTS):
    """Q = C^T q C, N = C^T q D, R = r + D^T q D (eq 25)."""
    c3, d3 = weighted_outputs(qc, w.tyre_weight_on)
    qw = np.diag([w.q_acc, w.q_deflection, w.q_tyre])
    q = c3.T @ qw @ c3
    # C^T q C is symmetric only up to rounding (the products are summed in a different order
    # for (i, j) and (j, i)); control.lqr rejects a Q that is not symmetric, so make it exact.
    q = 0.5 * (q + q.T)
    n = c3.T @ qw @ d3
    r = np.array([[w.r_force]]) + d3.T @ qw @ d3
    return q, n, r


def lqr_gain(qc: QuarterCarParams, w: LqrWeights = PAPER_WEIGHTS) -> np.ndarray:
    """Continuous full-state LQR gain K (shape (4,)): F = -K X, from control.lqr with the
    cross term N of eq (25)."""
    a, b, _, _ = state_space(qc)
    q, n, r = lqr_cost_matrices(qc, w)
    k, _, _ = control.lqr(a, b[:, [1]], q, r, n)
    return np.asarray(k, dtype=float).reshape(-1)
