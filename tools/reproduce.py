"""`eha reproduce --json OUT`: the paper's Table 2 (C road, 20 m/s, 10 s, before and after the
optimisation) and its 2 Hz / 30 mm bench test, simulated and set side by side with the
paper's values and our relative differences, for the paper's literal switching rule (the
headline) and for our corrected policies; plus PNG analogues of Figures 9-11 and 13-14.

JSON layout (kept stable): {"table2": {"before": {...}, "after": {...}, "change_pct": {"sigma_a",
"sigma_fd", "sigma_preg", "eta"}}, "bench": {"before", "after", "change_pct"}} for the
headline policy, and beside them "paper", "comparison" (differences, targets met), "policies"
(the same blocks for every policy) and the parameter sets used.

eta is reported in percent here, as the paper prints it (simulate_batch gives the ratio)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.fileio import write_json_atomic
from plant_sim.params import ParamSet, load_params
from tools.executor import (POLICIES, Evaluation, Executor, RoadSpec, add_executor_arguments,
                            check_executor_args, executor_from_args)

KEYS = ("sigma_a", "sigma_fd", "sigma_preg", "eta")
BENCH_KEYS = ("sigma_a", "sigma_preg")  # the bench test measured only these (section 5.4)
UNITS = {"sigma_a": "m/s^2", "sigma_fd": "N", "sigma_preg": "W", "eta": "%"}

# Paper, Table 2 (eta in percent) and section 5.4 (bench test, changes only).
PAPER_TABLE2 = {
    "before": {"sigma_a": 2.1585, "sigma_fd": 802.7, "sigma_preg": 59.82, "eta": 18.68},
    "after": {"sigma_a": 1.7571, "sigma_fd": 701.5, "sigma_preg": 89.53, "eta": 27.26},
    "change_pct": {"sigma_a": -18.60, "sigma_fd": -12.61, "sigma_preg": 49.67, "eta": 45.93},
}
PAPER_BENCH = {"change_pct": {"sigma_a": -22.23, "sigma_preg": 40.51}}

# paper-notes section 4: the reproduction targets.
ABS_TOLERANCE_PCT = 25.0
CHANGE_TOLERANCE_PCT = 30.0

HEADLINE_POLICY = "paper_rule_literal"


def table2_road(duration_s: float = 10.0, dt_s: float = 1e-3, seed: int = 1) -> RoadSpec:
    return RoadSpec(kind="iso8608", duration_s=duration_s, dt_s=dt_s, road_class="C", speed_m_s=20.0, seed=seed)


def bench_road(duration_s: float = 10.0, dt_s: float = 1e-3) -> RoadSpec:
    return RoadSpec(kind="sine", duration_s=duration_s, dt_s=dt_s, amplitude_m=0.03, frequency_hz=2.0)


def _row(m: dict[str, np.ndarray], i: int) -> dict[str, float]:
    row = {k: float(m[k][i]) for k in KEYS}
    row["eta"] *= 100.0
    return row


def change_pct(before: dict[str, float], after: dict[str, float], keys=KEYS) -> dict[str, float]:
    return {k: 100.0 * (after[k] / before[k] - 1.0) if before[k] != 0 else float("nan") for k in keys}


def simulate_pair(ex: Executor, before: ParamSet, after: ParamSet, road: RoadSpec, policy: str,
                  keep_series: bool = False) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Before and after in ONE batch on one road: their block, and the raw arrays."""
    m = ex.evaluate([before, after], Evaluation(road=road, policy=policy, dt_s=road.dt_s, keep_series=keep_series))
    b, a = _row(m, 0), _row(m, 1)
    block = {"before": b, "after": a, "change_pct": change_pct(b, a)}
    return block, m


def compare(table2: dict[str, Any], bench: dict[str, Any]) -> dict[str, Any]:
    """Our numbers against the paper's: relative differences, signs, and the section 4 targets."""
    abs_diff = {when: {k: 100.0 * (table2[when][k] / PAPER_TABLE2[when][k] - 1.0) for k in KEYS}
                for when in ("before", "after")}
    ch = {k: 100.0 * (table2["change_pct"][k] / PAPER_TABLE2["change_pct"][k] - 1.0) for k in KEYS}
    sign = {k: bool(np.sign(table2["change_pct"][k]) == np.sign(PAPER_TABLE2["change_pct"][k])) for k in KEYS}
    bch = {k: 100.0 * (bench["change_pct"][k] / PAPER_BENCH["change_pct"][k] - 1.0) for k in BENCH_KEYS}
    bsign = {k: bool(np.sign(bench["change_pct"][k]) == np.sign(PAPER_BENCH["change_pct"][k])) for k in BENCH_KEYS}
    met = {
        "table2_signs": all(sign.values()),
        "table2_changes_within_30pct": all(sign[k] and abs(ch[k]) <= CHANGE_TOLERANCE_PCT for k in KEYS),
        "table2_absolute_within_25pct": all(abs(abs_diff[w][k]) <= ABS_TOLERANCE_PCT
                                            for w in abs_diff for k in KEYS),
        "bench_signs": all(bsign.values()),
        "bench_changes_within_30pct": all(bsign[k] and abs(bch[k]) <= CHANGE_TOLERANCE_PCT for k in BENCH_KEYS),
    }
    return {"table2_absolute_diff_pct": abs_diff, "table2_change_vs_paper_pct": ch, "table2_sign_match": sign,
            "bench_change_vs_paper_pct": bch, "bench_sign_match": bsign, "targets_met": met,
            "tolerances_pct": {"absolute": ABS_TOLERANCE_PCT, "change": CHANGE_TOLERANCE_PCT}}


def reproduce(ex: Executor, before: ParamSet, after: ParamSet, *, policies=POLICIES,
              t2_road: RoadSpec | None = None, b_road: RoadSpec | None = None,
              plots_dir: Path | None = None, progress=lambda _m: None) -> dict[str, Any]:
    t2_road = t2_road or table2_road()
    b_road = b_road or bench_road()
    if HEADLINE_POLICY not in policies:
        policies = (HEADLINE_POLICY, *policies)
    per_policy: dict[str, Any] = {}
    series: dict[str, dict[str, np.ndarray]] = {}
    for policy in policies:
        keep = plots_dir is not None and policy == HEADLINE_POLICY
        progress(f"policy {policy}: Table 2 road")
        t2, t2_m = simulate_pair(ex, before, after, t2_road, policy, keep)
        progress(f"policy {policy}: bench sine")
        bench, b_m = simulate_pair(ex, before, after, b_road, policy, keep)
        per_policy[policy] = {"table2": t2, "bench": bench, "comparison": compare(t2, bench)}
        if keep:
            series = {"table2": t2_m, "bench": b_m}
    head = per_policy[HEADLINE_POLICY]
    report: dict[str, Any] = {
        "table2": head["table2"],
        "bench": head["bench"],
        "headline_policy": HEADLINE_POLICY,
        "paper": {"table2": PAPER_TABLE2, "bench": PAPER_BENCH},
        "comparison": head["comparison"],
        "policies": per_policy,
        "params": {"before": {"source": before.source, "hash": before.hash},
                   "after": {"source": after.source, "hash": after.hash}},
        "roads": {"table2": t2_road.describe(), "bench": b_road.describe()},
        "units": UNITS,
    }
    if plots_dir is not None:
        report["figures"] = write_figures(plots_dir, series, t2_road, b_road)
    return report


def _series(m: dict[str, np.ndarray], *names: str) -> np.ndarray:
    for n in names:
        if f"series.{n}" in m:
            return m[f"series.{n}"]
    raise KeyError(f"simulate_batch series has none of {names}; it has "
                   f"{sorted(k[7:] for k in m if k.startswith('series.'))}")


def write_figures(out: Path, series: dict[str, dict[str, np.ndarray]], t2_road: RoadSpec,
                  b_road: RoadSpec) -> list[str]:
    from tools.plots import before_after_series

    written = []
    specs = [
        ("table2", "fig09_sprung_acceleration.png", ("sprung_acc_m_s2",), "Figure 9 analogue: sprung mass acceleration",
         "x2'' (m/s^2)", "m/s^2"),
        ("table2", "fig10_tyre_dynamic_load.png", ("tyre_dynamic_force_n",), "Figure 10 analogue: tyre dynamic load",
         "kt (x1 - z) (N)", "N"),
        ("table2", "fig11_regen_power.png", ("regen_power_w",), "Figure 11 analogue: regenerated power",
         "P_reg (W)", "W"),
        ("bench", "fig13_bench_sprung_acceleration.png", ("sprung_acc_m_s2",),
         "Figure 13 analogue: bench 2 Hz / 30 mm, sprung mass acceleration", "x2'' (m/s^2)", "m/s^2"),
        ("bench", "fig14_bench_regen_power.png", ("regen_power_w",),
         "Figure 14 analogue: bench 2 Hz / 30 mm, regenerated power", "P_reg (W)", "W"),
    ]
    for which, fname, names, title, ylabel, unit in specs:
        m = series[which]
        y = _series(m, *names)
        road = t2_road if which == "table2" else b_road
        t = np.arange(y.shape[1]) * road.dt_s
        window = None if which == "table2" else (road.duration_s - 2.0, road.duration_s)
        before_after_series(out / fname, t, y[0], y[1], title=title, ylabel=ylabel, rms_unit=unit, window_s=window)
        written.append(str(out / fname))
    return written


def print_report(r: dict[str, Any], stream=sys.stdout) -> None:
    p = PAPER_TABLE2
    print(f"before: {r['params']['before']['source']}   after: {r['params']['after']['source']}", file=stream)
    print(f"Table 2 ({r['roads']['table2']}), headline policy {r['headline_policy']}:", file=stream)
    print(f"  {'':11s} {'before':>9s} {'paper':>9s} {'diff%':>7s} | {'after':>9s} {'paper':>9s} {'diff%':>7s} | "
          f"{'change%':>8s} {'paper':>8s} {'vs%':>7s}", file=stream)
    c = r["comparison"]
    for k in KEYS:
        t = r["table2"]
        print(f"  {k + ' ' + UNITS[k]:11s} {t['before'][k]:9.4g} {p['before'][k]:9.4g} "
              f"{c['table2_absolute_diff_pct']['before'][k]:+7.1f} | {t['after'][k]:9.4g} {p['after'][k]:9.4g} "
              f"{c['table2_absolute_diff_pct']['after'][k]:+7.1f} | {t['change_pct'][k]:+8.2f} "
              f"{p['change_pct'][k]:+8.2f} {c['table2_change_vs_paper_pct'][k]:+7.1f}", file=stream)
    b = r["bench"]
    print(f"Bench ({r['roads']['bench']}):", file=stream)
    for k in BENCH_KEYS:
        print(f"  {k + ' ' + UNITS[k]:11s} {b['before'][k]:9.4g} -> {b['after'][k]:9.4g}  change "
              f"{b['change_pct'][k]:+7.2f} %  paper {PAPER_BENCH['change_pct'][k]:+7.2f} %  "
              f"vs {c['bench_change_vs_paper_pct'][k]:+7.1f} %", file=stream)
    print(f"  targets met: {', '.join(f'{k}={v}' for k, v in c['targets_met'].items())}", file=stream)
    print("All policies (change % before -> after; Table 2 | bench):", file=stream)
    for pol, blk in r["policies"].items():
        t, bb = blk["table2"], blk["bench"]
        print(f"  {pol:20s} " + " ".join(f"{k} {t['change_pct'][k]:+6.1f}" for k in KEYS)
              + " | " + " ".join(f"{k} {bb['change_pct'][k]:+6.1f}" for k in BENCH_KEYS)
              + f"   (Preg {t['before']['sigma_preg']:.1f} -> {t['after']['sigma_preg']:.1f} W)", file=stream)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--before", default="calibrated_before",
                   help="parameter set before optimisation (name or TOML path; default calibrated_before)")
    p.add_argument("--after", default="calibrated",
                   help="parameter set after optimisation, the Table 1 optimum (default calibrated)")
    p.add_argument("--policy", action="append", choices=POLICIES, dest="policies",
                   help="policy to run (repeatable; default all; the paper's literal rule is always run)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated time (default 10 s)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S", help="time step (default 1e-3 s)")
    p.add_argument("--road-seed", type=int, default=1)
    p.add_argument("--json", metavar="OUT", required=True, help="write the report as JSON")
    p.add_argument("--plots", metavar="DIR", help="write the Figure 9-11 and 13-14 analogues here")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    check_executor_args(args)
    t2 = table2_road(args.duration, args.dt, args.road_seed)
    bb = bench_road(args.duration, args.dt)
    before = load_params(args.before)
    after = load_params(args.after)
    with executor_from_args(args) as ex:
        r = reproduce(ex, before, after, policies=tuple(args.policies or POLICIES), t2_road=t2, b_road=bb,
                      plots_dir=Path(args.plots) if args.plots else None,
                      progress=lambda m: print(f"[reproduce] {m}", file=sys.stderr, flush=True))
    print_report(r)
    write_json_atomic(args.json, r)
    return 0
