"""Synthetic force-characteristic bench files with hidden effects, simulated from first
principles, independently of the workflow's model code (this module imports neither
plant_sim.effects nor tools.discrepancy, and writes its CSV by hand).

The rig: a vibration table imposes the rod displacement x(t) as sine segments (each an
integer number of cycles, faded in and out over half a cycle so that x, v and a stay
continuous). The EHA unit, from the paper's Table 1 and section 3.3: piston A, motor q, eta_v,
eta_m, a BLDC generator (ke in V min/r, ideal kt) loaded by r + R + R0, inherent damping cs,
pipeline loss C2 v|v|, spring ks in parallel. Hidden effects, as the hardware has them:

* coulomb_friction: F_c sign(v) on the rod (discontinuous, as dry friction is);
* rotor_inertia: reflected mass times the rod acceleration;
* oil_compressibility: a series spring k between the piston and the damping path, a stiff
  ODE integrated by LSODA with the damper law inverted by Newton's method;
* force_offset: a constant;
* backlash: free play b between rod and piston, tracked on a 10 kHz grid;
* rectifier_drop: the generator current is sign(E) max(|E| - V_d, 0) / R_loop;
* sensor_delay: the force channel samples F(t - tau);
* leakage: a bypass orifice beside the motor, u_bypass = L sign(F) sqrt(|F| / 1 kN); the motor
  velocity solved from the piston's by Newton's method on the whole array;
* progressive_spring: k3 x^3 beside ks;
* damping_drift: the inherent damping falls by `drift` N s/m per kJ the damping path has
  absorbed, the energy found by fixed-point iteration (three passes) of the drifted force.

Measurement chain: force noise (Gaussian) then quantisation to the ADC step; displacement noise
`noise_x_m` (2 um) quantised to `lsb_x_m` (1 um); current noise 10 mA quantised to 5 mA; velocity (when
logged) with 0.5 mm/s noise; with `drift`, a slow zero drift of the load cell (1.5 N over the
test, a ramp plus a slow wave) and of the displacement sensor (15 um).

Two discretisations (BenchCase.generator), deliberately different:
* "A": the motion and its analytic derivatives on a 10 kHz grid, the oil column by LSODA,
  every channel sampled at grid instants (the sample rate must divide 10 kHz);
* "B": the displacement only, on a grid 8 (4 at >= 2 kHz) times finer than the sample rate;
  the rod velocity from central differences of it; the oil column by backward Euler on that
  grid; the force channel an integrating ADC (the mean over each sample interval, as a
  sigma-delta converter reports it), displacement latched at the sample instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

# paper Table 1 and docs/physics.md#baseline-parameters (typed from the paper, not read from plant_sim)
PISTON_AREA_M2 = 7.66e-4
MOTOR_Q_M3 = 4.25e-6
ETA_V, ETA_M = 0.92, 0.90
KE_V_MIN_PER_REV = 8.28e-3
WINDING_OHM, REGEN_OHM = 1.2, 3.0
KS_N_PER_M = 13000.0
CS_N_S_PER_M = 500.0
RHO, PIPE_D, PIPE_L, LAMBDA, ZETA = 870.0, 0.010, 1.0, 0.05, 3.0

SHAFT_RATIO = 2 * math.pi * PISTON_AREA_M2 / MOTOR_Q_M3          # rad/m
KE_SI = KE_V_MIN_PER_REV * 60 / (2 * math.pi)                     # V s/rad = kt (N m/A)
EMF_PER_V = KE_SI * SHAFT_RATIO * ETA_V                           # V per m/s of rod
FORCE_PER_A = SHAFT_RATIO * KE_SI / ETA_M                         # N per A
C2 = (LAMBDA * PIPE_L / PIPE_D + ZETA) * 8 * RHO * PISTON_AREA_M2 ** 3 / (math.pi ** 2 * PIPE_D ** 4)

FINE_DT = 1e-4

SWEEP = ((0.5, 0.030, 3), (1.0, 0.030, 4), (2.0, 0.025, 6), (3.0, 0.020, 9))   # 16 s
SHORT_SWEEP = ((1.0, 0.030, 3), (2.0, 0.025, 4), (3.0, 0.020, 6))             # 7 s
PAPER_1HZ = ((1.0, 0.030, 12),)                                                # 12 s


@dataclass(frozen=True)
class BenchCase:
    name: str
    hidden: dict[str, float] = field(default_factory=dict)   # effect name -> size (SI units)
    sample_rate_hz: float = 1000.0
    segments: tuple[tuple[float, float, int], ...] = SWEEP  # (frequency Hz, amplitude m, cycles)
    noise_n: float = 3.0
    lsb_n: float = 0.5
    load_ohm: float = 4.0
    current: bool = False
    velocity: bool = False
    seed: int = 0
    generator: str = "A"
    lsb_x_m: float = 1e-6
    drift: bool = False
    noise_x_m: float = 2e-6
    #: "exact": the physics of the file separates the hidden effect from its rivals, so an
    #: ambiguity group is a failure (classify); "" admits a group containing it
    expect: str = ""


def imposed_motion(t: np.ndarray, segments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.zeros_like(t)
    v = np.zeros_like(t)
    a = np.zeros_like(t)
    t0 = 0.0
    for f, amp, cycles in segments:
        dur = cycles / f
        fade = 0.5 / f
        sel = (t >= t0) & (t < t0 + dur)
        s = t[sel] - t0
        w = 2 * math.pi * f
        # raised-cosine envelope over the first and last half cycle, and its derivatives
        e, de, dde = np.ones_like(s), np.zeros_like(s), np.zeros_like(s)
        for mask, z, sign in (((s < fade), s, 1.0), ((s > dur - fade), dur - s, -1.0)):
            phase = math.pi * z[mask] / fade
            e[mask] = 0.5 * (1 - np.cos(phase))
            de[mask] = sign * 0.5 * math.pi / fade * np.sin(phase)
            dde[mask] = 0.5 * (math.pi / fade) ** 2 * np.cos(phase)
        sn, cs = np.sin(w * s), np.cos(w * s)
        x[sel] = amp * e * sn
        v[sel] = amp * (de * sn + e * w * cs)
        a[sel] = amp * (dde * sn + 2 * de * w * cs - e * w * w * sn)
        t0 += dur
    return x, v, a


def duration(segments) -> float:
    return sum(c / f for f, _, c in segments)


def loop_resistance(case: BenchCase) -> float:
    return WINDING_OHM + case.load_ohm + REGEN_OHM


def current_of(w: np.ndarray | float, case: BenchCase):
    emf = EMF_PER_V * np.asarray(w, dtype=float)
    drop = case.hidden.get("rectifier_drop", 0.0)
    return np.sign(emf) * np.maximum(np.abs(emf) - drop, 0.0) / loop_resistance(case)


def damper_force(w, case: BenchCase):
    w = np.asarray(w, dtype=float)
    return CS_N_S_PER_M * w + FORCE_PER_A * current_of(w, case) + C2 * w * np.abs(w)


def _damper_scalar(w: float, case: BenchCase) -> float:
    emf = EMF_PER_V * w
    drop = case.hidden.get("rectifier_drop", 0.0)
    cur = math.copysign(max(abs(emf) - drop, 0.0), emf) / loop_resistance(case)
    return CS_N_S_PER_M * w + FORCE_PER_A * cur + C2 * w * abs(w)


def _invert_damper(force: float, case: BenchCase, guess: float) -> float:
    """Newton's method on damper_force(w) = force (strictly increasing in w)."""
    w = guess
    for _ in range(60):
        h = 1e-7
        g = _damper_scalar(w, case) - force
        slope = (_damper_scalar(w + h, case) - _damper_scalar(w - h, case)) / (2 * h)
        step = g / slope
        w -= step
        if abs(step) < 1e-13:
            break
    return w


def motor_velocity(u: np.ndarray, case: BenchCase) -> np.ndarray:
    """What passes the motor when a bypass orifice leaks beside it: w + L sqrt(F(w) / 1 kN) = |u|
    by Newton's method (from w = |u|, monotone), signs restored."""
    leak = case.hidden.get("leakage", 0.0)
    if leak == 0:
        return u.copy()
    mag = np.abs(u)
    w = mag.copy()
    h = 1e-7
    for _ in range(40):
        g = np.maximum(damper_force(w, case), 0.0)
        res = w + leak * np.sqrt(g / 1000.0) - mag
        gp = np.maximum(damper_force(w + h, case), 0.0)
        slope = 1.0 + leak * (np.sqrt(gp / 1000.0) - np.sqrt(g / 1000.0)) / h
        w = np.clip(w - res / slope, 0.0, mag)
    return np.sign(u) * w


def drifted_force(t: np.ndarray, w: np.ndarray, u: np.ndarray, force: np.ndarray, case: BenchCase) -> np.ndarray:
    """The damping force with the inherent damping drifting by the energy absorbed so far."""
    drift = case.hidden.get("damping_drift", 0.0)
    if drift == 0:
        return force
    out = force
    for _ in range(3):
        p = out * u
        energy = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
        drop = np.minimum(drift * energy / 1000.0, CS_N_S_PER_M)
        out = force - drop * w
    return out


def piston_velocity(x: np.ndarray, v: np.ndarray, gap: float) -> np.ndarray:
    """Free play of total width `gap`: the piston moves only while the rod pushes it."""
    if gap == 0:
        return v.copy()
    p = x[0]
    out = np.zeros_like(v)
    half = gap / 2
    for i in range(len(x)):
        d = x[i] - p
        if d > half:
            p = x[i] - half
        elif d < -half:
            p = x[i] + half
        d = x[i] - p
        if (d >= half * (1 - 1e-12) and v[i] > 0) or (d <= -half * (1 - 1e-12) and v[i] < 0):
            out[i] = v[i]
    return out


def hydraulic_force(t: np.ndarray, w: np.ndarray, case: BenchCase) -> np.ndarray:
    """Damping-path force; with a soft oil column the Maxwell ODE dF/dt = k (w - w_d),
    damper_force(w_d) = F, the piston velocity w interpolated on the fine grid."""
    k = case.hidden.get("oil_compressibility", 0.0)
    if k == 0:
        return damper_force(w, case)
    state = {"w": float(w[0])}
    wl = w.tolist()
    last = len(wl) - 1

    def rhs(tt, y):
        pos = min(max(tt / FINE_DT, 0.0), last - 1e-9)
        i = int(pos)
        u = wl[i] + (pos - i) * (wl[min(i + 1, last)] - wl[i])
        wd = _invert_damper(float(y[0]), case, state["w"])
        state["w"] = wd
        return [k * (u - wd)]
    sol = solve_ivp(rhs, (t[0], t[-1]), [float(damper_force(w[0], case))], method="LSODA",
                    t_eval=t, rtol=1e-8, atol=1e-3, max_step=1e-3)
    assert sol.success, sol.message
    return sol.y[0]


def rod_force(t: np.ndarray, x: np.ndarray, v: np.ndarray, a: np.ndarray, case: BenchCase,
              column=None) -> tuple[np.ndarray, np.ndarray]:
    """(load-cell force before the sensor, motor velocity) on a fine grid."""
    u = piston_velocity(x, v, case.hidden.get("backlash", 0.0))
    w = motor_velocity(u, case)
    hyd = (column or hydraulic_force)(t, w, case)
    hyd = drifted_force(t, w, u, hyd, case)
    force = (KS_N_PER_M * x + case.hidden.get("progressive_spring", 0.0) * x ** 3 + hyd
             + case.hidden.get("coulomb_friction", 0.0) * np.sign(v)
             + case.hidden.get("rotor_inertia", 0.0) * a
             + case.hidden.get("force_offset", 0.0))
    return force, w


def column_backward_euler(t: np.ndarray, w: np.ndarray, case: BenchCase) -> np.ndarray:
    """Generator B's oil column: backward Euler, F1 = F0 + k h (w1 - u1), F1 = damper(u1),
    i.e. damper(u1) + k h u1 = F0 + k h w1, solved by Newton from the previous u."""
    k = case.hidden.get("oil_compressibility", 0.0)
    if k == 0:
        return damper_force(w, case)
    out = np.empty_like(w)
    f = float(damper_force(w[0], case))
    u = float(w[0])
    out[0] = f
    for i in range(1, len(w)):
        kh = k * (t[i] - t[i - 1])
        rhs = f + kh * w[i]
        for _ in range(30):
            g = _damper_scalar(u, case) + kh * u - rhs
            slope = (_damper_scalar(u + 1e-7, case) - _damper_scalar(u - 1e-7, case)) / 2e-7 + kh
            step = g / slope
            u -= step
            if abs(step) < 1e-12:
                break
        f = rhs - kh * u
        out[i] = f
    return out


def sensor_drift(ts: np.ndarray, size: float, end: float, phase: float) -> np.ndarray:
    """A slow zero drift: a ramp to `size` plus a wave of a third of it over the test."""
    return size * (ts / end + (1.0 / 3.0) * np.sin(2 * math.pi * ts / end + phase))


def simulate(case: BenchCase) -> dict[str, np.ndarray]:
    """The case's channels at its sample rate."""
    return simulate_with_truth(case)[0]


def simulate_with_truth(case: BenchCase) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(the case's channels, the force the load cell saw before its drift, noise and
    quantisation) at its sample rate: what no model can do better than is the recorded force's
    distance from the second (measurement_floor_gap)."""
    rng = np.random.default_rng(case.seed)
    end = duration(case.segments)
    dt = 1.0 / case.sample_rate_hz
    ts = np.arange(0.0, end, dt)
    delay = case.hidden.get("sensor_delay", 0.0)
    if case.generator == "A":
        tf = np.arange(0.0, end + 0.05, FINE_DT)
        x, v, a = imposed_motion(tf, case.segments)
        force, w = rod_force(tf, x, v, a, case)
        k = np.rint(ts / FINE_DT).astype(int)   # sample instants lie on the fine grid
        assert np.allclose(k * FINE_DT, ts, atol=1e-9), "generator A: the sample rate must divide 10 kHz"
        f_s = np.interp(ts - delay, tf, force) if delay else force[k]
        x_true, v_true, w_s = x[k], v[k], w[k]
    else:
        sub = 8 if case.sample_rate_hz < 2000 else 4
        h = dt / sub
        tf = np.arange(-dt, end + 0.05, h)
        x, _, _ = imposed_motion(np.maximum(tf, 0.0), case.segments)
        v = np.gradient(x, h)
        a = np.gradient(v, h)
        force, w = rod_force(tf, x, v, a, case, column=column_backward_euler)
        # the integrating ADC: the mean of the force over the interval ending at each sample
        # (of the delayed force, shifted on the fine grid)
        shifted = np.interp(tf - delay, tf, force) if delay else force
        csum = np.concatenate([[0.0], np.cumsum(shifted)])
        idx = np.rint((ts + dt) / h).astype(int)      # fine index of each sample instant (tf[0] = -dt)
        f_s = (csum[idx + 1] - csum[idx + 1 - sub]) / sub
        x_true, v_true, w_s = x[idx], v[idx], w[idx]
    f_clean = np.array(f_s, dtype=float)
    if case.drift:
        f_s = f_s + sensor_drift(ts, 1.5, end, 0.3)
        x_true = x_true + sensor_drift(ts, 15e-6, end, 1.1)
    f_s = np.round((f_s + rng.normal(0.0, case.noise_n, len(ts))) / case.lsb_n) * case.lsb_n
    x_s = np.round((x_true + rng.normal(0.0, case.noise_x_m, len(ts))) / case.lsb_x_m) * case.lsb_x_m
    out = {"time_s": ts, "displacement_m": x_s, "force_N": f_s}
    if case.velocity:
        out["velocity_m_s"] = v_true + rng.normal(0.0, 5e-4, len(ts))
    if case.current:
        cur = current_of(w_s, case) + rng.normal(0.0, 0.01, len(ts))
        out["current_A"] = np.round(cur / 0.005) * 0.005
    return out, f_clean


def measurement_floor_gap(channels: dict[str, np.ndarray], clean_force_n: np.ndarray) -> float:
    """The gap (NRMSE, RMS error over the recorded force's standard deviation) of the
    generator's own noiseless force: the measurement chain's share of any model's gap. Where
    0.6 x gap_before is below it, a 40 % gap shrink is out of reach of every model."""
    f = channels["force_N"]
    return float(np.sqrt(np.mean((f - clean_force_n) ** 2)) / np.std(f))


def write_bench_file(case: BenchCase, path: Path, channels: dict[str, np.ndarray] | None = None) -> Path:
    """The case's CSV (`channels`: from simulate or simulate_with_truth, made here when None)."""
    ch = simulate(case) if channels is None else channels
    cols = list(ch)
    lines = [f"# sample_rate_hz: {case.sample_rate_hz:g}",
             f"# case: {case.name}",
             f"# rig: synthetic ES-6-230-like vibration table, load {case.load_ohm:g} ohm",
             ",".join(cols)]
    table = np.column_stack([ch[c] for c in cols])
    lines += [",".join(f"{val:.9g}" for val in row) for row in table.tolist()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


#: the suite: each effect alone at two sizes, two pairs, two clean files (one noisy), at
#: 500, 1000 and 2000 Hz. Sizes are what a real rig shows and big enough to matter against
#: the noise (test_workflow checks the 40 % gap shrink on every one of them).
CASES: tuple[BenchCase, ...] = (
    BenchCase("coulomb_30N", {"coulomb_friction": 30.0}, 1000, seed=1),
    BenchCase("coulomb_80N_1hz_500Hz", {"coulomb_friction": 80.0}, 500, PAPER_1HZ, noise_n=5, lsb_n=1, seed=2),
    BenchCase("inertia_10kg", {"rotor_inertia": 10.0}, 1000, seed=3),
    BenchCase("inertia_26kg_2kHz", {"rotor_inertia": 26.0}, 2000, SHORT_SWEEP, noise_n=4, seed=4),
    BenchCase("oil_1e6", {"oil_compressibility": 1.0e6}, 1000, load_ohm=1.0, noise_n=2, seed=5),
    BenchCase("oil_3e5_500Hz", {"oil_compressibility": 3.0e5}, 500, noise_n=4, seed=6),
    BenchCase("offset_15N_2hz", {"force_offset": 15.0}, 1000, ((2.0, 0.025, 16),), seed=7),
    BenchCase("offset_50N_2kHz", {"force_offset": 50.0}, 2000, SHORT_SWEEP, noise_n=8, lsb_n=1, seed=8),
    BenchCase("backlash_0.5mm", {"backlash": 0.5e-3}, 1000, noise_n=2, seed=9),
    BenchCase("backlash_2mm_500Hz", {"backlash": 2.0e-3}, 500, ((2.0, 0.025, 16),), noise_n=5, lsb_n=1, seed=10),
    BenchCase("rectifier_1V", {"rectifier_drop": 1.0}, 1000, load_ohm=0.5, noise_n=2, current=True, seed=11),
    BenchCase("rectifier_2V_2kHz", {"rectifier_drop": 2.0}, 2000, ((1.5, 0.030, 10),), load_ohm=1.0,
              current=True, velocity=True, seed=12),
    BenchCase("delay_2ms", {"sensor_delay": 2e-3}, 1000, noise_n=2, seed=13),
    BenchCase("delay_6ms_500Hz", {"sensor_delay": 6e-3}, 500, noise_n=4, seed=14),
    BenchCase("pair_friction_inertia", {"coulomb_friction": 50.0, "rotor_inertia": 20.0}, 1000, seed=15),
    BenchCase("pair_offset_backlash_500Hz", {"force_offset": 30.0, "backlash": 1.5e-3}, 500, seed=16),
    BenchCase("clean", {}, 1000, noise_n=2, current=True, velocity=True, seed=17),
    BenchCase("clean_noisy_500Hz", {}, 500, PAPER_1HZ, noise_n=10, lsb_n=2, seed=18),
)


# --- the whole case set (make discrepancy-cases) and its representative subset (CI) -----------

#: each effect at two sizes, in SI units of the effect's own size: sizes a real rig shows, the
#: larger well clear of the noise. Whether the 40 % gap shrink is within reach at the smaller
#: one is measured, not assumed: case_set.py reports each file's measurement floor, and
#: `case_set.py --scan EFFECT=SIZE,...` rebuilds an effect's smaller-size slot at other sizes.
#: The leak's smaller slot at the cycle's 4 N of noise (5 kHz, the short sweep, a drifting load
#: cell) admits no size: from 0.1 to 1 m/s at 1 kN the floor is 0.65 to 0.99 of gap_before on
#: both generators (best at 0.2), above the 0.6 a 40 % shrink needs, because a larger leak
#: makes the law more nearly quadratic, which the nominal C2 takes up, and the force smaller
#: against the noise. So a leak alone gets the cycle's lowest noise, 2 N (_case_for), as the
#: delay gets a rate it can be seen at: there the floor is 0.43 of gap_before at 0.25 m/s
SIZES = {
    "coulomb_friction": (30.0, 80.0),
    "rotor_inertia": (12.0, 26.0),
    "oil_compressibility": (1.0e6, 3.0e5),
    "force_offset": (15.0, 50.0),
    "backlash": (0.5e-3, 2.0e-3),
    "rectifier_drop": (1.0, 2.0),
    "sensor_delay": (2e-3, 6e-3),
    "leakage": (0.25, 0.5),
    "progressive_spring": (3.0e6, 8.0e6),
    "damping_drift": (150.0, 300.0),
}
RATES = (250.0, 500.0, 1000.0, 2000.0, 5000.0)
PAIRS = ({"coulomb_friction": 50.0, "rotor_inertia": 20.0}, {"force_offset": 30.0, "backlash": 1.5e-3},
         {"progressive_spring": 5.0e6, "coulomb_friction": 40.0}, {"leakage": 0.12, "force_offset": 25.0})


def _case_for(name: str, hidden: dict, gen: str, k: int) -> BenchCase:
    """One case of the set: the sample rate cycles through RATES, the delay needs a rate whose
    sample period it exceeds, a leak alone the lowest noise, 5 kHz files run the short sweep
    (the file stays small)."""
    rate = RATES[k % len(RATES)]
    if "sensor_delay" in hidden:
        rate = max(rate, 1000.0)
    if ("rectifier_drop" in hidden or "leakage" in hidden) and rate < 500:
        rate = 500.0
    segs = SHORT_SWEEP if rate >= 5000 else SWEEP
    current = "rectifier_drop" in hidden
    load = 0.5 if "rectifier_drop" in hidden else (1.0 if "oil_compressibility" in hidden else 4.0)
    noise = (2.0, 3.0, 4.0)[k % 3]
    if set(hidden) == {"leakage"}:   # the nominal law takes up most of a leak alone (SIZES)
        noise = 2.0
    return BenchCase(f"{gen}_{name}", hidden, rate, segs, noise_n=noise, lsb_n=0.5 if k % 2 else 0.1,
                     load_ohm=load, current=current, seed=100 + k, generator=gen,
                     lsb_x_m=(1e-6, 5e-6, 1e-5)[k % 3], drift=k % 2 == 0)


#: 0.5-3 Hz, all at 30 mm (the sweep of a play beside another effect); and a shorter one at 5 kHz
SWEEP_30MM = ((0.5, 0.030, 3), (1.0, 0.030, 4), (2.0, 0.030, 6), (3.0, 0.030, 9))   # 16 s
SHORT_30MM = ((0.5, 0.030, 2), (1.0, 0.030, 3), (2.0, 0.030, 4), (3.0, 0.030, 6))   # 11 s
#: up to 10 Hz: where a compliant column and a late channel part (the column's lag saturates)
SWEEP_10HZ = ((0.5, 0.030, 3), (1.0, 0.030, 4), (2.5, 0.020, 5), (5.0, 0.010, 10), (10.0, 0.005, 20))  # 16 s


def resolving_cases(generator: str) -> tuple[BenchCase, ...]:
    """Files whose physics tells the hidden effects apart, so each must be named exactly: a
    sub-millimetre play (total gap 0.2-1 mm) beside a force offset or Coulomb friction at 1-5
    kHz, with a displacement sensor of 5 um noise (every backward flicker of it at a few kHz
    reopened a play run on the raw channel); and a compliant oil column on segments up to 10
    Hz, where a column and a late channel part."""
    g = generator
    seed = 300 if g == "A" else 400
    plays = (({"backlash": 0.4e-3, "force_offset": 30.0}, 5000, SHORT_30MM),
             ({"backlash": 0.2e-3, "coulomb_friction": 40.0}, 2000, SWEEP_30MM),
             ({"backlash": 0.6e-3, "coulomb_friction": 30.0}, 5000, SHORT_30MM),
             ({"backlash": 1.0e-3, "force_offset": 20.0}, 1000, SWEEP_30MM))
    out = [BenchCase(f"{g}_play_{1e3 * h['backlash']:g}mm_{'offset' if 'force_offset' in h else 'friction'}_"
                     f"{rate / 1000:g}kHz", h, rate, segs, noise_n=3.0, lsb_n=0.5, seed=seed + j, generator=g,
                     noise_x_m=5e-6, expect="exact")
           for j, (h, rate, segs) in enumerate(plays)]
    for j, (k, rate) in enumerate(((1.5e5, 1000), (3.0e5, 1000), (1.0e6, 2000))):
        out.append(BenchCase(f"{g}_oil_{k:g}_10Hz", {"oil_compressibility": k}, rate, SWEEP_10HZ,
                             noise_n=(3.0, 3.0, 2.0)[j], load_ohm=1.0, seed=seed + 10 + j, generator=g,
                             lsb_x_m=(1e-6, 5e-6, 1e-6)[j], drift=j == 1, expect="exact"))
    return tuple(out)


def case_set(generator: str) -> tuple[BenchCase, ...]:
    cases, k = [], 0
    for name, sizes in SIZES.items():
        for size in sizes:
            cases.append(_case_for(f"{name}_{size:g}", {name: size}, generator, k))
            k += 1
    for pair in PAIRS:
        cases.append(_case_for("pair_" + "_".join(sorted(pair)), dict(pair), generator, k))
        k += 1
    for j, (noise, drift) in enumerate(((2.0, False), (10.0, False), (3.0, True))):
        c = _case_for(f"null_{j}", {}, generator, k)
        cases.append(BenchCase(c.name, {}, RATES[j * 2], SWEEP, noise_n=noise, lsb_n=2.0 if noise >= 10 else 0.5,
                               current=j == 0, velocity=j == 0, seed=200 + j, generator=generator,
                               lsb_x_m=1e-5, drift=drift))
        k += 1
    return tuple(cases) + resolving_cases(generator)


ALL_CASES = case_set("A") + case_set("B")

#: CI's representative subset: every effect once, both generators, 250 Hz to 5 kHz, quantised
#: and drifting sensors, ambiguous groups and null files. The leakage enters through its pair
#: with an offset (a leak alone, A_leakage_0.5, is test_workflow's): on the sweep a leak alone is
#: largely taken up by the nominal damping law, so at 0.25 m/s and 4 N of noise the 40 % gap
#: shrink is out of reach of any model (make discrepancy-cases reports the measurement floor)
CI_CASES = tuple(c for c in ALL_CASES if c.name in {
    "B_coulomb_friction_30", "A_rotor_inertia_26", "B_oil_compressibility_300000", "B_backlash_0.0005",
    "A_sensor_delay_0.006", "B_pair_force_offset_leakage", "A_progressive_spring_8e+06", "B_damping_drift_300",
    "B_rectifier_drop_2", "A_force_offset_15", "B_null_1", "A_null_2"})


def classify(case: BenchCase, report: dict) -> tuple[str, str]:
    """(outcome, detail) of one file: "exact" (the named set is the hidden set, no
    alternatives), "group" (ambiguity groups name it: one member of each named effect's group,
    chosen or alternative, makes the hidden set; not for a case that expects "exact"), "null"
    (nothing hidden, nothing named), or "fail" (also when no delay is hidden and the channel
    timing reads a lag of a sample or more)."""
    named = [e["name"] for e in report["effects"]]
    groups = [{e["name"], *(a["name"] for a in e.get("alternatives", []))} for e in report["effects"]]
    hidden = set(case.hidden)
    for e in report["effects"]:
        rz = e["evidence"]["resolvability"]
        if not rz["resolvable"] or rz["margin"] < 1.0:
            return "fail", f"{e['name']} named below its resolvability limit ({rz['reason']})"
    if hidden and not report["gap_after"] <= 0.6 * report["gap_before"]:
        return "fail", f"gap {report['gap_before']:.4f} -> {report['gap_after']:.4f}: less than 40 % shrink"
    if not hidden:
        return ("null", "") if not named else ("fail", f"null file names {named}")
    lag = report["nominal"]["alignment"]["lag_samples"]
    if "sensor_delay" not in hidden and not -1.0 < lag < 1.0:
        return "fail", f"no delay hidden, but the channel timing reads a lag of {lag:.3g} samples"
    if set(named) == hidden and all(len(g) == 1 for g in groups):
        return "exact", ""
    if case.expect == "exact":
        return "fail", f"hidden {sorted(hidden)} and told apart by the file, named {named}, groups " \
                       f"{[sorted(g) for g in groups]}"
    if len(groups) == len(hidden) and _covers(groups, hidden):
        return "group", f"groups {[sorted(g) for g in groups]}"
    return "fail", f"hidden {sorted(hidden)}, named {named}, groups {[sorted(g) for g in groups]}"


def _covers(groups: list[set], hidden: set) -> bool:
    if not groups:
        return not hidden
    return any(_covers(groups[1:], hidden - {m}) for m in groups[0] if m in hidden)
