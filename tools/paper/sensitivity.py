"""`eha sensitivity`: the paper's parameter sensitivity analysis (section 5.1, Figures 6-8).
The EHA's A, q and ke are each swept over +-20 % of the initial ("before optimisation")
value, the others held, on Table 2's road; damping indicators (sigma_a, sigma_Fd) and
regeneration indicators (sigma_Preg, eta) are reported, one PNG per figure, and a JSON with
the curves and their shape: where the damping optimum falls and which way power moves.

All 3 x N sweep points are ONE batch through the executor."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.params import ParamSet
from tools.executor import Evaluation, Executor, require_converged

# (figure, key, section, field, label, what the paper reports: factor of the damping optimum,
# direction of regenerated power with the parameter)
SWEEPS = (
    ("fig06_piston_area", "A", "eha", "piston_area_m2", "piston area A", 1.2, "rises"),
    ("fig07_motor_displacement", "q", "eha", "motor_displacement_ml_per_rev", "motor displacement q", 0.8, "falls"),
    ("fig08_ke", "ke", "generator", "ke_v_min_per_rev", "back-EMF constant ke", 1.8, "rises"),
)
INDICATORS = ("sigma_a", "sigma_fd", "sigma_preg", "eta")


def trend(factors: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Direction of a curve: the sign of its least-squares slope, and whether it is monotonic."""
    slope = float(np.polyfit(factors, y, 1)[0])
    d = np.diff(y)
    return {"slope_per_unit_factor": slope, "direction": "rises" if slope > 0 else "falls",
            "monotonic": bool((d > 0).all() or (d < 0).all())}


def sweep(ex: Executor, base: ParamSet, ev: Evaluation, factors: np.ndarray,
          progress=lambda _m: None) -> dict[str, Any]:
    sets: list[ParamSet] = []
    for _fig, _key, section, field, _label, _opt, _dir in SWEEPS:
        v0 = getattr(getattr(base, section), field)
        sets += [base.with_values(**{section: {field: float(v0 * f)}}) for f in factors]
    progress(f"{len(sets)} simulations in one batch ({ev.road.describe()}, policy {ev.policy})")
    m = ex.evaluate(sets, ev, progress=progress)
    require_converged(m, [f"{key} x {f:.3g}" for _fig, key, *_ in SWEEPS for f in factors], ev.road.describe())
    n = len(factors)
    out: dict[str, Any] = {"factors": [float(f) for f in factors], "base": base.source, "base_hash": base.hash,
                           "policy": ev.policy, "road": ev.road.describe(), "sweeps": {}}
    for j, (fig, key, section, field, label, paper_opt, paper_dir) in enumerate(SWEEPS):
        sl = slice(j * n, (j + 1) * n)
        curves = {k: [float(v) for v in m[k][sl]] for k in INDICATORS}
        curves["eta"] = [100.0 * v for v in curves["eta"]]
        curves["xi"] = [float(v) for v in m["xi"][sl]]
        a = np.array(curves["sigma_a"])
        fd = np.array(curves["sigma_fd"])
        i_a, i_fd = int(np.argmin(a)), int(np.argmin(fd))
        power = trend(factors, np.array(curves["sigma_preg"]))
        out["sweeps"][key] = {
            "figure": fig, "field": f"[{section}].{field}", "label": label,
            "base_value": float(getattr(getattr(base, section), field)),
            "curves": curves,
            "damping_optimum_factor": {"sigma_a": float(factors[i_a]), "sigma_fd": float(factors[i_fd])},
            "damping_optimum_interior": {"sigma_a": 0 < i_a < n - 1, "sigma_fd": 0 < i_fd < n - 1},
            "power": power, "eta": trend(factors, np.array(curves["eta"])),
            "paper": {"damping_optimum_factor": paper_opt, "power": paper_dir,
                      "note": ("the paper's ke optimum (1.8x) lies outside its own +-20 % sweep"
                               if paper_opt > 1.2 else "")},
            "power_direction_matches_paper": power["direction"] == paper_dir,
        }
    return out


def write_figures(out_dir: Path, r: dict[str, Any]) -> list[str]:
    from tools.outputs.plots import sweep_panels

    written = []
    x = np.array(r["factors"])
    for s in r["sweeps"].values():
        c = s["curves"]
        path = out_dir / f"{s['figure']}.png"
        sweep_panels(path, x, xlabel=f"{s['label']} / initial value ({s['base_value']:.4g})",
                     title=f"Influence of {s['label']} ({r['policy']}, {r['road']})",
                     left=[("sigma_a (m/s^2)", np.array(c["sigma_a"])), ("sigma_Fd (N)", np.array(c["sigma_fd"]))],
                     right=[("sigma_Preg (W)", np.array(c["sigma_preg"])), ("eta (%)", np.array(c["eta"]))],
                     left_title="(a) damping performance", right_title="(b) energy regeneration")
        written.append(str(path))
    return written


def print_report(r: dict[str, Any], stream=sys.stdout) -> None:
    print(f"sensitivity around {r['base']} ({r['policy']}, {r['road']}), factors "
          f"{r['factors'][0]:g}..{r['factors'][-1]:g}", file=stream)
    for key, s in r["sweeps"].items():
        c = s["curves"]
        opt = s["damping_optimum_factor"]
        print(f"  {key:3s} ({s['figure']}): sigma_a {min(c['sigma_a']):.4g}..{max(c['sigma_a']):.4g} m/s^2, min at "
              f"{opt['sigma_a']:.2f}x; sigma_Fd min at {opt['sigma_fd']:.2f}x (paper "
              f"~{s['paper']['damping_optimum_factor']}x); "
              f"sigma_Preg {c['sigma_preg'][0]:.4g} -> {c['sigma_preg'][-1]:.4g} W ({s['power']['direction']}, paper "
              f"{s['paper']['power']})", file=stream)


