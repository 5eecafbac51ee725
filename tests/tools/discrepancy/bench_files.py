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
* sensor_delay: the force channel samples F(t - tau).

Measurement chain: force noise (Gaussian) then quantisation to the ADC step; displacement noise
2 um quantised to 1 um; current noise 10 mA quantised to 5 mA; velocity (when logged) with
0.5 mm/s noise.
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


def simulate(case: BenchCase) -> dict[str, np.ndarray]:
    """The case's channels at its sample rate."""
    rng = np.random.default_rng(case.seed)
    end = duration(case.segments)
    tf = np.arange(0.0, end + 0.05, FINE_DT)
    x, v, a = imposed_motion(tf, case.segments)
    w = piston_velocity(x, v, case.hidden.get("backlash", 0.0))
    force = (KS_N_PER_M * x + hydraulic_force(tf, w, case)
             + case.hidden.get("coulomb_friction", 0.0) * np.sign(v)
             + case.hidden.get("rotor_inertia", 0.0) * a
             + case.hidden.get("force_offset", 0.0))
    dt = 1.0 / case.sample_rate_hz
    ts = np.arange(0.0, end, dt)
    k = np.rint(ts / FINE_DT).astype(int)   # sample instants lie on the fine grid
    delay = case.hidden.get("sensor_delay", 0.0)
    f_s = np.interp(ts - delay, tf, force) if delay else force[k]
    f_s = np.round((f_s + rng.normal(0.0, case.noise_n, len(ts))) / case.lsb_n) * case.lsb_n
    x_s = np.round((x[k] + rng.normal(0.0, 2e-6, len(ts))) / 1e-6) * 1e-6
    out = {"time_s": ts, "displacement_m": x_s, "force_N": f_s}
    if case.velocity:
        out["velocity_m_s"] = v[k] + rng.normal(0.0, 5e-4, len(ts))
    if case.current:
        cur = current_of(w, case)[k] + rng.normal(0.0, 0.01, len(ts))
        out["current_A"] = np.round(cur / 0.005) * 0.005
    return out


def write_bench_file(case: BenchCase, path: Path) -> Path:
    ch = simulate(case)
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
#: the noise (the smaller one of each is about the smallest the 40 % gap shrink allows).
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
