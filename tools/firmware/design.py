"""Controller design with python-control: the paper's LQR (eq 23-28) and, for the firmware,
its discrete LQG gain table.

Erratum 7 (docs/physics.md#item-7): q3 weights the tyre deflection x1 - z, while Y holds kt (x1 - z).
`tyre_weight_on="deflection"` (default) weights x1 - z as the text of eq (23) says;
"load" weights kt (x1 - z) as Y would."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.params import QuarterCarParams
from plant_sim.quarter_car import state_space
from plant_sim.road import N0_PER_M, N00_PER_M, ROAD_CLASSES_G0_M3


def _control():
    """python-control, imported on the first design rather than with this module (it pulls
    scipy.signal in: over a second at every start of the command line, which imports this
    module through `eha gains` whether or not it designs anything)."""
    import control

    return control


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
    k, _, _ = _control().lqr(a, b[:, [1]], q, r, n)
    return np.asarray(k, dtype=float).reshape(-1)


# ---------------------------------------------------------------------------------------------
# Discrete LQG gain table for the firmware (docs/firmware.md).
#
# Design model: the quarter car of eq (2) plus two things the firmware has to live with:
#  * the road state. ISO 8608 filtered white noise (docs/physics.md#item-1)
#        z' = -2 pi n00 u z + 2 pi n0 sqrt(G0 u) w(t)
#    is appended as a fifth state X5 = z, so X = [x2-x1, x2', x1-z, x1', z] and the only
#    disturbance is w (unit white noise); both the corner 2 pi n00 u and the intensity scale
#    with the vehicle speed u, which is why the gains are tabulated by speed.
#  * the rotor inertia reflected to the rod (docs/physics.md#item-5), m_J between the two masses,
#    when the parameter set's EHA form is "consistent" (0 in paper_literal mode).
# The force input F is the EHA force on the sprung mass without the inertia term (what the
# generator current and the pipeline term give the firmware).
#
# Cost: the paper's eq (23)-(25) weights on [x2'', x2-x1, tyre term] (erratum 7 (docs/physics.md#item-7) as in
# LqrWeights), discretised *exactly* for a zero-order-held force over one control period by Van
# Loan's method (the sampled-data LQR: the discrete cost equals the integral of the continuous
# one over each period), then solved with control.dlqr(Ad, Bd, Qd, Rd, Nd).
# Kalman: the process noise intensity is discretised the same way (Van Loan), the measurement
# noise comes from the calibration file, control.dlqe gives the predictor; the firmware runs
# the current-estimator (filter) form with Lf = P C' (C P C' + R)^-1.
# ---------------------------------------------------------------------------------------------


def _expm(m: np.ndarray) -> np.ndarray:
    from scipy.linalg import expm
    return expm(m)


def quarter_car_with_inertia(qc: QuarterCarParams, reflected_mass_kg: float):
    """(A4, Bz4, Bf4, Cacc) of the quarter car with m_J between the masses.

    A4, Bz4 (road velocity z'), Bf4 (force F on the sprung mass, + up) and the two
    acceleration output rows Cacc (2x4: x2'', x1'') with their force feed-through Dacc (2,)."""
    ms, mu = qc.sprung_mass_kg, qc.unsprung_mass_kg
    ks, cs, kt = qc.spring_stiffness_n_per_m, qc.inherent_damping_n_s_per_m, qc.tyre_stiffness_n_per_m
    mj = float(reflected_mass_kg)
    mass = np.array([[ms + mj, -mj], [-mj, mu + mj]])
    minv = np.linalg.inv(mass)
    # Generalised forces [on sprung, on unsprung] as rows over X = [x2-x1, x2', x1-z, x1'] and F.
    f_x = np.array([[-ks, -cs, 0.0, cs], [ks, cs, -kt, -cs]])
    f_f = np.array([1.0, -1.0])
    acc_x = minv @ f_x           # rows: x2'', x1''
    acc_f = minv @ f_f
    a = np.zeros((4, 4))
    a[0, 1], a[0, 3] = 1.0, -1.0
    a[1] = acc_x[0]
    a[2, 3] = 1.0
    a[3] = acc_x[1]
    bz = np.array([0.0, 0.0, -1.0, 0.0])
    bf = np.array([0.0, acc_f[0], 0.0, acc_f[1]])
    return a, bz, bf, acc_x, acc_f


@dataclass(frozen=True)
class RoadAugmentedModel:
    """Continuous design model at one speed. X = [x2-x1, x2', x1-z, x1', z]."""
    speed_m_s: float
    a: np.ndarray       # (5, 5)
    bf: np.ndarray      # (5, 1) force input
    gw: np.ndarray      # (5, 1) road white noise input (unit intensity)
    cm: np.ndarray      # (3, 5) measurements [x2'', x1'', x2-x1]
    dm: np.ndarray      # (3, 1)
    cw: np.ndarray      # (3, 5) weighted outputs [x2'', x2-x1, tyre term]
    dw: np.ndarray      # (3, 1)


def road_augmented_model(params, speed_m_s: float, road_class: str = "C",
                         tyre_weight_on: str = "deflection", *, with_inertia: bool = True) -> RoadAugmentedModel:
    """The design model of the gain table at one vehicle speed (see the block comment).
    with_inertia=False drops m_J (the paper's eq (2) model)."""
    if road_class not in ROAD_CLASSES_G0_M3:
        raise ValueError(f"road_class must be one of {sorted(ROAD_CLASSES_G0_M3)}, got {road_class!r}")
    if not speed_m_s > 0:
        raise ValueError(f"design speed must be > 0 m/s (the road state is unobservable and "
                         f"marginally stable at 0), got {speed_m_s}")
    qc = params.quarter_car
    mj = params.eha.reflected_mass_kg if (with_inertia and params.eha.form == "consistent") else 0.0
    a4, bz, bf4, acc_x, acc_f = quarter_car_with_inertia(qc, mj)
    corner = 2.0 * np.pi * N00_PER_M * speed_m_s
    gain = 2.0 * np.pi * N0_PER_M * np.sqrt(ROAD_CLASSES_G0_M3[road_class] * speed_m_s)
    a = np.zeros((5, 5))
    a[:4, :4] = a4
    a[:4, 4] = -corner * bz      # X' = A4 X + bz z' with z' = -corner z + gain w
    a[4, 4] = -corner
    gw = np.zeros((5, 1))
    gw[:4, 0] = gain * bz
    gw[4, 0] = gain
    bf = np.zeros((5, 1))
    bf[:4, 0] = bf4
    cm = np.zeros((3, 5))
    cm[0, :4] = acc_x[0]
    cm[1, :4] = acc_x[1]
    cm[2, 0] = 1.0
    dm = np.array([[acc_f[0]], [acc_f[1]], [0.0]])
    if tyre_weight_on == "deflection":
        tyre_row = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    elif tyre_weight_on == "load":
        tyre_row = np.array([0.0, 0.0, qc.tyre_stiffness_n_per_m, 0.0, 0.0])
    else:
        raise ValueError(f"tyre_weight_on must be 'deflection' or 'load', got {tyre_weight_on!r}")
    cw = np.vstack([cm[0], np.eye(5)[0], tyre_row])
    dw = np.array([[acc_f[0]], [0.0], [0.0]])
    return RoadAugmentedModel(float(speed_m_s), a, bf, gw, cm, dm, cw, dw)


def c2d_zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (Ad, Bd)."""
    n, m = b.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = a
    blk[:n, n:] = b
    e = _expm(blk * dt_s)
    return e[:n, :n], e[:n, n:]


def discretise_cost(a: np.ndarray, b: np.ndarray, q: np.ndarray, n_cross: np.ndarray,
                    r: np.ndarray, dt_s: float):
    """Van Loan: the exact discrete weights (Qd, Nd, Rd) of the continuous cost
    integral [x;u]' [[Q, N], [N', R]] [x;u] dt over one period with u held (ZOH)."""
    nx, nu = b.shape
    k = nx + nu
    f = np.zeros((k, k))
    f[:nx, :nx] = a
    f[:nx, nx:] = b
    w = np.zeros((k, k))
    w[:nx, :nx] = q
    w[:nx, nx:] = n_cross
    w[nx:, :nx] = n_cross.T
    w[nx:, nx:] = r
    h = np.zeros((2 * k, 2 * k))
    h[:k, :k] = -f.T
    h[:k, k:] = w
    h[k:, k:] = f
    e = _expm(h * dt_s)
    wd = e[k:, k:].T @ e[:k, k:]
    wd = 0.5 * (wd + wd.T)
    return wd[:nx, :nx], wd[:nx, nx:], wd[nx:, nx:]


def discretise_noise(a: np.ndarray, g: np.ndarray, w: np.ndarray, dt_s: float) -> np.ndarray:
    """Van Loan: covariance over one period of the state driven by white noise g w, E[w w'] = W delta."""
    n = a.shape[0]
    h = np.zeros((2 * n, 2 * n))
    h[:n, :n] = -a
    h[:n, n:] = g @ w @ g.T
    h[n:, n:] = a.T
    e = _expm(h * dt_s)
    qd = e[n:, n:].T @ e[:n, n:]
    return 0.5 * (qd + qd.T)


#: measurement subsets of the filter: index = bit mask of the measurements dropped that tick
#: (bit 0 x2'', bit 1 x1'', bit 2 x2 - x1; docs/firmware.md#the-estimator-on-a-clipped-channel)
N_SUBSETS = 8


@dataclass(frozen=True)
class LqgBin:
    """One speed bin of the firmware's gain table (discrete, period dt_s). lf, m and nf hold
    one entry per measurement subset (N_SUBSETS, index = mask of the dropped channels; 0 is
    the full update, N_SUBSETS - 1 the prediction alone)."""
    speed_m_s: float
    ad: np.ndarray      # (5, 5)
    bd: np.ndarray      # (5,)
    k: np.ndarray       # (5,)  F = -k x
    lf: np.ndarray      # (S, 5, 3) filter gain, zero columns for the dropped channels
    m: np.ndarray       # (S, 5, 5) = (I - Lf C) Ad
    nf: np.ndarray      # (S, 5)  = (I - Lf C) Bd - Lf D
    lqr_poles: np.ndarray
    kalman_poles: np.ndarray


def regulator_gain(params, speed_m_s: float, dt_s: float, w: LqrWeights = PAPER_WEIGHTS, road_class: str = "C",
                   lqr_with_inertia: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(K (5,), closed-loop poles) of the discrete regulator of one gain-table bin: dlqr on the
    exactly discretised eq (25) cost over the road-augmented model (with m_J when
    lqr_with_inertia and the set's EHA form is "consistent")."""
    ctl = road_augmented_model(params, speed_m_s, road_class, w.tyre_weight_on, with_inertia=lqr_with_inertia)
    qw = np.diag([w.q_acc, w.q_deflection, w.q_tyre])
    q = ctl.cw.T @ qw @ ctl.cw
    n_cross = ctl.cw.T @ qw @ ctl.dw
    r = np.array([[w.r_force]]) + ctl.dw.T @ qw @ ctl.dw
    adc, bdc = c2d_zoh(ctl.a, ctl.bf, dt_s)
    qd, nd, rd = discretise_cost(ctl.a, ctl.bf, q, n_cross, r, dt_s)
    k, _, lqr_poles = _control().dlqr(adc, bdc, qd, rd, nd)
    return np.asarray(k, dtype=float).reshape(-1), np.asarray(lqr_poles)


def lqg_bin(params, speed_m_s: float, dt_s: float, meas_noise_var: np.ndarray,
            force_sigma_n: float, w: LqrWeights = PAPER_WEIGHTS, road_class: str = "C",
            lqr_with_inertia: bool = False) -> LqgBin:
    """dlqr with the exactly discretised eq (25) cost and the steady-state Kalman filter at one speed.

    The Kalman filter always uses the best model of the plant (with m_J in the consistent
    form). The regulator uses the paper's eq (2) model unless lqr_with_inertia (the batch
    simulator's "lqr_clipped" reference keeps the paper's design); m_J changes the optimum a
    lot (it couples the two accelerations), and the shipped table is designed with it
    (firmware_py/firmware.toml, docs/tuning.md#the-design).

    meas_noise_var: variances of [x2'', x1'', x2-x1] per sample (sensor noise + quantisation).
    force_sigma_n: RMS of the force the model does not explain (rotor inertia residue, friction,
    current-sensor error), as a per-sample white force error held over one period."""
    k, lqr_poles = regulator_gain(params, speed_m_s, dt_s, w, road_class, lqr_with_inertia)
    mdl = road_augmented_model(params, speed_m_s, road_class, w.tyre_weight_on, with_inertia=True)
    ad, bd = c2d_zoh(mdl.a, mdl.bf, dt_s)
    g = np.hstack([mdl.gw, mdl.bf])
    wc = np.diag([1.0, force_sigma_n ** 2 * dt_s])
    qn = discretise_noise(mdl.a, g, wc, dt_s)
    rn = np.diag(np.asarray(meas_noise_var, dtype=float))
    _, p, kal_poles = _control().dlqe(ad, np.eye(5), mdl.cm, qn, rn)
    p = np.asarray(p)
    lf, m, nf = subset_updates(p, mdl.cm, mdl.dm, rn, ad, bd)
    return LqgBin(float(speed_m_s), ad, bd.reshape(-1), np.asarray(k).reshape(-1), lf, m, nf,
                  np.asarray(lqr_poles), np.asarray(kal_poles))


def subset_updates(p: np.ndarray, cm: np.ndarray, dm: np.ndarray, rn: np.ndarray, ad: np.ndarray,
                   bd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's measurement update for every subset of the measurements (N_SUBSETS, index
    = mask of the dropped channels), each the exact Kalman update of one tick from the
    steady-state prior covariance P of the full filter: Lf_S = P C_S' (C_S P C_S' + R_S)^-1 on
    the kept rows S (zero columns for the dropped ones), M_S = (I - Lf_S C_S) Ad,
    NF_S = (I - Lf_S C_S) Bd - Lf_S D_S. A channel dropped for one tick (a clipped reading)
    then costs nothing of the optimality of the next, which is again the full update from a
    covariance barely larger than P; the empty subset is the prediction Ad, Bd."""
    ny, nx = cm.shape
    lf_all = np.zeros((N_SUBSETS, nx, ny))
    m_all = np.zeros((N_SUBSETS, nx, nx))
    nf_all = np.zeros((N_SUBSETS, nx))
    for mask in range(N_SUBSETS):
        keep = [j for j in range(ny) if not mask & (1 << j)]
        lf = np.zeros((nx, ny))
        if keep:
            c_s = cm[keep]
            s = c_s @ p @ c_s.T + rn[np.ix_(keep, keep)]
            lf[:, keep] = p @ c_s.T @ np.linalg.inv(s)
        i_lc = np.eye(nx) - lf @ cm
        lf_all[mask] = lf
        m_all[mask] = i_lc @ ad
        nf_all[mask] = (i_lc @ bd - lf @ dm).reshape(-1)
    return lf_all, m_all, nf_all


def lqg_gain_table(params, speeds_m_s, dt_s: float, meas_noise_var, force_sigma_n: float,
                   w: LqrWeights = PAPER_WEIGHTS, road_class: str = "C",
                   lqr_with_inertia: bool = False) -> list[LqgBin]:
    """The firmware's gain table: one LqgBin per design speed."""
    return [lqg_bin(params, float(u), dt_s, meas_noise_var, force_sigma_n, w, road_class, lqr_with_inertia)
            for u in speeds_m_s]
