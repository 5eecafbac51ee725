"""What the workflow writes and prints: the force-loop PNG beside the JSON and the report lines."""

from __future__ import annotations

from pathlib import Path

from eha_common.fileio import atomic_path
from tools.discrepancy.diagnostics import nrmse
from tools.discrepancy.record import Segment
from tools.discrepancy.workflow import Result


def write_loops_png(path: Path, res: Result) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = res.rec
    groups: dict[int, list[Segment]] = {}
    for s in rec.segments:
        groups.setdefault(s.group, []).append(s)
    keys = sorted(groups)[:6]
    fig, axes = plt.subplots(2, len(keys), figsize=(4.2 * len(keys), 7.5), squeeze=False)
    names = ", ".join(e["name"] for e in res.report["effects"]) or "none named"
    for j, g in enumerate(keys):
        s0, s1 = groups[g][0].start, groups[g][-1].stop
        sl = slice(s0, s1)
        for row, (key, label) in enumerate(((rec.x, "displacement (mm)"), (rec.v, "velocity (m/s)"))):
            ax = axes[row][j]
            k = key[sl] * (1e3 if row == 0 else 1.0)
            ax.plot(k, rec.f[sl], ".", ms=1.2, color="0.6", label="measured")
            ax.plot(k, res.pred_before[sl], "-", lw=0.8, color="tab:blue", label="nominal")
            ax.plot(k, res.pred_after[sl], "-", lw=0.8, color="tab:red", label=f"with {names}")
            ax.set_xlabel(label)
            ax.set_ylabel("force (N)")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{groups[g][0].frequency_hz:.2f} Hz, gap {nrmse(rec.f[sl], res.pred_before[sl]):.3f}"
                             f" -> {nrmse(rec.f[sl], res.pred_after[sl]):.3f}")
    axes[0][0].legend(loc="upper left", fontsize=7)
    fig.suptitle(f"{Path(rec.source).name}: force loops before / after ({names})")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def png_path_for(json_out: Path) -> Path:
    name = json_out.name[:-5] if json_out.name.endswith(".json") else json_out.name
    return json_out.with_name(name + ".loops.png")


def report_lines(res: Result, png: Path | None) -> list[str]:
    r = res.report
    n = r["nominal"]["parameters"]
    lines = [f"discrepancy analysis of {res.rec.source}: {res.rec.n} samples, {len(res.rec.segments)} segments",
             f"  nominal fit: ks {n['ks_n_per_m']:.6g} N/m, c {n['c_n_s_per_m']:.6g} N s/m, "
             f"C2 {n['c2_n_s2_per_m2']:.6g} N s^2/m^2",
             f"  nominal residual: RMS {r['nominal']['residual']['rms_n']:.3g} N, noise floor "
             f"{r['nominal']['residual']['noise_floor_n']:.3g} N, lag-1 autocorrelation "
             f"{r['nominal']['residual']['lag1_autocorrelation']:.2f}",
             "  segment  f (Hz)  ampl (mm)  gap before  gap after"]
    for s in r["segments"]:
        lines.append(f"  {s['index']:7d} {s['frequency_hz']:7.2f} {1e3 * s['amplitude_m']:10.1f} "
                     f"{s['gap_before']:11.4f} {s['gap_after']:10.4f}")
    if not r["effects"]:
        lines.append("  named effects: none (no candidate passes the held-out check: the nominal model suffices)")
    for e in r["effects"]:
        ps = ", ".join(f"{k} {v:.4g}" for k, v in e["parameters"].items())
        ev = e["evidence"]
        lines.append(f"  named effect: {e['name']} ({ps}); held-out error -{ev['held_out_rss_reduction']:.1%}, "
                     f"{ev['segments_improved']}/{ev['segments_total']} segments better, BIC drop {ev['bic_drop']:.0f}")
        for a in e.get("alternatives", []):
            ps = ", ".join(f"{k} {v:.4g}" for k, v in a["parameters"].items())
            lines.append(f"    cannot be told from: {a['name']} ({ps}); residual ratio {a['residual_ratio']:.4f}, "
                         f"extra held-out error {a['mean_held_out_excess_error']:+.3g} noise variances "
                         f"(tie limit {a['tie_limit']:.4f})")
    for c in r.get("candidates", []):
        if not c["resolvable"]:
            lines.append(f"  not named: {c['name']}: {c['reason']}")
    for n in r.get("notes", []):
        lines.append(f"  note ({n['kind']}): {n['text']}")
    nx = r.get("next_experiment")
    if nx and nx.get("possible"):
        lines.append(f"  next experiment to tell {' / '.join(nx['group'])} apart: {nx['frequency_hz']:.4g} Hz, "
                     f"{1e3 * nx['amplitude_m']:.3g} mm, {nx['cycles']} cycles ({nx['duration_s']:.3g} s), predicted "
                     f"forces differ by {nx['separation_rms_n']:.3g} N RMS ({nx['separation_over_noise']:.3g} x noise);"
                     f" --segments {nx['segments_flag']}")
    fu = r.get("follow_up")
    if fu and fu.get("ran"):
        lines.append(f"  follow-up on the {fu['source']}: {fu['samples']} samples appended; decided "
                     f"{', '.join(fu['decided']) or 'nothing'} ({'resolved' if fu['resolved'] else 'still ambiguous'})")
    elif fu:
        lines.append(f"  follow-up not run: {fu['reason']}")
    lines.append(f"  gap (NRMSE) before {r['gap_before']:.4f} -> after {r['gap_after']:.4f}")
    if png is not None:
        lines.append(f"  force loops before/after: {png}")
    return lines
