"""The EHA force and the generator current: paper eq (5)-(22), in the two forms of
`params.eha.form`, written once for scalars (the plant process) and for arrays of shape (P,)
(the batch simulator). Only arithmetic and `abs` are used in the per-substep laws, so the
same function runs on Python floats (fast for one plant) and on numpy arrays (a batch).

Symbols (SI): G = 2 pi A / q (shaft rad per m of rod travel), omega = G eta_v v,
E = ke_si omega, Rt = r + R + R0 (r winding, R the digipot, R0 the regen circuit).

* "consistent" (docs/physics.md#item-2 to #item-5): electrical damping c_e(R) = G^2 ke_si kt eta_v /
  (eta_m Rt) (this is eq (15) x A with ke in SI), pipeline force C2 v|v| (erratum 3 (docs/physics.md#item-3)),
  current I = 60 ke eta_v A v / (q Rt) = ke_si omega / Rt (erratum 4 (docs/physics.md#item-4)), P_reg = I^2 R0,
  rotor inertia reflected to the rod as m_J = J G^2 eta_v / eta_m (erratum 5 (docs/physics.md#item-5)).
* "paper_literal": eq (17) and (19) as printed: the same c_lit(R) = c_e(R), the pipeline
  term C2 v^2 (no sign: it pushes the wrong way on rebound), the current of eq (19) with its
  extra pipeline term, and no rotor inertia.

Sign convention: `rod_force` is the force of the actuator on the sprung mass (+ up); the
unsprung mass gets its negative. v = x2' - x1' (> 0 extension).

Load path: `load` is 1.0 when the generator's output has somewhere to go (MOSFET A on, or the
"bypass" topology while the bank discharges) and 0.0 when it is open circuit (literal
topology with A off, or both gates off = the firmware's safe state): then I = 0 and only the
pipeline (and cs in the quarter car) damps the motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from eha_common.errors import SimulationDivergedError
from plant_sim import effects as fx
from plant_sim.params import ParamSet

# Beyond any physical motion of a quarter car (m, m/s): a state past this has diverged.
DIVERGENCE_BOUND = 1e3


# The simulated motion ran away (non-finite or beyond DIVERGENCE_BOUND): the parameter set
# cannot be simulated on this road. The paper_literal form does this at large rebound
# velocities: its C2 v^2 term pushes *with* the motion there (erratum 3 (docs/physics.md#item-3)). The old name stays
# importable for code that catches it.
SimulationDiverged = SimulationDivergedError


@dataclass(frozen=True)
class PlantCoefficients:
    """Every constant the per-substep laws need, pre-derived from one ParamSet (floats) or
    stacked from several (arrays of shape (P,)). Built once; the laws never touch ParamSet."""
    ms: float | np.ndarray
    mu: float | np.ndarray
    ks: float | np.ndarray
    cs: float | np.ndarray
    kt: float | np.ndarray
    reflected_mass: float | np.ndarray     # m_J, 0 in the paper-literal form
    # inverse of the mass matrix [[ms + mJ, -mJ], [-mJ, mu + mJ]] (rotor inertia couples both)
    inv_ss: float | np.ndarray
    inv_su: float | np.ndarray
    inv_uu: float | np.ndarray
    literal: float | np.ndarray            # 1.0 paper_literal, 0.0 consistent
    k_force: float | np.ndarray            # c_e(R) = k_force / Rt, N s/m * ohm
    k_current: float | np.ndarray          # I = k_current v / Rt, A ohm s/m
    k_emf: float | np.ndarray              # E = k_emf v, V s/m
    c2: float | np.ndarray                 # pipeline N s^2/m^2
    neg_c2: float | np.ndarray             # -c2 (saves a negation per force evaluation)
    c2_current: float | np.ndarray         # eq (19) extra current term, A s^2/m^2 (literal only)
    r_winding: float | np.ndarray
    r0: float | np.ndarray
    r_min: float | np.ndarray              # digipot code 0 (the wiper)
    r_max: float | np.ndarray              # digipot full scale + wiper
    r_passive: float | np.ndarray
    digipot_steps: float | np.ndarray      # taps - 1
    ce_min: float | np.ndarray             # c_e(R_max): the least electrical damping
    ce_max: float | np.ndarray             # c_e(R_min)
    # x2'' = acc_s_g g - acc_s_e e, x1'' = acc_u_g g - acc_u_e e with g = f_rod - ks d - cs v
    acc_s_g: float | np.ndarray
    acc_s_e: float | np.ndarray
    acc_u_g: float | np.ndarray
    acc_u_e: float | np.ndarray
    # extra effects (plant_sim.effects; EffectsParams, 0 = off)
    coulomb_n: float | np.ndarray          # seal friction
    force_offset_n: float | np.ndarray     # constant rod force (resisting + displacement)
    dead_band_m_s: float | np.ndarray      # rectifier drop / k_E: no current below this |v|
    # end stops (EndStopParams): contact below stop_bump_m (< 0) and above stop_rebound_m
    stop_bump_m: float | np.ndarray
    stop_rebound_m: float | np.ndarray
    stop_k1: float | np.ndarray
    stop_k3: float | np.ndarray
    form: str = "consistent"               # "consistent", "paper_literal" or "mixed" (a batch)
    # which effect terms any set has on (decided once, so the laws skip the others)
    has_friction: bool = False
    has_offset: bool = False
    has_dead_band: bool = False
    plain: bool = False                    # consistent form, no extra effect on

    @classmethod
    def from_params(cls, p: ParamSet) -> "PlantCoefficients":
        qc, e, g = p.quarter_car, p.eha, p.generator
        literal = e.form == "paper_literal"
        ratio = e.shaft_ratio_rad_per_m
        ke_si, kt = g.ke_si_v_s_per_rad, g.kt_n_m_per_a
        eta_v, eta_m = e.volumetric_efficiency, e.mechanical_efficiency
        m_j = 0.0 if literal else e.reflected_mass_kg
        ms, mu = qc.sprung_mass_kg, qc.unsprung_mass_kg
        det = ms * mu + m_j * (ms + mu)
        inv_ss, inv_su, inv_uu = (mu + m_j) / det, m_j / det, (ms + m_j) / det
        kt_tyre = qc.tyre_stiffness_n_per_m
        k_force = ratio ** 2 * ke_si * kt * eta_v / eta_m
        r, r0 = g.winding_resistance_ohm, g.regen_circuit_resistance_ohm
        r_min, r_max = g.digipot_resistance_ohm(0), g.digipot_resistance_ohm(g.digipot_taps - 1)
        d = e.pipe_diameter_m
        loss = e.pipe_friction_coefficient * e.pipe_length_m / d + e.local_loss_coefficient
        c2_current = (loss * 4.0 * e.oil_density_kg_m3 * e.displacement_m3_per_rev * eta_m
                      * e.piston_area_m2 ** 2 / (math.pi ** 3 * d ** 4 * kt)) if literal else 0.0
        return cls(
            ms=ms, mu=mu, ks=qc.spring_stiffness_n_per_m, cs=qc.inherent_damping_n_s_per_m,
            kt=kt_tyre, reflected_mass=m_j, inv_ss=inv_ss, inv_su=inv_su, inv_uu=inv_uu,
            literal=1.0 if literal else 0.0,
            k_force=k_force,
            k_current=ke_si * ratio * eta_v,
            k_emf=ke_si * ratio * eta_v,
            c2=e.pipeline_coefficient_n_s2_per_m2, neg_c2=-e.pipeline_coefficient_n_s2_per_m2,
            c2_current=c2_current,
            r_winding=r, r0=r0, r_min=r_min, r_max=r_max, r_passive=g.passive_resistance_ohm,
            digipot_steps=float(g.digipot_taps - 1),
            ce_min=k_force / (r + r_max + r0), ce_max=k_force / (r + r_min + r0),
            acc_s_g=inv_ss - inv_su, acc_s_e=inv_su * kt_tyre,
            acc_u_g=inv_su - inv_uu, acc_u_e=inv_uu * kt_tyre,
            coulomb_n=p.effects.coulomb_friction_n, force_offset_n=p.effects.force_offset_n,
            dead_band_m_s=fx.rectifier_dead_band_m_s(p.effects.rectifier_drop_v, e, g),
            stop_bump_m=-p.end_stops.bump_travel_m, stop_rebound_m=p.end_stops.rebound_travel_m,
            stop_k1=p.end_stops.linear_n_per_m, stop_k3=p.end_stops.cubic_n_per_m3,
            form=e.form, has_friction=p.effects.coulomb_friction_n != 0.0,
            has_offset=p.effects.force_offset_n != 0.0, has_dead_band=p.effects.rectifier_drop_v != 0.0,
            plain=(e.form == "consistent" and p.effects.coulomb_friction_n == 0.0 and p.effects.force_offset_n == 0.0
                   and p.effects.rectifier_drop_v == 0.0),
        )

    @classmethod
    def stack(cls, param_sets: Sequence[ParamSet]) -> "PlantCoefficients":
        """Arrays of shape (P,) for the batch simulator."""
        each = [cls.from_params(p) for p in param_sets]
        forms = {c.form for c in each}
        flags = ("has_friction", "has_offset", "has_dead_band")
        return cls(form=forms.pop() if len(forms) == 1 else "mixed",
                   **{f: any(getattr(c, f) for c in each) for f in flags},
                   plain=all(c.plain for c in each),
                   **{f.name: np.array([getattr(c, f.name) for c in each], dtype=float)
                      for f in fields(cls) if f.name not in ("form", "plain") and f.name not in flags})


def check_modelled_effects(p: ParamSet, error: type) -> None:
    """The batch simulator models seal friction, force offset, rectifier drop and rotor
    inertia. The stateful effects (oil column, backlash) and the sensor delay are modelled by
    the scalar plant (check_plant_effects) and by plant_sim.effects' record model, not by the
    batch: refuse a set that asks for them rather than ignore them."""
    eff = p.effects
    for name, value in (("oil_compressibility_n_per_m", eff.oil_compressibility_n_per_m),
                        ("backlash_m", eff.backlash_m), ("sensor_delay_s", eff.sensor_delay_s)):
        if value != 0.0:
            raise error(f"{p.source}: [effects].{name} = {value}: not modelled by the batch simulator "
                        f"(the scalar plant ScalarPlant models it); set it to 0")


def check_plant_effects(p: ParamSet, error: type) -> None:
    """The scalar plant models every effect; the oil column needs a damping law it can invert
    (plant_sim.effects.DamperLaw: strictly increasing), which the printed C2 v^2 term is not."""
    if p.effects.oil_compressibility_n_per_m != 0.0 and p.eha.form == "paper_literal":
        raise error(f"{p.source}: [effects].oil_compressibility_n_per_m = {p.effects.oil_compressibility_n_per_m}"
                    f" with eha.form = 'paper_literal': the series oil column needs the consistent form "
                    f"(the printed C2 v^2 is not an invertible damping law)")


def max_stable_step_s(co: PlantCoefficients) -> float:
    """Largest RK4 step that keeps the stiffest damping mode of the relative motion stable
    (real-axis limit 2.78, with margin 2.5): the smoothed seal friction acts near v = 0 like
    a viscous F_c / smoothing, far stiffer than any damper."""
    inv_mass = co.acc_s_g - co.acc_u_g            # relative acceleration per unit rod force
    c = co.cs + co.ce_max + (co.coulomb_n / fx.COULOMB_SMOOTHING_M_S if co.has_friction else 0.0)
    return float(np.min(2.5 / (np.asarray(c * inv_mass) + 1e-12)))


def electrical_damping(resistance_ohm, load, co: PlantCoefficients):
    """c_e(R) in N s/m (eq 15 x A, = c_lit of eq 17); 0 without a load path."""
    return load * co.k_force / (co.r_winding + resistance_ohm + co.r0)


def digipot_quantised(resistance_ohm, co: PlantCoefficients):
    """The digipot tap nearest to R (generator.digipot_resistance_ohm of the rounded code)."""
    span = co.r_max - co.r_min
    code = np.clip(np.round((resistance_ohm - co.r_min) / span * co.digipot_steps), 0.0, co.digipot_steps)
    return co.r_min + span * code / co.digipot_steps


def resistance_for_damping(c_e, co: PlantCoefficients):
    """Inverse of electrical_damping with a load path: the R that gives c_e (not clipped)."""
    return co.k_force / c_e - co.r_winding - co.r0


def pipeline_force(v, co: PlantCoefficients):
    """The pipeline loss on the sprung mass (eq 16-17): -C2 v|v| (consistent) or -C2 v^2 as
    printed (literal), v the velocity of the oil path (the piston's)."""
    if co.form == "consistent":
        return co.neg_c2 * v * abs(v)
    if co.form == "paper_literal":
        return co.neg_c2 * v * v
    return co.neg_c2 * v * (co.literal * v + (1.0 - co.literal) * abs(v))


def seal_force(v, co: PlantCoefficients):
    """Seal friction and force offset on the sprung mass at rod velocity v (plant_sim.effects;
    their rod-force sign resists the motion, so they enter negated); 0.0 when both are off."""
    f = 0.0
    if co.has_friction:
        f = f - fx.coulomb_friction_force(v, co.coulomb_n)
    if co.has_offset:
        f = f - fx.force_offset(v, co.force_offset_n)
    return f


def passive_rod_force(v, co: PlantCoefficients):
    """The part of the rod force R cannot change, on the sprung mass (+ up): pipeline_force
    plus the seal effects that are on (seal_force), all at the rod velocity v."""
    f = pipeline_force(v, co)
    if co.has_friction:
        f = f - fx.coulomb_friction_force(v, co.coulomb_n)
    if co.has_offset:
        f = f - fx.force_offset(v, co.force_offset_n)
    return f


def hydraulic_force(u, c_e, co: PlantCoefficients):
    """The force of the damping path (pipeline + generator loop) on the sprung mass when the
    oil path moves at u: rod_force without the seal effects. With backlash or an oil column
    u is the piston's velocity, not the rod's."""
    return pipeline_force(u, co) - c_e * electrical_velocity(u, co)


def electrical_velocity(v, co: PlantCoefficients):
    """The part of v that drives current: v itself, or with a rectifier drop the velocity
    beyond its dead band, sign(v) max(|v| - v_d, 0) (plant_sim.effects.rectified_current)."""
    if co.has_dead_band:
        return fx.rectified_current(v, co.dead_band_m_s, 1.0)
    return v


def rod_force(v, c_e, co: PlantCoefficients, *, passive=None, out=None):
    """Actuator force on the sprung mass (+ up) except the reflected rotor inertia, given the
    electrical damping c_e = electrical_damping(R, load). The one force law of the project:
    the plant, the batch simulator and the force -> R inversion of the ideal controllers all
    go through passive_rod_force / electrical_velocity / electrical_damping. `passive` is
    passive_rod_force(v) when the caller has it already (the batch's controller does); `out`
    (arrays only) is where to write the result."""
    if passive is None:
        if co.plain:
            # the same law written with one multiplication less (the batch evaluates it four
            # times per step): -C2 v|v| - c_e v
            if out is None:
                return v * (co.neg_c2 * abs(v) - c_e)
            return np.multiply(v, co.neg_c2 * abs(v) - c_e, out=out)
        passive = passive_rod_force(v, co)
    if out is None:
        return passive - c_e * electrical_velocity(v, co)
    return np.subtract(passive, c_e * electrical_velocity(v, co), out=out)


def generator_current(v, resistance_ohm, load, co: PlantCoefficients):
    """Loop current, A (signed with v). Consistent: ke_si omega / Rt (erratum 4 (docs/physics.md#item-4)), with a
    rectifier drop (E - drop) / Rt beyond the dead band. Literal: eq (19) with its pipeline
    term."""
    rt = co.r_winding + resistance_ohm + co.r0
    if co.form == "consistent":
        return load * co.k_current * electrical_velocity(v, co) / rt
    return load * (co.k_current * electrical_velocity(v, co) / rt + co.literal * co.c2_current * v * v)


def generator_emf(v, co: PlantCoefficients):
    """Induced EMF E = ke n (eq 14), signed with v, V. Open circuit or not, the rotor turns."""
    return co.k_emf * v
