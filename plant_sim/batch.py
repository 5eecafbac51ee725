"""The batch simulator: P parameter sets driven over one road at once, vectorised over the
sets (arrays of shape (P,), no Python loop over sets), with the paper's ideal controllers.
Same equations as the scalar plant (plant_sim.quarter_car.rk4_step, plant_sim.eha,
plant_sim.storage); one RK4 step per control period dt_s (R, gates and road velocity held).

Controllers (ideal: full state, no sensors, decided at the start of each period):
* "passive": fixed R = resistance_ohm, or each set's generator.passive_resistance_ohm.
* "paper_rule_literal": the paper's switching test x2' (x2' - x1') > 0 -> track the LQR
  force F* = -K X (clipped to what R can give); otherwise R = R_min, "the motor load
  resistance is zero" as printed (erratum 6: that is the *largest* force). R_min is the
  digipot's code 0 (its wiper resistance).
* "paper_rule_rmax": the same test, otherwise R = R_max (least force; the erratum's fix).
* "lqr_clipped": F* clipped by passivity (erratum 9): the damper makes only F (x2'-x1') <= 0,
  with magnitude between the force at R_max and at R_min for the current velocity; when F*
  is not dissipative, R = R_max.

Storage gates follow the paper's section 2 cycle: charge (A on, B off) until the bank reaches
the upper threshold, then discharge (A off, B on) down to the lower one (`hysteresis_v`,
paper: 4 V and 9 V). With the literal topology the discharge half-cycle leaves the generator
open circuit (paper-notes item 10).

Samples for the metrics are the plant outputs at the end of every period (as ScalarPlant
reports them), so a batch run and a scalar-plant run of the same case give the same numbers.
The storage (time constants of seconds) advances every STORAGE_PERIODS periods with the mean
regen power of those periods, and the gate cycle is decided at the same instants (the scalar
plant advances it every period: the two differ only by when a threshold crossing is seen,
by at most STORAGE_PERIODS - 1 periods).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from plant_sim.eha import (DIVERGENCE_BOUND, PlantCoefficients, check_modelled_effects, digipot_quantised, electrical_damping, electrical_velocity,
                           generator_current, max_stable_step_s, passive_rod_force, resistance_for_damping,
                           rod_force)
from plant_sim.errors import InputError
from plant_sim.metrics import METRIC_NAMES, Metrics, MetricSums
from plant_sim.params import ParamSet
from plant_sim.quarter_car import accelerations_v, actuator_force, derivatives
from plant_sim.road import Road
from plant_sim.storage import StorageCoefficients, load_path, storage_step

POLICIES = ("passive", "paper_rule_literal", "paper_rule_rmax", "lqr_clipped")
PAPER_HYSTERESIS_V = (4.0, 9.0)
STORAGE_PERIODS = 10   # storage update interval of the batch, control periods
SERIES_NAMES = ("sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_deflection_m", "suspension_velocity_m_s",
                "sprung_velocity_m_s", "unsprung_velocity_m_s", "tyre_deflection_m", "tyre_dynamic_force_n",
                "actuator_force_n", "generator_current_a", "regen_power_w", "load_resistance_ohm",
                "supercap_voltage_v", "battery_soc", "gate_a", "gate_b")


class BatchInputError(InputError):
    """A batch-simulation request is invalid (policy, gain shape, step, resistance)."""


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Metrics of every set (arrays of shape (P,)); `series` holds (P, N) arrays (and
    "time_s" (N,)) when keep_series was asked for, else it is empty."""
    sigma_a: np.ndarray
    sigma_fd: np.ndarray
    sigma_preg: np.ndarray
    eta: np.ndarray
    xi: np.ndarray
    g3_margin_n: np.ndarray
    policy: str
    dt_s: float
    n_steps: int
    series: dict[str, np.ndarray] = field(default_factory=dict)
    # time at which a set's motion ran away (plant_sim.eha.SimulationDiverged), NaN where it
    # did not; a diverged set's metrics are NaN and its simulation stopped there
    diverged_at_s: np.ndarray | None = None

    def metrics(self, index: int) -> dict[str, float]:
        return Metrics(self.sigma_a, self.sigma_fd, self.sigma_preg, self.eta, self.xi,
                       self.g3_margin_n).as_dict(index)


def lqr_force(d, v2, e, v1, gain):
    """F* = -K X (the paper's eq (26)); gain is a sequence of 4 (floats or (P,) arrays)."""
    return -(gain[0] * d + gain[1] * v2 + gain[2] * e + gain[3] * v1)


def _lqr_force_stacked(x: np.ndarray, neg_gain: np.ndarray) -> np.ndarray:
    """F* = -K X for a stacked state x (4, P), given -K of shape (4,) or (P, 4)."""
    if neg_gain.ndim == 1:
        return neg_gain @ x
    return np.einsum("pj,jp->p", neg_gain, x)


def clipped_resistance(f_target, v, co: PlantCoefficients):
    """The R in [R_min, R_max] whose force is closest to f_target at suspension velocity v,
    through the one force law (rod_force = passive_rod_force(v) - c_e(R) v): the electrical
    part must supply f_target - passive_rod_force(v), i.e. c_e = (passive - f_target) / v;
    c_e is clipped into [c_e(R_max), c_e(R_min)], so a non-dissipative demand (or v = 0)
    gives R_max, the least force."""
    u = electrical_velocity(v, co)
    c_req = (passive_rod_force(v, co) - f_target) * u / (u * u + 1e-30)
    c = np.minimum(np.maximum(c_req, co.ce_min), co.ce_max)
    return np.minimum(np.maximum(resistance_for_damping(c, co), co.r_min), co.r_max)


def ideal_resistance(policy: str, d, v2, e, v1, co: PlantCoefficients, gain=None, fixed_r=None, *,
                     f_star=None):
    """The R the ideal controller `policy` commands for state X (floats or (P,) arrays);
    f_star (optional) is the LQR force -K X when the caller has it already."""
    if policy == "passive":
        return co.r_passive if fixed_r is None else fixed_r
    v = v2 - v1
    if f_star is None:
        f_star = lqr_force(d, v2, e, v1, gain)
    r_track = clipped_resistance(f_star, v, co)
    if policy == "lqr_clipped":
        return r_track
    on = v2 * v > 0
    if policy == "paper_rule_literal":
        return np.where(on, r_track, co.r_min)
    if policy == "paper_rule_rmax":
        return np.where(on, r_track, co.r_max)
    raise BatchInputError(f"policy {policy!r}: expected one of {', '.join(POLICIES)}")


def road_velocity_per_step(road: Road, dt_s: float, n_steps: int) -> np.ndarray:
    """The road velocity held over each simulation step. With dt_s a multiple of the road's
    step it is the block mean (so z is integrated exactly); with the road's step a multiple of
    dt_s each sample is repeated."""
    ratio = dt_s / road.dt_s
    m = int(round(ratio))
    if m >= 1 and abs(m - ratio) < 1e-9 * max(1.0, ratio):
        n_road = n_steps * m
        zd = np.zeros(n_road)
        have = min(n_road, len(road.zdot_m_s))
        zd[:have] = road.zdot_m_s[:have]
        return zd.reshape(n_steps, m).mean(axis=1)
    inv = road.dt_s / dt_s
    m = int(round(inv))
    if m >= 1 and abs(m - inv) < 1e-9 * inv:
        zd = np.repeat(road.zdot_m_s, m)
        out = np.zeros(n_steps)
        have = min(n_steps, len(zd))
        out[:have] = zd[:have]
        return out
    raise BatchInputError(f"dt_s = {dt_s:g} s and the road's step {road.dt_s:g} s: expected one to be "
                          f"an integer multiple of the other")


def _as_gain(lqr_gain, p: int) -> np.ndarray:
    k = np.asarray(lqr_gain, dtype=float)
    if k.shape == (4,) or k.shape == (p, 4):
        if not np.all(np.isfinite(k)):
            raise BatchInputError("lqr_gain has non-finite entries")
        return k
    raise BatchInputError(f"lqr_gain shape {k.shape}: expected (4,) or ({p}, 4)")


def simulate_batch(param_sets: Sequence[ParamSet], road: Road, *, policy: str, lqr_gain=None,
                   resistance_ohm=None, dt_s: float = 1e-3, keep_series: bool = False,
                   hysteresis_v: tuple[float, float] = PAPER_HYSTERESIS_V,
                   supercap_initial_v=None, substeps: int = 1,
                   digipot_taps_only: bool = False) -> BatchResult:
    """Simulate every set over the whole road (module docstring). resistance_ohm (passive
    only) is a float or a (P,) array; supercap_initial_v overrides each set's initial bank
    voltage (float or (P,)); substeps RK4 steps per control period dt_s (needed only with
    stiff extra effects such as seal friction: the call says when); digipot_taps_only rounds
    every commanded R to the digipot's nearest tap (the real actuator's resolution) instead of
    the ideal controllers' continuous R."""
    sets = list(param_sets)
    p = len(sets)
    if p == 0:
        raise BatchInputError("param_sets is empty: expected at least one parameter set")
    if policy not in POLICIES:
        raise BatchInputError(f"policy {policy!r}: expected one of {', '.join(POLICIES)}")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise BatchInputError(f"dt_s = {dt_s!r}: expected a finite number > 0 s")
    lo_v, hi_v = hysteresis_v
    if not 0 <= lo_v < hi_v:
        raise BatchInputError(f"hysteresis_v = {hysteresis_v!r}: expected 0 <= low < high V")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise BatchInputError(f"substeps = {substeps!r}: expected an integer >= 1")
    for s in sets:
        check_modelled_effects(s, BatchInputError)
    co = PlantCoefficients.stack(sets)
    sc = StorageCoefficients.stack([s.storage for s in sets])
    h_max = max_stable_step_s(co)
    if dt_s / substeps > h_max:
        raise BatchInputError(f"dt_s / substeps = {dt_s / substeps:g} s: RK4 is unstable above {h_max:.3g} s "
                              f"for these sets (seal friction [effects].coulomb_friction_n acts like a stiff "
                              f"damper near v = 0); pass substeps >= {math.ceil(dt_s / h_max)}")
    gain = None
    if policy != "passive":
        if lqr_gain is None:
            raise BatchInputError(f"policy {policy!r} needs lqr_gain (tools.design.lqr_gain)")
        gain = _as_gain(lqr_gain, p)
        neg_gain = -gain
    fixed_r = None
    if policy == "passive":
        fixed_r = co.r_passive if resistance_ohm is None else np.broadcast_to(
            np.asarray(resistance_ohm, dtype=float), (p,)).copy()
        if digipot_taps_only:
            fixed_r = digipot_quantised(fixed_r, co)
        if not np.all(np.isfinite(fixed_r)) or np.any(fixed_r < 0) or np.any(fixed_r > co.r_max):
            raise BatchInputError(f"resistance_ohm = {resistance_ohm!r}: expected 0 <= R <= R_max "
                                  f"({float(np.min(co.r_max)):g} ohm)")
    elif resistance_ohm is not None:
        raise BatchInputError(f"resistance_ohm is only for policy 'passive', not {policy!r}")

    n = int(round(road.duration_s / dt_s))
    if n < 1:
        raise BatchInputError(f"dt_s = {dt_s:g} s is longer than the road ({road.duration_s:g} s)")
    zdot = road_velocity_per_step(road, dt_s, n)

    x = np.zeros((4, p))                    # stacked X = [x2-x1, x2', x1-z, x1']
    kk = np.empty((4, 4, p))                # RK4 stage derivatives
    if supercap_initial_v is None:
        vc = np.array([s.storage.supercap_initial_v for s in sets], dtype=float)
    else:
        vc = np.broadcast_to(np.asarray(supercap_initial_v, dtype=float), (p,)).copy()
        if not np.all(np.isfinite(vc)) or np.any(vc < 0) or np.any(vc > [s.storage.supercap_max_v for s in sets]):
            raise BatchInputError(f"supercap_initial_v = {supercap_initial_v!r}: expected 0 <= v <= supercap_max_v")
    soc = np.array([s.storage.battery_initial_soc for s in sets], dtype=float)
    gate_a = (vc < hi_v).astype(float)
    gate_b = 1.0 - gate_a
    any_b = bool(np.any(gate_b > 0))
    load = load_path(gate_a, gate_b, sc.bypass)
    v_term = vc.copy()
    sums = MetricSums((p,))
    chunk = min(n, 512)
    buf = np.empty((4, chunk, p))           # x2'', kt (x1 - z), P_reg, v of the latest samples
    used = 0
    series = {name: np.empty((n, p)) for name in SERIES_NAMES} if keep_series else None
    h = dt_s / substeps
    h2, h6 = 0.5 * h, h / 6.0
    e_reg = np.zeros(p)                     # regen energy since the last storage update
    t_store = 0.0
    r = fixed_r
    c_e_prev = None

    diverged_at = np.full(p, np.nan)

    def stage(xs, out, zd, c_e):
        out[0], out[1], out[2], out[3] = derivatives(xs[0], xs[1], xs[2], xs[3], zd, c_e, co)

    # a diverging set overflows before the next check; it is flagged and stopped there
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n + 1):
            if k < n and policy != "passive":
                r = ideal_resistance(policy, x[0], x[1], x[2], x[3], co, gain, fixed_r,
                                     f_star=_lqr_force_stacked(x, neg_gain))
                if digipot_taps_only:
                    r = digipot_quantised(r, co)
            c_e = electrical_damping(r, load, co)
            if k < n:
                stage(x, kk[0], zdot[k], c_e)
            if k > 0:
                # The sample of period k-1: state x(t_k) with period k-1's R, i.e. what
                # ScalarPlant.outputs shows. It differs from this period's first RK4 stage only
                # by the change of c_e (the force law is linear in c_e), which saves a whole
                # derivative evaluation per period.
                v = kk[0, 0] if k < n else x[1] - x[3]
                if k < n:
                    a2 = kk[0, 1] + co.acc_s_g * (c_e - c_e_prev) * electrical_velocity(v, co)
                else:
                    a2 = accelerations_v(x[0], v, x[2], rod_force(v, c_e_prev, co), co)[0]
                i = generator_current(v, r_prev, load_prev, co)
                p_reg = i * i * co.r0
                fd = co.kt * x[2]
                buf[0, used], buf[1, used], buf[2, used], buf[3, used] = a2, fd, p_reg, v
                used += 1
                if used == chunk or k == n:
                    sums.add_series(buf[0, :used].T, buf[1, :used].T, buf[2, :used].T, buf[3, :used].T)
                    used = 0
                e_reg += p_reg * dt_s
                t_store += dt_s
                if series is not None:
                    f_rod = rod_force(v, c_e_prev, co)
                    a2s, a1s = accelerations_v(x[0], v, x[2], f_rod, co)
                    row = (a2s, a1s, x[0], v, x[1], x[3], x[2], fd, actuator_force(a2s, a1s, f_rod, co), np.abs(i),
                           p_reg, np.broadcast_to(r_prev, (p,)), v_term, soc, gate_a, gate_b)
                    for name, val in zip(SERIES_NAMES, row):
                        series[name][k - 1] = val
                # The bank and battery (time constants of seconds) advance every STORAGE_PERIODS
                # periods with the mean regen power; the paper's charge/discharge cycle is
                # decided on the bank voltage at the same instants.
                if k % STORAGE_PERIODS == 0 or k == n:
                    # a runaway set is stopped (state zeroed, flagged) so it cannot poison the others
                    bad = ~(np.abs(x).max(axis=0) < DIVERGENCE_BOUND)
                    if bad.any():
                        fresh = bad & np.isnan(diverged_at)
                        diverged_at[fresh] = k * dt_s
                        x[:, bad] = 0.0
                        e_reg[bad] = 0.0
                        kk[0][:, bad] = 0.0
                    st = storage_step(vc, soc, e_reg / t_store, gate_a, gate_b, t_store, sc, discharging=any_b)
                    vc, soc, v_term = st.supercap_v, st.battery_soc, st.supercap_terminal_v
                    e_reg[:] = 0.0
                    t_store = 0.0
                    if any_b or vc.max() >= hi_v:
                        to_dis = (gate_a > 0) & (vc >= hi_v)
                        to_chg = (gate_b > 0) & (vc <= lo_v)
                        gate_a = np.where(to_dis, 0.0, np.where(to_chg, 1.0, gate_a))
                        gate_b = 1.0 - gate_a
                        any_b = bool(np.any(gate_b > 0))
                        load = load_path(gate_a, gate_b, sc.bypass)
                        c_e = electrical_damping(r, load, co)
                        if k < n:
                            stage(x, kk[0], zdot[k], c_e)
            if k == n:
                break
            zd = zdot[k]
            for j in range(substeps):
                if j:
                    stage(x, kk[0], zd, c_e)
                stage(x + h2 * kk[0], kk[1], zd, c_e)
                stage(x + h2 * kk[1], kk[2], zd, c_e)
                stage(x + h * kk[2], kk[3], zd, c_e)
                x = x + h6 * (kk[0] + kk[3] + 2.0 * (kk[1] + kk[2]))
            c_e_prev, r_prev, load_prev = c_e, r, load

    m = sums.metrics(co)
    if not np.all(np.isnan(diverged_at)):
        m = Metrics(*(np.where(np.isnan(diverged_at), getattr(m, f), np.nan) for f in METRIC_NAMES))
    out_series: dict[str, np.ndarray] = {}
    if series is not None:
        out_series = {name: np.ascontiguousarray(a.T) for name, a in series.items()}
        out_series["time_s"] = (np.arange(n) + 1) * dt_s
    return BatchResult(sigma_a=m.sigma_a, sigma_fd=m.sigma_fd, sigma_preg=m.sigma_preg, eta=m.eta,
                       xi=m.xi, g3_margin_n=m.g3_margin_n, policy=policy, dt_s=float(dt_s), n_steps=n,
                       series=out_series, diverged_at_s=diverged_at)
