"""The batch simulator: P parameter sets driven over one road at once, vectorised over the
sets (arrays of shape (P,), no Python loop over sets), with the paper's ideal controllers.
Same equations as the scalar plant (the quarter car of plant_sim.quarter_car, the force and
current laws of plant_sim.eha, plant_sim.storage); one RK4 step per control period dt_s (R,
gates and road velocity held), the same step as quarter_car.rk4_step but expanded into fixed
per-set maps (_Rk4Maps): numpy's cost per call, not arithmetic, bounds a batch, so a step is
one contraction and four rod_force evaluations.

Controllers (ideal: full state, no sensors, decided at the start of each period):
* "passive": fixed R = resistance_ohm, or each set's generator.passive_resistance_ohm.
* "paper_rule_literal": the paper's switching test x2' (x2' - x1') > 0 -> track the LQR
  force F* = -K X (clipped to what R can give); otherwise R = R_min, "the motor load
  resistance is zero" as printed (erratum 6 (docs/physics.md#item-6): that is the *largest* force). R_min is the
  digipot's code 0 (its wiper resistance).
* "paper_rule_rmax": the same test, otherwise R = R_max (least force; the erratum's fix).
* "lqr_clipped": F* clipped by passivity (erratum 9 (docs/physics.md#item-9)): the damper makes only F (x2'-x1') <= 0,
  with magnitude between the force at R_max and at R_min for the current velocity; when F*
  is not dissipative, R = R_max.

Storage gates follow the paper's section 2 cycle: charge (A on, B off) until the bank reaches
the upper threshold, then discharge (A off, B on) down to the lower one (`hysteresis_v`,
paper: 4 V and 9 V). With the literal topology the discharge half-cycle leaves the generator
open circuit (docs/physics.md#item-10).

Samples for the metrics are the plant outputs at the end of every period (as ScalarPlant
reports them), so a batch run and a scalar-plant run of the same case give the same numbers.
The storage (time constants of seconds) advances every STORAGE_PERIODS periods with the mean
regen power of those periods, and the gate cycle is decided at the same instants (the scalar
plant advances it every period: the two differ only by when a threshold crossing is seen,
by at most STORAGE_PERIODS - 1 periods). The samples' metrics and series are computed per
chunk of periods from the recorded states with the same laws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

try:    # einsum's C core without the Python wrapper (a microsecond per call: the batch is call bound)
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:                         # pragma: no cover - other numpy layouts
    _einsum = np.einsum

from eha_common.errors import InputError
from plant_sim.eha import (
    DIVERGENCE_BOUND,
    PlantCoefficients,
    check_modelled_effects,
    digipot_quantised,
    electrical_damping,
    electrical_velocity,
    generator_current,
    max_stable_step_s,
    passive_rod_force,
    resistance_for_damping,
    rod_force,
)
from plant_sim.metrics import METRIC_NAMES, PAPER_METRIC_NAMES, Metrics, MetricSums
from plant_sim.params import ParamSet
from plant_sim.quarter_car import accelerations_v, actuator_force, end_stop_force
from plant_sim.road import Road
from plant_sim.storage import StorageCoefficients, battery_ocv, load_path, storage_step

POLICIES = ("passive", "paper_rule_literal", "paper_rule_rmax", "lqr_clipped")
PAPER_HYSTERESIS_V = (4.0, 9.0)
# storage update interval of the batch, control periods: 50 ms against the bank's time
# constants of seconds (a threshold crossing is seen at most 49 ms late; the bank's voltage
# moves by millivolts in that time), and the storage's numpy calls cost as much per update as
# a whole RK4 step
STORAGE_PERIODS = 50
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
    # eta under each reading of plant_sim.metrics.ETA_READINGS, ratios (P,) each
    eta_readings: dict[str, np.ndarray] = field(default_factory=dict)
    # the metrics added beside the paper's (plant_sim.metrics: Wk comfort, bands, energies), (P,) each
    added: dict[str, np.ndarray] = field(default_factory=dict)

    def __getattr__(self, name: str):
        added = self.__dict__.get("added", {})
        if name in added:
            return added[name]
        raise AttributeError(name)

    def metrics(self, index: int) -> dict[str, float]:
        return Metrics(**{name: getattr(self, name) for name in METRIC_NAMES}).as_dict(index)


def lqr_force(d, v2, e, v1, gain):
    """F* = -K X (the paper's eq (26)); gain is a sequence of 4 (floats or (P,) arrays)."""
    return -(gain[0] * d + gain[1] * v2 + gain[2] * e + gain[3] * v1)


def _clipped_damping(f_target, v, passive, co: PlantCoefficients):
    """The electrical damping c_e in [c_e(R_max), c_e(R_min)] whose force is closest to
    f_target at suspension velocity v, through the one force law (rod_force = passive_rod_force(v)
    - c_e electrical_velocity(v)); `passive` is passive_rod_force(v). The electrical part must
    supply f_target - passive, i.e. c_e = (passive - f_target) / u; a non-dissipative demand
    (or v = 0) gives c_e(R_max), the least force."""
    u = electrical_velocity(v, co)
    c_req = (passive - f_target) * u / (u * u + 1e-30)
    return np.minimum(np.maximum(c_req, co.ce_min), co.ce_max)


def clipped_resistance(f_target, v, co: PlantCoefficients):
    """The R in [R_min, R_max] whose force is closest to f_target at suspension velocity v
    (_clipped_damping, turned into the digipot resistance that gives it)."""
    c = _clipped_damping(f_target, v, passive_rod_force(v, co), co)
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


class _Rk4Maps:
    """One classical RK4 step of length h of the batch's state equations, expanded. With
    z = [x2-x1, x1-z, x2'-x1', x1'] the derivative is

        [v, x1' - z', (a2 - a1), a1],   (a2, a1) = acc_g g - acc_e (x1 - z),  g = F - ks (x2-x1)

    (plant_sim.quarter_car.accelerations_v with F the rod force including the inherent
    damper and the end stops' force): linear in z, z' and F. Taking the force F_s of each
    stage as an input, every stage velocity and deflection and the state after the step are
    linear in w = [z; z'] and F_1..F_4; the coefficients (fixed per set) are found by running
    the RK4 recurrence itself on coefficient vectors over that basis. `stage_terms[s]` /
    `stage_d_terms[s]`: the (coefficient, force index) pairs of stage s+2's velocity /
    deflection that are not identically zero (RK4 is explicit: stage s sees only F_1..F_s)."""

    def __init__(self, co: PlantCoefficients, h: float, p: int):
        nb = 9                                  # basis: d, e, v, x1', z', F_1..F_4
        one = np.ones(p)
        gr, gu = (co.acc_s_g - co.acc_u_g) * one, co.acc_u_g * one
        er, eu = (co.acc_s_e - co.acc_u_e) * one, co.acc_u_e * one
        ks = co.ks * one

        def unit(i):
            u = np.zeros((nb, p))
            u[i] = 1.0
            return u

        z0 = np.stack([unit(0), unit(1), unit(2), unit(3)])
        zd = unit(4)

        def deriv(zs, s):
            g = unit(5 + s) - ks * zs[0]
            return np.stack([zs[2], zs[3] - zd, gr * g - er * zs[1], gu * g - eu * zs[1]])

        stage_v, stage_d, k_all, zs = [], [], [], z0
        for s, c in enumerate((0.5, 0.5, 1.0, None)):
            k = deriv(zs, s)
            k_all.append(k)
            if c is not None:
                zs = z0 + (c * h) * k
                stage_v.append(zs[2])
                stage_d.append(zs[0])
        z_new = z0 + (h / 6.0) * (k_all[0] + 2.0 * k_all[1] + 2.0 * k_all[2] + k_all[3])
        self.stage_terms = [[(np.ascontiguousarray(v[5 + j]), j) for j in range(s + 1) if np.any(v[5 + j] != 0.0)]
                            for s, v in enumerate(stage_v)]
        self.stage_d_terms = [[(np.ascontiguousarray(v[5 + j]), j) for j in range(s + 1)
                               if np.any(v[5 + j] != 0.0)] for s, v in enumerate(stage_d)]
        for s, v in enumerate(stage_v):     # explicit: no stage sees its own or a later force
            assert not np.any(v[6 + s:] != 0.0)
        # The loop keeps w = [z (4), free velocity parts of stages 2-4 (3), free deflection parts
        # of stages 2-4 (3), z' (1), F_1..F_4 (4), next z' (1)] (16, P); one contraction `step`
        # (10, 16, P) gives the new z and the next step's free parts (the free parts of z_new,
        # plus the next z'); `restart` (6, 16, P) gives the free parts from z and z' alone (at
        # the start, and after a runaway set is zeroed).
        cols = [0, 1, 2, 3, 10, 11, 12, 13, 14]    # the 9-basis inside w
        free = np.concatenate([np.stack(stage_v)[:, :5], np.stack(stage_d)[:, :5]])
        free9 = np.concatenate([free, np.zeros((6, 4, p))], axis=1)
        step = np.zeros((10, 16, p))
        step[:4, cols] = z_new
        step[4:, cols] = np.einsum("smp,mjp->sjp", free9[:, :4], z_new)
        step[4:, 15] = free9[:, 4]
        self.step = np.ascontiguousarray(step)
        restart = np.zeros((6, 16, p))
        restart[:, cols] = free9
        self.restart = restart


def simulate_batch(param_sets: Sequence[ParamSet], road: Road, *, policy: str, lqr_gain=None,
                   resistance_ohm=None, dt_s: float = 1e-3, keep_series: bool = False,
                   hysteresis_v: tuple[float, float] = PAPER_HYSTERESIS_V,
                   supercap_initial_v=None, substeps: int = 1,
                   digipot_taps_only: bool = False) -> BatchResult:
    """Simulate every set over the whole road at once (vectorised over the sets).

    Parameters
    ----------
    param_sets : sequence of ParamSet
        The P sets; at least one.
    road : Road
        The road under every set.
    policy : str
        One of POLICIES (module docstring).
    lqr_gain : array or None
        The full-state gain of the LQR policies, (4,) or (P, 4).
    resistance_ohm : float, array or None
        The fixed R of the passive policy, a float or a (P,) array.
    dt_s : float
        Control period and integration step, s.
    keep_series : bool
        Whether the result keeps the (P, N) time series.
    hysteresis_v : (float, float)
        The supercap thresholds (charge below the first, discharge above the second), V.
    supercap_initial_v : float, array or None
        Overrides each set's initial bank voltage.
    substeps : int
        RK4 steps per control period (needed only with stiff extra effects such as seal
        friction: the call says when).
    digipot_taps_only : bool
        Round every commanded R to the digipot's nearest tap (the real actuator's resolution)
        instead of the ideal controllers' continuous R.

    Returns
    -------
    BatchResult
        Metrics of every set as (P,) arrays; a set whose motion ran away has NaN metrics and
        its time in `diverged_at_s`.

    Raises
    ------
    BatchInputError
        An empty list, an unknown policy, a bad step, thresholds or substeps, or an effect the
        batch simulator does not model.
    """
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
            raise BatchInputError(f"policy {policy!r} needs lqr_gain (tools.firmware.design.lqr_gain)")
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
    zdot = road_velocity_per_step(road, dt_s, n).tolist()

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

    # The state is z = [x2-x1, x1-z, x2'-x1', x1'] (4, P), a fixed linear change of the
    # paper's X (RK4 commutes with it exactly), kept in w = [z; z'] (5, P). RK4 runs expanded
    # (_Rk4Maps): every stage velocity and the new state are linear in w and the stage rod
    # forces, with coefficients fixed per set, so a step is four force evaluations
    # (eha.rod_force, the one force law) and a few multiply-adds.
    h = dt_s / substeps
    maps = _Rk4Maps(co, h, p)
    bufs = [np.zeros((16, p)), np.zeros((16, p))]
    (b21, _), = maps.stage_terms[0]
    (b32, _), = maps.stage_terms[1]
    (b41, _), (b43, _) = maps.stage_terms[2]
    if [[j for _, j in t] for t in maps.stage_terms] != [[0], [1], [0, 2]]:
        raise AssertionError("RK4 stage structure")   # classical RK4 has exactly these terms
    if [[j for _, j in t] for t in maps.stage_d_terms] != [[], [0], [1]]:
        raise AssertionError("RK4 stage structure")
    (c31, _), = maps.stage_d_terms[1]
    (c42, _), = maps.stage_d_terms[2]
    step_coef = maps.step
    # without a rectifier dead band the electrical force is c_e v, so the inherent damper cs v
    # joins it in one rod_force call (the force law is linear in c_e); otherwise it is added
    cs = co.cs * np.ones(p)
    fold_cs = not co.has_dead_band
    if policy != "passive":
        # F* = -K X with X = [d, v + x1', e, x1'] in the z coordinates
        gz = np.stack([neg_gain[..., 0], neg_gain[..., 2], neg_gain[..., 1], neg_gain[..., 1] + neg_gain[..., 3]],
                      axis=-1)
        gz_sets = gz.ndim == 2
    tv = np.empty(p)
    mul, add, sub, dot, einsum = np.multiply, np.add, np.subtract, np.dot, _einsum

    # Samples (the plant outputs at every period's end, as ScalarPlant.outputs shows them) are
    # recorded for a chunk of periods and turned into metrics (and series) once per chunk
    # with the shared laws on (chunk, P) arrays; in the loop only the state and the period's
    # damping are stored.
    chunk = min(n, 10 * STORAGE_PERIODS)
    z_rec = np.empty((chunk, 4, p))
    c_rec = np.empty((chunk, p))            # c_e(R) of the period with a load path
    p_rec = np.empty((chunk, p))            # P_reg samples (filled per storage block)
    blk = (chunk + STORAGE_PERIODS - 1) // STORAGE_PERIODS
    load_rec = np.empty((blk, p))
    store_rec = np.empty((4, blk, p))       # v_term, soc, gate_a, gate_b over each block
    sums = MetricSums((p,), dt_s)
    bank_j, battery_j = np.zeros(p), np.zeros(p)
    series = {name: np.empty((n, p)) for name in SERIES_NAMES} if keep_series else None
    diverged_at = np.full(p, np.nan)
    all_loaded = bool(np.all(load == 1.0))
    fixed_c = None if fixed_r is None else electrical_damping(fixed_r, 1.0, co)
    c = fixed_c
    c_e = fixed_c if all_loaded else fixed_c * load if fixed_c is not None else None
    cc = None if c_e is None else c_e + cs

    def resistance_of(c_blk):
        """The R of recorded dampings (the controllers decide c_e; R follows from it)."""
        if fixed_r is not None:
            return fixed_r
        return np.minimum(np.maximum(resistance_for_damping(c_blk, co), co.r_min), co.r_max)

    def samples(rows, zr, cr, ld):
        """(a2, a1, f_rod, v, i) of recorded rows: the shared force, acceleration and current laws."""
        v = zr[:, 2]
        c_e_r = cr * ld
        f_rod = rod_force(v, c_e_r, co)
        a2, a1 = accelerations_v(zr[:, 0], v, zr[:, 1], f_rod, co)
        return a2, a1, f_rod, v

    kc = 0                                  # row in the chunk
    kb = 0                                  # storage block in the chunk
    k0 = 0                                  # period of the chunk's first row
    load_rec[0] = load
    store_rec[:, 0] = v_term, soc, gate_a, gate_b
    # a diverging set overflows before the next check; it is flagged and stopped there
    with np.errstate(over="ignore", invalid="ignore"):
        # per buffer: the views the loop touches (made once: a view costs as much as a small op)
        views = [(buf, buf[:4], buf[2], buf[4], buf[5], buf[6], buf[11], buf[12], buf[13], buf[14], buf[:10],
                  buf[0], buf[7], buf[8], buf[9]) for buf in bufs]
        cur_i = 0
        cur = bufs[0]
        cur[10] = cur[15] = zdot[0]
        cur[4:10] = np.einsum("rip,ip->rp", maps.restart, cur)
        tv2 = np.empty(p)
        for k in range(n):
            zd_next = zdot[k + 1] if k + 1 < n else 0.0
            cur, z, v, fr0, fr1, fr2, f1, f2, f3, f4, _, d1, fd0, fd1, fd2 = views[cur_i]
            pf = passive_rod_force(v, co)
            if policy != "passive":
                f_star = einsum("pj,jp->p", gz, z) if gz_sets else dot(gz, z)
                c = _clipped_damping(f_star, v, pf, co)
                if policy != "lqr_clipped":
                    on = (v + z[3]) * v > 0
                    c = np.where(on, c, co.ce_max if policy == "paper_rule_literal" else co.ce_min)
                if digipot_taps_only:
                    c = electrical_damping(digipot_quantised(resistance_of(c), co), 1.0, co)
                c_e = c if all_loaded else c * load
                cc = c_e + cs
            for j in range(substeps):
                if j:
                    cur, z, v, fr0, fr1, fr2, f1, f2, f3, f4, _, d1, fd0, fd1, fd2 = views[cur_i]
                    pf = passive_rod_force(v, co)
                cur[15] = zd_next if j == substeps - 1 else zdot[k]
                # each stage's force: the rod force of its velocity plus the end stops' force
                # of its deflection (d_1 = d, d_2 free, d_3 and d_4 with one earlier force)
                if fold_cs:
                    rod_force(v, cc, co, passive=pf, out=f1)
                    add(f1, end_stop_force(d1, co), f1)
                    rod_force(add(fr0, mul(b21, f1, tv), tv2), cc, co, out=f2)
                    add(f2, end_stop_force(fd0, co), f2)
                    rod_force(add(fr1, mul(b32, f2, tv), tv2), cc, co, out=f3)
                    add(f3, end_stop_force(add(fd1, mul(c31, f1, tv), tv2), co), f3)
                    add(fr2, mul(b41, f1, tv), tv2)
                    rod_force(add(tv2, mul(b43, f3, tv), tv2), cc, co, out=f4)
                    add(f4, end_stop_force(add(fd2, mul(c42, f2, tv), tv2), co), f4)
                else:
                    sub(rod_force(v, c_e, co, passive=pf), cs * v, f1)
                    add(f1, end_stop_force(d1, co), f1)
                    vs = add(fr0, mul(b21, f1, tv))
                    sub(rod_force(vs, c_e, co), cs * vs, f2)
                    add(f2, end_stop_force(fd0, co), f2)
                    vs = add(fr1, mul(b32, f2, tv))
                    sub(rod_force(vs, c_e, co), cs * vs, f3)
                    add(f3, end_stop_force(add(fd1, mul(c31, f1, tv), tv2), co), f3)
                    vs = add(fr2, mul(b41, f1, tv))
                    add(vs, mul(b43, f3, tv), vs)
                    sub(rod_force(vs, c_e, co), cs * vs, f4)
                    add(f4, end_stop_force(add(fd2, mul(c42, f2, tv), tv2), co), f4)
                cur_i = 1 - cur_i
                nxt = views[cur_i]
                einsum("rip,ip->rp", step_coef, cur, out=nxt[10])
                nxt[0][10] = cur[15]
                cur = nxt[0]
            z = cur[:4]
            z_rec[kc] = z
            c_rec[kc] = c
            kc += 1
            k1 = k + 1
            if k1 % STORAGE_PERIODS == 0 or k1 == n:
                rows = slice(kb * STORAGE_PERIODS, kc)
                vb = z_rec[rows, 2]
                i = generator_current(vb, resistance_of(c_rec[rows]), load, co)
                pb = p_rec[rows]
                mul(i, i, pb)
                mul(pb, co.r0, pb)
                # a runaway set is stopped (state zeroed, flagged) so it cannot poison the others
                if not abs(z).max() < DIVERGENCE_BOUND:
                    bad = ~(np.abs(z).max(axis=0) < DIVERGENCE_BOUND)
                    fresh = bad & np.isnan(diverged_at)
                    diverged_at[fresh] = k1 * dt_s
                    z[:, bad] = 0.0
                    cur[4:10] = np.einsum("rip,ip->rp", maps.restart, cur)
                    pb[:, bad] = 0.0
                # The bank and battery (time constants of seconds) advance every STORAGE_PERIODS
                # periods with the mean regen power; the paper's charge/discharge cycle is
                # decided on the bank voltage at the same instants.
                m = kc - kb * STORAGE_PERIODS
                st = storage_step(vc, soc, mul(add.reduce(pb, axis=0), 1.0 / m), gate_a, gate_b, m * dt_s, sc,
                                  discharging=any_b)
                bank_j += st.stored_power_w * (m * dt_s)
                battery_j += st.battery_current_a * battery_ocv(soc, sc) * (m * dt_s)
                vc, soc, v_term = st.supercap_v, st.battery_soc, st.supercap_terminal_v
                if any_b or vc.max() >= hi_v:
                    to_dis = (gate_a > 0) & (vc >= hi_v)
                    to_chg = (gate_b > 0) & (vc <= lo_v)
                    gate_a = np.where(to_dis, 0.0, np.where(to_chg, 1.0, gate_a))
                    gate_b = 1.0 - gate_a
                    any_b = bool(np.any(gate_b > 0))
                    load = load_path(gate_a, gate_b, sc.bypass)
                    all_loaded = bool(np.all(load == 1.0))
                    if fixed_c is not None:
                        c_e = fixed_c if all_loaded else fixed_c * load
                        cc = c_e + cs
                kb += 1
                if kc == chunk or k1 == n:
                    zr = z_rec[:kc]
                    ld = np.repeat(load_rec[:kb], STORAGE_PERIODS, axis=0)[:kc]
                    a2, a1, f_rod, vr = samples(slice(0, kc), zr, c_rec[:kc], ld)
                    fd = co.kt * zr[:, 1]
                    sums.add_series(a2.T, fd.T, p_rec[:kc].T, vr.T, f_rod.T)
                    if series is not None:
                        rr = np.broadcast_to(resistance_of(c_rec[:kc]), (kc, p))
                        i = generator_current(vr, rr, ld, co)
                        st_rows = np.repeat(store_rec[:, :kb], STORAGE_PERIODS, axis=1)[:, :kc]
                        row = (a2, a1, zr[:, 0], vr, vr + zr[:, 3], zr[:, 3], zr[:, 1], fd,
                               actuator_force(a2, a1, f_rod, co), np.abs(i), p_rec[:kc], rr,
                               st_rows[0], st_rows[1], st_rows[2], st_rows[3])
                        for name, val in zip(SERIES_NAMES, row):
                            series[name][k0:k0 + kc] = val
                    k0 += kc
                    kc = kb = 0
                load_rec[kb] = load
                if series is not None:
                    store_rec[:, kb] = v_term, soc, gate_a, gate_b

    sums.add_storage(bank_j, battery_j)
    m = sums.metrics(co)
    etas = sums.eta_readings(co)
    if not np.all(np.isnan(diverged_at)):
        m = Metrics(*(np.where(np.isnan(diverged_at), getattr(m, f), np.nan) for f in METRIC_NAMES))
        etas = {k: np.where(np.isnan(diverged_at), v, np.nan) for k, v in etas.items()}
    out_series: dict[str, np.ndarray] = {}
    if series is not None:
        out_series = {name: np.ascontiguousarray(a.T) for name, a in series.items()}
        out_series["time_s"] = (np.arange(n) + 1) * dt_s
    return BatchResult(sigma_a=m.sigma_a, sigma_fd=m.sigma_fd, sigma_preg=m.sigma_preg, eta=m.eta,
                       xi=m.xi, g3_margin_n=m.g3_margin_n, policy=policy, dt_s=float(dt_s), n_steps=n,
                       series=out_series, diverged_at_s=diverged_at, eta_readings=etas,
                       added={name: np.asarray(getattr(m, name), dtype=float) for name in METRIC_NAMES
                              if name not in PAPER_METRIC_NAMES})
