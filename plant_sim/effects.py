"""The extra physical effects beyond the paper's EHA model, as small composable terms.

One implementation serves two callers (docs/architecture.md):
* the plant (`plant_sim.plant`), which calls the per-step functions on Python floats once per
  RK4 substep, keeping any state (backlash position, oil-column force, delay line) itself;
* the discrepancy workflow (`tools.discrepancy`), which calls the same functions on numpy
  arrays of a whole force-test record, or the record helpers at the bottom of this module,
  which are loops over exactly those per-step functions.

Every per-step function works on scalars and on numpy arrays alike. Sizes come from
`plant_sim.params.EffectsParams` (0 = off); the rotor inertia's size is the reflected mass of
`EhaParams.rotor_inertia_kg_m2` (`EhaParams.reflected_mass_kg`).

Sign convention: a "rod force" is the force the EHA unit exerts against the imposed motion,
positive when it resists a positive displacement or velocity. This is the sign of the load
cell on the force-test rig (paper section 3.2: F = ks x + c v + C2 v|v|). The quarter-car plant
applies minus this force to the sprung mass (and plus to the unsprung one).

The effects and what their sizes mean on the rig:

* coulomb_friction (N), `coulomb_friction_force`: dry friction of the piston and rod seals,
  a force of constant size that flips with the direction of motion. The paper's section 3.3
  says it neglects exactly this. Real EHA seals: 20-150 N.
* rotor_inertia (reflected mass, kg), `inertia_force`: the motor and generator rotor must be
  spun up and down with the rod; through the shaft ratio 2 pi A / q its inertia J appears at
  the rod as m_J = J (2 pi A / q)^2 eta_v / eta_m (docs/physics.md#item-5; ~26 kg for J = 2e-5
  kg m^2 at Table 1). On a single-frequency sine it only lowers the apparent spring by
  m_J w^2; several frequencies separate it.
* oil_compressibility (series stiffness, N/m), `DamperLaw`, `oil_column_force_rate`: the oil
  column (bulk modulus beta, volume V, hoses) is a spring k = beta A^2 / V in series with the
  hydraulic damping path (a Maxwell element); the piston-side hydraulic force lags the rod
  motion by about g'(v) / k. beta = 1.5 GPa and V = 0.16 L give ~4e6 N/m; entrained air and
  soft hoses bring it down to 1e5-1e6 N/m. 0 means a rigid column.
* force_offset (N), `force_offset`: a constant force: load-cell zero error, gas preload of
  the accumulator, the weight of a fixture hung on the cell.
* backlash (m), `backlash_update`, `backlash_velocity`: total free play between the rod and
  the piston (clevis, rod-end bearing, worn pin). After each reversal the rod travels the gap
  before the damping path is driven again, so the damping force drops to zero for that
  travel. The spring is in parallel, outside the play. Real: 0.2-3 mm.
* rectifier_drop (V), `rectified_current`, `DamperLaw.dead_band_m_s`: the forward drop of the
  three-phase bridge (two diodes conduct: ~1.2-1.6 V for silicon, ~0.6 V Schottky). No current
  flows until the EMF exceeds it, so the electrical damping has a velocity dead band
  v_d = V_drop / k_E with k_E = ke_si (2 pi A / q) eta_v, and outside it the electrical force
  is short by c_e v_d.
* sensor_delay (s), `DelayLine`, `delay_record`: the force (and current) channel lags the
  displacement channel: anti-alias filter group delay, DAQ channel skew, a slow load-cell
  amplifier. 1-10 ms is typical of an unmatched filter.

Three more that a real EHA force test shows, sized by `BenchEffects` (the vibration-table
mode of the plant, plant_sim.bench, and the workflow; the road plant does not model them):

* leakage (m/s at 1 kN), `bypass_velocity`, `bypass_piston_velocity`: internal leakage across
  the piston or the motor's gear flanks, a bypass through a fixed clearance in parallel with
  the motor. The bypass flow grows with the square root of the pressure (an orifice), which
  the damping force measures: as a rod velocity, u_bypass = L sign(F) sqrt(|F| / 1 kN). The
  motor only sees what is left, w with w + u_bypass(g(w)) = u, so the damping is weakest at
  low velocity (there the bypass takes a large share of the flow) and F -> g(u) at high
  velocity. L is the bypass velocity at 1 kN of damping force: 0.01-0.1 m/s for a worn pump
  (a volumetric efficiency of 0.9 at 0.3 m/s leaks ~0.03 m/s).
* progressive_spring (N/m^3), `progressive_spring_force`: the gas spring of a through-rod
  EHA with an accumulator on each side stiffens with stroke (polytropic compression): F =
  ks x + k3 x^3, the quadratic terms of the two sides cancelling. k3 = 1e6 N/m^3 adds 27 N at
  30 mm, a stiffness rise of 3 k3 x^2 = 2.7e3 N/m there.
* damping_drift (N s/m per kJ), `drifted_inherent_damping`, `dissipated_energy_record`: the
  oil warms with the energy the damping path dissipates, its viscosity falls, and the
  inherent (viscous) damping cs falls with it, by `drift` N s/m for every kJ dissipated since
  the start of the test (the electrical damping does not drift). A 0.2 L oil volume heats by
  ~3 K per kJ; mineral oil loses 2-3 % of its viscosity per K, so 10-40 N s/m per kJ on cs =
  500 N s/m.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from plant_sim.params import EffectsParams, EhaParams, GeneratorParams

Num = TypeVar("Num", float, np.ndarray)

#: velocity (m/s) over which the Coulomb friction changes sign. Smooth so that the RK4 plant
#: stays well posed (near v = 0 it acts like a viscous c = F_c / 2e-4: with F_c = 80 N on the
#: 40 kg unsprung mass that is a 1e-4 s time constant, one 0.1 ms substep, inside RK4's
#: stability limit), yet sharp enough that a 1 kHz force test sees a step: at the rig's
#: ~1 m/s^2 reversal rate it is crossed in ~0.4 ms.
COULOMB_SMOOTHING_M_S = 2e-4

EFFECT_NAMES = ("coulomb_friction", "rotor_inertia", "oil_compressibility", "force_offset",
                "backlash", "rectifier_drop", "sensor_delay", "leakage", "progressive_spring", "damping_drift")

#: the force at which BenchEffects.leakage_m_s_at_1kn is stated
LEAKAGE_REFERENCE_N = 1000.0


@dataclass(frozen=True)
class BenchEffects:
    """Sizes of the force-test effects beyond EffectsParams (0 = off), see the module docstring."""
    leakage_m_s_at_1kn: float = 0.0
    progressive_spring_n_per_m3: float = 0.0
    damping_drift_n_s_per_m_per_kj: float = 0.0

    #: allowed range of each field (lo, hi), for the error messages
    RANGES = {"leakage_m_s_at_1kn": (0.0, 1.0), "progressive_spring_n_per_m3": (0.0, 1e9),
              "damping_drift_n_s_per_m_per_kj": (0.0, 1e4)}

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.RANGES.items():
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo <= val <= hi):
                raise ValueError(f"{name} = {val!r}: expected {lo:g}..{hi:g}")

    def active(self) -> list[str]:
        sizes = {"leakage": self.leakage_m_s_at_1kn, "progressive_spring": self.progressive_spring_n_per_m3,
                 "damping_drift": self.damping_drift_n_s_per_m_per_kj}
        return [name for name, size in sizes.items() if size != 0.0]


# --- machine constants used by more than one effect -------------------------------------------

def emf_per_velocity_v_s_per_m(eha: EhaParams, generator: GeneratorParams) -> float:
    """k_E: generator EMF per rod velocity, E = ke_si * omega, omega = (2 pi A / q) eta_v v."""
    return generator.ke_si_v_s_per_rad * eha.shaft_ratio_rad_per_m * eha.volumetric_efficiency


def force_per_current_n_per_a(eha: EhaParams, generator: GeneratorParams) -> float:
    """K_F: rod force per loop current, F = (2 pi A / q) kt I / eta_m (paper eq (11), (13))."""
    return eha.shaft_ratio_rad_per_m * generator.kt_n_m_per_a / eha.mechanical_efficiency


def rectifier_dead_band_m_s(drop_v: float, eha: EhaParams, generator: GeneratorParams) -> float:
    """Rod velocity below which the EMF does not overcome the rectifier drop."""
    return drop_v / emf_per_velocity_v_s_per_m(eha, generator)


# --- per-step terms (scalars or arrays) -------------------------------------------------------

def coulomb_friction_force(velocity_m_s: Num, friction_n: float,
                           smoothing_m_s: float = COULOMB_SMOOTHING_M_S) -> Num:
    """Seal friction: friction_n * tanh(v / smoothing). friction_n = 0 gives zeros."""
    if isinstance(velocity_m_s, np.ndarray):
        return friction_n * np.tanh(velocity_m_s / smoothing_m_s)
    return friction_n * math.tanh(velocity_m_s / smoothing_m_s)


def inertia_force(acceleration_m_s2: Num, reflected_mass_kg: float) -> Num:
    """Rotor inertia reflected to the rod: m_J * a (a = rod acceleration)."""
    return reflected_mass_kg * acceleration_m_s2


def force_offset(like: Num, offset_n: float) -> Num:
    """A constant force offset, shaped like `like` (a scalar or an array)."""
    return like * 0.0 + offset_n


def rectified_current(emf_v: Num, drop_v: float, loop_resistance_ohm: float) -> Num:
    """Loop current through a bridge rectifier with forward drop `drop_v`:
    sign(E) max(|E| - drop, 0) / R_loop. With drop_v = 0 this is E / R_loop (paper eq (12))."""
    if isinstance(emf_v, np.ndarray):
        return np.sign(emf_v) * np.maximum(np.abs(emf_v) - drop_v, 0.0) / loop_resistance_ohm
    return math.copysign(max(abs(emf_v) - drop_v, 0.0), emf_v) / loop_resistance_ohm


def backlash_update(position_m: Num, engaged_m: Num, gap_m: float) -> Num:
    """Play operator: the new position of the piston-side end of a linkage with total free
    play `gap_m`, given the rod position and the previous piston-side position."""
    half = 0.5 * gap_m
    if isinstance(position_m, np.ndarray) or isinstance(engaged_m, np.ndarray):
        return np.minimum(np.maximum(engaged_m, position_m - half), position_m + half)
    return min(max(engaged_m, position_m - half), position_m + half)


def backlash_velocity(velocity_m_s: Num, position_m: Num, engaged_m: Num, gap_m: float) -> Num:
    """Velocity that reaches the damping path: the rod velocity while the play is taken up in
    the direction of motion, zero while the rod crosses the gap. `engaged_m` is the value
    backlash_update returned for this position."""
    if gap_m == 0.0:
        return velocity_m_s * 1.0
    half = 0.5 * gap_m
    tol = 1e-9 * max(gap_m, 1e-6)
    d = position_m - engaged_m
    if isinstance(d, np.ndarray) or isinstance(velocity_m_s, np.ndarray):
        v = np.asarray(velocity_m_s, dtype=float)
        pushing = ((d >= half - tol) & (v > 0)) | ((d <= -half + tol) & (v < 0))
        return np.where(pushing, v, 0.0)
    pushing = (d >= half - tol and velocity_m_s > 0) or (d <= -half + tol and velocity_m_s < 0)
    return velocity_m_s if pushing else 0.0


@dataclass(frozen=True)
class DamperLaw:
    """Hydraulic force of the EHA damping path as a function of the piston velocity u:

        g(u) = c_inherent u + c_electric dz(u, dead_band) + c_quad u|u|

    dz is the rectifier dead band (dz(u, 0) = u), c_electric the generator loop's damping
    (paper eq (17) first term; depends on the load R), c_quad the pipeline term C2 (eq (17),
    with the sign of u, docs/physics.md#item-3). g is strictly increasing, so it has an inverse,
    which the oil column (a series spring) needs."""
    c_inherent_n_s_per_m: float
    c_electric_n_s_per_m: float
    c_quad_n_s2_per_m2: float
    dead_band_m_s: float = 0.0

    def force(self, u_m_s: Num) -> Num:
        dz = rectified_current(u_m_s, self.dead_band_m_s, 1.0)
        return (self.c_inherent_n_s_per_m * u_m_s + self.c_electric_n_s_per_m * dz
                + self.c_quad_n_s2_per_m2 * u_m_s * abs(u_m_s))

    def velocity(self, force_n: Num) -> Num:
        """The inverse of force(): the piston velocity that makes `force_n`."""
        a = self.c_quad_n_s2_per_m2
        c0 = self.c_inherent_n_s_per_m
        c1 = c0 + self.c_electric_n_s_per_m
        vd = self.dead_band_m_s
        f_band = c0 * vd + a * vd * vd
        if isinstance(force_n, np.ndarray):
            mag = np.abs(force_n)
            inside = _solve_quadratic_array(a, c0, mag)
            outside = _solve_quadratic_array(a, c1, mag + self.c_electric_n_s_per_m * vd)
            return np.sign(force_n) * np.where(mag <= f_band, inside, outside)
        mag = abs(force_n)
        if mag <= f_band:
            u = _solve_quadratic(a, c0, mag)
        else:
            u = _solve_quadratic(a, c1, mag + self.c_electric_n_s_per_m * vd)
        return math.copysign(u, force_n)


def _solve_quadratic(a: float, b: float, rhs: float) -> float:
    """The root u >= 0 of a u^2 + b u = rhs (rhs >= 0), stable for a -> 0 (this form never
    subtracts nearly equal numbers); 0 for rhs = 0. With a = 0 it is rhs / b, the same number
    where b^2 does not underflow, and right where it does."""
    if a == 0.0:
        return rhs / b if b > 0.0 else 0.0
    den = b + math.sqrt(b * b + 4.0 * a * rhs)
    return 2.0 * rhs / den if den > 0.0 else 0.0


def _solve_quadratic_array(a: float, b: float, rhs: np.ndarray) -> np.ndarray:
    if a == 0.0:
        return rhs / b if b > 0.0 else np.zeros_like(rhs)
    den = b + np.sqrt(b * b + 4.0 * a * rhs)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0.0, 2.0 * rhs / np.where(den > 0.0, den, 1.0), 0.0)


def oil_column_force_rate(column_force_n: Num, velocity_m_s: Num, stiffness_n_per_m: float,
                          damper: DamperLaw) -> Num:
    """d/dt of the force carried by the oil column (a spring k in series with the damping
    path): k (v_rod - u), u = damper.velocity(F). The plant integrates this as a state; with
    k = 0 (rigid) the caller uses damper.force(v) directly instead."""
    return stiffness_n_per_m * (velocity_m_s - damper.velocity(column_force_n))


def oil_column_step(force_n: float, piston_velocity_m_s: float, v_start_m_s: float, v_end_m_s: float,
                    h_s: float, stiffness_n_per_m: float, damper: DamperLaw) -> tuple[float, float]:
    """One trapezoidal step (A-stable for the stiff column) of the oil column, the scalar step
    the plant takes per substep: the column force and the piston velocity after h_s, given
    them before and the velocity driving the column (the rod's, or what backlash passes) at
    the step's start and end. The same formula as oil_column_record's inner loop (a test
    checks the two sample for sample): f1 = f + (k h / 2) (v_start - u + v_end - u1), f1 = g(u1)."""
    kh = 0.5 * stiffness_n_per_m * h_s
    rhs = force_n + kh * (v_start_m_s - piston_velocity_m_s + v_end_m_s)
    u1 = _solve_damper_plus_spring(rhs, damper.c_quad_n_s2_per_m2, damper.c_inherent_n_s_per_m,
                                   damper.c_electric_n_s_per_m, damper.dead_band_m_s, kh)
    return rhs - kh * u1, u1


def bypass_piston_velocity(force_n: Num, damper: "DamperLaw", leakage_m_s_at_1kn: float) -> Num:
    """The piston velocity that makes damping force `force_n` with a leaking path: what the
    motor passes (damper.velocity) plus the bypass L sign(F) sqrt(|F| / 1 kN). Explicit: the
    oil column's inverse of a leaking damping path."""
    w = damper.velocity(force_n)
    if leakage_m_s_at_1kn == 0.0:
        return w
    if isinstance(force_n, np.ndarray):
        return w + leakage_m_s_at_1kn * np.sign(force_n) * np.sqrt(np.abs(force_n) / LEAKAGE_REFERENCE_N)
    return w + math.copysign(leakage_m_s_at_1kn * math.sqrt(abs(force_n) / LEAKAGE_REFERENCE_N), force_n)


def bypass_velocity(piston_velocity_m_s: Num, damper: "DamperLaw", leakage_m_s_at_1kn: float) -> Num:
    """The velocity w the motor path sees when the piston moves at u and the bypass leaks:
    w + L sign(g(w)) sqrt(|g(w)| / 1 kN) = u, g = damper.force, the whole law (inherent and
    electrical damping, rectifier dead band, pipeline term). g is strictly increasing, so w has
    the sign of u and |w| <= |u|.

    Exact, in closed form: with s = L^2 / 1 kN, squaring (|u| - w)^2 = s g(w) gives on each
    piece of g (inside the dead band g = c0 w + C2 w^2, outside (c0 + ce) w + C2 w^2 - ce v_d)
    a quadratic A w^2 - B w + C = 0 whose physical root is 2 C / (B + sqrt(B^2 - 4 A C)) (the
    form that never subtracts nearly equal numbers, valid for either sign of A = 1 - s C2).
    The piece is the one the piston velocity falls in: inside while |u| <= v_d + L sqrt(g(v_d)
    / 1 kN). Scaling the law by k and L by 1 / sqrt(k) leaves w unchanged (s g is what counts),
    which the workflow relies on. The damping force is then damper.force(w)."""
    if leakage_m_s_at_1kn == 0.0:
        return piston_velocity_m_s * 1.0
    s = leakage_m_s_at_1kn * leakage_m_s_at_1kn / LEAKAGE_REFERENCE_N
    a = damper.c_quad_n_s2_per_m2
    c0 = damper.c_inherent_n_s_per_m
    ce = damper.c_electric_n_s_per_m
    c1 = c0 + ce
    vd = damper.dead_band_m_s
    band_edge = vd + leakage_m_s_at_1kn * math.sqrt(max(c0 * vd + a * vd * vd, 0.0) / LEAKAGE_REFERENCE_N)
    if isinstance(piston_velocity_m_s, np.ndarray):
        m = np.abs(piston_velocity_m_s)
        b_in = 2.0 * m + s * c0
        d_in = s * (4.0 * m * c0 + s * c0 * c0 + 4.0 * a * m * m)
        den_in = b_in + np.sqrt(np.maximum(d_in, 0.0))
        b_out = 2.0 * m + s * c1
        c_out = m * m + s * ce * vd
        d_out = b_out * b_out - 4.0 * (1.0 - s * a) * c_out
        den_out = b_out + np.sqrt(np.maximum(d_out, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            w_in = np.where(den_in > 0.0, m * (2.0 * m / np.where(den_in > 0.0, den_in, 1.0)), 0.0)
            w_out = np.where(den_out > 0.0, 2.0 * c_out / np.where(den_out > 0.0, den_out, 1.0), 0.0)
        # |w| <= |u| holds for the exact root; the clamp keeps it against the last bit of rounding
        return np.sign(piston_velocity_m_s) * np.minimum(np.where(m <= band_edge, w_in, w_out), m)
    m = abs(piston_velocity_m_s)
    if m <= band_edge:
        b = 2.0 * m + s * c0
        den = b + math.sqrt(max(s * (4.0 * m * c0 + s * c0 * c0 + 4.0 * a * m * m), 0.0))
        # 2 m^2 / den as m (2 m / den): no underflow of m^2, and exactly m where no force acts
        return math.copysign(min(m * (2.0 * m / den), m) if den > 0.0 else 0.0, piston_velocity_m_s)
    b = 2.0 * m + s * c1
    c = m * m + s * ce * vd
    num = 2.0 * c
    den = b + math.sqrt(max(b * b - 4.0 * (1.0 - s * a) * c, 0.0))
    # |w| <= |u| holds for the exact root; the clamp keeps it against the last bit of rounding
    return math.copysign(min(num / den, m) if den > 0.0 else 0.0, piston_velocity_m_s)


def progressive_spring_force(position_m: Num, k3_n_per_m3: float) -> Num:
    """The progressive part of the gas spring, k3 x^3 (stiffness ks + 3 k3 x^2 in all)."""
    return k3_n_per_m3 * position_m * position_m * position_m


def drifted_inherent_damping(c_inherent_n_s_per_m: float, energy_j: float, drift_n_s_per_m_per_kj: float) -> float:
    """The inherent damping after `energy_j` has been dissipated in the oil (never below 0)."""
    return max(c_inherent_n_s_per_m - drift_n_s_per_m_per_kj * energy_j / 1000.0, 0.0)


def dissipated_energy_record(time_s: np.ndarray, damping_force_n: np.ndarray, velocity_m_s: np.ndarray) -> np.ndarray:
    """Energy (J) dissipated in the damping path since the record's start: the running
    trapezoidal integral of the damping power F u (>= 0 for a passive path)."""
    p = np.asarray(damping_force_n, dtype=float) * np.asarray(velocity_m_s, dtype=float)
    out = np.zeros_like(p)
    if len(p) > 1:
        out[1:] = np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(np.asarray(time_s, dtype=float)))
    return out


class SampleDelay:
    """A delay of exactly `n_samples` samples for a tuple of channels (the plant's sensor
    path at its control period): push the newest values, get those of n_samples ago; before
    the line has filled it returns `initial`."""

    def __init__(self, n_samples: int, initial: tuple) -> None:
        if n_samples < 0:
            raise ValueError(f"SampleDelay needs n_samples >= 0, got {n_samples}")
        self._line = collections.deque([tuple(initial)] * n_samples)

    def push(self, values: tuple) -> tuple:
        if not self._line:
            return tuple(values)
        self._line.append(tuple(values))
        return self._line.popleft()


class DelayLine:
    """A fixed transport delay for one scalar channel sampled every dt_s (the plant's sensor
    path). Values between samples are interpolated linearly; before the line has filled it
    returns the first value pushed."""

    def __init__(self, delay_s: float, dt_s: float) -> None:
        if delay_s < 0 or dt_s <= 0:
            raise ValueError(f"DelayLine needs delay_s >= 0 and dt_s > 0, got {delay_s}, {dt_s}")
        self._steps = delay_s / dt_s
        self._n = int(math.floor(self._steps))
        self._frac = self._steps - self._n
        self._buf = [0.0] * (self._n + 2)
        self._count = 0
        self._head = 0

    def push(self, value: float) -> float:
        """Store this sample, return the value `delay_s` ago."""
        size = len(self._buf)
        if self._count == 0:
            self._buf = [float(value)] * size
        self._head = (self._head + 1) % size
        self._buf[self._head] = float(value)
        self._count += 1
        newer = self._buf[(self._head - self._n) % size]
        older = self._buf[(self._head - self._n - 1) % size]
        return newer + self._frac * (older - newer)


# --- record helpers for the workflow (loops over the per-step terms) -------------------------

def delay_record(time_s: np.ndarray, values: np.ndarray, delay_s: float) -> np.ndarray:
    """values(t - delay) on the same time base (linear interpolation; the first value is held
    before the start), i.e. what a channel `delay_s` late would have recorded."""
    if delay_s == 0.0:
        return np.array(values, dtype=float)
    return np.interp(time_s - delay_s, time_s, values)


def backlash_record(position_m: np.ndarray, velocity_m_s: np.ndarray, gap_m: float) -> np.ndarray:
    """Velocity reaching the damping path over a record, starting with the play centred.
    The loop is backlash_update's scalar formula written out (a Python call per sample would
    dominate the workflow's run time); tests check the two agree sample for sample."""
    if gap_m == 0.0:
        return np.array(velocity_m_s, dtype=float)
    half = 0.5 * gap_m
    x = np.asarray(position_m, dtype=float)
    xl = x.tolist()
    engaged = [0.0] * len(xl)
    e = xl[0]
    for i, xi in enumerate(xl):
        lo = xi - half
        if e < lo:
            e = lo
        hi = xi + half
        if e > hi:
            e = hi
        engaged[i] = e
    return backlash_velocity(np.asarray(velocity_m_s, dtype=float), x, np.array(engaged), gap_m)


def oil_column_record(time_s: np.ndarray, velocity_m_s: np.ndarray, stiffness_n_per_m: float,
                      damper: DamperLaw, substeps: int | None = None) -> np.ndarray:
    """Force through the oil column over a record (trapezoidal rule, A-stable for the stiff
    column, on `substeps` steps per sample with the velocity interpolated linearly; by default
    enough steps that each is at most half of the column's time constant c / k); starts
    in equilibrium with the first velocity sample. Scaling the damper law and k by the same
    factor scales the result by it (the workflow relies on this)."""
    v = np.asarray(velocity_m_s, dtype=float)
    if stiffness_n_per_m == 0.0:
        return damper.force(v)
    if substeps is None:
        c_lin = damper.c_inherent_n_s_per_m + damper.c_electric_n_s_per_m
        tau = c_lin / stiffness_n_per_m if c_lin > 0 else 0.0
        dt_max = float(np.max(np.diff(time_s))) if len(time_s) > 1 else 0.0
        substeps = 1 if tau <= 0 else max(1, min(32, int(math.ceil(2.0 * dt_max / tau))))
    t = np.asarray(time_s, dtype=float).tolist()
    vl = v.tolist()
    k = stiffness_n_per_m
    a = damper.c_quad_n_s2_per_m2
    c0 = damper.c_inherent_n_s_per_m
    ce = damper.c_electric_n_s_per_m
    vd = damper.dead_band_m_s
    out = [0.0] * len(vl)
    f = float(damper.force(vl[0]))
    u = vl[0]
    out[0] = f
    sqrt = math.sqrt
    four_a = 4.0 * a
    for i in range(1, len(vl)):
        h = (t[i] - t[i - 1]) / substeps
        kh = 0.5 * k * h
        b_in = c0 + kh
        b_out = b_in + ce
        f_band = b_in * vd + a * vd * vd
        v0 = vl[i - 1]
        dv = (vl[i] - v0) / substeps
        for j in range(substeps):
            va = v0 + j * dv
            # trapezoid: f1 = f + kh (va - u + vb - u1) with f1 = g(u1), i.e. g(u1) + kh u1 =
            # rhs, monotone in u1: DamperLaw.velocity's closed form with c0 + kh for c0
            rhs = f + kh * (va - u + va + dv)
            mag = rhs if rhs >= 0.0 else -rhs
            if mag <= f_band:
                den = b_in + sqrt(b_in * b_in + four_a * mag)
                u1 = 2.0 * mag / den if den > 0.0 else 0.0
            else:
                m2 = mag + ce * vd
                den = b_out + sqrt(b_out * b_out + four_a * m2)
                u1 = 2.0 * m2 / den if den > 0.0 else 0.0
            if rhs < 0.0:
                u1 = -u1
            f = rhs - kh * u1
            u = u1
        out[i] = f
    return np.array(out)


def _solve_damper_plus_spring(rhs: float, a: float, c0: float, ce: float, vd: float, kh: float) -> float:
    """The u with g(u) + kh u = rhs for the DamperLaw g(c0, ce, a, vd): the implicit step of
    the oil column (oil_column_step; oil_column_record writes the same formula out inline)."""
    mag = abs(rhs)
    b_in = c0 + kh
    f_band = b_in * vd + a * vd * vd
    if mag <= f_band:
        u = _solve_quadratic(a, b_in, mag)
    else:
        u = _solve_quadratic(a, b_in + ce, mag + ce * vd)
    return math.copysign(u, rhs)


def active(effects: EffectsParams) -> list[str]:
    """Names of the effects of a parameter set that are switched on (size != 0)."""
    sizes = {"coulomb_friction": effects.coulomb_friction_n,
             "oil_compressibility": effects.oil_compressibility_n_per_m,
             "force_offset": effects.force_offset_n,
             "backlash": effects.backlash_m,
             "rectifier_drop": effects.rectifier_drop_v,
             "sensor_delay": effects.sensor_delay_s}
    return [name for name, size in sizes.items() if size != 0.0]


def rod_force_record(time_s: np.ndarray, position_m: np.ndarray, velocity_m_s: np.ndarray,
                     acceleration_m_s2: np.ndarray, *, spring_n_per_m: float, damper: DamperLaw,
                     effects: EffectsParams, reflected_mass_kg: float = 0.0,
                     friction_smoothing_m_s: float = COULOMB_SMOOTHING_M_S,
                     bench: BenchEffects | None = None) -> np.ndarray:
    """The load-cell force of a displacement-controlled force test with every effect of
    `effects` composed in the order the hardware has them:

        rod x, v --backlash--> damping-path velocity --oil column (series k)--> hydraulic force
        + spring ks x + seal friction(v) + reflected rotor mass * a + offset
        --sensor delay--> recorded force

    The rectifier drop enters through `damper.dead_band_m_s` (see rectifier_dead_band_m_s).
    The rotor mass is driven by the rod acceleration: exact on its own, a first-order
    approximation when combined with backlash or a soft oil column.

    The BenchEffects: the leakage sits between the piston and the damping law (bypass_velocity;
    with a soft oil column too, the column is not composed with a leak here: ValueError), the
    progressive spring beside ks, and the damping drift lowers the inherent damping by the
    energy the path has dissipated so far (to first order: the energy of the undrifted path)."""
    bench = bench or BenchEffects()
    u = backlash_record(position_m, velocity_m_s, effects.backlash_m)
    if bench.leakage_m_s_at_1kn and effects.oil_compressibility_n_per_m > 0.0:
        raise ValueError("rod_force_record: a leaking path behind a soft oil column is not composed")
    if effects.oil_compressibility_n_per_m > 0.0:
        hydraulic = oil_column_record(time_s, u, effects.oil_compressibility_n_per_m, damper)
        w = u
    else:
        w = bypass_velocity(u, damper, bench.leakage_m_s_at_1kn)
        hydraulic = damper.force(w)
    if bench.damping_drift_n_s_per_m_per_kj:
        energy = dissipated_energy_record(time_s, hydraulic, u)
        drop = np.minimum(bench.damping_drift_n_s_per_m_per_kj * energy / 1000.0, damper.c_inherent_n_s_per_m)
        hydraulic = hydraulic - drop * w
    x_arr = np.asarray(position_m, dtype=float)
    force = (spring_n_per_m * x_arr + progressive_spring_force(x_arr, bench.progressive_spring_n_per_m3) + hydraulic
             + coulomb_friction_force(np.asarray(velocity_m_s, dtype=float), effects.coulomb_friction_n,
                                      friction_smoothing_m_s)
             + inertia_force(np.asarray(acceleration_m_s2, dtype=float), reflected_mass_kg)
             + effects.force_offset_n)
    return delay_record(time_s, force, effects.sensor_delay_s)
