"""The drive modes against the passive code on paired roads: the figures behind `eha demo`'s
table (docs/workflows.md#the-demo) and the line of what the modes trade, computed from them.

Each setting (the passive code, the best passive setting, each drive mode) runs on the same
road seeds; a change is paired: per seed against the passive run of the same road, then its
mean and spread (min..max) over the seeds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from eha_common.errors import InputError
from plant_sim.eha import PlantCoefficients

# the figures of the paired change against the passive code (keys of the demo's figures)
CHANGE_ROWS = (("sigma_a_wk_m_s2", "Wk sigma_a"), ("sigma_a_7_15hz_m_s2", "sigma_a 7-15 Hz"),
               ("sigma_fd_n", "sigma_Fd"), ("harvested_energy_j", "harvested energy"),
               ("eta_actual_damper_pct", "real efficiency"))
TUNE_DATA = Path(__file__).resolve().parents[1] / "data" / "tune.json"


def best_passive_code(speed_m_s: float, path: Path = TUNE_DATA) -> int:
    """The digipot code the tuning study's passive curve finds best for Wk comfort at this speed
    (tools/data/tune.json, `make tune`)."""
    import json

    try:
        refs = json.loads(path.read_text(encoding="utf-8"))["references"]
        return int(refs[f"{speed_m_s:g}"]["best_passive"]["code"])
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: no best passive code at {speed_m_s:g} m/s ({exc}); run `make tune`") from None


def damping_ratio(co: PlantCoefficients, resistance_ohm: float) -> float:
    """The body mode's linear damping ratio with a fixed resistor: (c_s + c_e(R)) / (2 sqrt(k_s m_s)),
    c_e(R) = k_force / (R_winding + R0 + R); the pipeline's C2 v|v| and the rotor inertia left out."""
    ce = float(co.k_force) / (float(co.r_winding) + float(co.r0) + resistance_ohm)
    return (float(co.cs) + ce) / (2.0 * math.sqrt(float(co.ks) * float(co.ms)))


def _stats(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def paired_changes(per_seed: dict[str, list[dict]], against: str = "passive") -> dict:
    """Per setting and figure: the change against `against` on each seed's road (%), and its
    mean, min and max over the seeds."""
    out: dict = {}
    for setting, figs in per_seed.items():
        if setting == against:
            continue
        out[setting] = {}
        for key, _ in CHANGE_ROWS:
            ch = [100.0 * (f[key] - r[key]) / abs(r[key]) for f, r in zip(figs, per_seed[against]) if r[key]]
            if ch:
                out[setting][key] = {**_stats(ch), "per_seed": ch}
    return out


def mean_figures(figs: list[dict]) -> dict:
    """The mean over seeds of every number in the figures (the first seed's MOSFET switches)."""
    out = {}
    for key, v in figs[0].items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and all(f.get(key) is not None for f in figs):
            out[key] = float(np.mean([f[key] for f in figs]))
        else:
            out[key] = v
    return out


def trade_line(changes: dict, same_as_balanced: set[str]) -> str:
    """What the modes trade, from the paired changes: the mode with the lowest Wk sigma_a against
    the one with the most harvested energy, and which modes run the same gains."""
    modes = [m for m in ("comfort", "balanced", "harvest") if m in changes]
    if not modes:
        return "modes: none run"
    wk = {m: changes[m]["sigma_a_wk_m_s2"]["mean"] for m in modes}
    en = {m: changes[m]["harvested_energy_j"]["mean"] for m in modes}
    fd = {m: changes[m]["sigma_fd_n"]["mean"] for m in modes}
    calm = min(modes, key=lambda m: (wk[m], m != "comfort"))
    rich = max(modes, key=lambda m: (en[m], m == "harvest"))
    if calm == rich:
        text = (f"modes: {calm} is both the most comfortable (Wk sigma_a {wk[calm]:+.1f} %) and the best harvester "
                f"({en[calm]:+.1f} % energy) against passive: the modes trade nothing here")
    else:
        text = (f"modes trade comfort for harvest: {rich} harvests {en[rich] - en[calm]:+.1f} points more energy "
                f"than {calm} ({en[rich]:+.1f} % against {en[calm]:+.1f} % over passive) for "
                f"{wk[rich] - wk[calm]:+.1f} points of Wk sigma_a ({wk[rich]:+.1f} % against {wk[calm]:+.1f} %) "
                f"and {fd[rich] - fd[calm]:+.1f} points of sigma_Fd")
    if same_as_balanced:
        text += f"; {', '.join(sorted(same_as_balanced))} runs the same gains as balanced"
    return text


