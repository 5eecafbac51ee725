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


def plant_prediction(rec: Record, fit: Fit, without: str | None = None) -> np.ndarray:
    """The model's force through the plant's own code, plant_sim.effects.rod_force_record."""
    ks, law, eff, mass = physical(rec, fit, without)
    return fx.rod_force_record(rec.t, rec.x, rec.v, rec.a, spring_n_per_m=ks, damper=law,
                               effects=eff, reflected_mass_kg=mass)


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
    raise ValueError(name)
