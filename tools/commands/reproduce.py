"""`eha reproduce --json OUT`: Table 2 and the 2 Hz / 30 mm bench test side by side with the
paper's (tools.reproduce does the work, tools.paper holds the published figures)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from eha_common.fileio import write_json_atomic
from plant_sim.params import load_params
from tools.executor import POLICIES, add_executor_arguments, check_executor_args, executor_from_args
from tools.paper import BENCH_KEYS, KEYS, PAPER_BENCH, PAPER_TABLE2, UNITS, bench_road, table2_road
from tools.reproduce import reproduce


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
