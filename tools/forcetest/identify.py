"""`eha identify CSV [--json OUT]`: recursive least squares on a force-characteristic test.

The paper (section 3.2, eq (4)) fits the EHA's output force of a 1 Hz / 30 mm sine test from
5 s on, with the model of eq (1) and (17):

    F = ks x + c v + C2 v|v|

ks is the equivalent spring stiffness, c the total linear damping (inherent cs plus the
generator loop's electrical damping at the test's load, which is not assumed known) and C2 the
pipeline's quadratic coefficient. The estimate is the recursive least squares one with an
exponential forgetting factor lambda (memory about 1 / (1 - lambda) samples), so it follows a
slowly drifting rig; the 95 % confidence intervals come from the exponentially weighted
least-squares covariance (sandwich form, residual variance from the fit). They assume white
residuals; coloured residuals (a missing effect, see `eha discrepancy`) make them optimistic.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from eha_common.errors import InputError
from tools.forcetest.file import ForceTest

NAMES = ("ks_n_per_m", "c_n_s_per_m", "c2_n_s2_per_m2")
UNITS = ("N/m", "N s/m", "N s^2/m^2")
LABELS = ("ks (spring)", "c (linear damping, inherent + electrical)", "C2 (pipeline, v|v|)")
Z95 = 1.959963984540054
MIN_FIT_SAMPLES = 100


@dataclass(frozen=True)
class Estimate:
    value: float
    std: float
    ci95: tuple[float, float]


@dataclass(frozen=True)
class Identification:
    ks_n_per_m: Estimate
    c_n_s_per_m: Estimate
    c2_n_s2_per_m2: Estimate
    forgetting_factor: float
    start_s: float
    samples: int
    rms_residual_n: float
    nrmse: float
    #: (time_s, ks, c, C2) of the recursion once a second: how it converged
    trajectory: list[tuple[float, float, float, float]]

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in NAMES:
            d[k]["ci95"] = list(d[k]["ci95"])
        d["trajectory"] = [list(row) for row in self.trajectory]
        return d


def nominal_regressors(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Columns of the paper's force model: x, v, v|v|."""
    return np.column_stack([x, v, v * np.abs(v)])


def rls(phi: np.ndarray, y: np.ndarray, forgetting: float, p0: float = 1e6,
        record_every: int = 0) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray]]]:
    """Recursive least squares with forgetting factor on regressors `phi` (N, p):

        K = P f / (lambda + f' P f);  theta += K (y - f' theta);  P = (P - K f' P) / lambda

    Returns the final estimate, the final P, and (index, estimate) every `record_every`
    samples. Written on Python floats: for p = 3 that is several times faster than numpy's
    per-call overhead on 3-vectors."""
    n, p = phi.shape
    if p == 3:
        return _rls3(phi, y, forgetting, p0, record_every)
    theta = [0.0] * p
    pm = [[p0 if i == j else 0.0 for j in range(p)] for i in range(p)]
    history = []
    lam = forgetting
    inv_lam = 1.0 / lam
    rows = phi.tolist()
    ys = y.tolist()
    rng = range(p)
    for k in range(n):
        f = rows[k]
        pf = [sum(pm[i][j] * f[j] for j in rng) for i in rng]
        denom = lam + sum(f[i] * pf[i] for i in rng)
        gain = [pf[i] / denom for i in rng]
        err = ys[k] - sum(f[i] * theta[i] for i in rng)
        theta = [theta[i] + gain[i] * err for i in rng]
        # P symmetric: P - K (P f)' keeps it so up to round-off; symmetrise as we go
        pm = [[(pm[i][j] - gain[i] * pf[j]) * inv_lam for j in rng] for i in rng]
        for i in rng:
            for j in range(i + 1, p):
                m = 0.5 * (pm[i][j] + pm[j][i])
                pm[i][j] = pm[j][i] = m
        if record_every and (k + 1) % record_every == 0:
            history.append((k, np.array(theta)))
    return np.array(theta), np.array(pm), history


def _rls3(phi: np.ndarray, y: np.ndarray, lam: float, p0: float,
          record_every: int) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray]]]:
    """rls() for three parameters, unrolled (P kept as its six distinct entries)."""
    a, b, c, d, e, g = p0, 0.0, 0.0, p0, 0.0, p0   # P = [[a b c] [b d e] [c e g]]
    t0 = t1 = t2 = 0.0
    inv = 1.0 / lam
    history = []
    ys = y.tolist()
    for k, (f0, f1, f2) in enumerate(phi.tolist()):
        q0 = a * f0 + b * f1 + c * f2
        q1 = b * f0 + d * f1 + e * f2
        q2 = c * f0 + e * f1 + g * f2
        den = lam + f0 * q0 + f1 * q1 + f2 * q2
        k0, k1, k2 = q0 / den, q1 / den, q2 / den
        err = ys[k] - (f0 * t0 + f1 * t1 + f2 * t2)
        t0 += k0 * err
        t1 += k1 * err
        t2 += k2 * err
        a = (a - k0 * q0) * inv
        b = (b - k0 * q1) * inv
        c = (c - k0 * q2) * inv
        d = (d - k1 * q1) * inv
        e = (e - k1 * q2) * inv
        g = (g - k2 * q2) * inv
        if record_every and (k + 1) % record_every == 0:
            history.append((k, np.array([t0, t1, t2])))
    return np.array([t0, t1, t2]), np.array([[a, b, c], [b, d, e], [c, e, g]]), history


def identify(test: ForceTest, *, start_s: float = 0.0, forgetting: float | None = None,
             memory_s: float = 5.0) -> Identification:
    """Identify ks, c, C2 from a force test (samples at t >= start_s)."""
    t = test.time_s
    if forgetting is not None and not (0.0 < forgetting <= 1.0):
        raise InputError(f"--forgetting {forgetting:g}: expected 0 < lambda <= 1")
    if not (0.0 <= start_s < t[-1]):
        raise InputError(f"{test.source}: --start-s {start_s:g}: expected 0 <= start < the test's "
                         f"end ({t[-1]:g} s)")
    v, _ = test.kinematics()
    keep = t >= start_s
    n = int(keep.sum())
    if n < MIN_FIT_SAMPLES:
        raise InputError(f"{test.source}: only {n} samples from {start_s:g} s on, expected at least {MIN_FIT_SAMPLES}")
    fs = test.sample_rate_hz
    if forgetting is None:
        forgetting = 1.0 - 1.0 / (memory_s * fs)
    if not (0.0 < forgetting <= 1.0):
        raise InputError(f"--forgetting {forgetting:g}: expected 0 < lambda <= 1")
    phi = nominal_regressors(test.displacement_m[keep], v[keep])
    y = test.force_n[keep]
    # scale columns to unit RMS so that P stays well conditioned; unscale the answer
    scale = np.sqrt(np.mean(phi ** 2, axis=0))
    scale[scale == 0] = 1.0
    phis = phi / scale
    theta_s, _, hist = rls(phis, y, forgetting, record_every=max(1, int(round(fs))))
    theta = theta_s / scale
    # covariance of the exponentially weighted LS estimate: P (sum w^2 f f') P sigma^2
    w = forgetting ** np.arange(n - 1, -1, -1, dtype=float)
    a = (phis * w[:, None]).T @ phis
    b = (phis * (w ** 2)[:, None]).T @ phis
    resid = y - phis @ theta_s
    dof = max(w.sum() - phis.shape[1], 1.0)
    sigma2 = float(np.sum(w * resid ** 2) / dof)
    a_inv = np.linalg.inv(a)
    cov = sigma2 * a_inv @ b @ a_inv / np.outer(scale, scale)
    std = np.sqrt(np.diag(cov))
    ests = [Estimate(float(theta[i]), float(std[i]),
                     (float(theta[i] - Z95 * std[i]), float(theta[i] + Z95 * std[i]))) for i in range(3)]
    t_fit = t[keep]
    traj = [(float(t_fit[k]), *(float(x) for x in th / scale)) for k, th in hist]
    rms = float(np.sqrt(np.mean(resid ** 2)))
    nrmse = rms / float(np.sqrt(np.mean((y - y.mean()) ** 2)))
    return Identification(ests[0], ests[1], ests[2], float(forgetting), float(start_s), n, rms, nrmse, traj)


