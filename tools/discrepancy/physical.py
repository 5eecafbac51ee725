"""From a fit to physical parameters in rig units, and the force the plant's own code
(plant_sim.effects.rod_force_record) predicts with them (step 4)."""

from __future__ import annotations

import numpy as np

from plant_sim import effects as fx
from plant_sim.params import EffectsParams
from tools.discrepancy.model import Fit
from tools.discrepancy.record import Record


def physical(rec: Record, fit: Fit, without: str | None = None
             ) -> tuple[float, fx.DamperLaw, EffectsParams, float]:
    """(ks, damper law, EffectsParams, reflected mass) of a fit, ready for rod_force_record;
    `without` switches one named effect off at its fitted other values (its contribution)."""
    c, sh = fit.coef, fit.shapes
    on = [e for e in fit.effects if e != without]
    rect = "rectifier_drop" in fit.effects
    dead_band = sh.dead_band_m_s if "rectifier_drop" in on else 0.0
    if "oil_compressibility" in fit.effects:
        ct = c["c_total"]
        share = sh.inherent_share if rect else 1.0
        law = fx.DamperLaw(ct * share, ct * (1 - share), ct * sh.oil_quad_ratio, dead_band)
        k_oil = ct / sh.oil_tau_s if "oil_compressibility" in on else 0.0
    elif "leakage" in fit.effects:
        # the fitted law behind the bypass: c_total times the unit law of the fit (leak_law)
        ct = c["c_total"]
        share = sh.inherent_share if rect else 1.0
        law = fx.DamperLaw(ct * share, ct * (1 - share), ct * sh.leak_quad_ratio, dead_band)
        k_oil = 0.0
    elif rect:
        law = fx.DamperLaw(c["cs"], c["ce"], c["C2"], dead_band)
        k_oil = 0.0
    else:
        law = fx.DamperLaw(c["c"], 0.0, c["C2"])
        k_oil = 0.0
    p = rec.params
    drop_v = dead_band * fx.emf_per_velocity_v_s_per_m(p.eha, p.generator)
    eff = EffectsParams(coulomb_friction_n=c.get("friction_n", 0.0) if "coulomb_friction" in on else 0.0,
                        oil_compressibility_n_per_m=k_oil,
                        force_offset_n=c.get("offset_n", 0.0) if "force_offset" in on else 0.0,
                        backlash_m=sh.gap_m if "backlash" in on else 0.0,
                        rectifier_drop_v=drop_v,
                        sensor_delay_s=sh.delay_s if "sensor_delay" in on else 0.0)
    mass = c.get("mass_kg", 0.0) if "rotor_inertia" in on else 0.0
    return c["ks"], law, eff, mass


def leakage_of(fit: Fit) -> float:
    """L (m/s at 1 kN) from the fitted beta = L sqrt(c / 1 kN) and the fitted motor-path c."""
    c = fit.coef.get("c_total", 0.0)
    return fit.shapes.leak_m_s * float(np.sqrt(fx.LEAKAGE_REFERENCE_N / c)) if c > 0 else 0.0


def bench_effects(fit: Fit, without: str | None = None) -> fx.BenchEffects:
    """The force-test effects of a fit (plant_sim.effects.BenchEffects)."""
    on = [e for e in fit.effects if e != without]
    c = fit.coef
    return fx.BenchEffects(
        leakage_m_s_at_1kn=leakage_of(fit) if "leakage" in on else 0.0,
        progressive_spring_n_per_m3=c.get("k3", 0.0) if "progressive_spring" in on else 0.0,
        damping_drift_n_s_per_m_per_kj=c.get("drift", 0.0) if "damping_drift" in on else 0.0)


def plant_prediction(rec: Record, fit: Fit, without: str | None = None) -> np.ndarray:
    """The model's force through the plant's own code, plant_sim.effects.rod_force_record."""
    return predict_motion(fit, rec, rec.t, rec.x_smooth, rec.v, rec.a, without)


def predict_motion(fit: Fit, rec: Record, t: np.ndarray, x: np.ndarray, v: np.ndarray, a: np.ndarray,
                   without: str | None = None) -> np.ndarray:
    """The fitted model's force for any imposed motion (the next experiment's design uses it)."""
    ks, law, eff, mass = physical(rec, fit, without)
    return fx.rod_force_record(t, x, v, a, spring_n_per_m=ks, damper=law, effects=eff,
                               reflected_mass_kg=mass, bench=bench_effects(fit, without))


def effect_parameters(rec: Record, fit: Fit, name: str) -> dict[str, float]:
    ks, law, eff, mass = physical(rec, fit)
    p = rec.params
    if name == "coulomb_friction":
        return {"friction_n": eff.coulomb_friction_n}
    if name == "rotor_inertia":
        per_j = p.eha.shaft_ratio_rad_per_m ** 2 * p.eha.volumetric_efficiency / p.eha.mechanical_efficiency
        return {"reflected_mass_kg": mass, "rotor_inertia_kg_m2": mass / per_j}
    if name == "oil_compressibility":
        return {"series_stiffness_n_per_m": eff.oil_compressibility_n_per_m,
                "time_constant_s": fit.shapes.oil_tau_s}
    if name == "force_offset":
        return {"offset_n": eff.force_offset_n}
    if name == "backlash":
        return {"gap_m": eff.backlash_m}
    if name == "rectifier_drop":
        out = {"drop_v": eff.rectifier_drop_v, "dead_band_m_s": law.dead_band_m_s,
               "inherent_damping_n_s_per_m": law.c_inherent_n_s_per_m,
               "electrical_damping_n_s_per_m": law.c_electric_n_s_per_m}
        if rec.current is not None:
            col = fx.rectified_current(rec.v, law.dead_band_m_s, 1.0)
            g = float(col @ rec.current / max(col @ col, 1e-30))
            if g > 0:
                out["loop_resistance_ohm"] = fx.emf_per_velocity_v_s_per_m(p.eha, p.generator) / g
        return out
    if name == "sensor_delay":
        return {"delay_s": eff.sensor_delay_s}
    be = bench_effects(fit)
    if name == "leakage":
        w = fx.bypass_velocity(np.array([float(np.max(np.abs(rec.v)))]), law, be.leakage_m_s_at_1kn)
        vmax = float(np.max(np.abs(rec.v)))
        return {"leakage_m_s_at_1kn": be.leakage_m_s_at_1kn,
                "bypass_share_at_peak_velocity": float(1.0 - w[0] / vmax) if vmax > 0 else 0.0}
    if name == "progressive_spring":
        xmax = float(np.max(np.abs(rec.x)))
        return {"k3_n_per_m3": be.progressive_spring_n_per_m3,
                "stiffness_rise_at_peak_stroke_n_per_m": 3.0 * be.progressive_spring_n_per_m3 * xmax * xmax}
    if name == "damping_drift":
        u = fx.backlash_record(rec.x_smooth, rec.v, eff.backlash_m)
        energy = float(fx.dissipated_energy_record(rec.t, law.force(u), u)[-1])
        return {"drift_n_s_per_m_per_kj": be.damping_drift_n_s_per_m_per_kj, "energy_dissipated_kj": energy / 1000.0,
                "inherent_damping_drop_n_s_per_m": be.damping_drift_n_s_per_m_per_kj * energy / 1000.0}
    raise ValueError(name)
