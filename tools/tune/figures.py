"""What the tuning study shows (docs/tuning.md): the printed table of the three modes against the
passive code and the best passive code, and the picture engineers look at, the passive curve
over the digipot range and the regulator's designs and front on the same axes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tools.tune.study import MODES

LABELS = {"sigma_a_wk": "Wk sigma_a", "sigma_fd": "sigma_Fd", "harvested_energy_j": "harvested E"}


def _pct(c: dict[str, float]) -> str:
    return f"{c['mean']:+6.1f} % [{c['min']:+.1f}..{c['max']:+.1f}]"


def report_text(r: dict[str, Any]) -> str:
    cfg = r["config"]
    fkey = f"{cfg['front_speed_m_s']:g}"
    lines = [f"eha tune: class {cfg['road_class']} roads, seeds {', '.join(map(str, cfg['seeds']))}, "
             f"{cfg['duration_s']:g} s each, paired; passive = digipot code {cfg['passive_code']} "
             f"({cfg['passive_resistance_ohm']:.2f} ohm); {len(r['designs'])} designs at {fkey} m/s; "
             f"wall time {r['wall_time_s']:.0f} s"]
    for key, ref in r["references"].items():
        p, b = ref["passive"]["mean"], ref["best_passive"]["mean"]
        lines.append(f"  {key:>4} m/s  passive:      Wk sigma_a {p['sigma_a_wk']:.3f} m/s^2, "
                     f"sigma_Fd {p['sigma_fd']:.0f} N, harvested {p['harvested_energy_j']:.0f} J")
        lines.append(f"  {key:>4} m/s  best passive (code {ref['best_passive']['code']}): Wk sigma_a "
                     f"{b['sigma_a_wk']:.3f}, sigma_Fd {b['sigma_fd']:.0f} N, "
                     f"harvested {b['harvested_energy_j']:.0f} J")
    lines.append("change, mean [min..max over the seeds]:")
    for m in MODES:
        mo = r["modes"][m]
        w = mo["inputs"]
        lines.append(f"{m} (design {mo['design']}: q_acc {w['q_acc']:.3g}, q_deflection {w['q_deflection']:.3g}, "
                     f"q_tyre {w['q_tyre']:.3g}, r_force {w['r_force']:.3g}); goal "
                     f"{'met' if mo['goal_met'] else 'NOT met'} at {fkey} m/s: {mo['goal']}")
        if not mo["goal_met"]:
            miss = ", ".join(f"{k} by {v:.1f} pp" for k, v in mo["shortfall_pp"].items() if v > 0)
            lines.append(f"    nearest design misses {miss}")
        for key, ch in mo["change_pct"].items():
            for against in ("passive", "best_passive"):
                cells = "  ".join(f"{LABELS[f]} {_pct(ch[against][f])}" for f in LABELS)
                lines.append(f"    {key:>4} m/s vs {against:<12} {cells}")
    return "\n".join(lines)


def write_figure(r: dict[str, Any], path: str | Path) -> Path:
    """Per speed (columns): Wk sigma_a against sigma_Fd (top) and against harvested energy
    (bottom): the passive curve (line, codes marked), the passive code, the designs (dots), the
    front (ringed) and the three modes (labelled)."""
    from tools.outputs.plots import new_figure, save_png

    speeds = list(r["passive_curve"])
    fig, ax = new_figure(2, len(speeds), width_in=4.0 * len(speeds), height_in=3.4)
    colours = {"comfort": "tab:green", "balanced": "tab:red", "harvest": "tab:orange"}
    for col, key in enumerate(speeds):
        curve = r["passive_curve"][key]["mean"]
        ref = r["references"][key]
        ds = [d for d in r["designs"] if key in d["speeds"]]
        front = set(r["fronts"][key])
        for row, xk, xl in ((0, "sigma_fd", "sigma_Fd (N)"), (1, "harvested_energy_j", "harvested energy (J)")):
            a = ax[row][col]
            a.plot(curve[xk], curve["sigma_a_wk"], "-", color="tab:blue", lw=1.0,
                   label="passive, digipot 0..255 (batch)")
            codes = r["passive_curve"][key]["codes"]
            ohm = r["passive_curve"][key]["resistance_ohm"]
            for i in (0, len(codes) // 8, len(codes) // 2, len(codes) - 1):
                a.annotate(f"{ohm[i]:.1f} ohm", (curve[xk][i], curve["sigma_a_wk"][i]), fontsize=6, color="tab:blue")
            for role, mk, lab in (("passive", "s", "passive code (firmware)"),
                                  ("best_passive", "D", "best passive for Wk (firmware)")):
                m = ref[role]["mean"]
                a.plot([m[xk]], [m["sigma_a_wk"]], mk, color="tab:blue", mfc="white", ms=6, label=lab)
            xs = [d["speeds"][key]["mean"][xk] for d in ds]
            ys = [d["speeds"][key]["mean"]["sigma_a_wk"] for d in ds]
            a.plot(xs, ys, ".", color="grey", ms=5, label="LQG designs (firmware)")
            fx = [d["speeds"][key]["mean"][xk] for d in ds if d["id"] in front]
            fy = [d["speeds"][key]["mean"]["sigma_a_wk"] for d in ds if d["id"] in front]
            a.plot(fx, fy, "o", color="black", mfc="none", ms=7, label="front")
            for m in ("comfort", "balanced", "harvest"):
                d = r["designs"][r["modes"][m]["design"]]
                if key in d["speeds"]:
                    mm = d["speeds"][key]["mean"]
                    a.plot([mm[xk]], [mm["sigma_a_wk"]], "*", color=colours[m], ms=11, label=m)
            a.set_xlabel(xl)
            a.set_ylabel("Wk sigma_a (m/s^2)")
            a.grid(True, alpha=0.3)
            if row == 0:
                a.set_title(f"C road, {key} m/s")
            if row == 0 and col == 0:
                a.legend(fontsize=6, loc="best")
    return save_png(fig, path)
